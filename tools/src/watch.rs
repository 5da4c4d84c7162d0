//! `eatrctl watch`: a live view of a running system in the terminal.
//!
//! Roles and their states (from [`status::Monitor`], so exactly what `eatrctl status` shows),
//! the executor's mode, buffer depth, clamps and deadline misses, topic rates and latencies, and
//! one joint's commanded against measured position over the last [`HISTORY_S`] seconds.
//!
//! The pure part, [`WatchModel`], ingests samples and produces a [`View`]; the rest reads
//! shared memory ([`Source`]) and draws (ratatui on a terminal, or plain text with `--plain`).
//!
//! Exit codes: 0 quit (`q`, Esc, Ctrl-C, SIGTERM) or `--frames` drawn; 1 a terminal or
//! shared-memory error; 2 bad arguments or config, an unknown joint, or standard output is not
//! a terminal and `--plain` was not given.

use crate::status::{self, Monitor};
use eatr_rt_config::Config;
use eatr_shm_schema::ipc::{monotonic_ns, Subscriber};
use eatr_shm_schema::services::{ExecutorStateTopic, JointCommandTopic, ProprioStateTopic};
use eatr_shm_schema::{ExecutorState, JointCommand, Mode, ProprioState, MAX_DOF};
use serde_json::Value;
use std::collections::VecDeque;
use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Seconds of the joint's history the view shows.
pub const HISTORY_S: f64 = 15.0;
/// Rates are measured over this window.
pub const RATE_WINDOW_NS: u64 = 2_000_000_000;
/// At most this many joint samples are kept (a bound beyond the time span).
pub const HISTORY_CAPACITY: usize = 4096;
/// Commands not yet matched by a measured sample; beyond it the oldest are kept unpaired.
const PENDING_CAPACITY: usize = 256;
/// Shared memory is read at least this often, whatever the refresh period.
const SAMPLE_PERIOD: Duration = Duration::from_millis(50);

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

/// A rate from `(t_ns, count)` points over a sliding window: `count` is a sequence number or
/// a counter, so a reader that misses samples (latest-wins topics) still measures the rate.
#[derive(Debug, Clone)]
pub struct RateMeter {
    window_ns: u64,
    points: VecDeque<(u64, u64)>,
}

impl RateMeter {
    pub fn new(window_ns: u64) -> Self {
        Self {
            window_ns,
            points: VecDeque::new(),
        }
    }

    /// Adds a point. A point not newer than the last is ignored (the same sample seen again);
    /// a count below the last one (the writer restarted) starts the meter over.
    pub fn push(&mut self, t_ns: u64, count: u64) {
        if let Some(&(t, c)) = self.points.back() {
            if t_ns <= t {
                return;
            }
            if count < c {
                self.points.clear();
            }
        }
        self.points.push_back((t_ns, count));
        // Keep one point at or before the window's start, so the window is always spanned.
        while self.points.len() > 2 && self.points[1].0 + self.window_ns <= t_ns {
            self.points.pop_front();
        }
    }

    /// Counts per second over the window; 0 when nothing came for a whole window before
    /// `now_ns`; `None` before two points.
    pub fn rate_hz(&self, now_ns: u64) -> Option<f64> {
        let (&(t0, c0), &(t1, c1)) = (self.points.front()?, self.points.back()?);
        if now_ns.saturating_sub(t1) > self.window_ns {
            return Some(0.0);
        }
        (t1 > t0).then(|| (c1 - c0) as f64 / ((t1 - t0) as f64 / 1e9))
    }

    /// The newest point.
    pub fn last(&self) -> Option<(u64, u64)> {
        self.points.back().copied()
    }
}

/// One point of the joint's history: the measured position at `t_ns` and the target that was
/// in effect then (the newest command sent at or before it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointSample {
    pub t_ns: u64,
    pub commanded: Option<f64>,
    pub measured: Option<f64>,
}

/// The joint's history: at most `span_ns` back from the newest sample and `capacity` samples.
#[derive(Debug, Clone)]
pub struct History {
    span_ns: u64,
    capacity: usize,
    samples: VecDeque<JointSample>,
}

impl History {
    pub fn new(span_ns: u64, capacity: usize) -> Self {
        Self {
            span_ns,
            capacity: capacity.max(1),
            samples: VecDeque::new(),
        }
    }

    /// Appends a sample; one older than the newest is dropped (clocks only move forward).
    pub fn push(&mut self, sample: JointSample) {
        if self.samples.back().is_some_and(|s| sample.t_ns < s.t_ns) {
            return;
        }
        self.samples.push_back(sample);
        while self.samples.len() > self.capacity
            || self
                .samples
                .front()
                .is_some_and(|s| s.t_ns + self.span_ns < sample.t_ns)
        {
            self.samples.pop_front();
        }
    }

    pub fn samples(&self) -> impl Iterator<Item = &JointSample> {
        self.samples.iter()
    }

    #[cfg(test)]
    fn len(&self) -> usize {
        self.samples.len()
    }
}

/// What the executor last said about itself (`executor/state`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecutorSnapshot {
    pub t_ns: u64,
    pub seq: u64,
    pub tick: u64,
    pub epoch: u32,
    pub mode: Option<Mode>,
    pub buffer_depth_ticks: u32,
    pub tick_period_ns: u64,
    pub last_chunk_obs_tick: u64,
}

/// The pure state of the view: samples in, [`View`] out.
#[derive(Debug, Clone)]
pub struct WatchModel {
    joint: usize,
    joint_name: String,
    /// The executor's tick period from the config, until `executor/state` says otherwise.
    tick_period_ns: u64,
    history: History,
    /// Commands newer than the newest measured sample, oldest first: `(t_ns, q)`.
    pending: VecDeque<(u64, Option<f64>)>,
    /// The newest command at or before the newest measured sample.
    in_effect: Option<f64>,
    last_command: Option<(u64, u64, Option<f64>)>,
    last_measured: Option<(u64, Option<f64>)>,
    commands: RateMeter,
    proprio: RateMeter,
    states: RateMeter,
    commands_seen: u64,
    commands_lost: u64,
    commands_wrong_dof: u64,
    executor: Option<ExecutorSnapshot>,
    /// Clamp totals (pos, vel, acc) and deadline misses against executor time (tick x period).
    clamps: [RateMeter; 3],
    deadline_misses: RateMeter,
    status: Value,
    status_t_ns: u64,
    note: Option<String>,
}

