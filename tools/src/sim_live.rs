//! `eatrctl sim eval --live`: the trials through the running system in real time — for each
//! trial a whole `eatrd up --sim` on the trial's scene (its own config and service names),
//! the bottle-to-basket sequencer, `eatr-task-monitor --sim-truth` judging each subtask from
//! the world's truth and telling the sequencer, and this process following `sim/task`,
//! `task/state` and the executor's health to score the trial as the lockstep runner would
//! ([`eatr_sim::tally::Tally`], the same [`EpisodeResult`]).
//!
//! The episode clock starts when the sequencer's first subtask runs (the executor accepted
//! its instruction) and reads the world's physics time, so a trial's times are comparable
//! with a lockstep episode's. Each trial's config, task file and logs stay under
//! `<report>.live/trial-NNN/` for whoever wants to see why a trial went as it did.
//!
//! [`LiveEpisode`] is the bookkeeping, pure and tested without processes; [`LiveRunner`] is
//! the shell that starts the system, feeds it and stops it.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use eatr_rt_config::task::TaskFile;
use eatr_rt_config::Config;
use eatr_shm_schema::health::{AnyHealth, ExecutorCounters, HealthSubscriber};
use eatr_shm_schema::ipc::{Ipc, IpcOptions};
use eatr_shm_schema::services::TaskStateTopic;
use eatr_shm_schema::HealthCommon;
use eatr_shm_schema::{Role, TaskPhase, TaskState};
use eatr_sim::eval::{LiveStats, TrialPlan};
use eatr_sim::tally::Tally;
use eatr_sim::topics::SimTaskTopic;
use eatr_sim::{Condition, EpisodeResult, EpisodeSpec, SubtaskResult, TaskTruth, SUBTASKS};

/// An exit code and a message, as `sim eval` reports failures.
pub type Failure = (u8, String);

/// Longest wait from `eatrd up` to the task's first subtask running (the roles start, the
/// network loads, the executor accepts the first instruction), s.
const STARTUP_TIMEOUT_S: f64 = 90.0;

/// How often the trial's topics are read: the task truth comes at `simrobot.task_rate_hz`
/// (10 Hz); twice that misses none.
const POLL: Duration = Duration::from_millis(50);

/// How long a stopped process gets to exit before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(10);

/// What drives the live trials.
#[derive(Debug, Clone)]
pub enum LivePolicy {
    /// The network: its weights and the pretrained encoders' directory.
    Model { weights: PathBuf, encoders: PathBuf },
    /// The scripted expert.
    Expert,
}

/// The bookkeeping of one live trial: fed what the running system publishes, in any order
/// and at any rate, it gives the trial's [`EpisodeResult`].
#[derive(Debug, Clone)]
pub struct LiveEpisode {
    /// Physics time when the first subtask was seen running, s; `None` before.
    t0_s: Option<f64>,
    /// The sequencer ran its first subtask and no truth has been seen since.
    started: bool,
    last_truth_t_s: Option<f64>,
    t_ep_s: f64,
    tally: Tally,
    done_t_s: [Option<f64>; 5],
    /// Subtasks started so far (the one in progress included).
    reached: usize,
    finished: bool,
    last_truth: Option<TaskTruth>,
    counters: Option<ExecutorCounters>,
    /// The policy's and the executor's health, first seen with the clock running and newest.
    policy: Option<(Snapshot, Snapshot)>,
    executor: Option<(Snapshot, Snapshot)>,
}

/// The numbers of one role's health sample a trial's [`LiveStats`] come from.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Snapshot {
    /// Episode time when it was taken, s.
    t_s: f64,
    outputs: u64,
    overruns: u64,
    missed: u64,
    deadline_misses: u64,
    latency_ms_p50: f64,
    latency_ms_p99: f64,
}

impl Snapshot {
    fn of(common: &HealthCommon, t_s: f64) -> Self {
        Snapshot {
            t_s,
            outputs: common.output_count,
            overruns: common.overruns,
            missed: common.missed_ticks,
            deadline_misses: common.deadline_misses,
            latency_ms_p50: f64::from(common.latency_ms_p50),
            latency_ms_p99: f64::from(common.latency_ms_p99),
        }
    }
}

