//! Replies into a [`ProprioState`]: the latest measurement of each joint and the IMU, when
//! it arrived, and which are fresh enough to be valid.

use eatr_shm_schema::{ProprioState, MAX_DOF};

use super::bridge::Decoded;

/// Latest measurement of each joint and the IMU, and when it arrived.
#[derive(Debug, Clone)]
pub struct StateAssembler {
    dof: usize,
    timeout_ns: u64,
    q_rad: [f32; MAX_DOF],
    dq_rad_s: [f32; MAX_DOF],
    tau_nm: [f32; MAX_DOF],
    /// Arrival of each joint's last reply, ns; 0 = never.
    t_ns: [u64; MAX_DOF],
    quat_wxyz: [f32; 4],
    imu_t_ns: u64,
}

impl StateAssembler {
    pub fn new(dof: usize, joint_timeout_ms: f64) -> Self {
        Self {
            dof,
            timeout_ns: (joint_timeout_ms * 1e6) as u64,
            q_rad: [0.0; MAX_DOF],
            dq_rad_s: [0.0; MAX_DOF],
            tau_nm: [0.0; MAX_DOF],
            t_ns: [0; MAX_DOF],
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            imu_t_ns: 0,
        }
    }

    /// Takes a decoded reply or IMU frame received at `t_ns`; other items are not state.
    pub fn apply(&mut self, decoded: &Decoded, t_ns: u64) {
        match *decoded {
            Decoded::Reply {
                joint_index,
                q_rad,
                dq_rad_s,
                tau_nm,
            } if joint_index < self.dof => {
                self.q_rad[joint_index] = q_rad as f32;
                self.dq_rad_s[joint_index] = dq_rad_s as f32;
                self.tau_nm[joint_index] = tau_nm as f32;
                self.t_ns[joint_index] = t_ns.max(1);
            }
            Decoded::Imu { quat_wxyz } => {
                for (dst, src) in self.quat_wxyz.iter_mut().zip(quat_wxyz) {
                    *dst = src as f32;
                }
                self.imu_t_ns = t_ns.max(1);
            }
            _ => {}
        }
    }

    /// Last measured position of `joint` (NaN before its first reply).
    pub fn q_rad(&self, joint: usize) -> f64 {
        if self.t_ns[joint] == 0 {
            f64::NAN
        } else {
            f64::from(self.q_rad[joint])
        }
    }

    /// When `joint`'s last reply arrived (0 = never).
    pub fn reply_t_ns(&self, joint: usize) -> u64 {
        self.t_ns[joint]
    }

    /// Writes the measured state as of `now_ns` into `state`: values, ages and valid bits. A
    /// joint without a reply younger than the timeout keeps its last value with its valid bit
    /// clear; one never heard from reads 0 with its bit clear (never presented as valid).
    /// Returns the valid mask.
    pub fn fill(&self, now_ns: u64, state: &mut ProprioState) -> u64 {
        let age_ns = |t: u64| {
            if t == 0 {
                u64::MAX
            } else {
                now_ns.saturating_sub(t)
            }
        };
        let mut valid = 0u64;
        state.n_joints = self.dof as u32;
        for j in 0..self.dof {
            let age = age_ns(self.t_ns[j]);
            state.q_rad[j] = self.q_rad[j];
            state.dq_rad_s[j] = self.dq_rad_s[j];
            state.tau_nm[j] = self.tau_nm[j];
            state.joint_age_us[j] = u32::try_from(age / 1000).unwrap_or(u32::MAX);
            if age <= self.timeout_ns {
                valid |= 1 << j;
            }
        }
        state.valid_mask = valid;
        let imu_age = age_ns(self.imu_t_ns);
        state.base_quat_wxyz = self.quat_wxyz;
        state.imu_age_us = u32::try_from(imu_age / 1000).unwrap_or(u32::MAX);
        state.imu_valid = u32::from(imu_age <= self.timeout_ns);
        valid
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[allow(unused_imports)]
    use crate::can::bridge::*;
    #[allow(unused_imports)]
    use crate::can::frame::{err_class, BusItem, CanFrame};
    use crate::can::mit::ImuFrame;
    use crate::can::mit::MitReply;
    use eatr_rt_config::Config;
    #[allow(unused_imports)]
    use eatr_shm_schema::ZeroValid;

    fn config() -> Config {
        Config::load(None).expect("built-in config")
    }

    fn reply_frame(layout: &CanLayout, bus: usize, motor_id: u8, q_rad: f64) -> BusItem {
        let slot = layout.buses[bus].slot(motor_id).expect("configured motor");
        let data = MitReply {
            motor_id,
            q_rad,
            dq_rad_s: 0.5,
            tau_nm: -1.0,
        }
        .encode(&slot.ranges);
        BusItem::Frame(CanFrame::new(layout.feedback_id, &data).unwrap())
    }

    #[test]
    fn a_joint_without_a_fresh_reply_is_invalid_and_keeps_its_last_value() {
        let layout = CanLayout::from_config(&config()).unwrap();
        let mut assembler = StateAssembler::new(layout.dof, 20.0);
        let mut state = ProprioState::zeroed_box();
        // Nothing heard yet: nothing valid.
        assert_eq!(assembler.fill(1_000_000, &mut state), 0);
        assert!(assembler.q_rad(0).is_nan());
        let t0 = 1_000_000_000;
        for bus in 0..layout.buses.len() {
            for slot in layout.buses[bus].joints.clone() {
                let item = reply_frame(&layout, bus, slot.motor_id, 0.25);
                assembler.apply(&layout.decode(bus, &item), t0);
            }
        }
        let imu = BusItem::Frame(
            CanFrame::new(
                0x7A,
                &ImuFrame {
                    quat_wxyz: [1.0, 0.0, 0.0, 0.0],
                }
                .encode(),
            )
            .unwrap(),
        );
        assembler.apply(&layout.decode(3, &imu), t0);
        assert_eq!(assembler.fill(t0 + 5_000_000, &mut state), (1u64 << 33) - 1);
        assert!(state.all_valid());
        assert_eq!(state.joint_age_us[0], 5_000);
        // Joint 3 answers again later, the others fall silent past the 20 ms timeout.
        let knee = reply_frame(&layout, 0, 4, 0.5);
        assembler.apply(&layout.decode(0, &knee), t0 + 25_000_000);
        let valid = assembler.fill(t0 + 30_000_000, &mut state);
        assert_eq!(valid, 1 << 3);
        assert!(!state.all_valid() && state.imu_valid == 0);
        assert!(
            (state.q_rad[0] - 0.25).abs() < 2e-4,
            "last value kept, not zero-filled"
        );
        assert!((state.q_rad[3] - 0.5).abs() < 2e-4);
    }
}
