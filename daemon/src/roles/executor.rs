//! `executor`: the 10 Hz loop. Each tick, in order: **read** the newest chunk and
//! proprioception; **update** the pure [`ExecutorCore`]; **write** the command to
//! `<prefix>/executor/command` and the tick, epoch and mode to `<prefix>/executor/state`.
//! The schedule is absolute (`clock_nanosleep`, `TIMER_ABSTIME`); late wake-ups are counted as
//! overruns with their missed ticks, which are skipped.
//!
//! The loop neither allocates per tick nor logs synchronously: records leave through
//! [`RtLog`], counter names are built once. Operator requests (rare) build their answer text.

use eatr_shm_schema::control_port::{ControlAnswer, ControlServer};
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::ipc::Publisher;
use eatr_shm_schema::services::{
    ActionChunkTopic, ExecutorStateTopic, JointCommandTopic, ProprioStateTopic,
    TaskInstructionTopic,
};
use eatr_shm_schema::{
    ActionChunk, ControlKind, ControlRequest, Mode, ProprioState, RoleState, TaskInstruction,
    ZeroValid,
};

use crate::executor::core::{ChunkRejected, ExecutorCore, ProprioInput};
use crate::executor::safety::ClampKind;
use crate::rt_log::{RtEvent, RtLog};
use crate::runtime::{report_loop_timing, RoleContext, RoleError};
use crate::timing::{LatencyStats, PeriodicTimer};
use std::sync::Arc;

/// Warnings about late wake-ups are throttled to one per this many ns.
const OVERRUN_WARNING_INTERVAL_NS: u64 = 5_000_000_000;