impl Default for LiveEpisode {
    fn default() -> Self {
        LiveEpisode {
            t0_s: None,
            started: false,
            last_truth_t_s: None,
            t_ep_s: 0.0,
            tally: Tally::default(),
            done_t_s: [None; 5],
            reached: 0,
            finished: false,
            last_truth: None,
            counters: None,
            policy: None,
            executor: None,
        }
    }
}

/// Episode time on the ms grid: no float dust in the JSON.
fn to_ms(t_s: f64) -> f64 {
    (t_s * 1e3).round() / 1e3
}

impl LiveEpisode {
    /// Takes the sequencer's state: a subtask index past `k` means subtask `k` was judged done
    /// (at the episode time of the newest truth), `finished` that all were.
    pub fn observe_task(&mut self, state: &TaskState) {
        let Ok(phase) = state.phase() else { return };
        if self.t0_s.is_none() {
            // The clock starts when the first instruction is in force, not while the roles
            // start and the executor has not accepted it yet.
            if phase == TaskPhase::Running || state.subtask > 0 || phase == TaskPhase::Finished {
                self.started = true;
            }
            return;
        }
        let passed = if phase == TaskPhase::Finished {
            SUBTASKS.len()
        } else {
            (state.subtask as usize).min(SUBTASKS.len())
        };
        for slot in self.done_t_s.iter_mut().take(passed) {
            slot.get_or_insert(to_ms(self.t_ep_s));
        }
        self.reached = self.reached.max((passed + 1).min(SUBTASKS.len()));
        self.finished |= phase == TaskPhase::Finished;
    }

    /// Takes one `sim/task` truth (the same one twice counts once).
    pub fn observe_truth(&mut self, truth: &TaskTruth) {
        if self.last_truth_t_s == Some(truth.t_s) {
            return;
        }
        self.last_truth_t_s = Some(truth.t_s);
        if self.t0_s.is_none() {
            if !self.started {
                return;
            }
            self.t0_s = Some(truth.t_s);
            self.reached = 1;
        }
        self.t_ep_s = truth.t_s - self.t0_s.unwrap_or(truth.t_s);
        self.tally.observe(truth, to_ms(self.t_ep_s));
        self.last_truth = Some(truth.clone());
    }

    /// Takes the executor's newest health (its counters count from the executor's start).
    pub fn observe_executor(&mut self, common: &HealthCommon, counters: &ExecutorCounters) {
        self.counters = Some(*counters);
        Self::keep(&mut self.executor, common, self.t0_s.map(|_| self.t_ep_s));
    }

    /// Takes the policy role's newest health.
    pub fn observe_policy(&mut self, common: &HealthCommon) {
        Self::keep(&mut self.policy, common, self.t0_s.map(|_| self.t_ep_s));
    }

    /// The first and the newest snapshot taken with the clock running (`t_s`).
    fn keep(slot: &mut Option<(Snapshot, Snapshot)>, common: &HealthCommon, t_s: Option<f64>) {
        let Some(t_s) = t_s else { return };
        let now = Snapshot::of(common, t_s);
        match slot {
            Some((_, newest)) => *newest = now,
            None => *slot = Some((now, now)),
        }
    }

    /// The policy's and the executor's figures over the trial, when both were seen.
    pub fn live_stats(&self) -> Option<LiveStats> {
        let ((p0, p1), (e0, e1)) = (self.policy?, self.executor?);
        let chunks = p1.outputs.saturating_sub(p0.outputs);
        let span_s = p1.t_s - p0.t_s;
        Some(LiveStats {
            policy_chunks: chunks,
            policy_rate_hz: if span_s > 0.0 {
                (chunks as f64 / span_s * 100.0).round() / 100.0
            } else {
                0.0
            },
            policy_overruns: p1.overruns.saturating_sub(p0.overruns),
            policy_missed_periods: p1.missed.saturating_sub(p0.missed),
            policy_latency_ms_p50: (p1.latency_ms_p50 * 10.0).round() / 10.0,
            policy_latency_ms_p99: (p1.latency_ms_p99 * 10.0).round() / 10.0,
            executor_deadline_misses: e1.deadline_misses.saturating_sub(e0.deadline_misses),
        })
    }