/// Everything a frame shows, as text and points.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// `running`, `degraded` or `stopped`.
    pub system: String,
    /// `eatrctl status`'s JSON, from which the roles table is drawn.
    pub status: Value,
    /// The roles table: ROLE, ALIVE, PID, STATE, RATE_HZ, AGE_MS, DETAILS.
    pub roles: Vec<[String; 7]>,
    pub mode: Option<Mode>,
    /// Labelled values: the executor panel.
    pub executor: Vec<(String, String)>,
    /// Labelled values: rates and latencies.
    pub rates: Vec<(String, String)>,
    pub joint: JointView,
    /// A connection problem, shown instead of silently showing nothing.
    pub note: Option<String>,
}

/// The joint's plot: `(seconds before now, rad)` points.
#[derive(Debug, Clone, PartialEq)]
pub struct JointView {
    pub name: String,
    pub index: usize,
    pub commanded: Vec<(f64, f64)>,
    pub measured: Vec<(f64, f64)>,
    pub last_commanded: Option<f64>,
    pub last_measured: Option<f64>,
    /// Y range covering both series, with a margin; `[-1, 1]` without data.
    pub y_bounds: [f64; 2],
    pub span_s: f64,
}

impl WatchModel {
    pub fn new(joint: usize, joint_name: &str, tick_period_ns: u64) -> Self {
        let meter = || RateMeter::new(RATE_WINDOW_NS);
        Self {
            joint,
            joint_name: joint_name.to_string(),
            tick_period_ns: tick_period_ns.max(1),
            history: History::new((HISTORY_S * 1e9) as u64, HISTORY_CAPACITY),
            pending: VecDeque::new(),
            in_effect: None,
            last_command: None,
            last_measured: None,
            commands: meter(),
            proprio: meter(),
            states: meter(),
            commands_seen: 0,
            commands_lost: 0,
            commands_wrong_dof: 0,
            executor: None,
            clamps: [meter(), meter(), meter()],
            deadline_misses: meter(),
            status: Value::Null,
            status_t_ns: 0,
            note: None,
        }
    }

    #[cfg(test)]
    fn history(&self) -> &History {
        &self.history
    }

    /// One `executor/command` sample: `q_targets` holds its `n_joints` targets. Commands are
    /// buffered, so every one is seen; a gap in `seq` counts lost ones.
    pub fn ingest_command(&mut self, t_ns: u64, seq: u64, q_targets: &[f32]) {
        if let Some((_, last_seq, _)) = self.last_command {
            if seq > last_seq + 1 {
                self.commands_lost += seq - last_seq - 1;
            }
        }
        self.commands_seen += 1;
        self.commands.push(t_ns, seq);
        let q = q_targets.get(self.joint).map(|&q| f64::from(q));
        if q.is_none() {
            self.commands_wrong_dof += 1;
        }
        self.last_command = Some((t_ns, seq, q));
        self.pending.push_back((t_ns, q));
        while self.pending.len() > PENDING_CAPACITY {
            // No measured sample for a long while: keep the target alone.
            let (t, q) = self.pending.pop_front().expect("non-empty");
            self.in_effect = q;
            self.history.push(JointSample {
                t_ns: t,
                commanded: q,
                measured: None,
            });
        }
    }

    /// One `proprio/state` sample (the newest; older ones are not seen). `valid` is the joint's
    /// valid bit.
    pub fn ingest_measured(&mut self, t_ns: u64, seq: u64, q: &[f32], valid: bool) {
        self.proprio.push(t_ns, seq);
        while self.pending.front().is_some_and(|&(t, _)| t <= t_ns) {
            self.in_effect = self.pending.pop_front().expect("non-empty").1;
        }
        let measured = q
            .get(self.joint)
            .filter(|_| valid)
            .map(|&q| f64::from(q))
            .filter(|q| q.is_finite());
        self.last_measured = Some((t_ns, measured));
        self.history.push(JointSample {
            t_ns,
            commanded: self.in_effect,
            measured,
        });
    }

    /// One `executor/state` sample.
    pub fn ingest_executor_state(&mut self, state: ExecutorSnapshot) {
        self.states.push(state.t_ns, state.seq);
        if state.tick_period_ns > 0 {
            self.tick_period_ns = state.tick_period_ns;
        }
        self.executor = Some(state);
    }

    /// A status query's JSON (as `eatrctl status --json` prints it), taken at `now_ns`.
    pub fn ingest_status(&mut self, now_ns: u64, json: Value) {
        let executor = &json["roles"]["executor"];
        if let Some(tick) = executor["tick"].as_u64() {
            let t = tick.saturating_mul(self.tick_period_ns);
            for (meter, key) in
                self.clamps
                    .iter_mut()
                    .zip(["clamps_pos", "clamps_vel", "clamps_acc"])
            {
                if let Some(n) = executor["counters"][key].as_u64() {
                    meter.push(t, n);
                }
            }
            if let Some(n) = executor["deadline_misses"].as_u64() {
                self.deadline_misses.push(t, n);
            }
        }
        self.status = json;
        self.status_t_ns = now_ns;
    }

    /// Why samples are missing (a service could not be opened), or `None` to clear it.
    pub fn set_note(&mut self, note: Option<String>) {
        self.note = note;
    }