/// Log records the loop can queue before the log thread catches up.
const LOG_QUEUE_CAPACITY: usize = 256;

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let log = Arc::new(RtLog::new(LOG_QUEUE_CAPACITY));
    let log_thread = log.spawn_writer("executor", ctx.stop.clone());
    ctx.apply_rt();
    let config = &ctx.config;
    let dof = config.robot.dof();
    // Counter names, built once: `clamps_<kind>` and `clamp_<kind>.<joint>`.
    let clamp_total_names: Vec<String> = ClampKind::ALL
        .iter()
        .map(|k| format!("clamps_{}", k.short()))
        .collect();
    let clamp_joint_names: Vec<Vec<String>> = ClampKind::ALL
        .iter()
        .map(|k| {
            config
                .robot
                .joints
                .iter()
                .map(|j| format!("clamp_{}.{}", k.short(), j.name))
                .collect()
        })
        .collect();
    let mut core = ExecutorCore::new(config);
    let substeps = u64::from(core.substeps());
    let mut chunks = ctx.ipc.subscriber::<ActionChunkTopic>()?;
    let mut proprio_in = ctx.ipc.subscriber::<ProprioStateTopic>()?;
    let mut commands = ctx.ipc.publisher::<JointCommandTopic>()?;
    let mut state_out = ctx.ipc.publisher::<ExecutorStateTopic>()?;
    let mut health = ctx.health()?;
    let mut control = ControlServer::new(&ctx.ipc)?;
    let mut instructions = ctx.ipc.publisher::<TaskInstructionTopic>()?;
    let mut instruction_id = 0u32;
    let mut control_requests = 0u64;

    let mut timer = PeriodicTimer::new(config.executor.command_rate_hz);
    let tick_period_ns = timer.schedule().period_ns() * substeps;
    let mut jitter = LatencyStats::default();
    let mut proprio: Box<ProprioState> = ProprioState::zeroed_box();
    let mut have_proprio = false;
    let mut chunk: Box<ActionChunk> = ActionChunk::zeroed_box();
    let mut q_measured = vec![0f32; dof];
    let mut dq_measured = vec![0f32; dof];
    let mut last_chunk_seq = 0u64;
    let mut last_mode = core.mode();
    let mut last_stepped_tick: Option<u64> = None;
    let mut last_overrun_warning_ns = 0u64;
    let mut send_failures = 0u64;
    tracing::info!(
        rate_hz = config.executor.rate_hz,
        command_rate_hz = config.executor.command_rate_hz,
        dof,
        "executor: started"
    );

    while !ctx.stop.is_raised() {
        let wake = timer.wait();
        // Ticks follow the schedule: a skipped period is a skipped tick.
        let tick = wake.cycle / substeps;
        let sub = (wake.cycle % substeps) as u32;
        let now = monotonic_ns();
        jitter.record_ns(wake.lateness_ns);
        health.loop_iteration();
        if wake.missed > 0 && now - last_overrun_warning_ns > OVERRUN_WARNING_INTERVAL_NS {
            last_overrun_warning_ns = now;
            log.push(RtEvent::Overrun {
                tick,
                missed: wake.missed,
                overruns: timer.schedule().overruns(),
            });
        }

        // Operator requests take effect in this very cycle.
        let served = control.serve(|request| {
            handle_control(
                &mut core,
                request,
                &mut instructions,
                &mut instruction_id,
                now,
                &log,
            )
        });
        if let Ok(n) = served {
            control_requests += n as u64;
        }
        // Instructions are sent rarely: hand the one in force to subscribers that joined
        // since (a restarted policy, a recorder). Connecting one opens its shared memory — the
        // same work `send` does for every publisher here, and only when a subscriber appears.
        let _ = instructions.update_connections();

        // Read: the newest state every command (a command after damping or a gap starts
        // from it), chunks once per tick.
        if let Ok(Some(state)) = proprio_in.latest() {
            *proprio = state;
            have_proprio = true;
            q_measured.copy_from_slice(&proprio.q_rad[..dof]);
            dq_measured.copy_from_slice(&proprio.dq_rad_s[..dof]);
        }
        let input = have_proprio.then(|| ProprioInput {
            t_ns: proprio.header.t_ns,
            all_valid: proprio.all_valid() && proprio.n_joints as usize == dof,
            q_rad: &q_measured,
            dq_rad_s: &dq_measured,
            hold_since_ns: proprio.hold_since_ns,
        });
        let out = if last_stepped_tick != Some(tick) {
            // A new tick.
            let mut new_chunk = false;
            let _ = chunks.for_each(|c| {
                *chunk = *c;
                new_chunk = true;
            });
            // Update.
            if new_chunk {
                match core.on_chunk(tick, now, &chunk) {
                    Ok(transition) => {
                        last_chunk_seq = chunk.header.seq;
                        if transition.clamps > 0 {
                            log.push(RtEvent::ChunkClamped {
                                tick,
                                clamps: transition.clamps,
                            });
                        }
                    }
                    Err(ChunkRejected::NotAccepting(_)) => {}
                    Err(reason) => log.push(RtEvent::ChunkDropped { tick, reason }),
                }
            }
            last_stepped_tick = Some(tick);
            core.step_at(tick, sub, now, input)
        } else {
            core.substep(sub, now, input)
        };
        let mode = out.mode;
        let epoch = out.epoch;
        let depth = out.buffer_depth_ticks as u32;
        let obs_tick = out.last_chunk_obs_tick;

        // Write.
        let scheduled = wake.scheduled_ns;
        let sent = commands.send_with(scheduled, |cmd| {
            cmd.tick = tick;
            cmd.sub_tick = sub;
            cmd.epoch = epoch;
            cmd.mode = mode.into();
            cmd.n_joints = dof as u32;
            for j in 0..dof {
                cmd.q_target_rad[j] = out.q_target_rad[j] as f32;
                cmd.dq_ff_rad_s[j] = out.dq_ff_rad_s[j] as f32;
                cmd.kp_nm_per_rad[j] = out.kp_nm_per_rad[j] as f32;
                cmd.kd_nm_s_per_rad[j] = out.kd_nm_s_per_rad[j] as f32;
            }
        });
        match sent {
            Ok(_) => health.output(monotonic_ns()),
            Err(_) => {
                // The actuator still holds the command before: the next one steps from it.
                core.command_not_delivered();
                send_failures += 1;
                log.push(RtEvent::CommandSendFailed { tick });
            }
        }
        if sub == 0 {
            let _ = state_out.send_with(scheduled, |s| {
                s.tick = tick;
                s.tick_period_ns = tick_period_ns;
                s.epoch = epoch;
                s.mode = mode.into();
                s.buffer_depth_ticks = depth;
                s.last_chunk_obs_tick = obs_tick;
                s.last_chunk_seq = last_chunk_seq;
            });
        }
        if mode != last_mode {
            log.push(RtEvent::ModeChange {
                tick,
                from: last_mode,
                to: mode,
            });
            last_mode = mode;
        }

        timer.finished();
        let schedule = timer.schedule();
        let counters = core.counters();
        let clamps = core.clamps();
        let role_state = match mode {
            Mode::Running | Mode::Starting => RoleState::Ok,
            _ => RoleState::Degraded,
        };
        health.maybe_publish(monotonic_ns(), role_state, |h| {
            h.mode = mode.into();
            h.tick = tick;
            h.epoch = epoch;
            report_loop_timing(h, schedule, &jitter);
            h.deadline_misses = counters.deadline_misses;
            h.push_counter("buffer_depth_ticks", u64::from(depth));
            h.push_counter("chunks_accepted", counters.chunks_accepted);
            h.push_counter("chunks_stale_epoch", counters.chunks_stale_epoch);
            h.push_counter("chunks_invalid", counters.chunks_invalid);
            h.push_counter("chunks_too_late", counters.chunks_too_late);
            h.push_counter("chunks_too_soon", counters.chunks_too_soon);
            h.push_counter("rows_skipped", counters.rows_skipped);
            h.push_counter("safety_trips", counters.safety_trips);
            h.push_counter("mode_changes", counters.mode_changes);
            h.push_counter("gap_reanchors", counters.gap_reanchors);
            h.push_counter("bridge_holds", counters.bridge_holds);
            h.push_counter("command_send_failures", send_failures);
            h.push_counter("control_requests", control_requests);
            h.push_counter("instruction_id", u64::from(instruction_id));
            h.push_counter("log_records_dropped", log.dropped());
            for (k, kind) in ClampKind::ALL.into_iter().enumerate() {
                h.push_counter(&clamp_total_names[k], clamps.total(kind));
            }
            // Per joint and kind, where a clamp happened.
            for (k, kind) in ClampKind::ALL.into_iter().enumerate() {
                for (j, name) in clamp_joint_names[k].iter().enumerate() {
                    let n = clamps.count(j, kind);
                    if n > 0 {
                        h.push_counter(name, n);
                    }
                }
            }
        });
    }
    health.publish_stopping();
    let _ = log_thread.join();
    Ok(())
}

