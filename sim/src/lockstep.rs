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
use crate::executor::{ClampKind, ExecutorCore, ExecutorParams, ProprioInput, TickOutput};
use crate::expert::Expert;
use crate::instruction::basket_target;
pub use crate::instructions::{Instructions, SUBTASKS};
use crate::judge::{Subtask, SubtaskJudge};
pub use crate::outcome::{EpisodeResult, SubtaskResult};
use crate::policy::{LockstepPolicy, PolicyInput, Views};
use crate::render::Renderer;
use crate::state::{JointState, SimState};
use crate::tally::Tally;
use crate::truth::{task_truth, TaskParams, TaskTruth};
use crate::world::World;
use crate::SimError;

/// How an episode is run.
#[derive(Debug, Clone, PartialEq)]
pub struct LockstepSettings {
    /// What the policy is told.
    pub instructions: Instructions,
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
    /// The config's settings: the instructions of the task it runs, subtask by subtask.
    pub fn from_config(config: &Config) -> Result<Self, SimError> {
        Ok(Self::with_instructions(
            config,
            Instructions::of_task(config)?,
        ))
    }

    /// The config's settings with `instructions`.
    pub fn with_instructions(config: &Config, instructions: Instructions) -> Self {
        LockstepSettings {
            instructions,
            timeout_s: 120.0,
            policy_latency_s: 0.05,
            policy_rate_hz: config.policy.rate_hz,
            settle_s: 1.0,
            approach_done_m: 0.15,
        }
    }
}