    /// The frame at `now_ns`.
    pub fn view(&self, now_ns: u64) -> View {
        let status = &self.status;
        let roles: Vec<[String; 7]> = status["roles"]
            .as_object()
            .into_iter()
            .flatten()
            .map(|(name, r)| {
                [
                    name.clone(),
                    if r["alive"].as_bool() == Some(true) {
                        "yes"
                    } else {
                        "no"
                    }
                    .to_string(),
                    status::text(&r["pid"]),
                    status::text(&r["state"]),
                    status::text(&r["rate_hz"]),
                    status::text(&r["last_sample_age_ms"]),
                    status::role_details(name, r),
                ]
            })
            .collect();
        let system = status["state"].as_str().unwrap_or("unknown").to_string();
        let ex = &status["roles"]["executor"];
        let ex_alive = ex["alive"].as_bool() == Some(true);
        // The state topic is fresher than health; health's mode when there is no state yet.
        let mode = self
            .executor
            .filter(|_| ex_alive)
            .and_then(|e| e.mode)
            .or_else(|| {
                ex["mode"]
                    .as_str()
                    .and_then(Mode::from_name)
                    .filter(|_| ex_alive)
            });
        let age_ms = |t_ns: u64| format!("{:.1} ms", now_ns.saturating_sub(t_ns) as f64 / 1e6);
        let rate = |meter: &RateMeter| match meter.rate_hz(now_ns) {
            Some(hz) => format!("{hz:.1} Hz"),
            None => "-".to_string(),
        };
        let per_s = |meter: &RateMeter| {
            // Executor time: the rate is per second of ticks, stale or not.
            meter
                .rate_hz(meter.last().map_or(0, |(t, _)| t))
                .map_or("-".to_string(), |r| format!("{r:.1}"))
        };

        let mut executor = Vec::new();
        let e = self.executor.filter(|_| ex_alive);
        executor.push((
            "mode".to_string(),
            mode.map_or("-".to_string(), |m| m.as_str().to_uppercase()),
        ));
        executor.push((
            "tick / epoch".to_string(),
            match e {
                Some(e) => format!("{} / {}", e.tick, e.epoch),
                None => format!(
                    "{} / {}",
                    status::text(&ex["tick"]),
                    status::text(&ex["epoch"])
                ),
            },
        ));
        executor.push((
            "buffer".to_string(),
            match e {
                Some(e) => format!(
                    "{} ticks ({:.2} s)",
                    e.buffer_depth_ticks,
                    f64::from(e.buffer_depth_ticks) * e.tick_period_ns as f64 / 1e9
                ),
                None => format!(
                    "{} ticks",
                    status::text(&ex["counters"]["buffer_depth_ticks"])
                ),
            },
        ));
        executor.push((
            "last chunk obs_tick".to_string(),
            e.map_or("-".to_string(), |e| {
                if e.last_chunk_obs_tick == 0 {
                    "none yet".to_string()
                } else {
                    format!(
                        "{} ({} ticks ago)",
                        e.last_chunk_obs_tick,
                        e.tick.saturating_sub(e.last_chunk_obs_tick)
                    )
                }
            }),
        ));
        let counter = |key: &str| status::text(&ex["counters"][key]);
        executor.push((
            "clamps pos/vel/acc".to_string(),
            format!(
                "{}/{}/{}  ({}/{}/{} per s)",
                counter("clamps_pos"),
                counter("clamps_vel"),
                counter("clamps_acc"),
                per_s(&self.clamps[0]),
                per_s(&self.clamps[1]),
                per_s(&self.clamps[2]),
            ),
        ));
        executor.push((
            "deadline misses".to_string(),
            format!(
                "{}  ({} per s)",
                status::text(&ex["deadline_misses"]),
                per_s(&self.deadline_misses)
            ),
        ));
        executor.push((
            "overruns / missed ticks".to_string(),
            format!(
                "{} / {}",
                status::text(&ex["overruns"]),
                status::text(&ex["missed_ticks"])
            ),
        ));
        executor.push((
            "chunks accepted / too late".to_string(),
            format!(
                "{} / {}  safety trips {}",
                counter("chunks_accepted"),
                counter("chunks_too_late"),
                counter("safety_trips")
            ),
        ));

        let policy = &status["roles"]["policy"];
        let proprio = &status["roles"]["proprio"];
        let mut rates = vec![
            (
                "executor/command".to_string(),
                format!(
                    "{}  age {}  seen {} lost {}",
                    rate(&self.commands),
                    self.last_command
                        .map_or("-".to_string(), |(t, _, _)| age_ms(t)),
                    self.commands_seen,
                    self.commands_lost
                ),
            ),
            (
                "executor/state".to_string(),
                format!(
                    "{}  age {}",
                    rate(&self.states),
                    self.executor.map_or("-".to_string(), |e| age_ms(e.t_ns))
                ),
            ),
            (
                "proprio/state".to_string(),
                format!(
                    "{}  age {}",
                    rate(&self.proprio),
                    self.last_measured
                        .map_or("-".to_string(), |(t, _)| age_ms(t))
                ),
            ),
            (
                "policy latency".to_string(),
                format!(
                    "p50 {} ms  p99 {} ms  chunks {}",
                    status::text(&policy["latency_ms_p50"]),
                    status::text(&policy["latency_ms_p99"]),
                    status::text(&policy["chunks"])
                ),
            ),
            (
                "proprio reply".to_string(),
                format!(
                    "p99 {} us  cycle p99 {} us",
                    status::text(&proprio["counters"]["reply_latency_us_p99"]),
                    status::text(&proprio["counters"]["cycle_cost_us_p99"])
                ),
            ),
            (
                "executor jitter".to_string(),
                format!(
                    "p50 {} us  p99 {} us  max {} us",
                    status::text(&ex["jitter_us_p50"]),
                    status::text(&ex["jitter_us_p99"]),
                    status::text(&ex["jitter_us_max"])
                ),
            ),
        ];
        if self.commands_wrong_dof > 0 {
            rates.push((
                "commands without joint".to_string(),
                self.commands_wrong_dof.to_string(),
            ));
        }

        View {
            system,
            status: status.clone(),
            roles,
            mode,
            executor,
            rates,
            joint: self.joint_view(now_ns),
            note: self.note.clone(),
        }
    }

    fn joint_view(&self, now_ns: u64) -> JointView {
        let x = |t_ns: u64| -(now_ns.saturating_sub(t_ns) as f64 / 1e9);
        let mut commanded = Vec::new();
        let mut measured = Vec::new();
        for s in self.history.samples() {
            if let Some(q) = s.commanded {
                commanded.push((x(s.t_ns), q));
            }
            if let Some(q) = s.measured {
                measured.push((x(s.t_ns), q));
            }
        }
        let (lo, hi) = commanded
            .iter()
            .chain(&measured)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(_, q)| {
                (lo.min(q), hi.max(q))
            });
        let y_bounds = if lo.is_finite() {
            // At least 0.01 rad tall, so a still joint is a flat line, not noise blown up.
            let margin = ((hi - lo) * 0.1).max(0.005);
            [lo - margin, hi + margin]
        } else {
            [-1.0, 1.0]
        };
        JointView {
            name: self.joint_name.clone(),
            index: self.joint,
            commanded,
            measured,
            last_commanded: self.in_effect.or(self.last_command.and_then(|c| c.2)),
            last_measured: self.last_measured.and_then(|m| m.1),
            y_bounds,
            span_s: HISTORY_S,
        }
    }
}

