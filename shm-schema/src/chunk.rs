//! `eatr/policy/chunk`: one action chunk from the policy.

use iceoryx2::prelude::ZeroCopySend;

use crate::{SampleHeader, MAX_DOF, MAX_HORIZON};

/// A chunk of joint targets: row k targets executor tick `obs_tick + k`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::ActionChunk")]
pub struct ActionChunk {
    /// `t_ns` equals `t_ready_ns`.
    pub header: SampleHeader,
    /// Executor tick at which the observation was assembled; row k targets `obs_tick + k`.
    pub obs_tick: u64,
    /// When the observation was assembled, `CLOCK_MONOTONIC` ns.
    pub t_obs_ns: u64,
    /// When the chunk was ready to send, `CLOCK_MONOTONIC` ns.
    pub t_ready_ns: u64,
    /// `header.seq` of the stereo frame used (0 = none).
    pub frame_seq: u64,
    /// `header.seq` of the proprio state used.
    pub state_seq: u64,
    /// Executor epoch the observation belongs to; a chunk of another epoch is dropped.
    pub epoch: u32,
    /// Id of the instruction the chunk was computed for.
    pub instruction_id: u32,
    /// Rows in use.
    pub horizon: u32,
    /// Joints per row in use.
    pub dof: u32,
    /// Zero-padded ASCII name of the model (or `replay:<source>`).
    pub model_id: [u8; 32],
    /// Joint position targets, in rad: `targets_rad[k][j]` for row k, joint j.
    pub targets_rad: [[f32; MAX_DOF]; MAX_HORIZON],
}

impl ActionChunk {
    /// Row `k` restricted to the joints in use (clamped to the capacity if `dof` is corrupt).
    pub fn row(&self, k: usize) -> &[f32] {
        &self.targets_rad[k][..(self.dof as usize).min(MAX_DOF)]
    }

    /// Rows in use (clamped to the capacity if `horizon` is corrupt).
    pub fn rows(&self) -> usize {
        (self.horizon as usize).min(MAX_HORIZON)
    }
}
