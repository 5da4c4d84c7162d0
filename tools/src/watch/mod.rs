//! `eatrctl watch`: a live view of a running system in the terminal.
//!
//! Roles and their states (from [`crate::status::Monitor`], so exactly what `eatrctl status` shows),
//! the executor's mode, buffer depth, clamps and deadline misses, topic rates and latencies, and
//! one joint's commanded against measured position over the last [`HISTORY_S`] seconds.
//!
//! The pure part, [`WatchModel`], ingests samples and the typed status and produces a
//! [`view::View`]; the rest reads shared memory ([`source`]) and draws it, with ratatui on a terminal
//! ([`draw`], [`terminal`]) or as plain text with `--plain` ([`text`]), on one refresh
//! schedule ([`refresh`]). The pieces:
//!
//! - [`meters`]: rates from sequence numbers and the bounded joint history, the two
//!   measurements a latest-wins reader can still make exactly;
//! - [`model`]: the samples a watch keeps, and how a command is paired with the measurement
//!   it was in effect for;
//! - [`view`]: what a frame shows, derived from the model alone, so it is tested without a
//!   system or a terminal.
//!
//! Exit codes: 0 quit (`q`, Esc, Ctrl-C, SIGTERM) or `--frames` drawn; 1 a terminal or
//! shared-memory error; 2 bad arguments or config, an unknown joint, or standard output is not
//! a terminal and `--plain` was not given.

mod draw;
#[cfg(test)]
mod fixtures;
mod meters;
mod model;
mod refresh;
mod source;
mod terminal;
mod text;
mod view;

use model::WatchModel;

use eatr_rt_config::Config;
use std::io::IsTerminal;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// Seconds of the joint's history the view shows.
pub const HISTORY_S: f64 = 15.0;
/// Rates are measured over this window.
pub const RATE_WINDOW_NS: u64 = 2_000_000_000;
/// At most this many joint samples are kept (a bound beyond the time span).
pub const HISTORY_CAPACITY: usize = 4096;

/// Options of `eatrctl watch`.
#[derive(clap::Args, Debug, Clone)]
pub struct WatchArgs {
    /// The joint whose commanded and measured position is plotted (default: the first joint
    /// of `robot.joints`).
    #[arg(long, value_name = "NAME")]
    pub joint: Option<String>,
    /// Refresh period, in ms.
    #[arg(long, default_value_t = 200, value_name = "MS",
          value_parser = clap::value_parser!(u64).range(10..=60_000))]
    pub period_ms: u64,
    /// Draw this many frames, then exit.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: Option<u64>,
    /// Print one plain-text snapshot per refresh instead of the terminal view (for logs,
    /// pipes and tests).
    #[arg(long)]
    pub plain: bool,
}

/// Index of joint `wanted` in `names` (the order of `q` in every sample); the first joint when
/// none is asked for.
pub fn find_joint(names: &[&str], wanted: Option<&str>) -> Result<usize, String> {
    let Some(wanted) = wanted else {
        return if names.is_empty() {
            Err("the config has no joints".into())
        } else {
            Ok(0)
        };
    };
    if let Some(i) = names.iter().position(|n| *n == wanted) {
        return Ok(i);
    }
    // Names that contain what was typed first (`knee` → left_knee, right_knee), else the first.
    let lower = wanted.to_lowercase();
    let mut similar: Vec<&str> = names
        .iter()
        .copied()
        .filter(|n| !lower.is_empty() && n.to_lowercase().contains(&lower))
        .collect();
    let hint = if similar.is_empty() {
        "valid names include"
    } else {
        "did you mean"
    };
    if similar.is_empty() {
        similar = names.to_vec();
    }
    let shown = similar.len().min(6);
    let more = if similar.len() > shown { ", ..." } else { "" };
    Err(format!(
        "unknown joint {wanted:?}; {hint} {}{more} ({} joints in robot.joints)",
        similar[..shown].join(", "),
        names.len()
    ))
}

/// `eatrctl watch`: returns the exit code.
pub fn run(config: &Config, args: &WatchArgs) -> u8 {
    let names = config.robot.joint_names();
    let joint = match find_joint(&names, args.joint.as_deref()) {
        Ok(j) => j,
        Err(e) => {
            eatr_tools::esay!("eatrctl watch: {e}");
            return 2;
        }
    };
    if !args.plain && !std::io::stdout().is_terminal() {
        eatr_tools::esay!(
            "eatrctl watch: standard output is not a terminal; run it in a terminal, or pass \
             --plain for one plain-text snapshot per refresh (for logs and pipes)"
        );
        return 2;
    }
    // SIGTERM and SIGHUP (and SIGINT in plain mode; in the terminal view Ctrl-C is a key) end
    // the watch through its loop, so the terminal is always restored.
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
        signal_hook::consts::SIGINT,
    ] {
        if let Err(e) = signal_hook::flag::register(signal, Arc::clone(&stop)) {
            eatr_tools::esay!("eatrctl watch: cannot handle signal {signal}: {e}");
            return 1;
        }
    }
    let tick_period_ns = (1e9 / config.executor.rate_hz) as u64;
    let model = WatchModel::new(joint, names[joint], tick_period_ns);
    let source = source::Source::new(config);
    let result = if args.plain {
        refresh::run_plain(source, model, args, &stop)
    } else {
        refresh::run_terminal(source, model, args, &stop)
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            eatr_tools::esay!("eatrctl watch: {e}");
            1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_joint_is_the_first_and_names_are_found() {
        let names = ["left_hip_pitch", "left_knee", "right_knee"];
        assert_eq!(find_joint(&names, None), Ok(0));
        assert_eq!(find_joint(&names, Some("right_knee")), Ok(2));
        assert!(find_joint(&[], None).is_err());
    }

    #[test]
    fn an_unknown_joint_lists_similar_or_some_valid_names() {
        let names = ["left_hip_pitch", "left_knee", "right_knee"];
        let err = find_joint(&names, Some("knee")).unwrap_err();
        assert!(err.contains("unknown joint \"knee\""), "{err}");
        assert!(err.contains("did you mean left_knee, right_knee"), "{err}");
        let err = find_joint(&names, Some("elbow")).unwrap_err();
        assert!(
            err.contains("valid names include left_hip_pitch, left_knee, right_knee"),
            "{err}"
        );
        assert!(err.contains("3 joints"), "{err}");
        let many: Vec<String> = (0..33).map(|i| format!("j{i}")).collect();
        let many: Vec<&str> = many.iter().map(String::as_str).collect();
        let err = find_joint(&many, Some("x")).unwrap_err();
        assert!(err.contains("j0, j1, j2, j3, j4, j5, ..."), "{err}");
        // Case matters for a match (names are identifiers), not for suggestions.
        let err = find_joint(&names, Some("LEFT_KNEE")).unwrap_err();
        assert!(err.contains("did you mean left_knee"), "{err}");
    }
}
