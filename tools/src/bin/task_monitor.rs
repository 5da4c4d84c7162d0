//! `eatr-task-monitor`: an example completion monitor for the task sequencer.
//!
//! The method's deployment has an external VLM look at the camera and say, once per subtask,
//! "complete" (paper §"Deployment"). This program is the shape of such a client, with
//! everything but the VLM: it follows `task/state` and `executor/state`, keeps the newest
//! stereo frame, asks a [`CompletionJudge`] after each observation, and sends the verdict to
//! `<prefix>/task/progress` naming the subtask it judged (so a late verdict about a subtask an
//! operator already skipped is refused, not applied to the next one).
//!
//! Two judges. [`DwellJudge`] has no vision: it calls a subtask complete once its
//! instruction has been executed — the executor RUNNING on chunks of the subtask's epoch — for
//! `--dwell-s` seconds, with a live camera. Replace `judge` with a VLM query on `frame` for a
//! real robot; the protocol stays the same. [`SimTruthJudge`] (`--sim-truth`, the MuJoCo
//! simulation only) judges from the world's task truth on `sim/task` — the bottle in the
//! primary view, a gripper at the bottle, the bottle lifted in a gripper, resting in the
//! instructed basket, the arms home — so the five subtasks of bottle-to-basket switch when the
//! robot has really done them.
//!
//! Exit codes: 0 the task finished; 1 gave up (`--timeout-s`); 2 bad arguments or config;
//! 3 no sequencer runs.

use clap::Parser;
use eatr_rt_config::Config;
use eatr_shm_schema::control_port::ControlError;
use eatr_shm_schema::ipc::{monotonic_ns, Ipc, IpcOptions};
use eatr_shm_schema::services::{
    ExecutorStateTopic, StereoFrameTopic, TaskInstructionTopic, TaskStateTopic,
};
use eatr_shm_schema::task_port::TaskClient;
use eatr_shm_schema::{
    ExecutorState, Mode, StereoFrame, TaskPhase, TaskProgressKind, TaskState, ZeroValid,
};
use eatr_sim::judge::{Subtask, SubtaskJudge};
use eatr_sim::topics::SimTaskTopic;
use eatr_sim::{BasketColour, TaskTruth};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "eatr-task-monitor",
    version,
    about = "Example completion monitor for eatr's task sequencer"
)]
struct Cli {
    /// Config of the system to monitor (default: the built-in one).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Seconds of executed instruction (executor RUNNING in the subtask's epoch) after which a
    /// subtask counts as complete.
    #[arg(long, default_value_t = 5.0, value_name = "S", value_parser = eatr_tools::args::delay_s)]
    dwell_s: f64,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 600.0, value_name = "S", value_parser = eatr_tools::args::duration_s)]
    timeout_s: f64,
    /// Judge from the MuJoCo world's task truth (`sim/task`) instead of the dwell time: each
    /// subtask of bottle-to-basket is complete when the world says it is done.
    #[arg(long)]
    sim_truth: bool,
    /// Observation period, in ms.
    #[arg(long, default_value_t = 100, value_name = "MS", value_parser = clap::value_parser!(u64).range(1..=60_000))]
    period_ms: u64,
}

/// What a judge sees at one observation.
pub struct Observation<'a> {
    pub now_ns: u64,
    pub task: &'a TaskState,
    pub executor: Option<&'a ExecutorState>,
    /// The newest stereo pair, if one arrived within the last second.
    pub frame: Option<&'a StereoFrame>,
    /// The instruction in force.
    pub instruction: Option<&'a str>,
    /// The MuJoCo world's task truth (`--sim-truth`), if one arrived within the last second.
    pub truth: Option<&'a TaskTruth>,
}

/// Decides whether the current subtask is complete.
pub trait CompletionJudge {
    /// `Some(reason)` when the subtask of `obs.task` is complete.
    fn judge(&mut self, obs: &Observation) -> Option<String>;
}

/// Complete after `dwell_ns` of RUNNING in the subtask's epoch with a live camera.
pub struct DwellJudge {
    dwell_ns: u64,
    /// (subtask, epoch) being timed, running time accumulated, last observation.
    timing: Option<(u32, u32, u64, u64)>,
}

impl DwellJudge {
    pub fn new(dwell_s: f64) -> Self {
        Self {
            dwell_ns: (dwell_s * 1e9) as u64,
            timing: None,
        }
    }
}

