//! `policy`: assembles an observation at `policy.rate_hz` (newest stereo frame, newest
//! proprioception, the executor's tick and epoch, the current instruction), refuses stale
//! inputs, runs the configured policy and publishes the chunk on `<prefix>/policy/chunk`,
//! stamped with `obs_tick`, epoch and the sequence numbers of the inputs used.
//!
//! Two kinds: `model` runs the EATR-Stereo network (`eatr_policy::net`) on the newest stereo
//! pair, the last K states sampled at the policy rate and the current instruction;
//! `scripted` needs no model and exercises the robot loop exactly as a model would; `expert`
//! (MuJoCo simulation only) is the task world's scripted expert on privileged state.

use eatr_policy::gate::{ExecutorStamp, GateLimits, ObservationGate, ObservationStamp, Refusal};
use eatr_shm_schema::ipc::{monotonic_ns, Publisher, Subscriber};
use eatr_shm_schema::services::{
    ActionChunkTopic, ExecutorStateTopic, ProprioStateTopic, StereoFrameTopic, TaskInstructionTopic,
};
use eatr_shm_schema::{
    ActionChunk, ExecutorState, ProprioState, RoleState, StereoFrame, TaskInstruction, ZeroValid,
};

use crate::runtime::{self, report_latency, Cycle, Outputs, Pace, Role, RoleContext, RoleError};
use crate::timing::LatencyStats;
use eatr_shm_schema::health::PolicyHealth;

mod engine;
mod expert;
mod health;
mod publish;
use engine::{Engine, ScriptedTiming};
use publish::{fill_chunk, ChunkMeta};

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let config = &ctx.config;
    // Affinity and thread count before the model is loaded: candle sizes its thread pools
    // once, at their first use, from the environment — a pool sized for the whole machine
    // would put a spinning worker on the executor's CPU.
    ctx.apply_rt();
    eatr_policy::net::set_thread_defaults();
    // The network allocates and frees a few MB of tensors per step: keep them in the heap
    // instead of page-faulting them in again every step.
    eatr_rt_config::rt::keep_heap_memory();
    let engine = Engine::from_config(&ctx)?;
    let mut role = PolicyRole::new(&ctx, engine)?;
    tracing::info!(kind = %role.model_id, rate_hz = config.policy.rate_hz, "policy: started");
    let pace = Pace::Periodic {
        rate_hz: config.policy.rate_hz,
    };
    runtime::run(&ctx, pace, &mut role)
}

/// What the last cycle produced.
#[derive(Debug, Clone, Copy)]
struct Step {
    t_obs_ns: u64,
    t_ready_ns: u64,
    stamp: ObservationStamp,
}

struct PolicyRole {
    engine: Engine,
    gate: ObservationGate,
    frames: Subscriber<StereoFrame>,
    proprio_in: Subscriber<ProprioState>,
    executor_in: Subscriber<ExecutorState>,
    instructions: Subscriber<TaskInstruction>,
    chunks_out: Publisher<ActionChunk>,
    latency: LatencyStats,
    period_ns: u64,
    scripted_timing: ScriptedTiming,
    dof: usize,
    horizon: usize,
    /// `(seq, capture t_ns)` of the newest frame.
    frame_meta: Option<(u64, u64)>,
    proprio: Box<ProprioState>,
    have_proprio: bool,
    executor: Option<ExecutorState>,
    instruction_id: u32,
    instruction: String,
    measured: Vec<f64>,
    targets: Vec<f64>,
    refusals: [u64; Refusal::ALL.len()],
    deadline_misses: u64,
    model_id: String,
    detail: String,
    /// This cycle's computed chunk, not yet published.
    step: Option<Step>,
    published_last: bool,
}

impl PolicyRole {
    fn new(ctx: &RoleContext, engine: Engine) -> Result<Self, RoleError> {
        let config = &ctx.config;
        let dof = config.robot.dof();
        let horizon = engine.horizon();
        let (model_id, detail) = engine.describe();
        Ok(Self {
            engine,
            gate: ObservationGate::new(GateLimits::from_config(config)),
            frames: ctx.ipc.subscriber::<StereoFrameTopic>()?,
            proprio_in: ctx.ipc.subscriber::<ProprioStateTopic>()?,
            executor_in: ctx.ipc.subscriber::<ExecutorStateTopic>()?,
            instructions: ctx.ipc.subscriber::<TaskInstructionTopic>()?,
            chunks_out: ctx.ipc.publisher::<ActionChunkTopic>()?,
            latency: LatencyStats::default(),
            period_ns: (1e9 / config.policy.rate_hz).round() as u64,
            scripted_timing: ScriptedTiming {
                latency_ns: (config.policy.scripted.latency_ms * 1e6) as u64,
                compute_ns: (config.policy.scripted.compute_ms * 1e6) as u64,
            },
            dof,
            horizon,
            frame_meta: None,
            proprio: ProprioState::zeroed_box(),
            have_proprio: false,
            executor: None,
            instruction_id: 0,
            instruction: config.initial_instruction(),
            measured: vec![0f64; dof],
            targets: vec![0f64; horizon * dof],
            refusals: [0; Refusal::ALL.len()],
            deadline_misses: 0,
            model_id,
            detail,
            step: None,
            published_last: false,
        })
    }
}

