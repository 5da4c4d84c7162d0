//! `eatr/sim/robot/*`: the simulated robot's side of the wire (simulation only).
//!
//! Commands travel from the proprio role to the simulated robot as [`crate::JointCommand`] on
//! `eatr/sim/robot/command`; the robot's physical state comes back as [`SimRobotState`].

use iceoryx2::prelude::ZeroCopySend;

use crate::{SampleHeader, MAX_DOF};

/// What the simulated actuators and IMU measure.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::SimRobotState")]
pub struct SimRobotState {
    /// `t_ns` is the simulation time of the state (`CLOCK_MONOTONIC`).
    pub header: SampleHeader,
    pub n_joints: u32,
    /// Bit i set: actuator i replied in this step (a dead simulated motor clears it).
    pub alive_mask_lo: u32,
    pub alive_mask_hi: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Joint positions, in rad.
    pub q_rad: [f32; MAX_DOF],
    /// Joint velocities, in rad/s.
    pub dq_rad_s: [f32; MAX_DOF],
    /// Joint torques, in N·m.
    pub tau_nm: [f32; MAX_DOF],
    /// Base orientation w, x, y, z.
    pub base_quat_wxyz: [f32; 4],
}

impl SimRobotState {
    pub fn alive_mask(&self) -> u64 {
        u64::from(self.alive_mask_lo) | (u64::from(self.alive_mask_hi) << 32)
    }

    pub fn set_alive_mask(&mut self, mask: u64) {
        self.alive_mask_lo = mask as u32;
        self.alive_mask_hi = (mask >> 32) as u32;
    }
}
