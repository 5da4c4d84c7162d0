//! Lockstep: the world, the policy and the executor core stepped in one process in simulated
//! time, with no wall clock. The policy's compute time is charged as a configurable latency:
//! an observation at tick `n` yields a chunk the executor can take at the first tick at or
//! after `t(n) + latency`; the policy starts its next observation at its next period after
//! that. The executor's commands reach the physics through the same MIT actuator law as the
//! CAN path.

use std::time::Instant;

use eatr_drivers::sim::ActuatorCommand;
use eatr_rt_config::Config;
use eatr_shm_schema::{ActionChunk, Mode};

use crate::episode::{BasketColour, EpisodeSpec, Side};
use crate::executor::{ClampKind, ExecutorCore, ExecutorParams, ProprioInput};
use crate::expert::{Expert, Phase};
use crate::instruction::basket_target;
use crate::truth::{task_truth, TaskParams, TaskTruth};
use crate::world::World;
use crate::SimError;

/// The names of the task's five subtasks, in order.
pub const SUBTASKS: [&str; 5] = ["search", "approach", "grasp", "place", "return"];

/// How an episode is run.
#[derive(Debug, Clone, PartialEq)]
pub struct LockstepSettings {
    /// The instruction in force (names the basket).
    pub instruction: String,
    /// Simulated time after which the episode fails, s.
    pub timeout_s: f64,
    /// Charged compute time of one policy step, s.
    pub policy_latency_s: f64,
    /// Policy rate (observations per second).
    pub policy_rate_hz: f64,
    /// Settling at home before the episode's clock starts, s.
    pub settle_s: f64,
    /// `approach` is done when the grasping hand is this close to the bottle's axis, m.
    pub approach_done_m: f64,
}

impl LockstepSettings {
    pub fn from_config(config: &Config) -> Self {
        LockstepSettings {
            instruction: config.policy.instruction.clone(),
            timeout_s: 120.0,
            policy_latency_s: 0.05,
            policy_rate_hz: config.policy.rate_hz,
            settle_s: 1.0,
            approach_done_m: 0.15,
        }
    }
}

/// One subtask's outcome.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SubtaskResult {
    pub name: &'static str,
    pub done: bool,
    /// Episode time when it was done, s.
    pub t_s: Option<f64>,
}

/// One episode's outcome (`eatrctl sim episode --json` prints it).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpisodeResult {
    pub seed: u64,
    pub condition: String,
    pub positions: String,
    pub instruction: String,
    /// The bottle rests in the instructed basket and the arms are back home.
    pub success: bool,
    /// The bottle was grasped at some point.
    pub grasp: bool,
    /// Where the bottle rests at the end.
    pub placed_in: Option<BasketColour>,
    pub returned: bool,
    pub t_grasp_s: Option<f64>,
    /// Episode time to success, s.
    pub t_total_s: Option<f64>,
    pub subtasks: Vec<SubtaskResult>,
    /// Simulated time run, s, and the wall time it took.
    pub sim_s: f64,
    pub wall_s: f64,
    pub chunks_accepted: u64,
    pub chunks_rejected: u64,
    pub executor_clamps: u64,
    pub final_phase: Phase,
    /// The expert's phases and when each began (episode time, s).
    pub phases: Vec<(Phase, f64)>,
}

/// The episode runner.
pub struct Lockstep {
    config: Config,
    settings: LockstepSettings,
}

impl Lockstep {
    pub fn new(config: &Config, settings: LockstepSettings) -> Result<Self, SimError> {
        if !(settings.timeout_s > 0.0 && settings.timeout_s.is_finite()) {
            return Err(SimError::bad(
                "timeout",
                format!("must be > 0 s, got {}", settings.timeout_s),
            ));
        }
        if !(settings.policy_latency_s >= 0.0 && settings.policy_latency_s.is_finite()) {
            return Err(SimError::bad(
                "policy latency",
                format!("must be >= 0 s, got {}", settings.policy_latency_s),
            ));
        }
        if !(settings.policy_rate_hz > 0.0 && settings.policy_rate_hz.is_finite()) {
            return Err(SimError::bad(
                "policy rate",
                format!("must be > 0 Hz, got {}", settings.policy_rate_hz),
            ));
        }
        Ok(Lockstep {
            config: config.clone(),
            settings,
        })
    }

