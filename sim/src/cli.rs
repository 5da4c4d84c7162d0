//! `eatrctl sim render` and `eatrctl sim episode`: argument checks (always) and the runs (with
//! the `mujoco` feature; without it they answer [`SimError::NoMujoco`] after the arguments).

use std::path::{Path, PathBuf};

use eatr_rt_config::Config;

use crate::episode::{Condition, PositionSet};
use crate::policy::LockstepPolicy;
use crate::SimError;

/// `--set JOINT=RAD,...`: joint indices (config order) and positions, inside the joint limits.
pub fn parse_set(text: &str, config: &Config) -> Result<Vec<(usize, f64)>, SimError> {
    let mut out = Vec::new();
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (name, value) = item
            .split_once('=')
            .ok_or_else(|| SimError::bad("--set", format!("{item:?} is not JOINT=RAD")))?;
        let name = name.trim();
        let index = config
            .robot
            .joints
            .iter()
            .position(|j| j.name == name)
            .ok_or_else(|| {
                SimError::bad(
                    "--set",
                    format!(
                        "unknown joint {name:?}; the joints are: {}",
                        config.robot.joint_names().join(", ")
                    ),
                )
            })?;
        let rad: f64 = value.trim().parse().map_err(|_| {
            SimError::bad(
                "--set",
                format!("{name}: {value:?} is not a number of radians"),
            )
        })?;
        let l = &config.robot.joints[index].limits;
        if !(rad.is_finite() && rad >= l.pos_min_rad && rad <= l.pos_max_rad) {
            return Err(SimError::bad(
                "--set",
                format!(
                    "{name}={rad} is outside its limits [{}, {}] rad",
                    l.pos_min_rad, l.pos_max_rad
                ),
            ));
        }
        out.push((index, rad));
    }
    Ok(out)
}

/// Arguments of `sim render`.
#[derive(Debug, Clone)]
pub struct RenderArgs {
    pub seed: u64,
    pub condition: Condition,
    pub positions: PositionSet,
    /// `--set`, unparsed (checked against the config first).
    pub set: Option<String>,
    pub left: PathBuf,
    pub right: PathBuf,
    /// How long the robot settles before the views are taken, s.
    pub settle_s: f64,
}

/// The policies a lockstep episode runs: the scripted expert and the EATR-Stereo network
/// (the caller loads it: [`EpisodeRunner::run`]).
pub const POLICIES: [&str; 2] = ["expert", "model"];

/// Arguments of `sim episode`.
#[derive(Debug, Clone)]
pub struct EpisodeArgs {
    pub policy: String,
    pub seed: u64,
    pub condition: Condition,
    pub positions: PositionSet,
    pub instruction: Option<String>,
    /// The `place` subtask's instruction instead of the task's (it must name a basket); the
    /// other subtasks keep theirs. Not with `instruction`.
    pub place_instruction: Option<String>,
    pub timeout_s: f64,
    pub latency_s: f64,
}

/// An output file can be written: its folder exists (checked before anything runs).
pub fn check_output(path: &Path) -> Result<(), SimError> {
    let parent = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !parent.is_dir() {
        return Err(SimError::bad(
            "output",
            format!(
                "{}: the folder {} does not exist",
                path.display(),
                parent.display()
            ),
        ));
    }
    Ok(())
}

/// Checks every argument of `sim render` before anything starts.
pub fn check_render(config: &Config, args: &RenderArgs) -> Result<Vec<(usize, f64)>, SimError> {
    let set = match &args.set {
        Some(text) => parse_set(text, config)?,
        None => Vec::new(),
    };
    check_output(&args.left)?;
    check_output(&args.right)?;
    if !(args.settle_s >= 0.0 && args.settle_s.is_finite()) {
        return Err(SimError::bad(
            "--settle-s",
            format!("must be >= 0, got {}", args.settle_s),
        ));
    }
    crate::mjcf::check_joint_set(config)?;
    Ok(set)
}

/// Checks every argument of `sim episode` before anything starts.
pub fn check_episode(config: &Config, args: &EpisodeArgs) -> Result<(), SimError> {
    if !POLICIES.contains(&args.policy.as_str()) {
        return Err(SimError::bad(
            "--policy",
            format!(
                "{:?}: the policies that run in lockstep are {}",
                args.policy,
                POLICIES.join(", ")
            ),
        ));
    }
    if !(args.timeout_s > 0.0 && args.timeout_s.is_finite()) {
        return Err(SimError::bad(
            "--timeout-s",
            format!("must be > 0, got {}", args.timeout_s),
        ));
    }
    if !(args.latency_s >= 0.0 && args.latency_s.is_finite()) {
        return Err(SimError::bad(
            "--latency-ms",
            format!("must be >= 0, got {} s", args.latency_s),
        ));
    }
    if args.instruction.is_some() && args.place_instruction.is_some() {
        return Err(SimError::bad(
            "--instruction",
            "one instruction for the whole episode replaces the task's, place's included: \
             give it or a place instruction, not both",
        ));
    }
    for (what, text) in [
        ("--instruction", &args.instruction),
        ("place instruction", &args.place_instruction),
    ] {
        let Some(text) = text else { continue };
        if text.len() > 256 {
            return Err(SimError::bad(what, "at most 256 bytes"));
        }
        if crate::instruction::basket_target(text).is_none() {
            return Err(SimError::bad(
                what,
                format!("{text:?} names no basket (red, blue, left or right)"),
            ));
        }
    }
    crate::mjcf::check_joint_set(config)?;
    Ok(())
}