/// Applies one operator request to the core and says what happened.
fn handle_control(
    core: &mut ExecutorCore,
    request: &ControlRequest,
    instructions: &mut Publisher<TaskInstruction>,
    instruction_id: &mut u32,
    now_ns: u64,
    log: &RtLog,
) -> ControlAnswer {
    let (accepted, message) = match request.kind() {
        Err(e) => (false, format!("refused: {e}")),
        Ok(ControlKind::Estop) => {
            core.estop();
            (true, "e-stop engaged: damping until resume".to_string())
        }
        Ok(ControlKind::Resume) => match core.resume() {
            Ok(()) => (
                true,
                "resumed: holding the measured pose, waiting for a chunk".to_string(),
            ),
            Err(e) => (false, format!("refused: {e}")),
        },
        Ok(ControlKind::Reset) => match core.reset() {
            Ok(()) => (
                true,
                "reset: holding the measured pose, waiting for a chunk".to_string(),
            ),
            Err(e) => (false, format!("refused: {e}")),
        },
        Ok(ControlKind::SimFault) => (
            false,
            "refused: fault injection goes to the simulated robot (eatr/sim/robot/faults)"
                .to_string(),
        ),
        Ok(ControlKind::SetInstruction) => match request.text() {
            None => (
                false,
                "refused: the instruction is not valid UTF-8".to_string(),
            ),
            Some(text) if text.trim().is_empty() => {
                (false, "refused: the instruction is empty".to_string())
            }
            Some(text) => {
                core.bump_epoch();
                *instruction_id += 1;
                let (id, epoch) = (*instruction_id, core.epoch());
                match instructions.send_with(now_ns, |i| {
                    i.epoch = epoch;
                    i.id = id;
                    i.set_text(text);
                }) {
                    Ok(_) => (true, format!("instruction {id} set: {text:?}")),
                    Err(e) => (false, format!("refused: {e}")),
                }
            }
        },
    };
    log.push(RtEvent::Control {
        kind: request.kind().ok(),
        accepted,
        epoch: core.epoch(),
        mode: core.mode(),
        pid: request.requester_pid,
    });
    ControlAnswer {
        accepted,
        epoch: core.epoch(),
        mode: core.mode(),
        message,
    }
}