impl CompletionJudge for DwellJudge {
    fn judge(&mut self, obs: &Observation) -> Option<String> {
        let task = obs.task;
        if task.phase().ok()? != TaskPhase::Running {
            self.timing = None;
            return None;
        }
        let key = (task.subtask, task.epoch);
        let (subtask, epoch, mut running_ns, last_ns) = match self.timing {
            Some((s, e, run, last)) if (s, e) == key => (s, e, run, last),
            _ => (key.0, key.1, 0, obs.now_ns),
        };
        let executing = obs
            .executor
            .is_some_and(|x| x.epoch == task.epoch && x.mode().ok() == Some(Mode::Running));
        if executing && obs.frame.is_some() {
            running_ns += obs.now_ns.saturating_sub(last_ns);
        }
        self.timing = Some((subtask, epoch, running_ns, obs.now_ns));
        (running_ns >= self.dwell_ns).then(|| {
            format!(
                "dwell judge: {:.1} s executed in epoch {epoch}, frame {}",
                running_ns as f64 / 1e9,
                obs.frame.map_or(0, |f| f.header.seq)
            )
        })
    }
}

/// Complete when the MuJoCo world's task truth says so (see [`SubtaskJudge`]).
#[derive(Default)]
pub struct SimTruthJudge {
    judge: SubtaskJudge,
    /// The basket the instructions named last: the return subtask's instruction names none.
    target: Option<BasketColour>,
    /// Subtask names that are not one of the five, already reported.
    unknown: Vec<String>,
}

impl CompletionJudge for SimTruthJudge {
    fn judge(&mut self, obs: &Observation) -> Option<String> {
        let truth = obs.truth?;
        if let Some(target) = obs
            .instruction
            .and_then(|text| SubtaskJudge::target(text, truth))
        {
            self.target = Some(target);
        }
        if obs.task.phase().ok()? != TaskPhase::Running {
            return None;
        }
        let name = obs.task.subtask_name()?;
        let Some(subtask) = Subtask::from_name(name) else {
            if !self.unknown.iter().any(|n| n == name) {
                eatr_tools::esay!(
                    "eatr-task-monitor: subtask {name:?} is not one of {:?}: the sim truth cannot judge it \
                     (complete it with `eatrctl task done`)",
                    Subtask::ALL.map(Subtask::name)
                );
                self.unknown.push(name.to_string());
            }
            return None;
        };
        self.judge
            .done(subtask, truth, self.target, None)
            .then(|| SubtaskJudge::reason(subtask, truth))
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let config = match Config::load(cli.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eatr_tools::esay!("eatr-task-monitor: {e}");
            return ExitCode::from(2);
        }
    };
    match monitor(&config, &cli) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eatr_tools::esay!("eatr-task-monitor: {e}");
            ExitCode::from(2)
        }
    }
}