/// A text sparkline of `values` in `width` columns over `bounds` (each column the mean of
/// its values; a space where there is none).
pub fn sparkline(values: &[(f64, f64)], span_s: f64, width: usize, bounds: [f64; 2]) -> String {
    const BARS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];
    let mut sums = vec![(0.0, 0usize); width];
    for &(x, q) in values {
        // x runs from -span_s (oldest) to 0 (now).
        let col = (((x + span_s) / span_s) * width as f64).floor();
        if col >= 0.0 && width > 0 {
            let col = (col as usize).min(width - 1);
            sums[col].0 += q;
            sums[col].1 += 1;
        }
    }
    let range = (bounds[1] - bounds[0]).max(f64::MIN_POSITIVE);
    sums.iter()
        .map(|&(sum, n)| {
            if n == 0 {
                ' '
            } else {
                let level = ((sum / n as f64 - bounds[0]) / range * 8.0).floor();
                BARS[(level.max(0.0) as usize).min(7)]
            }
        })
        .collect()
}

fn fmt_rad(q: Option<f64>) -> String {
    q.map_or("-".to_string(), |q| format!("{q:+.4}"))
}

/// The plain-text snapshot: `eatrctl status`'s table, then the watch panels.
pub fn render_plain(view: &View, frame: u64, elapsed_s: f64) -> String {
    let mut out = format!("== eatrctl watch  frame {frame}  t=+{elapsed_s:.1}s\n");
    out.push_str(&status::render_table(&view.status));
    if let Some(note) = &view.note {
        out.push_str(&format!("note: {note}\n"));
    }
    for (label, value) in view.executor.iter().chain(&view.rates) {
        out.push_str(&format!("  {label:<27} {value}\n"));
    }
    let j = &view.joint;
    let err = match (j.last_commanded, j.last_measured) {
        (Some(c), Some(m)) => format!("{:+.4}", m - c),
        _ => "-".to_string(),
    };
    out.push_str(&format!(
        "joint {} [{}]  commanded {} rad  measured {} rad  error {} rad  ({} / {} points, last {:.0} s, range [{:+.3}, {:+.3}] rad)\n",
        j.name,
        j.index,
        fmt_rad(j.last_commanded),
        fmt_rad(j.last_measured),
        err,
        j.commanded.len(),
        j.measured.len(),
        j.span_s,
        j.y_bounds[0],
        j.y_bounds[1],
    ));
    const WIDTH: usize = 60;
    out.push_str(&format!(
        "  commanded |{}|\n",
        sparkline(&j.commanded, j.span_s, WIDTH, j.y_bounds)
    ));
    out.push_str(&format!(
        "  measured  |{}|\n",
        sparkline(&j.measured, j.span_s, WIDTH, j.y_bounds)
    ));
    out
}

/// The terminal frame.
pub fn draw(frame: &mut ratatui::Frame, view: &View, period_ms: u64) {
    use ratatui::layout::{Constraint, Layout};
    use ratatui::style::{Color, Modifier, Style};
    use ratatui::symbols::Marker;
    use ratatui::text::{Line, Span};
    use ratatui::widgets::{
        Axis, Block, Cell, Chart, Dataset, GraphType, LegendPosition, Paragraph, Row, Table,
    };

    let bold = Style::default().add_modifier(Modifier::BOLD);
    let system_color = match view.system.as_str() {
        "running" => Color::Green,
        "degraded" => Color::Yellow,
        _ => Color::Red,
    };
    let mode_color = match view.mode {
        Some(Mode::Running) => Color::Green,
        Some(Mode::Starting | Mode::Draining) => Color::Yellow,
        Some(_) => Color::Red,
        None => Color::DarkGray,
    };
    let role_rows = view.roles.len() as u16;
    let [title, roles_area, panels, chart_area, footer] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(role_rows + 3),
        Constraint::Length(view.executor.len().max(view.rates.len()) as u16 + 2),
        Constraint::Min(6),
        Constraint::Length(1),
    ])
    .areas(frame.area());

    let status = &view.status;
    frame.render_widget(
        Paragraph::new(Line::from(vec![
            Span::styled("eatr ", bold),
            Span::styled(view.system.to_uppercase(), bold.fg(system_color)),
            Span::raw(format!(
                "  prefix={}  robot={}  executor ",
                status["service_prefix"].as_str().unwrap_or("?"),
                status["robot"].as_str().unwrap_or("?"),
            )),
            Span::styled(
                view.mode
                    .map_or("-".to_string(), |m| m.as_str().to_uppercase()),
                bold.fg(mode_color),
            ),
        ])),
        title,
    );

    let header = Row::new([
        "ROLE", "ALIVE", "PID", "STATE", "RATE_HZ", "AGE_MS", "DETAILS",
    ])
    .style(bold);
    let rows = view.roles.iter().map(|r| {
        let color = match r[3].as_str() {
            "ok" => Color::Green,
            "degraded" | "silent" => Color::Yellow,
            _ => Color::Red,
        };
        Row::new(
            r.iter()
                .enumerate()
                .map(|(i, c)| {
                    let cell = Cell::from(c.clone());
                    if i == 3 {
                        cell.style(Style::default().fg(color))
                    } else {
                        cell
                    }
                })
                .collect::<Vec<_>>(),
        )
    });
    frame.render_widget(
        Table::new(
            rows,
            [
                Constraint::Length(10),
                Constraint::Length(5),
                Constraint::Length(7),
                Constraint::Length(9),
                Constraint::Length(8),
                Constraint::Length(8),
                Constraint::Fill(1),
            ],
        )
        .header(header)
        .block(Block::bordered().title(" roles ")),
        roles_area,
    );

    let [left, right] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(panels);
    let panel = |items: &[(String, String)], width: usize| {
        items
            .iter()
            .map(|(k, v)| {
                Line::from(vec![
                    Span::styled(format!("{k:<width$} "), Style::default().fg(Color::Cyan)),
                    Span::raw(v.clone()),
                ])
            })
            .collect::<Vec<_>>()
    };
    let mut executor_lines = panel(&view.executor, 26);
    if let Some(first) = executor_lines.first_mut() {
        // The mode in its colour.
        *first = Line::from(vec![
            Span::styled(format!("{:<26} ", "mode"), Style::default().fg(Color::Cyan)),
            Span::styled(view.executor[0].1.clone(), bold.fg(mode_color)),
        ]);
    }
    frame.render_widget(
        Paragraph::new(executor_lines).block(Block::bordered().title(" executor ")),
        left,
    );
    frame.render_widget(
        Paragraph::new(panel(&view.rates, 22))
            .block(Block::bordered().title(" rates and latencies ")),
        right,
    );

    let j = &view.joint;
    let err = match (j.last_commanded, j.last_measured) {
        (Some(c), Some(m)) => format!("{:+.4}", m - c),
        _ => "-".to_string(),
    };
    let datasets = vec![
        Dataset::default()
            .name(format!("commanded {}", fmt_rad(j.last_commanded)))
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Yellow))
            .data(&j.commanded),
        Dataset::default()
            .name(format!("measured {}", fmt_rad(j.last_measured)))
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Cyan))
            .data(&j.measured),
    ];
    let [y0, y1] = j.y_bounds;
    let chart = Chart::new(datasets)
        .block(Block::bordered().title(format!(
            " joint {} [{}]: commanded vs measured, rad (error {err}) ",
            j.name, j.index
        )))
        .x_axis(Axis::default().bounds([-j.span_s, 0.0]).labels([
            format!("-{} s", j.span_s),
            format!("-{} s", j.span_s / 2.0),
            "now".to_string(),
        ]))
        .y_axis(Axis::default().bounds([y0, y1]).labels([
            format!("{y0:+.3}"),
            format!("{:+.3}", (y0 + y1) / 2.0),
            format!("{y1:+.3}"),
        ]))
        // The newest points are on the right: the legend goes over the oldest.
        .legend_position(Some(LegendPosition::TopLeft))
        .hidden_legend_constraints((Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)));
    frame.render_widget(chart, chart_area);

    let footer_text = match &view.note {
        Some(note) => Line::from(Span::styled(note.clone(), Style::default().fg(Color::Red))),
        None => Line::from(Span::styled(
            format!("q / Esc / Ctrl-C quit   refresh {period_ms} ms"),
            Style::default().fg(Color::DarkGray),
        )),
    };
    frame.render_widget(Paragraph::new(footer_text), footer);
}