    /// Whether the episode clock runs: the first subtask ran and a truth came after.
    pub fn running(&self) -> bool {
        self.t0_s.is_some()
    }

    /// Episode time so far, s.
    pub fn t_s(&self) -> f64 {
        self.t_ep_s
    }

    /// All five subtasks done.
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// The executor latched SAFE: nothing moves any more, the trial cannot succeed.
    pub fn latched_safe(&self) -> bool {
        self.counters.is_some_and(|c| c.safe_latches > 0)
    }

    /// The trial's outcome, in `sim episode`'s terms. `task` is the task the sequencer ran,
    /// `place_instruction` the one that named the basket, `joint_names` the robot's joints in
    /// order (for the joints clamped most).
    pub fn result(
        &self,
        policy: &str,
        spec: &EpisodeSpec,
        task: &TaskFile,
        place_instruction: &str,
        joint_names: &[String],
        wall_s: f64,
    ) -> EpisodeResult {
        let mut instructions: Vec<String> = Vec::new();
        for subtask in task.subtask.iter().take(self.reached.max(1)) {
            if instructions.last() != Some(&subtask.instruction) {
                instructions.push(subtask.instruction.clone());
            }
        }
        // No executor health seen (a system that never got going): nothing counted.
        let count = |f: fn(&ExecutorCounters) -> u64| self.counters.as_ref().map_or(0, f);
        let by_kind: BTreeMap<&'static str, u64> = [
            ("pos", count(|c| c.clamps_pos)),
            ("vel", count(|c| c.clamps_vel)),
            ("acc", count(|c| c.clamps_acc)),
        ]
        .into_iter()
        .collect();
        let mut per_joint: Vec<(String, u64)> = match &self.counters {
            Some(c) => joint_names
                .iter()
                .zip(c.clamps_by_joint.iter())
                .map(|(name, kinds)| (name.clone(), kinds.iter().sum::<u64>()))
                .filter(|(_, n)| *n > 0)
                .collect(),
            None => Vec::new(),
        };
        per_joint.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        per_joint.truncate(3);
        let truth = self.last_truth.as_ref();
        EpisodeResult {
            policy: policy.to_string(),
            seed: spec.seed,
            condition: spec.condition.to_string(),
            positions: spec.positions.to_string(),
            instruction: place_instruction.to_string(),
            instructions,
            success: self.finished,
            grasp: self.tally.t_grasp_s().is_some(),
            placed_in: truth.and_then(|t| t.placed_in),
            returned: truth.is_some_and(|t| t.returned),
            t_grasp_s: self.tally.t_grasp_s(),
            min_hand_to_bottle_m: self.tally.min_hand_to_bottle_m(),
            max_bottle_lift_m: self.tally.max_bottle_lift_m(),
            nearest_hand: self.tally.nearest_hand(),
            expert_hand: eatr_sim::episode::unnamed_hand(spec.bottle_xy_m),
            t_total_s: if self.finished {
                self.done_t_s[SUBTASKS.len() - 1]
            } else {
                None
            },
            subtasks: SUBTASKS
                .iter()
                .zip(self.done_t_s)
                .map(|(name, t_s)| SubtaskResult {
                    name: name.to_string(),
                    done: t_s.is_some(),
                    t_s,
                })
                .collect(),
            sim_s: to_ms(self.t_ep_s),
            wall_s,
            chunks_accepted: count(|c| c.chunks_accepted),
            chunks_rejected: count(|c| {
                c.chunks_stale_epoch + c.chunks_invalid + c.chunks_too_late + c.chunks_too_soon
            }),
            executor_clamps: by_kind.values().sum(),
            executor_clamps_by_kind: by_kind,
            most_clamped_joints: per_joint,
            // The running system's policies publish no phases.
            final_phase: None,
            phases: Vec::new(),
        }
    }
}

/// Starts a running system per trial and scores it (see the module docs).
pub struct LiveRunner<'a> {
    config: &'a Config,
    /// The config the trials' configs are made from, as TOML.
    base: toml::Table,
    eatrd: PathBuf,
    monitor: PathBuf,
    policy: LivePolicy,
    policy_name: String,
    condition: Condition,
    timeout_s: f64,
    task: TaskFile,
    logs: PathBuf,
    /// The robot's joints in order, for the joints clamped most.
    joint_names: Vec<String>,
}

