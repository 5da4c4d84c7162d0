//! `eatr/executor/command`: what the executor asks every joint to do.

use iceoryx2::prelude::ZeroCopySend;

use crate::{Mode, SampleHeader, UnknownWireValue, MAX_DOF};

/// One command for every joint: PD target with feed-forward velocity (MIT mode).
///
/// A damping command (SAFE, ESTOP) has `kp_nm_per_rad` all zero.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::JointCommand")]
pub struct JointCommand {
    /// `t_ns` is the time the command is meant for.
    pub header: SampleHeader,
    /// Executor tick the command belongs to.
    pub tick: u64,
    /// Index within the tick when commands are upsampled (0 at the tick itself).
    pub sub_tick: u32,
    /// Executor epoch.
    pub epoch: u32,
    /// [`Mode`] as `u32`.
    pub mode: u32,
    /// Joints in use.
    pub n_joints: u32,
    /// Position targets, in rad.
    pub q_target_rad: [f32; MAX_DOF],
    /// Feed-forward velocities, in rad/s.
    pub dq_ff_rad_s: [f32; MAX_DOF],
    /// Position gains, in N·m/rad.
    pub kp_nm_per_rad: [f32; MAX_DOF],
    /// Damping gains, in N·m·s/rad.
    pub kd_nm_s_per_rad: [f32; MAX_DOF],
}

impl JointCommand {
    pub fn mode(&self) -> Result<Mode, UnknownWireValue> {
        Mode::try_from(self.mode)
    }
}