/// One executor tick of a lockstep episode: what a demonstration frame records. The
/// joints are those the executor read at the tick, before its command moved anything.
#[derive(Debug)]
pub struct TickRecord<'a> {
    pub tick: u64,
    /// Episode time, s.
    pub t_s: f64,
    /// The world at the tick (what the cameras see).
    pub world: &'a SimState,
    /// Joint positions at the tick (what the executor read), config order, rad.
    pub q_rad: &'a [f64],
    /// The base's orientation, w x y z.
    pub base_quat_wxyz: [f64; 4],
    /// The executor's command of the tick (its first sub-step): target positions, config
    /// order, rad — what was sent.
    pub q_target_rad: &'a [f64],
    /// The subtask in progress (the first not yet done), `None` once all are.
    pub subtask: Option<&'static str>,
    /// The instruction in force at the tick.
    pub instruction: &'a str,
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
        self.run_episode_observed(spec, |_| Ok(()))
    }

    /// [`Lockstep::run_episode`], handing every executor tick to `on_tick` (a demonstration
    /// recorder renders and stores it); an error from `on_tick` ends the episode with it.
    pub fn run_episode_observed(
        &self,
        spec: EpisodeSpec,
        on_tick: impl FnMut(&TickRecord<'_>) -> Result<(), SimError>,
    ) -> Result<EpisodeResult, SimError> {
        let mut expert = Expert::new(&self.config)?;
        self.run_episode_with(spec, &mut expert, None, on_tick)
    }

    /// Runs episode `spec` driven by `policy`, which starts it afresh (a policy keeps no
    /// state from an earlier episode: the caller makes a new one or resets it). A policy
    /// that [wants views](LockstepPolicy::wants_views) needs `renderer`; a policy error
    /// ends the episode with it.
    pub fn run_episode_with(
        &self,
        spec: EpisodeSpec,
        policy: &mut dyn LockstepPolicy,
        renderer: Option<&mut Renderer>,
        mut on_tick: impl FnMut(&TickRecord<'_>) -> Result<(), SimError>,
    ) -> Result<EpisodeResult, SimError> {
        let config = &self.config;
        let s = &self.settings;
        if policy.wants_views() && renderer.is_none() {
            return Err(SimError::Policy {
                name: policy.name(),
                message: "it looks at the head views, and this episode has no renderer".into(),
            });
        }
        let wall = Instant::now();
        let mut world = World::new(config, spec)?;
        world.settle_at_home(config, s.settle_s);
        let t0 = world.time_s();
        let views = renderer.filter(|_| policy.wants_views()).map(|renderer| {
            let n = renderer.view_bytes();
            ViewBuffers {
                renderer,
                left: vec![0u8; n],
                right: vec![0u8; n],
            }
        });
        let core = ExecutorCore::new(&ExecutorParams::from_config(config));
        let params = TaskParams::from_config(config);
        let mut told = Told::default();
        told.follow(s.instructions.in_force(Some(0)), &spec);
        let clock = Clock::new(config, s, core.substeps());
        let dof = config.robot.joints.len();
        let mut ep = Episode {
            world,
            phases: policy.phase().map(|p| (p, 0.0)).into_iter().collect(),
            policy,
            views,
            core,
            clock,
            q32: vec![0f32; dof],
            dq32: vec![0f32; dof],
            pending: None,
            next_obs_tick: 1,
            accepted: 0,
            rejected: 0,
        };
        let mut subtask_t: [Option<f64>; 5] = [None; 5];
        let mut success_t: Option<f64> = None;
        let mut truth: TaskTruth;
        let mut tally = Tally::default();
        let max_ticks = (s.timeout_s / clock.tick_s).ceil() as u64;
        let mut tick = 0u64;
        loop {
            let now_ns = clock.tick_ns(tick);
            // Episode time on the tick grid, rounded to the ms (no float dust in the JSON).
            let t_ep = ((ep.world.time_s() - t0) * 1e3).round() / 1e3;
            let state = ep.world.state();
            truth = task_truth(&state, &params);
            tally.observe(&truth, t_ep);
            self.judge(&truth, ep.policy.hand(), told.target, t_ep, &mut subtask_t);
            // A subtask judged done brings the next one's instruction into force.
            told.follow(
                s.instructions
                    .in_force(subtask_t.iter().position(Option::is_none)),
                &spec,
            );
            if success_t.is_none() && subtask_t[4].is_some() {
                success_t = subtask_t[4];
            }
            if success_t.is_some() || tick >= max_ticks {
                break;
            }
            let base_quat_wxyz = ep.world.base_quat_wxyz();
            let sensed = Sensed {
                state: &state,
                truth: &truth,
                base_quat_wxyz,
            };
            let instruction = told.in_force();
            let (tripped, command) = ep.step(tick, now_ns, t_ep, &sensed, instruction)?;
            on_tick(&TickRecord {
                tick,
                t_s: t_ep,
                world: &state,
                q_rad: &state.joint_q_rad[..dof],
                base_quat_wxyz,
                q_target_rad: &command.q_target_rad,
                subtask: subtask_t
                    .iter()
                    .position(Option::is_none)
                    .map(|k| SUBTASKS[k]),
                instruction,
            })?;
            if tripped {
                // A safety trip ends the episode as a failure: nothing moves any more.
                break;
            }
            tick += 1;
        }
        let clamps = ep.core.clamps();
        let clamp_total: u64 = ClampKind::ALL.iter().map(|&k| clamps.total(k)).sum();
        let by_kind = ClampKind::ALL
            .iter()
            .map(|&k| (k.short(), clamps.total(k)))
            .collect();
        let mut per_joint: Vec<(String, u64)> = config
            .robot
            .joints
            .iter()
            .enumerate()
            .map(|(j, joint)| {
                let n = ClampKind::ALL.iter().map(|&k| clamps.count(j, k)).sum();
                (joint.name.clone(), n)
            })
            .filter(|(_, n)| *n > 0)
            .collect();
        per_joint.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        per_joint.truncate(3);
        let subtasks = SUBTASKS
            .iter()
            .zip(subtask_t)
            .map(|(name, t)| SubtaskResult {
                name: name.to_string(),
                done: t.is_some(),
                t_s: t,
            })
            .collect();
        Ok(EpisodeResult {
            policy: ep.policy.name(),
            seed: spec.seed,
            condition: spec.condition.to_string(),
            positions: spec.positions.to_string(),
            instruction: told.target_instruction,
            instructions: told.given,
            success: success_t.is_some(),
            grasp: tally.t_grasp_s().is_some(),
            placed_in: truth.placed_in,
            returned: truth.returned,
            t_grasp_s: tally.t_grasp_s(),
            min_hand_to_bottle_m: tally.min_hand_to_bottle_m(),
            max_bottle_lift_m: tally.max_bottle_lift_m(),
            nearest_hand: tally.nearest_hand(),
            expert_hand: crate::episode::unnamed_hand(spec.bottle_xy_m),
            t_total_s: success_t,
            subtasks,
            sim_s: ((ep.world.time_s() - t0) * 1e3).round() / 1e3,
            wall_s: wall.elapsed().as_secs_f64(),
            chunks_accepted: ep.accepted,
            chunks_rejected: ep.rejected,
            executor_clamps: clamp_total,
            executor_clamps_by_kind: by_kind,
            most_clamped_joints: per_joint,
            final_phase: ep.policy.phase(),
            phases: ep.phases,
        })
    }

    /// The task monitor's judgement from the truth: each subtask is done once its condition
    /// holds after the previous one is done.
    fn judge(
        &self,
        truth: &TaskTruth,
        hand: Option<Side>,
        target: Option<BasketColour>,
        t_s: f64,
        done: &mut [Option<f64>; 5],
    ) {
        let judge = SubtaskJudge {
            approach_done_m: self.settings.approach_done_m,
        };
        // The hand the policy grasps with; the nearer one for a policy that does not say.
        for (k, subtask) in Subtask::ALL.into_iter().enumerate() {
            if done[k].is_none()
                && (k == 0 || done[k - 1].is_some())
                && judge.done(subtask, truth, target, hand)
            {
                done[k] = Some(t_s);
            }
        }
    }
}

/// The instructions given so far and the basket they named last (as the task monitor keeps
/// it: the return subtask's instruction names none).
#[derive(Default)]
struct Told {
    given: Vec<String>,
    target: Option<BasketColour>,
    target_instruction: String,
}

impl Told {
    /// `text` is in force from now on.
    fn follow(&mut self, text: &str, spec: &EpisodeSpec) {
        if self.given.last().map(String::as_str) == Some(text) {
            return;
        }
        self.given.push(text.to_string());
        if let Some(named) = basket_target(text) {
            self.target = Some(named.colour(spec));
            self.target_instruction = text.to_string();
        }
    }

    fn in_force(&self) -> &str {
        self.given.last().map_or("", String::as_str)
    }
}

/// The lockstep's time grid: the executor's ticks and substeps, the policy's period and its
/// charged latency.
#[derive(Debug, Clone, Copy)]
struct Clock {
    tick_s: f64,
    substeps: u32,
    sub_s: f64,
    policy_period_ticks: u64,
    latency_ns: u64,
}

impl Clock {
    fn new(config: &Config, s: &LockstepSettings, substeps: u32) -> Self {
        let tick_s = 1.0 / config.executor.rate_hz;
        Clock {
            tick_s,
            substeps,
            sub_s: tick_s / f64::from(substeps),
            policy_period_ticks: ((config.executor.rate_hz / s.policy_rate_hz).round() as u64)
                .max(1),
            latency_ns: (s.policy_latency_s * 1e9).round() as u64,
        }
    }

    fn tick_ns(&self, tick: u64) -> u64 {
        (tick as f64 * self.tick_s * 1e9).round() as u64
    }

    /// The tick of the policy's next observation after one at `tick`: its first period once
    /// the step is done.
    fn next_obs_tick(&self, tick: u64) -> u64 {
        let done_tick = tick + (self.latency_ns as f64 / (self.tick_s * 1e9)).ceil() as u64;
        (done_tick.max(tick + 1)).div_ceil(self.policy_period_ticks) * self.policy_period_ticks
    }
}

/// What the world shows at a tick, before the tick's command moves anything.
struct Sensed<'a> {
    state: &'a SimState,
    truth: &'a TaskTruth,
    base_quat_wxyz: [f64; 4],
}