/// The subscribers of a watch: the status monitor and the three topics, each opened once,
/// when its writer runs (so a watch never creates a service before its writer), and dropped
/// when the system stops.
struct Source {
    monitor: Monitor,
    state: Option<Subscriber<ExecutorState>>,
    commands: Option<Subscriber<JointCommand>>,
    proprio: Option<Subscriber<ProprioState>>,
    polled_once: bool,
}

impl Source {
    fn new(config: &Config) -> Self {
        Self {
            monitor: Monitor::new(config),
            state: None,
            commands: None,
            proprio: None,
            polled_once: false,
        }
    }

    /// Polls the status (and opens the topics of roles that came up).
    /// What one frame needs: the status, then the samples of the topics it opened (they give
    /// their newest sample at once).
    fn poll_frame(&mut self, model: &mut WatchModel) -> Result<(), String> {
        self.poll_status(model)?;
        self.poll_samples(model)
    }

    fn poll_status(&mut self, model: &mut WatchModel) -> Result<(), String> {
        // The first poll waits for each live role's first health sample (history gives it at
        // once); later ones do not wait, so a silent role cannot slow the refresh.
        let timeout = if self.polled_once {
            Duration::ZERO
        } else {
            Duration::from_millis(500)
        };
        self.polled_once = true;
        let status = self.monitor.poll(timeout)?;
        let alive = |role: &str| status.json["roles"][role]["alive"].as_bool() == Some(true);
        let (executor_alive, proprio_alive) = (alive("executor"), alive("proprio"));
        let mut notes = Vec::new();
        if status.exit_code == 3 {
            notes.push(format!(
                "no eatr process runs with service prefix {:?}; start one with `eatrd up --sim`",
                status.json["service_prefix"].as_str().unwrap_or("?")
            ));
        }
        match self.monitor.ipc() {
            None => {
                if self.state.is_some() || self.commands.is_some() || self.proprio.is_some() {
                    self.state = None;
                    self.commands = None;
                    self.proprio = None;
                    self.monitor.release_domain();
                }
            }
            Some(ipc) => {
                if executor_alive && self.state.is_none() {
                    match ipc.subscriber::<ExecutorStateTopic>() {
                        Ok(s) => self.state = Some(s),
                        Err(e) => notes.push(e.to_string()),
                    }
                }
                if executor_alive && self.commands.is_none() {
                    match ipc.subscriber::<JointCommandTopic>() {
                        Ok(s) => self.commands = Some(s),
                        Err(e) => notes.push(e.to_string()),
                    }
                }
                if proprio_alive && self.proprio.is_none() {
                    match ipc.subscriber::<ProprioStateTopic>() {
                        Ok(s) => self.proprio = Some(s),
                        Err(e) => notes.push(e.to_string()),
                    }
                }
            }
        }
        model.set_note((!notes.is_empty()).then(|| notes.join("; ")));
        model.ingest_status(monotonic_ns(), status.json);
        Ok(())
    }

    /// Reads every waiting command and the newest state and proprioception.
    fn poll_samples(&mut self, model: &mut WatchModel) -> Result<(), String> {
        if let Some(sub) = &mut self.commands {
            sub.for_each(|c| {
                let n = (c.n_joints as usize).min(MAX_DOF);
                model.ingest_command(c.header.t_ns, c.header.seq, &c.q_target_rad[..n]);
            })
            .map_err(|e| e.to_string())?;
        }
        if let Some(sub) = &mut self.state {
            if let Some(s) = sub.latest().map_err(|e| e.to_string())? {
                model.ingest_executor_state(ExecutorSnapshot {
                    t_ns: s.header.t_ns,
                    seq: s.header.seq,
                    tick: s.tick,
                    epoch: s.epoch,
                    mode: s.mode().ok(),
                    buffer_depth_ticks: s.buffer_depth_ticks,
                    tick_period_ns: s.tick_period_ns,
                    last_chunk_obs_tick: s.last_chunk_obs_tick,
                });
            }
        }
        if let Some(sub) = &mut self.proprio {
            let joint = model.joint;
            sub.with_latest(|p| {
                let n = (p.n_joints as usize).min(MAX_DOF);
                model.ingest_measured(
                    p.header.t_ns,
                    p.header.seq,
                    &p.q_rad[..n],
                    p.joint_valid(joint),
                );
            })
            .map_err(|e| e.to_string())?;
        }
        Ok(())
    }
}