#[cfg(not(feature = "mujoco"))]
pub fn render(config: &Config, args: &RenderArgs) -> Result<serde_json::Value, SimError> {
    check_render(config, args)?;
    Err(SimError::NoMujoco)
}

/// Renders the two head views of the episode's scene after the robot settles at home (or at
/// the joints given) and returns the contract's JSON object.
#[cfg(feature = "mujoco")]
pub fn render(config: &Config, args: &RenderArgs) -> Result<serde_json::Value, SimError> {
    use crate::{EpisodeSpec, Renderer, World};
    let set = check_render(config, args)?;
    let spec = EpisodeSpec::sample(args.seed, args.condition, args.positions);
    let mut world = World::new(config, spec)?;
    // EGL before the physics runs: a missing driver fails before anything else happens.
    let mut renderer = Renderer::new(config)?;
    let mut q: Vec<f64> = config.robot.joints.iter().map(|j| j.home_rad).collect();
    for &(j, rad) in &set {
        q[j] = rad;
    }
    world.hold(config, &q, args.settle_s);
    let state = world.state();
    let n = renderer.view_bytes();
    let (mut left, mut right) = (vec![0u8; n], vec![0u8; n]);
    let view = renderer.render(&state, &mut left, &mut right)?;
    let k = renderer.intrinsics();
    write_png(&args.left, &left, k.width_px, k.height_px)?;
    write_png(&args.right, &right, k.width_px, k.height_px)?;
    let px = |p: Option<[f64; 2]>| p.map(|[u, v]| serde_json::json!([u, v]));
    Ok(serde_json::json!({
        "seed": args.seed,
        "condition": args.condition.as_str(),
        "positions": args.positions.as_str(),
        "bottle_px": { "left": px(view.bottle_px[0]), "right": px(view.bottle_px[1]) },
        "bottle_visible_fraction": { "left": view.visible_fraction[0], "right": view.visible_fraction[1] },
    }))
}

/// Runs lockstep episodes of any [`LockstepPolicy`], with one EGL context for all of them
/// when the policy looks at the head views.
pub struct EpisodeRunner {
    #[cfg(feature = "mujoco")]
    renderer: Option<crate::Renderer>,
    /// `--trace`: one JSON line per executor tick of every episode run.
    #[cfg(feature = "mujoco")]
    trace: Option<Trace>,
}

/// Where a traced episode's ticks go, and the file's name for its errors.
#[cfg(feature = "mujoco")]
struct Trace {
    path: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
}

impl EpisodeRunner {
    /// A runner; `views`: open the renderer (EGL) for a policy that looks.
    #[cfg(feature = "mujoco")]
    pub fn new(config: &Config, views: bool) -> Result<Self, SimError> {
        let renderer = if views {
            Some(crate::Renderer::new(config)?)
        } else {
            None
        };
        Ok(Self {
            renderer,
            trace: None,
        })
    }

    /// Writes every executor tick of the episodes it runs to `path` (created or truncated),
    /// one JSON object a line: seed, tick, episode time, the subtask in progress, the
    /// instruction in force, the measured joints and the command sent (config order, rad),
    /// both grippers' grasp points and the bottle's position (world frame, m). A run of the
    /// network and the running system's recording of the same scene compare tick by tick.
    #[cfg(feature = "mujoco")]
    pub fn trace_to(mut self, path: &Path) -> Result<Self, SimError> {
        check_output(path)?;
        let file = std::fs::File::create(path).map_err(|source| SimError::Io {
            path: path.display().to_string(),
            source,
        })?;
        self.trace = Some(Trace {
            path: path.to_path_buf(),
            out: std::io::BufWriter::new(file),
        });
        Ok(self)
    }

    #[cfg(not(feature = "mujoco"))]
    pub fn trace_to(self, _path: &Path) -> Result<Self, SimError> {
        Err(SimError::NoMujoco)
    }

    #[cfg(not(feature = "mujoco"))]
    pub fn new(_config: &Config, _views: bool) -> Result<Self, SimError> {
        Err(SimError::NoMujoco)
    }