/// The binaries `--live` runs, beside this one.
fn sibling(name: &str) -> Result<PathBuf, Failure> {
    let exe = std::env::current_exe().map_err(|e| (1, format!("--live: where is eatrctl? {e}")))?;
    let dir = exe.parent().unwrap_or(Path::new("."));
    let path = dir.join(name);
    if path.is_file() {
        Ok(path)
    } else {
        Err((
            2,
            format!(
                "--live runs the system with {name}, and there is none beside eatrctl in {}: \
                 build the workspace (`cargo build --release --features eatr-sim/mujoco`)",
                dir.display()
            ),
        ))
    }
}

fn set(table: &mut toml::Table, path: &[&str], value: toml::Value) {
    let (last, parents) = path.split_last().expect("a key path has a key");
    let mut at = table;
    for key in parents {
        at = at
            .entry(key.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .expect("the config's sections are tables (it parsed)");
    }
    at.insert(last.to_string(), value);
}

fn path_value(path: &Path) -> toml::Value {
    toml::Value::String(path.display().to_string())
}

impl<'a> LiveRunner<'a> {
    /// Checks what every trial needs before the first: the binaries, the MuJoCo world, the
    /// config's text (`config_path`, else the built-in one) and the task.
    pub fn new(
        config: &'a Config,
        config_path: Option<&Path>,
        policy: LivePolicy,
        policy_name: String,
        condition: Condition,
        timeout_s: f64,
        report: &Path,
    ) -> Result<Self, Failure> {
        if !eatr_sim::mujoco_available() {
            return Err((
                2,
                "--live runs the MuJoCo task world, and this build has no MuJoCo: build with \
                 `--features eatr-sim/mujoco`"
                    .into(),
            ));
        }
        let eatrd = sibling("eatrd")?;
        let monitor = sibling("eatr-task-monitor")?;
        let (text, origin) = match config_path {
            Some(path) => (
                std::fs::read_to_string(path)
                    .map_err(|e| (2, format!("--config {}: {e}", path.display())))?,
                path.display().to_string(),
            ),
            None => (
                eatr_rt_config::BUILTIN_CONFIG.to_string(),
                eatr_rt_config::BUILTIN_CONFIG_NAME.to_string(),
            ),
        };
        let mut base: toml::Table = text
            .parse()
            .map_err(|e| (2, format!("{origin}: not TOML: {e}")))?;
        // Paths the config names are relative to its folder; a trial's config lives
        // elsewhere, so they go in resolved.
        let model = &config.policy.model;
        for (key, value) in [
            (&["policy", "model", "cache_dir"][..], &model.cache_dir),
            (
                &["policy", "scripted", "file"][..],
                &config.policy.scripted.file,
            ),
        ] {
            if let Some(path) = value {
                set(&mut base, key, path_value(path));
            }
        }
        let (task, _) = config
            .task()
            .map_err(|e| (2, format!("task: {e}")))?
            .unwrap_or_else(|| {
                (
                    TaskFile::bottle_to_basket(),
                    eatr_rt_config::task::BOTTLE_TO_BASKET_ORIGIN.to_string(),
                )
            });
        // Absolute: the trial's config names its task file by path, and a relative one would
        // be read relative to the config's folder.
        let logs = std::path::absolute(format!("{}.live", report.display()))
            .map_err(|e| (2, format!("{}.live: {e}", report.display())))?;
        std::fs::create_dir_all(&logs)
            .map_err(|e| (2, format!("{}: cannot create it: {e}", logs.display())))?;
        Ok(LiveRunner {
            config,
            base,
            eatrd,
            monitor,
            policy,
            policy_name,
            condition,
            timeout_s,
            task,
            logs,
            joint_names: config.robot.joints.iter().map(|j| j.name.clone()).collect(),
        })
    }

    /// Where the trials' configs and logs go.
    pub fn logs(&self) -> &Path {
        &self.logs
    }

    /// Writes trial `index`'s config and task file into its folder; returns the config's path,
    /// the config as loaded, and the trial's task (the plan's `place` instruction in it).
    fn write_trial(
        &self,
        index: usize,
        plan: &TrialPlan,
        dir: &Path,
    ) -> Result<(PathBuf, Config, TaskFile), Failure> {
        let io = |what: &Path, e: std::io::Error| (1, format!("{}: {e}", what.display()));
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
        let mut task = self.task.clone();
        if let Some(place) = &plan.place_instruction {
            for subtask in task.subtask.iter_mut().filter(|s| s.name == "place") {
                subtask.instruction = place.clone();
            }
        }
        let task_path = dir.join("task.toml");
        let task_text = toml::to_string(&task).expect("a task file serialises");
        std::fs::write(&task_path, task_text).map_err(|e| io(&task_path, e))?;

        let mut table = self.base.clone();
        // Its own service names: nothing else on the machine is touched, and a trial never
        // reads a sample its predecessor left behind.
        let pid = std::process::id();
        let s = toml::Value::String;
        set(
            &mut table,
            &["ipc", "service_prefix"],
            s(format!("evl{pid}t{index}")),
        );
        set(
            &mut table,
            &["ipc", "iceoryx2_prefix"],
            s(format!("ev{pid}t{index}_")),
        );
        let seed = i64::try_from(plan.seed)
            .map_err(|_| (2, format!("seed {}: above what a config holds", plan.seed)))?;
        set(&mut table, &["simrobot", "engine"], s("mujoco".into()));
        set(
            &mut table,
            &["simrobot", "seed"],
            toml::Value::Integer(seed),
        );
        set(
            &mut table,
            &["simrobot", "condition"],
            s(self.condition.to_string()),
        );
        set(
            &mut table,
            &["simrobot", "positions"],
            s(plan.positions.to_string()),
        );
        set(&mut table, &["task", "file"], path_value(&task_path));
        if let LivePolicy::Model { weights, encoders } = &self.policy {
            set(&mut table, &["policy", "kind"], s("model".into()));
            set(
                &mut table,
                &["policy", "model", "weights"],
                path_value(weights),
            );
            set(
                &mut table,
                &["policy", "model", "encoders_dir"],
                path_value(encoders),
            );
            // The lockstep's sampler noise for this scene: the same draws from the start.
            let noise = self.config.policy.model.noise_seed ^ plan.seed;
            if let Ok(noise) = i64::try_from(noise) {
                set(
                    &mut table,
                    &["policy", "model", "noise_seed"],
                    toml::Value::Integer(noise),
                );
            }
        } else {
            set(&mut table, &["policy", "kind"], s("expert".into()));
        }
        let config_path = dir.join("config.toml");
        let text = toml::to_string(&table).expect("a TOML table serialises");
        std::fs::write(&config_path, &text).map_err(|e| io(&config_path, e))?;
        let mut config = Config::load(Some(&config_path))
            .map_err(|e| (2, format!("trial {index}'s config: {e}")))?;
        config.use_simulation();
        Ok((config_path, config, task))
    }

    /// Runs trial `index` of `plan` through a fresh running system: its outcome, and what
    /// the system measured of itself over it.
    pub fn run(
        &self,
        index: usize,
        plan: &TrialPlan,
    ) -> Result<(EpisodeResult, Option<LiveStats>), Failure> {
        let dir = self.logs.join(format!("trial-{index:03}"));
        let (config_path, trial_config, task) = self.write_trial(index, plan, &dir)?;
        let ipc_options = IpcOptions::new(
            &trial_config.ipc.service_prefix,
            &trial_config.ipc.iceoryx2_prefix,
        );
        // Declared before every IPC object and child, so dropped after them all: the trial's
        // domain leaves nothing in /dev/shm, however the trial ends.
        let _clean = CleanDomain(ipc_options.clone());
        // Subscribed before the system starts, so the first samples are not missed.
        let node = format!("{}.live-eval", trial_config.ipc.service_prefix);
        let ipc =
            Ipc::observer(&ipc_options, &node).map_err(|e| (1, format!("trial {index}: {e}")))?;
        let ipc_err = |e: &dyn std::fmt::Display| (1, format!("trial {index}: {e}"));
        let mut truths = ipc.subscriber::<SimTaskTopic>().map_err(|e| ipc_err(&e))?;
        let mut tasks = ipc
            .subscriber::<TaskStateTopic>()
            .map_err(|e| ipc_err(&e))?;
        let mut executor =
            HealthSubscriber::new(&ipc, &trial_config.ipc.service_prefix, Role::Executor)
                .map_err(|e| ipc_err(&e))?;
        let mut policy_health =
            HealthSubscriber::new(&ipc, &trial_config.ipc.service_prefix, Role::Policy)
                .map_err(|e| ipc_err(&e))?;

        let config_arg = config_path.as_os_str();
        // The system stops itself should this process fail to stop it.
        let duration_s = format!("{:.0}", self.timeout_s + STARTUP_TIMEOUT_S + 60.0);
        let mut up = start(
            &self.eatrd,
            &[
                "up".as_ref(),
                "--sim".as_ref(),
                "--config".as_ref(),
                config_arg,
                "--duration".as_ref(),
                duration_s.as_ref(),
            ],
            &dir.join("up.log"),
            libc::SIGINT,
        )?;
        let monitor_timeout_s = format!("{:.0}", self.timeout_s + STARTUP_TIMEOUT_S + 30.0);
        let mut monitor = start(
            &self.monitor,
            &[
                "--sim-truth".as_ref(),
                "--config".as_ref(),
                config_arg,
                "--timeout-s".as_ref(),
                monitor_timeout_s.as_ref(),
            ],
            &dir.join("monitor.log"),
            libc::SIGTERM,
        )?;

        let launched = Instant::now();
        let mut started_at: Option<Instant> = None;
        let mut episode = LiveEpisode::default();
        let mut bad_truths = 0u64;
        loop {
            if let Some(status) = up.exited() {
                return Err((
                    1,
                    format!(
                        "trial {index} (seed {}): the system stopped ({status}) before the \
                         trial ended: {}",
                        plan.seed,
                        last_lines(&dir.join("up.log"), 5)
                    ),
                ));
            }
            if let Some(state) = tasks.latest().map_err(|e| ipc_err(&e))? {
                episode.observe_task(&state);
            }
            match truths.with_latest(|t| t.truth()) {
                Ok(Some(Ok(truth))) => episode.observe_truth(&truth),
                Ok(Some(Err(_))) => bad_truths += 1,
                Ok(None) => {}
                Err(e) => return Err(ipc_err(&e)),
            }
            if let Some(AnyHealth::Executor(health)) = executor.latest().map_err(|e| ipc_err(&e))? {
                episode.observe_executor(&health.common, &health.counters);
            }
            if let Some(health) = policy_health.latest().map_err(|e| ipc_err(&e))? {
                episode.observe_policy(health.common());
            }
            if episode.running() {
                started_at.get_or_insert_with(Instant::now);
                if episode.finished() || episode.t_s() >= self.timeout_s || episode.latched_safe() {
                    break;
                }
                // Physics behind the wall clock (an overloaded machine) must not hold a trial
                // forever.
                if started_at
                    .is_some_and(|t| t.elapsed().as_secs_f64() > 2.0 * self.timeout_s + 30.0)
                {
                    break;
                }
            } else if launched.elapsed().as_secs_f64() > STARTUP_TIMEOUT_S {
                return Err((
                    1,
                    format!(
                        "trial {index} (seed {}): the task's first subtask did not run within \
                         {STARTUP_TIMEOUT_S} s of `eatrd up`: {}",
                        plan.seed,
                        last_lines(&dir.join("up.log"), 5)
                    ),
                ));
            }
            // The topics are latest-wins samples at 10 Hz: polling at twice their rate is
            // how a reader of such a topic keeps up (there is no event to wait on here).
            std::thread::sleep(POLL);
        }
        if bad_truths > 0 {
            eatr_tools::esay!("trial {index}: {bad_truths} sim/task samples refused");
        }
        let wall_s = started_at.map_or(0.0, |t| t.elapsed().as_secs_f64());
        monitor.stop();
        up.stop();
        let spec = EpisodeSpec::sample(plan.seed, self.condition, plan.positions);
        // The trial's own task names its `place` instruction: the plan's, else the file's.
        let place = task
            .subtask
            .iter()
            .find(|s| s.name == "place")
            .map_or("", |s| s.instruction.as_str());
        let result = episode.result(
            &self.policy_name,
            &spec,
            &task,
            place,
            &self.joint_names,
            wall_s,
        );
        Ok((result, episode.live_stats()))
    }
}

/// Starts `program` with `args`, its standard output and error into `log`, ending with this
/// process and stopped with `signal` when dropped.
fn start(
    program: &Path,
    args: &[&std::ffi::OsStr],
    log: &Path,
    signal: libc::c_int,
) -> Result<Stopping, Failure> {
    let io = |e: std::io::Error| (1, format!("{}: {e}", log.display()));
    let out = File::create(log).map_err(io)?;
    let err = out.try_clone().map_err(io)?;
    let mut command = Command::new(program);
    command
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err);
    eatr_rt_config::rt::end_with_this_process(&mut command);
    let child = command
        .spawn()
        .map_err(|e| (1, format!("cannot start {}: {e}", program.display())))?;
    Ok(Stopping::new(child, signal))
}

