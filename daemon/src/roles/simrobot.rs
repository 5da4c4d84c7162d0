//! `simrobot`: the simulated robot. Integrates the joint dynamics of `eatr-drivers` at
//! `simrobot.physics_rate_hz` from the latest command on `<prefix>/sim/robot/command` and
//! publishes what its actuators and IMU measure on `<prefix>/sim/robot/state`.

use eatr_drivers::sim::{ActuatorCommand, SimRobot};
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::services::{SimRobotCommandTopic, SimRobotStateTopic};
use eatr_shm_schema::{JointCommand, RoleState, ZeroValid};

use crate::runtime::{report_loop_timing, RoleContext, RoleError};
use crate::timing::{LatencyStats, PeriodicTimer};

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    ctx.apply_rt();
    let sim = &ctx.config.simrobot;
    let mut robot = SimRobot::new(&ctx.config);
    let dof = robot.dof();
    let mut commands = ctx.ipc.subscriber::<SimRobotCommandTopic>()?;
    let mut publisher = ctx.ipc.publisher::<SimRobotStateTopic>()?;
    let mut health = ctx.health()?;
    let mut timer = PeriodicTimer::new(sim.physics_rate_hz);
    let mut jitter = LatencyStats::default();
    let dt_s = 1.0 / sim.physics_rate_hz;
    let mut latest: Box<JointCommand> = JointCommand::zeroed_box();
    let mut have_command = false;
    let mut commands_received = 0u64;
    let mut bad_commands = 0u64;
    tracing::info!(
        dof,
        rate_hz = sim.physics_rate_hz,
        "simrobot: simulated actuators and IMU"
    );

    while !ctx.stop.is_raised() {
        let wake = timer.wait();
        jitter.record_ns(wake.lateness_ns);
        health.loop_iteration();
        commands
            .for_each(|cmd| {
                commands_received += 1;
                if cmd.n_joints as usize == dof {
                    *latest = *cmd;
                    have_command = true;
                } else {
                    bad_commands += 1;
                }
            })
            .unwrap_or_else(|e| {
                tracing::warn!("simrobot: {e}");
                0
            });
        let cmd = &latest;
        robot.step(dt_s, |j| {
            have_command.then(|| ActuatorCommand {
                q_rad: f64::from(cmd.q_target_rad[j]),
                dq_rad_s: f64::from(cmd.dq_ff_rad_s[j]),
                kp_nm_per_rad: f64::from(cmd.kp_nm_per_rad[j]),
                kd_nm_s_per_rad: f64::from(cmd.kd_nm_s_per_rad[j]),
            })
        });
        let now = monotonic_ns();
        let quat = robot.base_quat_wxyz();
        let sent = publisher.send_with(now, |state| {
            state.n_joints = dof as u32;
            state.set_alive_mask(if dof == 64 {
                u64::MAX
            } else {
                (1u64 << dof) - 1
            });
            for j in 0..dof {
                let (q, dq, tau) = robot.joint(j);
                state.q_rad[j] = q as f32;
                state.dq_rad_s[j] = dq as f32;
                state.tau_nm[j] = tau as f32;
            }
            for (dst, src) in state.base_quat_wxyz.iter_mut().zip(quat) {
                *dst = src as f32;
            }
        });
        match sent {
            Ok(_) => health.output(now),
            Err(e) => tracing::warn!("simrobot: {e}"),
        }
        timer.finished();
        let schedule = timer.schedule();
        health.maybe_publish(now, RoleState::Ok, |h| {
            report_loop_timing(h, schedule, &jitter);
            h.push_counter("commands_received", commands_received);
            h.push_counter("commands_wrong_dof", bad_commands);
        });
    }
    health.publish_stopping();
    Ok(())
}