/// `eatrctl watch`: returns the exit code.
pub fn run(config: &Config, args: &WatchArgs) -> u8 {
    let names = config.robot.joint_names();
    let joint = match find_joint(&names, args.joint.as_deref()) {
        Ok(j) => j,
        Err(e) => {
            eprintln!("eatrctl watch: {e}");
            return 2;
        }
    };
    if !args.plain && !std::io::stdout().is_terminal() {
        eprintln!(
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
            eprintln!("eatrctl watch: cannot handle signal {signal}: {e}");
            return 1;
        }
    }
    let tick_period_ns = (1e9 / config.executor.rate_hz) as u64;
    let model = WatchModel::new(joint, names[joint], tick_period_ns);
    let source = Source::new(config);
    let result = if args.plain {
        run_plain(source, model, args, &stop)
    } else {
        run_terminal(source, model, args, &stop)
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("eatrctl watch: {e}");
            1
        }
    }
}

/// The refresh schedule shared by both outputs: read samples every [`SAMPLE_PERIOD`] and
/// produce a frame every period, until `frames` frames or `quit` says so.
struct Schedule {
    period_ns: u64,
    start_ns: u64,
    next_frame_ns: u64,
    frames: u64,
    max_frames: Option<u64>,
}

impl Schedule {
    fn new(args: &WatchArgs) -> Self {
        let now = monotonic_ns();
        Self {
            period_ns: args.period_ms * 1_000_000,
            start_ns: now,
            next_frame_ns: now,
            frames: 0,
            max_frames: args.frames,
        }
    }

    fn frame_due(&self, now_ns: u64) -> bool {
        now_ns >= self.next_frame_ns
    }

    /// Counts a frame; `true` when it was the last one.
    fn frame_done(&mut self, now_ns: u64) -> bool {
        self.frames += 1;
        self.next_frame_ns += self.period_ns;
        if self.next_frame_ns <= now_ns {
            // Behind (a slow terminal): skip, do not burst.
            self.next_frame_ns = now_ns + self.period_ns;
        }
        self.max_frames.is_some_and(|n| self.frames >= n)
    }

    /// How long to wait before reading samples again.
    fn wait(&self, now_ns: u64) -> Duration {
        Duration::from_nanos(self.next_frame_ns.saturating_sub(now_ns)).min(SAMPLE_PERIOD)
    }

    fn elapsed_s(&self, now_ns: u64) -> f64 {
        now_ns.saturating_sub(self.start_ns) as f64 / 1e9
    }
}

fn run_plain(
    mut source: Source,
    mut model: WatchModel,
    args: &WatchArgs,
    stop: &AtomicBool,
) -> Result<(), String> {
    let mut schedule = Schedule::new(args);
    let stdout = std::io::stdout();
    while !stop.load(Ordering::Relaxed) {
        source.poll_samples(&mut model)?;
        let now = monotonic_ns();
        if schedule.frame_due(now) {
            source.poll_frame(&mut model)?;
            let now = monotonic_ns();
            let text = render_plain(
                &model.view(now),
                schedule.frames + 1,
                schedule.elapsed_s(now),
            );
            let mut out = stdout.lock();
            if writeln!(out, "{text}").and_then(|_| out.flush()).is_err() {
                // The reader went away (`| head`): nothing more to say.
                return Ok(());
            }
            if schedule.frame_done(now) {
                return Ok(());
            }
        }
        std::thread::sleep(schedule.wait(monotonic_ns()));
    }
    Ok(())
}

/// Puts the terminal back: raw mode off, the main screen and the cursor back.
fn restore_terminal() {
    use crossterm::{cursor, execute, terminal};
    let _ = terminal::disable_raw_mode();
    let _ = execute!(
        std::io::stdout(),
        terminal::LeaveAlternateScreen,
        cursor::Show
    );
}

/// Raw mode and the alternate screen for as long as it lives (and a panic restores them
/// before its message is printed).
struct TerminalGuard;

impl TerminalGuard {
    fn enter() -> std::io::Result<Self> {
        use crossterm::{cursor, execute, terminal};
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            restore_terminal();
            previous(info);
        }));
        terminal::enable_raw_mode()?;
        let guard = TerminalGuard;
        execute!(
            std::io::stdout(),
            terminal::EnterAlternateScreen,
            terminal::Clear(terminal::ClearType::All),
            cursor::Hide
        )?;
        Ok(guard)
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        restore_terminal();
    }
}

/// What the keyboard or the terminal said.
enum Input {
    Quit,
    Resize,
    Failed(String),
}

/// Reads terminal events on a thread of its own and sends what matters. crossterm's reader
/// spins without returning once the terminal hangs up (a closed pty reads EOF or EIO forever),
/// so it must not run on the loop that notices the hang-up (SIGHUP, a failed draw) and exits.
fn spawn_input() -> std::io::Result<std::sync::mpsc::Receiver<Input>> {
    use crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("watch-input".into())
        .spawn(move || loop {
            let input = match event::read() {
                Ok(Event::Key(key)) if key.kind == KeyEventKind::Press => {
                    let ctrl_c = key.code == KeyCode::Char('c')
                        && key.modifiers.contains(KeyModifiers::CONTROL);
                    if ctrl_c || matches!(key.code, KeyCode::Char('q') | KeyCode::Esc) {
                        Input::Quit
                    } else {
                        continue;
                    }
                }
                Ok(Event::Resize(..)) => Input::Resize,
                Ok(_) => continue,
                Err(e) => Input::Failed(e.to_string()),
            };
            let last = !matches!(input, Input::Resize);
            if tx.send(input).is_err() || last {
                return;
            }
        })?;
    Ok(rx)
}