/// The renderer and its two views, for a policy that looks.
struct ViewBuffers<'r> {
    renderer: &'r mut Renderer,
    left: Vec<u8>,
    right: Vec<u8>,
}

/// One episode's world, policy and executor core, stepped tick by tick.
struct Episode<'p, 'r> {
    world: World,
    policy: &'p mut dyn LockstepPolicy,
    views: Option<ViewBuffers<'r>>,
    core: ExecutorCore,
    clock: Clock,
    /// The measured joints as the executor takes them.
    q32: Vec<f32>,
    dq32: Vec<f32>,
    /// The policy's chunk in flight and when it is ready, ns.
    pending: Option<(Box<ActionChunk>, u64)>,
    next_obs_tick: u64,
    accepted: u64,
    rejected: u64,
    /// The policy's phases and when each began (episode time, s).
    phases: Vec<(&'static str, f64)>,
}

impl Episode<'_, '_> {
    /// One executor tick at `now_ns` (episode time `t_ep`): the ready chunk in, the executor's
    /// step, the policy's observation when due, the physics through the actuator law.
    /// Whether a safety trip stopped the executor, and the tick's command.
    fn step(
        &mut self,
        tick: u64,
        now_ns: u64,
        t_ep: f64,
        sensed: &Sensed<'_>,
        instruction: &str,
    ) -> Result<(bool, TickOutput), SimError> {
        let joints = self.world.joint_state();
        self.read_joints(&joints);
        self.deliver(tick, now_ns);
        let proprio = ProprioInput {
            t_ns: now_ns,
            all_valid: true,
            q_rad: &self.q32,
            dq_rad_s: &self.dq32,
            hold_since_ns: 0,
        };
        let out = self.core.step(tick, now_ns, Some(proprio)).clone();
        if let Some(phase) = self.policy.phase() {
            if self.phases.last().map(|p| p.0) != Some(phase) {
                self.phases.push((phase, t_ep));
            }
        }
        let input = PolicyInput {
            tick,
            t_s: t_ep,
            joints: &joints,
            base_quat_wxyz: sensed.base_quat_wxyz,
            truth: sensed.truth,
            instruction,
            views: None,
        };
        if tick.is_multiple_of(self.clock.policy_period_ticks) {
            self.policy.sense(&input)?;
        }
        // The policy observes at its period, once the previous step is done.
        if self.pending.is_none() && tick >= self.next_obs_tick {
            self.observe(now_ns, input, sensed.state)?;
        }
        self.actuate(now_ns, out.clone());
        Ok((matches!(self.core.mode(), Mode::Safe | Mode::Estop), out))
    }

