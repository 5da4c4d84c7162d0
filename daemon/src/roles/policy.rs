//! `policy`: assembles an observation at `policy.rate_hz` (newest stereo frame, newest
//! proprioception, the executor's tick and epoch, the current instruction), refuses stale
//! inputs, runs the configured policy and publishes the chunk on `<prefix>/policy/chunk`,
//! stamped with `obs_tick`, epoch and the sequence numbers of the inputs used.
//!
//! Two kinds: `model` runs the EATR-Stereo network (`eatr_policy::net`) on the newest stereo
//! pair, the last K states sampled at the policy rate and the current instruction;
//! `replay` needs no model and exercises the robot loop exactly as a model would.

use eatr_policy::net::{EatrPolicy, Image};
use eatr_policy::replay::Replay;
use eatr_policy::robot::{encoders_dir, state_vector, weights_for_config};
use eatr_rt_config::PolicyKind;
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::services::{
    ActionChunkTopic, ExecutorStateTopic, ProprioStateTopic, StereoFrameTopic, TaskInstructionTopic,
};
use eatr_shm_schema::{write_text, ExecutorState, ProprioState, RoleState, ZeroValid};
use std::collections::VecDeque;

use crate::runtime::{report_latency, report_loop_timing, RoleContext, RoleError};
use crate::timing::{sleep_until_ns, LatencyStats, PeriodicTimer};

/// Why an observation was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Refusal {
    NoExecutor,
    NoState,
    NoFrame,
    StaleState,
    StaleFrame,
    Skew,
}

impl Refusal {
    const ALL: [Refusal; 6] = [
        Refusal::NoExecutor,
        Refusal::NoState,
        Refusal::NoFrame,
        Refusal::StaleState,
        Refusal::StaleFrame,
        Refusal::Skew,
    ];

    fn counter(self) -> &'static str {
        match self {
            Refusal::NoExecutor => "refused_no_executor_state",
            Refusal::NoState => "refused_no_state",
            Refusal::NoFrame => "refused_no_frame",
            Refusal::StaleState => "refused_stale_state",
            Refusal::StaleFrame => "refused_stale_frame",
            Refusal::Skew => "refused_frame_state_skew",
        }
    }
}

/// What computes the chunks.
enum Engine {
    Replay(Replay),
    Model(Box<ModelEngine>),
}

/// The network and the inputs it keeps between steps.
struct ModelEngine {
    policy: EatrPolicy,
    /// The last K states at the policy rate, oldest first.
    history: VecDeque<Vec<f32>>,
    left: Vec<u8>,
    right: Vec<u8>,
    view_px: (usize, usize),
    raw_chunk: Vec<f32>,
    instruction_changes: u64,
    inference_errors: u64,
}

impl ModelEngine {
    fn load(config: &eatr_rt_config::Config) -> Result<Self, RoleError> {
        let (path, created) =
            weights_for_config(config).map_err(|e| RoleError::Setup(format!("policy: {e}")))?;
        if created {
            tracing::info!(path = %path.display(), "policy: initialised weights from policy.model.seed");
        }
        let encoders = encoders_dir(config.policy.model.encoders_dir.as_deref());
        let policy = EatrPolicy::load(&path, config.policy.model.noise_seed, &encoders)
            .map_err(|e| RoleError::Setup(format!("policy: {e}")))?;
        let net = policy.config();
        if net.action_dim != config.robot.dof() || net.state_dim != config.robot.state_dim() {
            return Err(RoleError::Setup(format!(
                "policy: {} was made for {} actions and a {}-D state, this robot has {} joints and a {}-D state",
                path.display(),
                net.action_dim,
                net.state_dim,
                config.robot.dof(),
                config.robot.state_dim()
            )));
        }
        if net.horizon > config.executor.horizon {
            return Err(RoleError::Setup(format!(
                "policy: {} predicts {} steps, the executor buffers at most executor.horizon = {}",
                path.display(),
                net.horizon,
                config.executor.horizon
            )));
        }
        tracing::info!(
            model = policy.model_id(),
            backbone = %policy.backbone_name(),
            kernels = policy.kernels().name(),
            threads = eatr_policy::net::threads::thread_count_label(),
            path = %path.display(),
            "policy: model loaded"
        );
        let chunk_len = net.horizon * net.action_dim;
        Ok(Self {
            policy,
            history: VecDeque::new(),
            left: Vec::new(),
            right: Vec::new(),
            view_px: (0, 0),
            raw_chunk: vec![0.0; chunk_len],
            instruction_changes: 0,
            inference_errors: 0,
        })
    }

    /// Appends the state of this policy tick; before K ticks have passed, the oldest state
    /// stands in for the missing ones.
    fn push_state(&mut self, state: Vec<f32>) {
        let k = self.policy.config().history;
        if self.history.is_empty() {
            self.history
                .extend(std::iter::repeat_n(state.clone(), k - 1));
        }
        self.history.push_back(state);
        while self.history.len() > k {
            self.history.pop_front();
        }
    }

