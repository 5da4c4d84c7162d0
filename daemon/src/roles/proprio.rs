//! `proprio`: the bridge between the executor and the actuators. Each bus cycle it forwards the
//! latest `<prefix>/executor/command` to the actuators (before the first command: a damping
//! hold, never a jump), collects what they measure and publishes `<prefix>/proprio/state` with
//! per-joint age and valid bits.
//!
//! In simulation the actuators are the `simrobot` role behind `<prefix>/sim/robot/*`; the CAN
//! transport puts the MIT-mode codec in this place.

use eatr_rt_config::BusTransport;
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::services::{
    JointCommandTopic, ProprioStateTopic, SimRobotCommandTopic, SimRobotStateTopic,
};
use eatr_shm_schema::{JointCommand, Mode, RoleState, SimRobotState, ZeroValid, MAX_DOF};

use crate::runtime::{report_loop_timing, RoleContext, RoleError};
use crate::timing::{LatencyStats, PeriodicTimer};

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let config = &ctx.config;
    if let Some(bus) = config
        .proprio
        .buses
        .iter()
        .find(|b| b.transport != BusTransport::Sim)
    {
        return Err(RoleError::Setup(format!(
            "bus {:?} uses transport {:?}, which is not available in this build yet (SocketCAN is \
             tracked separately); run with --sim for the shared-memory simulation transport",
            bus.name, bus.transport
        )));
    }
    ctx.apply_rt();
    let dof = config.robot.dof();
    let joint_timeout_ns = (config.proprio.joint_timeout_ms * 1e6) as u64;
    let safe_kd = config.executor.safe_damping_nm_s_per_rad as f32;

    let mut executor_commands = ctx.ipc.subscriber::<JointCommandTopic>()?;
    let mut to_actuators = ctx.ipc.publisher::<SimRobotCommandTopic>()?;
    let mut from_actuators = ctx.ipc.subscriber::<SimRobotStateTopic>()?;
    let mut state_out = ctx.ipc.publisher::<ProprioStateTopic>()?;
    let mut health = ctx.health()?;
    let mut timer = PeriodicTimer::new(config.proprio.bus_rate_hz);
    let mut jitter = LatencyStats::default();

    let mut command: Box<JointCommand> = JointCommand::zeroed_box();
    let mut have_command = false;
    let mut measured: Box<SimRobotState> = SimRobotState::zeroed_box();
    // When each joint's value in `measured` was taken (0 = never).
    let mut joint_t_ns = [0u64; MAX_DOF];
    let mut imu_t_ns = 0u64;
    let mut commands_received = 0u64;
    let mut commands_wrong_dof = 0u64;
    let mut states_wrong_dof = 0u64;
    let mut frames_tx = 0u64;
    let mut frames_rx = 0u64;
    let mut reply_timeouts = 0u64;
    tracing::info!(
        dof,
        rate_hz = config.proprio.bus_rate_hz,
        "proprio: simulation transport"
    );

    while !ctx.stop.is_raised() {
        let wake = timer.wait();
        jitter.record_ns(wake.lateness_ns);
        health.loop_iteration();

        // Read: the newest executor command and the newest actuator measurement.
        let _ = executor_commands
            .for_each(|cmd| {
                commands_received += 1;
                if cmd.n_joints as usize == dof {
                    *command = *cmd;
                    have_command = true;
                } else {
                    commands_wrong_dof += 1;
                }
            })
            .map_err(|e| tracing::warn!("proprio: {e}"));
        let _ = from_actuators
            .for_each(|state| {
                if state.n_joints as usize != dof {
                    states_wrong_dof += 1;
                    return;
                }
                let alive = state.alive_mask();
                for j in 0..dof {
                    if alive & (1 << j) != 0 {
                        measured.q_rad[j] = state.q_rad[j];
                        measured.dq_rad_s[j] = state.dq_rad_s[j];
                        measured.tau_nm[j] = state.tau_nm[j];
                        joint_t_ns[j] = state.header.t_ns;
                        frames_rx += 1;
                    }
                }
                measured.base_quat_wxyz = state.base_quat_wxyz;
                imu_t_ns = state.header.t_ns;
            })
            .map_err(|e| tracing::warn!("proprio: {e}"));

        // Write: forward the command, or hold with damping until the executor speaks.
        let now = monotonic_ns();
        let forwarded = to_actuators.send_with(now, |out| {
            if have_command {
                *out = *command;
            } else {
                out.n_joints = dof as u32;
                out.mode = Mode::Safe.into();
                out.kd_nm_s_per_rad[..dof].fill(safe_kd);
            }
        });
        match forwarded {
            Ok(_) => frames_tx += dof as u64,
            Err(e) => tracing::warn!("proprio: {e}"),
        }

        let mut valid_mask = 0u64;
        let mut all_valid = true;
        let published = state_out.send_with(now, |state| {
            state.n_joints = dof as u32;
            state.n_buses = config.proprio.buses.len() as u32;
            for j in 0..dof {
                let age_ns = if joint_t_ns[j] == 0 {
                    u64::MAX
                } else {
                    now.saturating_sub(joint_t_ns[j])
                };
                state.q_rad[j] = measured.q_rad[j];
                state.dq_rad_s[j] = measured.dq_rad_s[j];
                state.tau_nm[j] = measured.tau_nm[j];
                state.joint_age_us[j] = u32::try_from(age_ns / 1000).unwrap_or(u32::MAX);
                if age_ns <= joint_timeout_ns {
                    valid_mask |= 1 << j;
                } else {
                    all_valid = false;
                    reply_timeouts += 1;
                }
            }
            state.valid_mask = valid_mask;
            let imu_age_ns = if imu_t_ns == 0 {
                u64::MAX
            } else {
                now.saturating_sub(imu_t_ns)
            };
            state.base_quat_wxyz = measured.base_quat_wxyz;
            state.imu_age_us = u32::try_from(imu_age_ns / 1000).unwrap_or(u32::MAX);
            state.imu_valid = u32::from(imu_age_ns <= joint_timeout_ns);
            all_valid &= state.imu_valid == 1;
            // One simulated bus per configured bus; replies are counted on the first.
            for (b, counters) in state
                .buses
                .iter_mut()
                .take(config.proprio.buses.len())
                .enumerate()
            {
                if b == 0 {
                    counters.frames_tx = frames_tx;
                    counters.frames_rx = frames_rx;
                    counters.reply_timeouts = reply_timeouts;
                }
            }
        });
        match published {
            Ok(_) => health.output(now),
            Err(e) => tracing::warn!("proprio: {e}"),
        }

        timer.finished();
        let schedule = timer.schedule();
        let role_state = if all_valid {
            RoleState::Ok
        } else {
            RoleState::Degraded
        };
        health.maybe_publish(now, role_state, |h| {
            report_loop_timing(h, schedule, &jitter);
            h.push_counter("commands_received", commands_received);
            h.push_counter("commands_wrong_dof", commands_wrong_dof);
            h.push_counter("states_wrong_dof", states_wrong_dof);
            h.push_counter("joint_reply_timeouts", reply_timeouts);
            h.push_counter("valid_joints", u64::from(valid_mask.count_ones()));
        });
    }
    health.publish_stopping();
    Ok(())
}