    fn read_joints(&mut self, joints: &JointState) {
        for j in 0..self.q32.len() {
            self.q32[j] = joints.q_rad[j] as f32;
            self.dq32[j] = joints.dq_rad_s[j] as f32;
        }
    }

    /// Hands the pending chunk to the executor once it is ready.
    fn deliver(&mut self, tick: u64, now_ns: u64) {
        if let Some((chunk, ready_ns)) = self.pending.take() {
            if ready_ns <= now_ns {
                match self.core.on_chunk(tick, now_ns, &chunk) {
                    Ok(_) => self.accepted += 1,
                    Err(_) => self.rejected += 1,
                }
            } else {
                self.pending = Some((chunk, ready_ns));
            }
        }
    }

    /// The policy's chunk for this tick's observation, ready after the charged latency.
    fn observe(
        &mut self,
        now_ns: u64,
        input: PolicyInput<'_>,
        state: &SimState,
    ) -> Result<(), SimError> {
        let tick = input.tick;
        let latency_ns = self.clock.latency_ns;
        let views = match &mut self.views {
            Some(v) => {
                v.renderer.render(state, &mut v.left, &mut v.right)?;
                let k = v.renderer.intrinsics();
                Some(Views {
                    left_rgb: &v.left,
                    right_rgb: &v.right,
                    width_px: k.width_px,
                    height_px: k.height_px,
                })
            }
            None => None,
        };
        let input = PolicyInput { views, ..input };
        let mut chunk = self.policy.chunk(&input)?;
        // Row k targets tick `tick + k`, whatever the policy wrote.
        chunk.obs_tick = tick;
        chunk.epoch = self.core.epoch();
        chunk.t_obs_ns = now_ns;
        chunk.t_ready_ns = now_ns + latency_ns;
        chunk.header.t_ns = chunk.t_ready_ns;
        let ready = now_ns + latency_ns;
        self.pending = Some((chunk, ready));
        self.next_obs_tick = self.clock.next_obs_tick(tick);
        Ok(())
    }

    /// The commands of this tick (and of its upsampled steps) through the actuator law.
    fn actuate(&mut self, now_ns: u64, out: TickOutput) {
        let Clock {
            substeps, sub_s, ..
        } = self.clock;
        let mut command = out;
        for sub in 0..substeps {
            if sub > 0 {
                let joints = self.world.joint_state();
                self.read_joints(&joints);
                let t_ns = now_ns + (f64::from(sub) * sub_s * 1e9) as u64;
                let p = ProprioInput {
                    t_ns,
                    all_valid: true,
                    q_rad: &self.q32,
                    dq_rad_s: &self.dq32,
                    hold_since_ns: 0,
                };
                command = self.core.substep(sub, t_ns, Some(p)).clone();
            }
            let c = &command;
            self.world.step(sub_s, |j| {
                Some(ActuatorCommand {
                    q_rad: c.q_target_rad[j],
                    dq_rad_s: c.dq_ff_rad_s[j],
                    kp_nm_per_rad: c.kp_nm_per_rad[j],
                    kd_nm_s_per_rad: c.kd_nm_s_per_rad[j],
                    // The executor commands no feed-forward torque (its frames carry 0).
                    tau_ff_nm: 0.0,
                })
            });
        }
    }
}