fn monitor(config: &Config, cli: &Cli) -> Result<u8, String> {
    let options = IpcOptions::new(&config.ipc.service_prefix, &config.ipc.iceoryx2_prefix);
    let node = format!(
        "{}.task-monitor-{}",
        config.ipc.service_prefix,
        std::process::id()
    );
    let ipc = Ipc::observer(&options, &node).map_err(|e| e.to_string())?;
    let mut task_states = ipc
        .subscriber::<TaskStateTopic>()
        .map_err(|e| e.to_string())?;
    let mut executor_states = ipc
        .subscriber::<ExecutorStateTopic>()
        .map_err(|e| e.to_string())?;
    let mut frames = ipc
        .subscriber::<StereoFrameTopic>()
        .map_err(|e| e.to_string())?;
    let mut instructions = ipc
        .subscriber::<TaskInstructionTopic>()
        .map_err(|e| e.to_string())?;
    let mut truths = if cli.sim_truth {
        Some(
            ipc.subscriber::<SimTaskTopic>()
                .map_err(|e| e.to_string())?,
        )
    } else {
        None
    };
    let mut client = TaskClient::new(&ipc).map_err(|e| e.to_string())?;
    let mut judge: Box<dyn CompletionJudge> = if cli.sim_truth {
        Box::new(SimTruthJudge::default())
    } else {
        Box::new(DwellJudge::new(cli.dwell_s))
    };
    let mut instruction = String::new();
    let mut truth: Option<(TaskTruth, u64)> = None;
    let mut bad_truths = 0u64;
    let mut task: Option<TaskState> = None;
    let mut executor: Option<ExecutorState> = None;
    // Frames are large: keep the newest in one heap buffer instead of copying each.
    let mut frame = StereoFrame::zeroed_box();
    let mut frame_t_ns = 0u64;
    let started = Instant::now();
    loop {
        if started.elapsed().as_secs_f64() > cli.timeout_s {
            eatr_tools::esay!(
                "eatr-task-monitor: gave up after {} s (subtask {})",
                cli.timeout_s,
                task.map_or(0, |t| t.subtask)
            );
            if let Some((t, _)) = &truth {
                // What the world showed last: why the subtask was not judged done.
                let p = t.bottle.position();
                eatr_tools::esay!(
                    "eatr-task-monitor: the world at {:.1} s: bottle at ({:.3}, {:.3}, {:.3}) m, \
                     {:.3} m above the table, grasped {}, touching left/right gripper {}/{}, \
                     placed in {:?}, fallen {}, arms home {}",
                    t.t_s,
                    p.x,
                    p.y,
                    p.z,
                    t.bottle_lift_m,
                    t.grasped,
                    t.touching_gripper[0],
                    t.touching_gripper[1],
                    t.placed_in,
                    t.fallen,
                    t.returned
                );
            }
            return Ok(1);
        }
        std::thread::sleep(Duration::from_millis(cli.period_ms));
        if let Some(state) = task_states.latest().map_err(|e| e.to_string())? {
            task = Some(state);
        }
        if let Some(state) = executor_states.latest().map_err(|e| e.to_string())? {
            executor = Some(state);
        }
        frames
            .with_latest(|f| {
                frame.copy_from(f);
                frame_t_ns = f.header.t_ns;
            })
            .map_err(|e| e.to_string())?;
        if let Some(latest) = instructions.latest().map_err(|e| e.to_string())? {
            if let Some(text) = latest.text() {
                instruction = text.to_string();
            }
        }
        if let Some(truths) = truths.as_mut() {
            match truths.with_latest(|t| (t.truth(), t.header.t_ns)) {
                Ok(Some((Ok(t), t_ns))) => truth = Some((t, t_ns)),
                Ok(Some((Err(e), _))) => {
                    bad_truths += 1;
                    if bad_truths.is_power_of_two() {
                        eatr_tools::esay!("eatr-task-monitor: {e} ({bad_truths} refused)");
                    }
                }
                Ok(None) => {}
                Err(e) => return Err(e.to_string()),
            }
        }
        let Some(state) = task else {
            if !client.has_server() && started.elapsed() > Duration::from_secs(5) {
                eatr_tools::esay!("eatr-task-monitor: no task sequencer runs (start one with `eatrd up --task FILE`)");
                return Ok(3);
            }
            continue;
        };
        if state.phase() == Ok(TaskPhase::Finished) {
            eatr_tools::say!(
                "task {:?} finished after {} switches",
                state.task_name().unwrap_or("?"),
                state.switches
            );
            return Ok(0);
        }
        let now_ns = monotonic_ns();
        let fresh = frame_t_ns > 0 && now_ns.saturating_sub(frame_t_ns) < 1_000_000_000;
        let truth_fresh = truth
            .as_ref()
            .filter(|(_, t_ns)| now_ns.saturating_sub(*t_ns) < 1_000_000_000)
            .map(|(t, _)| t);
        let obs = Observation {
            now_ns,
            task: &state,
            executor: executor.as_ref(),
            frame: fresh.then_some(&*frame),
            instruction: (!instruction.is_empty()).then_some(instruction.as_str()),
            truth: truth_fresh,
        };
        let Some(reason) = judge.judge(&obs) else {
            continue;
        };
        match client.request(
            TaskProgressKind::Done,
            state.subtask,
            &reason,
            Duration::from_secs(1),
        ) {
            Ok(answer) => eatr_tools::say!(
                "subtask {} {:?}: {} — {}",
                state.subtask,
                state.subtask_name().unwrap_or("?"),
                if answer.accepted == 1 {
                    "done"
                } else {
                    "refused"
                },
                answer.message().unwrap_or("?")
            ),
            Err(e @ ControlError::NoServer(_)) => {
                eatr_tools::esay!("eatr-task-monitor: {e}");
                return Ok(3);
            }
            Err(e) => eatr_tools::esay!("eatr-task-monitor: {e}"),
        }
        // The next task/state shows the switch; until then the judge must not fire again.
        task = None;
    }
}