fn run_terminal(
    mut source: Source,
    mut model: WatchModel,
    args: &WatchArgs,
    stop: &AtomicBool,
) -> Result<(), String> {
    use ratatui::backend::CrosstermBackend;
    use std::sync::mpsc::RecvTimeoutError;

    let io = |e: std::io::Error| format!("terminal: {e}");
    let _guard = TerminalGuard::enter().map_err(io)?;
    let mut terminal =
        ratatui::Terminal::new(CrosstermBackend::new(std::io::stdout())).map_err(io)?;
    let input = spawn_input().map_err(io)?;
    let mut schedule = Schedule::new(args);
    while !stop.load(Ordering::Relaxed) {
        source.poll_samples(&mut model)?;
        let now = monotonic_ns();
        if schedule.frame_due(now) {
            source.poll_frame(&mut model)?;
            let now = monotonic_ns();
            let view = model.view(now);
            terminal
                .draw(|frame| draw(frame, &view, args.period_ms))
                .map_err(io)?;
            if schedule.frame_done(now) {
                return Ok(());
            }
        }
        match input.recv_timeout(schedule.wait(monotonic_ns())) {
            Ok(Input::Quit) => return Ok(()),
            // Redraw at once in the new size.
            Ok(Input::Resize) => schedule.next_frame_ns = monotonic_ns(),
            Ok(Input::Failed(e)) => return Err(format!("terminal: {e}")),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Err("terminal: input closed".into()),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    const MS: u64 = 1_000_000;
    const S: u64 = 1_000_000_000;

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

    #[test]
    fn the_history_is_bounded_by_span_and_capacity() {
        let mut h = History::new(10 * S, 1000);
        for i in 0..=300u64 {
            h.push(JointSample {
                t_ns: i * 100 * MS,
                commanded: Some(0.0),
                measured: Some(i as f64),
            });
        }
        // 30 s pushed at 10 Hz: the last 10 s (101 samples, both ends included) remain.
        assert_eq!(h.len(), 101);
        assert_eq!(h.samples().next().unwrap().t_ns, 20 * S);
        let mut h = History::new(100 * S, 5);
        for i in 0..20u64 {
            h.push(JointSample {
                t_ns: i,
                commanded: None,
                measured: Some(0.0),
            });
        }
        assert_eq!(h.len(), 5);
        assert_eq!(h.samples().next().unwrap().t_ns, 15);
        // Older than the newest: dropped.
        h.push(JointSample {
            t_ns: 3,
            commanded: None,
            measured: None,
        });
        assert_eq!(h.len(), 5);
        assert_eq!(h.samples().last().unwrap().t_ns, 19);
    }

    #[test]
    fn a_measured_sample_pairs_with_the_command_in_effect_at_its_time() {
        let mut m = WatchModel::new(1, "b", 100 * MS);
        // Measured before any command: no target yet.
        m.ingest_measured(50 * MS, 1, &[9.0, 0.5], true);
        // Three commands arrive in one drain; the measured sample after it falls between them.
        m.ingest_command(100 * MS, 1, &[0.0, 1.0]);
        m.ingest_command(200 * MS, 2, &[0.0, 2.0]);
        m.ingest_command(300 * MS, 3, &[0.0, 3.0]);
        m.ingest_measured(250 * MS, 2, &[9.0, 1.9], true);
        // The 300 ms command is in effect only from 300 ms on.
        m.ingest_measured(350 * MS, 3, &[9.0, 2.9], true);
        // An invalid joint has no measured value but keeps the target.
        m.ingest_measured(360 * MS, 4, &[9.0, 2.9], false);
        let samples: Vec<_> = m.history().samples().copied().collect();
        assert_eq!(
            samples,
            vec![
                JointSample {
                    t_ns: 50 * MS,
                    commanded: None,
                    measured: Some(0.5)
                },
                JointSample {
                    t_ns: 250 * MS,
                    commanded: Some(2.0),
                    measured: Some(1.899999976158142)
                },
                JointSample {
                    t_ns: 350 * MS,
                    commanded: Some(3.0),
                    measured: Some(2.9000000953674316)
                },
                JointSample {
                    t_ns: 360 * MS,
                    commanded: Some(3.0),
                    measured: None
                },
            ]
        );
        let v = m.view(S);
        assert_eq!(v.joint.commanded.len(), 3);
        assert_eq!(v.joint.measured.len(), 3);
        assert_eq!(v.joint.last_commanded, Some(3.0));
        assert_eq!(v.joint.last_measured, None);
        // x is seconds before now.
        assert!((v.joint.measured[0].0 + 0.95).abs() < 1e-9);
    }

    #[test]
    fn commands_without_measurements_are_kept_unpaired_and_gaps_are_counted() {
        let mut m = WatchModel::new(0, "a", 100 * MS);
        for seq in 1..=(PENDING_CAPACITY as u64 + 10) {
            m.ingest_command(seq * MS, seq, &[seq as f32]);
        }
        assert_eq!(m.history().len(), 10);
        assert!(m.history().samples().all(|s| s.measured.is_none()));
        m.ingest_command(10 * S, 300, &[0.0]);
        assert_eq!(m.commands_lost, 300 - (PENDING_CAPACITY as u64 + 10) - 1);
        // A command with fewer joints than the watched index.
        let mut m = WatchModel::new(5, "f", 100 * MS);
        m.ingest_command(MS, 1, &[0.0; 3]);
        m.ingest_measured(2 * MS, 1, &[0.0; 6], true);
        assert_eq!(m.history().samples().next().unwrap().commanded, None);
        assert!(m
            .view(3 * MS)
            .rates
            .iter()
            .any(|(k, v)| k == "commands without joint" && v == "1"));
    }

    #[test]
    fn rates_come_from_sequence_numbers_over_the_window() {
        let mut r = RateMeter::new(2 * S);
        assert_eq!(r.rate_hz(0), None);
        // 200 Hz published, read every 50 ms (seq advances by 10 per read).
        for i in 0..100u64 {
            r.push(i * 50 * MS, 1 + i * 10);
        }
        let now = 99 * 50 * MS;
        assert!((r.rate_hz(now).unwrap() - 200.0).abs() < 1e-9);
        // The same sample again changes nothing.
        r.push(now, 991);
        assert!((r.rate_hz(now).unwrap() - 200.0).abs() < 1e-9);
        // The window is about 2 s: 40 intervals and one point before it.
        assert!(r.points.len() <= 42, "{}", r.points.len());
        // Silence for more than a window: 0.
        assert_eq!(r.rate_hz(now + 3 * S), Some(0.0));
        // A restarted writer (seq back to 1) starts over rather than going negative.
        r.push(now + 4 * S, 1);
        assert_eq!(r.rate_hz(now + 4 * S), None);
        r.push(now + 5 * S, 11);
        assert!((r.rate_hz(now + 5 * S).unwrap() - 10.0).abs() < 1e-9);
    }

    fn status_json() -> Value {
        json!({
            "state": "running",
            "service_prefix": "eatr",
            "robot": "r",
            "roles": {
                "executor": {
                    "alive": true, "pid": 7, "state": "ok", "rate_hz": 10.0,
                    "last_sample_age_ms": 3.0, "tick": 100, "epoch": 1, "mode": "running",
                    "overruns": 0, "missed_ticks": 0, "deadline_misses": 2,
                    "jitter_us_p50": 10.0, "jitter_us_p99": 20.0, "jitter_us_max": 30.0,
                    "counters": {"clamps_pos": 10, "clamps_vel": 0, "clamps_acc": 0,
                                 "buffer_depth_ticks": 25}
                },
                "policy": {
                    "alive": true, "pid": 8, "state": "ok", "rate_hz": 5.0,
                    "last_sample_age_ms": 50.0, "chunks": 3, "latency_ms_p50": 120.5,
                    "latency_ms_p99": 250.25, "detail": "net", "overruns": 0,
                    "counters": {}
                }
            }
        })
    }

    #[test]
    fn clamp_rates_use_executor_time_and_the_view_shows_status_values() {
        let mut m = WatchModel::new(0, "a", 100 * MS);
        let mut json = status_json();
        m.ingest_status(0, json.clone());
        // 10 ticks (1 s) later, 20 more position clamps; the same health twice counts once.
        json["roles"]["executor"]["tick"] = json!(110);
        json["roles"]["executor"]["counters"]["clamps_pos"] = json!(30);
        m.ingest_status(S, json.clone());
        m.ingest_status(S + 200 * MS, json);
        let v = m.view(2 * S);
        assert_eq!(v.system, "running");
        assert_eq!(v.mode, Some(Mode::Running));
        let get = |items: &[(String, String)], k: &str| {
            items.iter().find(|(key, _)| key == k).unwrap().1.clone()
        };
        assert_eq!(
            get(&v.executor, "clamps pos/vel/acc"),
            "30/0/0  (20.0/0.0/0.0 per s)"
        );
        assert_eq!(get(&v.executor, "buffer"), "25 ticks");
        assert_eq!(
            get(&v.rates, "policy latency"),
            "p50 120.5 ms  p99 250.25 ms  chunks 3"
        );
        assert_eq!(v.roles.len(), 2);
        assert_eq!(v.roles[0][0], "executor");
        assert!(v.roles[0][6].starts_with("mode=running tick=110"));
        // The state topic, when there is one, is fresher than health.
        m.ingest_executor_state(ExecutorSnapshot {
            t_ns: 2 * S,
            seq: 5,
            tick: 111,
            epoch: 1,
            mode: Some(Mode::Draining),
            buffer_depth_ticks: 12,
            tick_period_ns: 100 * MS,
            last_chunk_obs_tick: 101,
        });
        let v = m.view(2 * S);
        assert_eq!(v.mode, Some(Mode::Draining));
        assert_eq!(get(&v.executor, "buffer"), "12 ticks (1.20 s)");
        assert_eq!(
            get(&v.executor, "last chunk obs_tick"),
            "101 (10 ticks ago)"
        );
    }

    #[test]
    fn the_y_range_covers_both_series_and_the_sparkline_spans_the_history() {
        let mut m = WatchModel::new(0, "a", 100 * MS);
        assert_eq!(m.view(0).joint.y_bounds, [-1.0, 1.0]);
        m.ingest_command(S, 1, &[1.0]);
        m.ingest_measured(2 * S, 1, &[0.0], true);
        m.ingest_measured(3 * S, 2, &[0.5], true);
        let j = m.view(3 * S).joint;
        assert!((j.y_bounds[0] + 0.1).abs() < 1e-9 && (j.y_bounds[1] - 1.1).abs() < 1e-9);
        let line = sparkline(&j.measured, j.span_s, 15, j.y_bounds);
        assert_eq!(line.chars().count(), 15);
        // -1 s and -0 s both land in the last of 15 one-second columns (their mean, 0.25 rad,
        // is the third of eight levels over [-0.1, 1.1]); the rest is empty.
        assert_eq!(line.trim_start().chars().count(), 1);
        assert!(line.ends_with('▃'), "{line:?}");
        // The oldest second is the first column.
        assert_eq!(
            sparkline(&[(-14.5, 1.0)], 15.0, 15, [0.0, 1.0]),
            format!("█{}", " ".repeat(14))
        );
        assert_eq!(sparkline(&[], 15.0, 4, [0.0, 1.0]), "    ");
    }

    #[test]
    fn the_plain_snapshot_and_the_terminal_frame_show_the_panels() {
        let mut m = WatchModel::new(0, "left_hip_pitch", 100 * MS);
        m.ingest_status(0, status_json());
        m.ingest_command(S, 1, &[0.25]);
        m.ingest_measured(S + MS, 1, &[0.2], true);
        let view = m.view(2 * S);
        let text = render_plain(&view, 1, 0.0);
        assert!(text.starts_with("== eatrctl watch  frame 1"), "{text}");
        assert!(
            text.contains("eatr RUNNING  prefix=eatr  robot=r"),
            "{text}"
        );
        assert!(text.contains("joint left_hip_pitch [0]  commanded +0.2500 rad  measured +0.2000 rad  error -0.0500 rad"), "{text}");

        let backend = ratatui::backend::TestBackend::new(160, 40);
        let mut terminal = ratatui::Terminal::new(backend).unwrap();
        terminal.draw(|f| draw(f, &view, 200)).unwrap();
        let screen: String = terminal
            .backend()
            .buffer()
            .content()
            .iter()
            .map(|c| c.symbol())
            .collect();
        for needle in [
            "RUNNING",
            "roles",
            "executor",
            "left_hip_pitch",
            "q / Esc / Ctrl-C quit",
            "p50 120.5 ms",
        ] {
            assert!(screen.contains(needle), "{needle} missing");
        }
    }
}
