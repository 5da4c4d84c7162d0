//! `policy`: assembles an observation at `policy.rate_hz` (newest stereo frame, newest
//! proprioception, the executor's tick and epoch, the current instruction), refuses stale
//! inputs, runs the configured policy and publishes the chunk on `<prefix>/policy/chunk`,
//! stamped with `obs_tick`, epoch and the sequence numbers of the inputs used.
//!
//! Only the `replay` kind is available in this build: it needs no model and exercises the
//! robot loop exactly as a model would.

use eatr_policy::replay::Replay;
use eatr_rt_config::PolicyKind;
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::services::{
    ActionChunkTopic, ExecutorStateTopic, ProprioStateTopic, StereoFrameTopic, TaskInstructionTopic,
};
use eatr_shm_schema::{write_text, ExecutorState, ProprioState, RoleState, ZeroValid};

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

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let config = &ctx.config;
    if config.policy.kind != PolicyKind::Replay {
        return Err(RoleError::Setup(
            "policy.kind = \"model\" is not available in this build yet (the EATR-Stereo network \
             is tracked separately); use policy.kind = \"replay\""
                .into(),
        ));
    }
    let mut replay =
        Replay::from_config(config).map_err(|e| RoleError::Setup(format!("policy: {e}")))?;
    ctx.apply_rt();
    let dof = config.robot.dof();
    let horizon = replay.horizon();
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
    let mut measured = vec![0f64; dof];
    let mut targets = vec![0f64; horizon * dof];
    let mut refusals = [0u64; Refusal::ALL.len()];
    let mut deadline_misses = 0u64;
    let model_id = replay.name().to_string();
    tracing::info!(kind = %model_id, rate_hz = config.policy.rate_hz, "policy: started");

    while !ctx.stop.is_raised() {
        let wake = timer.wait();
        jitter.record_ns(wake.lateness_ns);
        health.loop_iteration();
        let t_obs = monotonic_ns();

        if let Ok(Some(meta)) = frames.with_latest(|f| (f.header.seq, f.header.t_ns)) {
            frame_meta = Some(meta);
        }
        if let Ok(Some(state)) = proprio_in.latest() {
            *proprio = state;
            have_proprio = true;
        }
        if let Ok(Some(state)) = executor_in.latest() {
            executor = Some(state);
        }
        if let Ok(Some(instruction)) = instructions.latest() {
            instruction_id = instruction.id;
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
                replay.chunk(obs_tick, exec.epoch, &measured, &mut targets);
                if compute_ns > 0 {
                    burn_cpu(t_obs + compute_ns);
                }
                if latency_ns > 0 {
                    sleep_until_ns(t_obs + latency_ns);
                }
                let t_ready = monotonic_ns();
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