    /// Runs episode `spec` with the scripted expert as the policy.
    pub fn run_episode(&self, spec: EpisodeSpec) -> Result<EpisodeResult, SimError> {
        let config = &self.config;
        let s = &self.settings;
        let wall = Instant::now();
        let mut world = World::new(config, spec)?;
        world.settle_at_home(config, s.settle_s);
        let t0 = world.time_s();
        let mut expert = Expert::new(config)?;
        let mut core = ExecutorCore::new(&ExecutorParams::from_config(config));
        let params = TaskParams::from_config(config);
        let target = basket_target(&s.instruction).map(|t| t.colour(&spec));

        let tick_s = 1.0 / config.executor.rate_hz;
        let substeps = core.substeps();
        let sub_s = tick_s / f64::from(substeps);
        let policy_period_ticks =
            ((config.executor.rate_hz / s.policy_rate_hz).round() as u64).max(1);
        let latency_ns = (s.policy_latency_s * 1e9).round() as u64;
        let dof = config.robot.joints.len();
        let mut q32 = vec![0f32; dof];
        let mut dq32 = vec![0f32; dof];
        let mut pending: Option<(Box<ActionChunk>, u64)> = None;
        let mut next_obs_tick = 1u64;
        let (mut accepted, mut rejected) = (0u64, 0u64);
        let mut subtask_t: [Option<f64>; 5] = [None; 5];
        let mut grasp_t: Option<f64> = None;
        let mut success_t: Option<f64> = None;
        let mut truth: TaskTruth;
        let max_ticks = (s.timeout_s / tick_s).ceil() as u64;
        let mut tick = 0u64;
        let mut phases = vec![(expert.phase(), 0.0)];
        loop {
            let now_ns = (tick as f64 * tick_s * 1e9).round() as u64;
            // Episode time on the tick grid, rounded to the ms (no float dust in the JSON).
            let t_ep = ((world.time_s() - t0) * 1e3).round() / 1e3;
            let state = world.state();
            truth = task_truth(&state, &params);
            self.judge(&truth, &expert, target, t_ep, &mut subtask_t, &mut grasp_t);
            if success_t.is_none() && subtask_t[4].is_some() {
                success_t = subtask_t[4];
            }
            if success_t.is_some() || tick >= max_ticks {
                break;
            }
            let joints = world.joint_state();
            for j in 0..dof {
                q32[j] = joints.q_rad[j] as f32;
                dq32[j] = joints.dq_rad_s[j] as f32;
            }
            let proprio = ProprioInput {
                t_ns: now_ns,
                all_valid: true,
                q_rad: &q32,
                dq_rad_s: &dq32,
                hold_since_ns: 0,
            };
            if let Some((chunk, ready_ns)) = pending.take() {
                if ready_ns <= now_ns {
                    match core.on_chunk(tick, now_ns, &chunk) {
                        Ok(_) => accepted += 1,
                        Err(_) => rejected += 1,
                    }
                } else {
                    pending = Some((chunk, ready_ns));
                }
            }
            let out = core.step(tick, now_ns, Some(proprio)).clone();
            if phases.last().map(|p| p.0) != Some(expert.phase()) {
                phases.push((expert.phase(), t_ep));
            }
            // The policy observes at its period, once the previous step is done.
            if pending.is_none() && tick >= next_obs_tick {
                let mut chunk = expert.chunk(tick, &truth, &joints, &s.instruction);
                chunk.epoch = core.epoch();
                chunk.t_obs_ns = now_ns;
                chunk.t_ready_ns = now_ns + latency_ns;
                chunk.header.t_ns = chunk.t_ready_ns;
                let ready = now_ns + latency_ns;
                pending = Some((chunk, ready));
                let done_tick = tick + (latency_ns as f64 / (tick_s * 1e9)).ceil() as u64;
                next_obs_tick =
                    (done_tick.max(tick + 1)).div_ceil(policy_period_ticks) * policy_period_ticks;
            }
            // The commands of this tick (and of its upsampled steps) through the actuator law.
            let mut command = out;
            for sub in 0..substeps {
                if sub > 0 {
                    let joints = world.joint_state();
                    for j in 0..dof {
                        q32[j] = joints.q_rad[j] as f32;
                        dq32[j] = joints.dq_rad_s[j] as f32;
                    }
                    let t_ns = now_ns + (f64::from(sub) * sub_s * 1e9) as u64;
                    let p = ProprioInput {
                        t_ns,
                        all_valid: true,
                        q_rad: &q32,
                        dq_rad_s: &dq32,
                        hold_since_ns: 0,
                    };
                    command = core.substep(sub, t_ns, Some(p)).clone();
                }
                let c = &command;
                world.step(sub_s, |j| {
                    Some(ActuatorCommand {
                        q_rad: c.q_target_rad[j],
                        dq_rad_s: c.dq_ff_rad_s[j],
                        kp_nm_per_rad: c.kp_nm_per_rad[j],
                        kd_nm_s_per_rad: c.kd_nm_s_per_rad[j],
                    })
                });
            }
            if matches!(core.mode(), Mode::Safe | Mode::Estop) {
                // A safety trip ends the episode as a failure: nothing moves any more.
                break;
            }
            tick += 1;
        }
        let clamps = core.clamps();
        let clamp_total: u64 = ClampKind::ALL.iter().map(|&k| clamps.total(k)).sum();
        let subtasks = SUBTASKS
            .iter()
            .zip(subtask_t)
            .map(|(name, t)| SubtaskResult {
                name,
                done: t.is_some(),
                t_s: t,
            })
            .collect();
        Ok(EpisodeResult {
            seed: spec.seed,
            condition: spec.condition.to_string(),
            positions: spec.positions.to_string(),
            instruction: s.instruction.clone(),
            success: success_t.is_some(),
            grasp: grasp_t.is_some(),
            placed_in: truth.placed_in,
            returned: truth.returned,
            t_grasp_s: grasp_t,
            t_total_s: success_t,
            subtasks,
            sim_s: ((world.time_s() - t0) * 1e3).round() / 1e3,
            wall_s: wall.elapsed().as_secs_f64(),
            chunks_accepted: accepted,
            chunks_rejected: rejected,
            executor_clamps: clamp_total,
            final_phase: expert.phase(),
            phases,
        })
    }

    /// The task monitor's judgement from the truth: each subtask is done once its condition
    /// holds after the previous one is done.
    fn judge(
        &self,
        truth: &TaskTruth,
        expert: &Expert,
        target: Option<BasketColour>,
        t_s: f64,
        done: &mut [Option<f64>; 5],
        grasp_t: &mut Option<f64>,
    ) {
        if truth.grasped && grasp_t.is_none() {
            *grasp_t = Some(t_s);
        }
        let hand = match expert.hand() {
            Some(Side::Left) => 0,
            _ => 1,
        };
        let conditions = [
            truth.bottle_in_view[0],
            truth.hand_to_bottle_m[hand] < self.settings.approach_done_m,
            truth.grasped,
            target.is_some() && truth.placed_in == target,
            truth.returned && target.is_some() && truth.placed_in == target,
        ];
        for k in 0..5 {
            if done[k].is_none() && (k == 0 || done[k - 1].is_some()) && conditions[k] {
                done[k] = Some(t_s);
            }
        }
    }
}