    /// Runs episode `args` driven by `policy` (fresh for the episode) and returns what it
    /// did (`sim episode --json` prints it).
    #[cfg(feature = "mujoco")]
    pub fn run(
        &mut self,
        config: &Config,
        args: &EpisodeArgs,
        policy: &mut dyn LockstepPolicy,
    ) -> Result<crate::EpisodeResult, SimError> {
        use crate::{EpisodeSpec, Lockstep};
        check_episode(config, args)?;
        let spec = EpisodeSpec::sample(args.seed, args.condition, args.positions);
        let mut trace = self.trace.as_mut();
        let seed = args.seed;
        let result = Lockstep::new(config, lockstep_settings(config, args)?)?.run_episode_with(
            spec,
            policy,
            self.renderer.as_mut(),
            |tick| match trace.as_deref_mut() {
                Some(trace) => trace.write(seed, tick),
                None => Ok(()),
            },
        )?;
        if let Some(trace) = self.trace.as_mut() {
            trace.flush()?;
        }
        Ok(result)
    }

    /// [`EpisodeRunner::run`] with a fresh scripted expert as the policy.
    #[cfg(feature = "mujoco")]
    pub fn run_expert(
        &mut self,
        config: &Config,
        args: &EpisodeArgs,
    ) -> Result<crate::EpisodeResult, SimError> {
        let mut expert = crate::Expert::new(config)?;
        self.run(config, args, &mut expert)
    }

    #[cfg(not(feature = "mujoco"))]
    pub fn run_expert(
        &mut self,
        config: &Config,
        args: &EpisodeArgs,
    ) -> Result<crate::EpisodeResult, SimError> {
        check_episode(config, args)?;
        Err(SimError::NoMujoco)
    }

    #[cfg(not(feature = "mujoco"))]
    pub fn run(
        &mut self,
        config: &Config,
        args: &EpisodeArgs,
        _policy: &mut dyn LockstepPolicy,
    ) -> Result<crate::EpisodeResult, SimError> {
        check_episode(config, args)?;
        Err(SimError::NoMujoco)
    }
}

#[cfg(feature = "mujoco")]
impl Trace {
    fn write(&mut self, seed: u64, tick: &crate::TickRecord<'_>) -> Result<(), SimError> {
        use std::io::Write;
        let line = serde_json::json!({
            "seed": seed,
            "tick": tick.tick,
            "t_s": tick.t_s,
            "subtask": tick.subtask,
            "instruction": tick.instruction,
            "q_rad": tick.q_rad,
            "q_target_rad": tick.q_target_rad,
            "grasp_site_m": tick.world.grasp_site_m,
            "bottle_m": tick.world.bottle.pos_m,
        });
        writeln!(self.out, "{line}").map_err(|source| self.error(source))
    }

    fn flush(&mut self) -> Result<(), SimError> {
        use std::io::Write;
        self.out.flush().map_err(|source| self.error(source))
    }

    fn error(&self, source: std::io::Error) -> SimError {
        SimError::Io {
            path: self.path.display().to_string(),
            source,
        }
    }
}

/// One frame of a demonstration: an executor tick as the lockstep saw it, and the two views
/// rendered from the world at that tick.
#[derive(Debug)]
pub struct DemoFrame<'a> {
    /// Episode time, s.
    pub t_s: f64,
    /// Joint positions at the tick, config order, rad.
    pub q_rad: &'a [f64],
    /// The base's orientation, w x y z.
    pub base_quat_wxyz: [f64; 4],
    /// The executor's command of the tick, config order, rad.
    pub q_target_rad: &'a [f64],
    /// The subtask in progress.
    pub subtask: Option<&'static str>,
    /// The instruction in force.
    pub instruction: &'a str,
    /// Primary (left) and auxiliary (right) views, RGB8, row-major, top row first.
    pub left_rgb: &'a [u8],
    pub right_rgb: &'a [u8],
    pub width_px: u32,
    pub height_px: u32,
}

/// Records expert episodes in lockstep with both views rendered at every executor tick
/// (`eatrctl demo`): one EGL context for every episode it records.
pub struct DemoRecorder {
    #[cfg(feature = "mujoco")]
    renderer: crate::Renderer,
    #[cfg(feature = "mujoco")]
    views: (Vec<u8>, Vec<u8>),
}

impl DemoRecorder {
    /// Opens the renderer (EGL) for the task world of `config`.
    #[cfg(feature = "mujoco")]
    pub fn new(config: &Config) -> Result<Self, SimError> {
        let renderer = crate::Renderer::new(config)?;
        let n = renderer.view_bytes();
        Ok(Self {
            renderer,
            views: (vec![0u8; n], vec![0u8; n]),
        })
    }