/// A child that is stopped with `signal` (then killed after [`STOP_GRACE`]) when it goes out
/// of scope, so an error path leaves no process behind.
struct Stopping {
    child: Option<Child>,
    signal: libc::c_int,
}

impl Stopping {
    fn new(child: Child, signal: libc::c_int) -> Self {
        Stopping {
            child: Some(child),
            signal,
        }
    }

    fn exited(&mut self) -> Option<ExitStatus> {
        self.child.as_mut()?.try_wait().ok().flatten()
    }

    fn stop(&mut self) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        if let Ok(pid) = libc::pid_t::try_from(child.id()) {
            // SAFETY: kill takes a pid and a signal number; the child is ours and not reaped.
            unsafe { libc::kill(pid, self.signal) };
        }
        let asked = Instant::now();
        while asked.elapsed() < STOP_GRACE {
            if let Ok(Some(_)) = child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = child.kill();
        let _ = child.wait();
    }
}

impl Drop for Stopping {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Removes what is left of a trial's iceoryx2 domain once every node of it is gone.
struct CleanDomain(IpcOptions);

impl Drop for CleanDomain {
    fn drop(&mut self) {
        if let Err(e) = eatr_shm_schema::ipc::cleanup_domain(&self.0) {
            eatr_tools::esay!("sim eval --live: the trial's shared memory stays behind: {e}");
        }
    }
}

/// The last `n` lines of a log, on one line, to say why a system stopped.
fn last_lines(path: &Path, n: usize) -> String {
    match std::fs::read_to_string(path) {
        Ok(text) => {
            let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
            let tail = lines[lines.len().saturating_sub(n)..].join(" | ");
            format!("{} says: {tail}", path.display())
        }
        Err(e) => format!("{}: {e}", path.display()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eatr_shm_schema::ZeroValid;
    use eatr_sim::{Pose, PositionSet};

    fn counters() -> ExecutorCounters {
        eatr_shm_schema::health::ExecutorHealth::zeroed_box().counters
    }

    fn state(subtask: u32, phase: TaskPhase) -> TaskState {
        let mut s = *TaskState::zeroed_box();
        s.subtask = subtask;
        s.subtask_count = 5;
        s.phase = phase as u32;
        s
    }

    fn truth(t_s: f64, hand_m: f64, grasped: bool) -> TaskTruth {
        let pose = Pose {
            pos_m: [0.0; 3],
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
        };
        TaskTruth {
            seed: 3,
            t_s,
            condition: Condition::Clean,
            positions: PositionSet::Id,
            bottle: pose,
            bottle_lift_m: if grasped { 0.1 } else { 0.0 },
            touching_gripper: [false, grasped],
            grasped,
            grasping_hand: None,
            placed_in: None,
            returned: false,
            bottle_in_view: [true; 2],
            bottle_px: [None; 2],
            hand_to_bottle_m: [0.5, hand_m],
            fallen: false,
            baskets: [pose, pose],
        }
    }

    #[test]
    fn the_clock_starts_with_the_first_subtask_and_switches_time_the_subtasks() {
        let mut ep = LiveEpisode::default();
        // Before the sequencer runs its first subtask the world is not scored.
        ep.observe_truth(&truth(1.0, 0.01, false));
        ep.observe_task(&state(0, TaskPhase::Pending));
        ep.observe_truth(&truth(1.5, 0.01, false));
        assert!(!ep.running());
        ep.observe_task(&state(0, TaskPhase::Running));
        ep.observe_truth(&truth(2.0, 0.30, false));
        assert!(ep.running());
        ep.observe_truth(&truth(2.0, 0.01, false)); // the same sample again: ignored
        ep.observe_truth(&truth(4.5, 0.20, false));
        ep.observe_task(&state(2, TaskPhase::Running)); // search and approach done at 2.5 s
        ep.observe_truth(&truth(7.0, 0.05, true));
        let mut counters = counters();
        counters.chunks_accepted = 70;
        counters.chunks_too_late = 2;
        counters.clamps_vel = 4;
        counters.clamps_by_joint[7][1] = 4;
        let mut common = *eatr_shm_schema::health::ExecutorHealth::zeroed_box();
        ep.observe_executor(&common.common, &counters);
        let mut policy = common.common;
        policy.output_count = 40;
        policy.overruns = 3;
        ep.observe_policy(&policy);
        let task = TaskFile::bottle_to_basket();
        let spec = EpisodeSpec::sample(3, Condition::Clean, PositionSet::Id);
        let joints: Vec<String> = (0..33).map(|j| format!("j{j}")).collect();
        let r = ep.result("expert", &spec, &task, "put it in red", &joints, 5.5);
        assert_eq!(r.sim_s, 5.0);
        assert_eq!(r.t_grasp_s, Some(5.0));
        assert!(r.grasp && !r.success && r.t_total_s.is_none());
        assert_eq!(
            r.min_hand_to_bottle_m, 0.05,
            "samples before the start are not scored"
        );
        let done: Vec<Option<f64>> = r.subtasks.iter().map(|s| s.t_s).collect();
        assert_eq!(done, [Some(2.5), Some(2.5), None, None, None]);
        // The instructions of the three subtasks started, in order.
        assert_eq!(r.instructions.len(), 3);
        assert_eq!(r.instructions[2], task.subtask[2].instruction);
        assert_eq!((r.chunks_accepted, r.chunks_rejected), (70, 2));
        assert_eq!(r.executor_clamps, 4);
        assert_eq!(r.executor_clamps_by_kind["vel"], 4);
        assert_eq!(r.most_clamped_joints, [("j7".to_string(), 4)]);

        ep.observe_truth(&truth(20.25, 0.05, false));
        ep.observe_task(&state(5, TaskPhase::Finished));
        policy.output_count = 40 + 130;
        policy.overruns = 5;
        policy.latency_ms_p50 = 31.25;
        ep.observe_policy(&policy);
        common.common.deadline_misses = 1;
        ep.observe_executor(&common.common, &counters);
        let stats = ep.live_stats().unwrap();
        // Counted from the first sample with the clock running (5 s) to the last (18.25 s).
        assert_eq!(stats.policy_chunks, 130);
        assert_eq!(stats.policy_rate_hz, 9.81);
        assert_eq!(stats.policy_overruns, 2);
        assert_eq!(stats.policy_latency_ms_p50, 31.3);
        assert_eq!(stats.executor_deadline_misses, 1);
        assert!(ep.finished());
        let r = ep.result("expert", &spec, &task, "put it in red", &joints, 19.0);
        assert!(r.success);
        assert_eq!(r.t_total_s, Some(18.25));
        assert!(r.subtasks.iter().all(|s| s.done));
        assert_eq!(r.instructions.len(), 5);
    }

    #[test]
    fn a_latched_safe_executor_ends_the_trial() {
        let mut ep = LiveEpisode::default();
        let common = eatr_shm_schema::health::ExecutorHealth::zeroed_box().common;
        ep.observe_executor(&common, &counters());
        assert!(!ep.latched_safe());
        let mut latched = counters();
        latched.safe_latches = 1;
        ep.observe_executor(&common, &latched);
        assert!(ep.latched_safe());
    }
}
