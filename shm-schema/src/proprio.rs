//! `eatr/proprio/state`: the measured state of the robot.

use iceoryx2::prelude::ZeroCopySend;

use crate::{SampleHeader, MAX_BUSES, MAX_DOF};

/// Counters of one CAN bus, cumulative since the proprio role started.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::BusCounters")]
pub struct BusCounters {
    /// Frames sent.
    pub frames_tx: u64,
    /// Frames received.
    pub frames_rx: u64,
    /// CAN error frames seen.
    pub error_frames: u64,
    /// Frames that arrived but could not be decoded (wrong length, unknown id).
    pub decode_errors: u64,
    /// Joints that did not answer within their cycle's reply window (a late reply is used
    /// one cycle later; a joint goes invalid only after the joint timeout).
    pub reply_timeouts: u64,
    /// Measured bus load over the last second, in per mille of the bit rate.
    pub load_permille: u32,
    /// 0 = error-active, 1 = error-passive, 2 = bus-off, 3 = down.
    pub bus_state: u32,
}

/// Measured joint positions, velocities and torques, the base orientation, and how fresh each
/// value is.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::ProprioState")]
pub struct ProprioState {
    /// `t_ns` is when this state was assembled.
    pub header: SampleHeader,
    /// Joints in use; entries beyond are zero.
    pub n_joints: u32,
    /// Buses in use in `buses`.
    pub n_buses: u32,
    /// Bit i set: joint i's values are from a reply younger than the joint timeout. A joint
    /// without a valid reply keeps its last value here and its bit clear; never zero-filled.
    pub valid_mask: u64,
    /// Bit i set: the bridge sent joint i a damping hold (zero stiffness, aimed at its
    /// measured position) this cycle instead of the executor's command.
    pub held_mask: u64,
    /// When the bridge began its current damping hold of one or more joints, in ns; 0 while
    /// it follows the executor's command on every joint. An executor that sees a hold begun
    /// after its commands did knows the robot was damped and re-anchors at its pose.
    pub hold_since_ns: u64,
    /// Joint positions, in rad, config joint order.
    pub q_rad: [f32; MAX_DOF],
    /// Joint velocities, in rad/s.
    pub dq_rad_s: [f32; MAX_DOF],
    /// Joint torques, in N·m.
    pub tau_nm: [f32; MAX_DOF],
    /// Age of each joint's last reply at assembly time, in µs (saturates at `u32::MAX`).
    pub joint_age_us: [u32; MAX_DOF],
    /// Base orientation quaternion w, x, y, z (unit norm).
    pub base_quat_wxyz: [f32; 4],
    /// Age of the IMU reading at assembly time, in µs.
    pub imu_age_us: u32,
    /// 1 when the IMU reading is younger than the joint timeout.
    pub imu_valid: u32,
    /// Per-bus counters, config bus order.
    pub buses: [BusCounters; MAX_BUSES],
}

impl ProprioState {
    /// Whether joint `index` is valid.
    pub fn joint_valid(&self, index: usize) -> bool {
        index < MAX_DOF && self.valid_mask & (1u64 << index) != 0
    }

    /// Whether every joint in use and the IMU are valid.
    pub fn all_valid(&self) -> bool {
        let n = self.n_joints.min(MAX_DOF as u32);
        let want = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
        self.valid_mask & want == want && self.imu_valid == 1
    }
}