    /// One chunk of raw targets into `targets` (horizon x dof).
    fn infer(&mut self, instruction: &str, targets: &mut [f64]) -> Result<(), String> {
        if self
            .policy
            .set_instruction(instruction)
            .map_err(|e| e.to_string())?
        {
            self.instruction_changes += 1;
        }
        let (w, h) = self.view_px;
        let primary = Image::new(w, h, &self.left).ok_or("left view smaller than its size")?;
        let auxiliary = Image::new(w, h, &self.right).ok_or("right view smaller than its size")?;
        self.policy
            .infer(
                &primary,
                &auxiliary,
                self.history.make_contiguous(),
                &mut self.raw_chunk,
            )
            .map_err(|e| e.to_string())?;
        for (dst, src) in targets.iter_mut().zip(&self.raw_chunk) {
            *dst = f64::from(*src);
        }
        Ok(())
    }
}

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
    let mut engine = match config.policy.kind {
        PolicyKind::Replay => Engine::Replay(
            Replay::from_config(config).map_err(|e| RoleError::Setup(format!("policy: {e}")))?,
        ),
        PolicyKind::Model => Engine::Model(Box::new(ModelEngine::load(config)?)),
    };
    let dof = config.robot.dof();
    let state_dim = config.robot.state_dim();
    let horizon = match &engine {
        Engine::Replay(replay) => replay.horizon(),
        Engine::Model(model) => model.policy.config().horizon,
    };
    let camera_timeout_ns = (config.policy.camera_timeout_ms * 1e6) as u64;
    let state_timeout_ns = (config.policy.state_timeout_ms * 1e6) as u64;
    let max_skew_ns = (config.policy.max_skew_ms * 1e6) as u64;
    let latency_ns = (config.policy.replay.latency_ms * 1e6) as u64;
    let compute_ns = (config.policy.replay.compute_ms * 1e6) as u64;

    let mut frames = ctx.ipc.subscriber::<StereoFrameTopic>()?;
    let mut proprio_in = ctx.ipc.subscriber::<ProprioStateTopic>()?;
    let mut executor_in = ctx.ipc.subscriber::<ExecutorStateTopic>()?;
    let mut instructions = ctx.ipc.subscriber::<TaskInstructionTopic>()?;
    let mut chunks_out = ctx.ipc.publisher::<ActionChunkTopic>()?;
    let mut health = ctx.health()?;
    let mut timer = PeriodicTimer::new(config.policy.rate_hz);
    let mut latency = LatencyStats::default();
    let mut jitter = LatencyStats::default();

    let mut frame_meta: Option<(u64, u64)> = None; // (seq, capture t_ns)
    let mut proprio: Box<ProprioState> = ProprioState::zeroed_box();
    let mut have_proprio = false;
    let mut executor: Option<ExecutorState> = None;
    let mut instruction_id = 0u32;
    let mut instruction = config.policy.instruction.clone();
    let mut last_state_seq = None;
    let mut measured = vec![0f64; dof];
    let mut targets = vec![0f64; horizon * dof];
    let mut refusals = [0u64; Refusal::ALL.len()];
    let mut deadline_misses = 0u64;
    let (model_id, detail) = match &engine {
        Engine::Replay(replay) => (
            replay.name().to_string(),
            format!("replay {}", replay.name()),
        ),
        Engine::Model(model) => (
            model.policy.model_id().to_string(),
            format!(
                "{} {}",
                model.policy.model_id(),
                model.policy.backbone_name()
            ),
        ),
    };
    tracing::info!(kind = %model_id, rate_hz = config.policy.rate_hz, "policy: started");

    while !ctx.stop.is_raised() {
        let wake = timer.wait();
        jitter.record_ns(wake.lateness_ns);
        health.loop_iteration();
        let t_obs = monotonic_ns();

        let newest = match &mut engine {
            Engine::Replay(_) => frames.with_latest(|f| (f.header.seq, f.header.t_ns)),
            // The model reads pixels: copy the pair out of shared memory once per policy tick.
            Engine::Model(model) => frames.with_latest(|f| {
                let bytes = f.view_bytes();
                model.left.clear();
                model.left.extend_from_slice(&f.left[..bytes]);
                model.right.clear();
                model.right.extend_from_slice(&f.right[..bytes]);
                model.view_px = (f.width_px as usize, f.height_px as usize);
                (f.header.seq, f.header.t_ns)
            }),
        };
        if let Ok(Some(meta)) = newest {
            frame_meta = Some(meta);
        }
        if let Ok(Some(state)) = proprio_in.latest() {
            *proprio = state;
            have_proprio = true;
        }
        if let Engine::Model(model) = &mut engine {
            // The history holds one state per policy tick (the rate the network was trained at).
            if have_proprio
                && last_state_seq != Some(proprio.header.seq)
                && t_obs.saturating_sub(proprio.header.t_ns) <= state_timeout_ns
            {
                last_state_seq = Some(proprio.header.seq);
                let mut state = vec![0f32; state_dim];
                state_vector(
                    &config.robot,
                    &proprio.q_rad[..dof],
                    proprio.base_quat_wxyz,
                    &mut state,
                );
                model.push_state(state);
            }
        }
        if let Ok(Some(state)) = executor_in.latest() {
            executor = Some(state);
        }
        if let Ok(Some(latest)) = instructions.latest() {
            instruction_id = latest.id;
            if let Some(text) = latest.text() {
                if text != instruction {
                    instruction = text.to_string();
                }
            }
        }

        let refusal = check_inputs(
            t_obs,
            executor.as_ref(),
            have_proprio.then_some(&*proprio),
            frame_meta,
            (camera_timeout_ns, state_timeout_ns, max_skew_ns),
        );
        let mut published = false;
        match refusal {
            Err(reason) => refusals[reason as usize] += 1,
            Ok(()) => {
                let exec = executor.expect("checked");
                // The executor's tick now, from its last published tick and schedule.
                let obs_tick =
                    exec.tick + t_obs.saturating_sub(exec.header.t_ns) / exec.tick_period_ns.max(1);
                for (m, q) in measured.iter_mut().zip(&proprio.q_rad[..dof]) {
                    *m = f64::from(*q);
                }
                let computed = match &mut engine {
                    Engine::Replay(replay) => {
                        replay.chunk(obs_tick, exec.epoch, &measured, &mut targets);
                        if compute_ns > 0 {
                            burn_cpu(t_obs + compute_ns);
                        }
                        if latency_ns > 0 {
                            sleep_until_ns(t_obs + latency_ns);
                        }
                        true
                    }
                    Engine::Model(model) => match model.infer(&instruction, &mut targets) {
                        Ok(()) => true,
                        Err(e) => {
                            model.inference_errors += 1;
                            if model.inference_errors.is_power_of_two() {
                                tracing::error!(
                                    count = model.inference_errors,
                                    "policy: inference failed: {e}"
                                );
                            }
                            false
                        }
                    },
                };
                let t_ready = monotonic_ns();
                if computed {
                    let (frame_seq, _) = frame_meta.expect("checked");
                    let state_seq = proprio.header.seq;
                    let sent = chunks_out.send_with(t_ready, |c| {
                        c.obs_tick = obs_tick;
                        c.t_obs_ns = t_obs;
                        c.t_ready_ns = t_ready;
                        c.frame_seq = frame_seq;
                        c.state_seq = state_seq;
                        c.epoch = exec.epoch;
                        c.instruction_id = instruction_id;
                        c.horizon = horizon as u32;
                        c.dof = dof as u32;
                        write_text(&mut c.model_id, &model_id);
                        for (k, row) in targets.chunks_exact(dof).enumerate() {
                            for (dst, src) in c.targets_rad[k].iter_mut().zip(row) {
                                *dst = *src as f32;
                            }
                        }
                    });
                    match sent {
                        Ok(_) => {
                            published = true;
                            health.output(t_ready);
                            latency.record_ns(t_ready - t_obs);
                            if t_ready - t_obs > timer.schedule().period_ns() {
                                deadline_misses += 1;
                            }
                        }
                        Err(e) => tracing::warn!("policy: {e}"),
                    }
                }
            }
        }

        timer.finished();
        let schedule = timer.schedule();
        let state = if published {
            RoleState::Ok
        } else {
            RoleState::Degraded
        };
        health.maybe_publish(monotonic_ns(), state, |h| {
            report_loop_timing(h, schedule, &jitter);
            report_latency(h, &latency);
            h.deadline_misses = deadline_misses;
            h.epoch = executor.map_or(0, |e| e.epoch);
            h.push_counter("chunks", chunks_out.next_seq() - 1);
            for reason in Refusal::ALL {
                h.push_counter(reason.counter(), refusals[reason as usize]);
            }
            h.set_detail(&detail);
            if let Engine::Model(model) = &engine {
                h.push_counter("instruction_changes", model.instruction_changes);
                h.push_counter("inference_errors", model.inference_errors);
            }
        });
    }
    health.publish_stopping();
    Ok(())
}

/// Keeps the CPU busy until `until_ns`, the way a model's inference would.
fn burn_cpu(until_ns: u64) {
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    while monotonic_ns() < until_ns {
        for _ in 0..1000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
        }
        std::hint::black_box(x);
    }
}

fn check_inputs(
    now: u64,
    executor: Option<&ExecutorState>,
    proprio: Option<&ProprioState>,
    frame: Option<(u64, u64)>,
    (camera_timeout_ns, state_timeout_ns, max_skew_ns): (u64, u64, u64),
) -> Result<(), Refusal> {
    executor.ok_or(Refusal::NoExecutor)?;
    let proprio = proprio.ok_or(Refusal::NoState)?;
    let (_, frame_t) = frame.ok_or(Refusal::NoFrame)?;
    if now.saturating_sub(proprio.header.t_ns) > state_timeout_ns {
        return Err(Refusal::StaleState);
    }
    if now.saturating_sub(frame_t) > camera_timeout_ns {
        return Err(Refusal::StaleFrame);
    }
    if proprio.header.t_ns.abs_diff(frame_t) > max_skew_ns {
        return Err(Refusal::Skew);
    }
    Ok(())
}