    #[cfg(not(feature = "mujoco"))]
    pub fn new(_config: &Config) -> Result<Self, SimError> {
        Err(SimError::NoMujoco)
    }

    /// Runs one expert episode (as `sim episode` would) and hands every tick with its two
    /// views to `on_frame`; returns the episode's result object (`sim episode`'s JSON).
    #[cfg(feature = "mujoco")]
    pub fn record(
        &mut self,
        config: &Config,
        args: &EpisodeArgs,
        mut on_frame: impl FnMut(&DemoFrame<'_>) -> Result<(), SimError>,
    ) -> Result<serde_json::Value, SimError> {
        use crate::{EpisodeSpec, Lockstep};
        check_episode(config, args)?;
        let settings = lockstep_settings(config, args)?;
        let spec = EpisodeSpec::sample(args.seed, args.condition, args.positions);
        let k = self.renderer.intrinsics();
        let Self { renderer, views } = self;
        let result = Lockstep::new(config, settings)?.run_episode_observed(spec, |tick| {
            let (left, right) = (&mut views.0, &mut views.1);
            renderer.render(tick.world, left, right)?;
            on_frame(&DemoFrame {
                t_s: tick.t_s,
                q_rad: tick.q_rad,
                base_quat_wxyz: tick.base_quat_wxyz,
                q_target_rad: tick.q_target_rad,
                subtask: tick.subtask,
                instruction: tick.instruction,
                left_rgb: left,
                right_rgb: right,
                width_px: k.width_px,
                height_px: k.height_px,
            })
        })?;
        serde_json::to_value(&result).map_err(|e| SimError::State(e.to_string()))
    }

    #[cfg(not(feature = "mujoco"))]
    pub fn record(
        &mut self,
        config: &Config,
        args: &EpisodeArgs,
        _on_frame: impl FnMut(&DemoFrame<'_>) -> Result<(), SimError>,
    ) -> Result<serde_json::Value, SimError> {
        check_episode(config, args)?;
        Err(SimError::NoMujoco)
    }
}

/// The lockstep's settings for `args`: the config's (the task's instructions, subtask by
/// subtask), with the episode's one instruction if it gives one, its timeout and charged
/// latency.
#[cfg(feature = "mujoco")]
fn lockstep_settings(
    config: &Config,
    args: &EpisodeArgs,
) -> Result<crate::LockstepSettings, SimError> {
    let instructions = match &args.instruction {
        Some(text) => crate::Instructions::One(text.clone()),
        None => crate::Instructions::of_task(config)?,
    };
    let instructions = match &args.place_instruction {
        Some(text) => instructions.with_place(text),
        None => instructions,
    };
    let mut settings = crate::LockstepSettings::with_instructions(config, instructions);
    settings.timeout_s = args.timeout_s;
    settings.policy_latency_s = args.latency_s;
    Ok(settings)
}

#[cfg(feature = "mujoco")]
fn write_png(path: &Path, rgb: &[u8], width: u32, height: u32) -> Result<(), SimError> {
    let io = |source| SimError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, width, height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder
            .write_header()
            .map_err(|e| io(std::io::Error::other(e.to_string())))?;
        writer
            .write_image_data(rgb)
            .map_err(|e| io(std::io::Error::other(e.to_string())))?;
    }
    eatr_rt_config::files::write_output(path, &bytes).map_err(|e| io(std::io::Error::other(e)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_parses_and_names_unknown_joints() {
        let config = Config::load(None).unwrap();
        let set = parse_set("head_yaw=0.4, waist_pitch=-0.1", &config).unwrap();
        assert_eq!(set.len(), 2);
        assert_eq!(config.robot.joints[set[0].0].name, "head_yaw");
        let e = parse_set("neck_tilt=0.1", &config).unwrap_err().to_string();
        assert!(e.contains("neck_tilt") && e.contains("head_pitch"), "{e}");
        let e = parse_set("head_yaw=3.0", &config).unwrap_err().to_string();
        assert!(e.contains("outside its limits"), "{e}");
        assert!(parse_set("head_yaw", &config).is_err());
    }

    #[test]
    fn episode_arguments_are_checked_first() {
        let config = Config::load(None).unwrap();
        let mut args = EpisodeArgs {
            policy: "expert".into(),
            seed: 1,
            condition: Condition::Clean,
            positions: PositionSet::Id,
            instruction: Some("put it in the red basket".into()),
            place_instruction: None,
            timeout_s: 120.0,
            latency_s: 0.05,
        };
        check_episode(&config, &args).unwrap();
        args.instruction = Some("dance".into());
        assert!(check_episode(&config, &args)
            .unwrap_err()
            .to_string()
            .contains("names no basket"));
        args.instruction = None;
        args.policy = "network".into();
        assert!(check_episode(&config, &args).is_err());
    }
}