impl Role for PolicyRole {
    type Health = PolicyHealth;

    fn name(&self) -> &'static str {
        "policy"
    }

    fn read(&mut self, cycle: &Cycle) -> Result<(), RoleError> {
        if let Some(meta) = self.engine.read_frame(&mut self.frames) {
            self.frame_meta = Some(meta);
        }
        if let Ok(Some(state)) = self.proprio_in.latest() {
            *self.proprio = state;
            self.have_proprio = true;
        }
        if self.have_proprio
            && self
                .gate
                .state_fresh(cycle.now_ns, self.proprio.header.t_ns)
        {
            self.engine.take_state(&self.proprio);
        }
        if let Ok(Some(state)) = self.executor_in.latest() {
            self.executor = Some(state);
        }
        if let Ok(Some(latest)) = self.instructions.latest() {
            self.instruction_id = latest.id;
            if let Some(text) = latest.text() {
                if text != self.instruction {
                    self.instruction = text.to_string();
                }
            }
        }
        Ok(())
    }

    fn update(&mut self, cycle: &Cycle) {
        let t_obs = cycle.now_ns;
        self.step = None;
        let executor = self.executor.map(|e| ExecutorStamp {
            tick: e.tick,
            t_ns: e.header.t_ns,
            tick_period_ns: e.tick_period_ns,
            epoch: e.epoch,
        });
        let state_t = self.have_proprio.then_some(self.proprio.header.t_ns);
        let frame_t = self.frame_meta.map(|(_, t)| t);
        match self.gate.check(t_obs, executor, state_t, frame_t) {
            Err(reason) => self.refusals[reason as usize] += 1,
            Ok(stamp) => {
                for (m, q) in self
                    .measured
                    .iter_mut()
                    .zip(&self.proprio.q_rad[..self.dof])
                {
                    *m = f64::from(*q);
                }
                let computed = self.engine.compute(
                    t_obs,
                    stamp,
                    &self.measured,
                    &self.instruction,
                    &mut self.targets,
                    self.scripted_timing,
                );
                if computed {
                    self.step = Some(Step {
                        t_obs_ns: t_obs,
                        t_ready_ns: monotonic_ns(),
                        stamp,
                    });
                }
            }
        }
    }

    fn write(&mut self, _cycle: &Cycle, out: &mut Outputs) {
        self.published_last = false;
        let Some(step) = self.step else {
            return;
        };
        let (frame_seq, _) = self.frame_meta.expect("checked by the gate");
        let meta = ChunkMeta {
            obs_tick: step.stamp.obs_tick,
            t_obs_ns: step.t_obs_ns,
            t_ready_ns: step.t_ready_ns,
            frame_seq,
            state_seq: self.proprio.header.seq,
            epoch: step.stamp.epoch,
            instruction_id: self.instruction_id,
            horizon: self.horizon,
            dof: self.dof,
        };
        let (model_id, targets) = (&self.model_id, &self.targets);
        let sent = self
            .chunks_out
            .send_with(step.t_ready_ns, |c| fill_chunk(c, &meta, model_id, targets));
        match sent {
            Ok(_) => {
                self.published_last = true;
                out.sent(step.t_ready_ns);
                let took = step.t_ready_ns - step.t_obs_ns;
                self.latency.record_ns(took);
                if took > self.period_ns {
                    self.deadline_misses += 1;
                }
            }
            Err(e) => tracing::warn!("policy: {e}"),
        }
    }

    fn report(&self, h: &mut PolicyHealth) -> RoleState {
        report_latency(&mut h.common, &self.latency);
        h.common.deadline_misses = self.deadline_misses;
        h.common.epoch = self.executor.map_or(0, |e| e.epoch);
        match self.engine.live_detail() {
            Some(detail) => h.common.set_detail(&detail),
            None => h.common.set_detail(&self.detail),
        }
        health::fill_counters(
            &mut h.counters,
            self.chunks_out.next_seq() - 1,
            &self.refusals,
            &self.engine,
        );
        if self.published_last {
            RoleState::Ok
        } else {
            RoleState::Degraded
        }
    }
}
