//! What the executor writes: the command every command period and, at a tick's first
//! command, the tick, epoch and mode (the policy and the recorder align to it).

use eatr_executor::core::TickOutput;
use eatr_shm_schema::{ExecutorState, JointCommand, Mode};

/// What the latest command was, for the state sample and health.
#[derive(Debug, Clone, Copy)]
pub(super) struct Sent {
    pub tick: u64,
    pub sub: u32,
    pub mode: Mode,
    pub epoch: u32,
    pub depth_ticks: u32,
    pub obs_tick: u64,
}

impl Sent {
    pub const BEFORE_FIRST: Sent = Sent {
        tick: 0,
        sub: 0,
        mode: Mode::Starting,
        epoch: 0,
        depth_ticks: 0,
        obs_tick: 0,
    };
}

/// Fills the command sample from the core's output (f64 in the core, f32 on the wire).
pub(super) fn fill_command(cmd: &mut JointCommand, sent: &Sent, dof: usize, out: &TickOutput) {
    cmd.tick = sent.tick;
    cmd.sub_tick = sent.sub;
    cmd.epoch = sent.epoch;
    cmd.mode = sent.mode.into();
    cmd.n_joints = dof as u32;
    for j in 0..dof {
        cmd.q_target_rad[j] = out.q_target_rad[j] as f32;
        cmd.dq_ff_rad_s[j] = out.dq_ff_rad_s[j] as f32;
        cmd.kp_nm_per_rad[j] = out.kp_nm_per_rad[j] as f32;
        cmd.kd_nm_s_per_rad[j] = out.kd_nm_s_per_rad[j] as f32;
    }
}

/// Fills the state sample published at a tick's first command.
pub(super) fn fill_state(
    s: &mut ExecutorState,
    sent: &Sent,
    tick_period_ns: u64,
    last_chunk_seq: u64,
) {
    s.tick = sent.tick;
    s.tick_period_ns = tick_period_ns;
    s.epoch = sent.epoch;
    s.mode = sent.mode.into();
    s.buffer_depth_ticks = sent.depth_ticks;
    s.last_chunk_obs_tick = sent.obs_tick;
    s.last_chunk_seq = last_chunk_seq;
}
