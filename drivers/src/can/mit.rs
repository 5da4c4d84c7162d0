//! MIT-mode frames of quasi-direct-drive actuators (DESIGN §6), and the IMU frame.
//!
//! - **Command**, 8 bytes, big-endian bit packing: position 16 bits, velocity 12, kp 12,
//!   kd 12, torque 12 (`p[15:8] p[7:0] v[11:4] v[3:0]|kp[11:8] kp[7:0] kd[11:4]
//!   kd[3:0]|t[11:8] t[7:0]`).
//! - **Reply**, 6 bytes: motor id, position 16, velocity 12, torque 12.
//! - **Special** frames: `FF FF FF FF FF FF FF FC` enter motor mode, `..FD` exit, `..FE` set
//!   zero.
//! - **IMU**, 8 bytes: quaternion w, x, y, z as big-endian `i16`, scaled by 32767.
//!
//! Values map linearly onto `[min, max]` of the actuator model's range, rounded to the nearest
//! code and saturated at the ends. Quantisation error: at most half a step,
//! `(max - min) / (2^bits - 1) / 2` — for a ±12.5 rad position range 0.19 mrad, for a ±30 rad/s
//! velocity range 7.3 mrad/s, for a ±150 N·m torque range 37 mN·m.
//!
//! ```
//! use eatr_drivers::can::{ActuatorRanges, MitCommand};
//! let ranges = ActuatorRanges { pos_rad: 12.5, vel_rad_s: 30.0, effort_nm: 150.0, kp_max: 500.0, kd_max: 10.0 };
//! let zero = MitCommand { q_rad: 0.0, dq_rad_s: 0.0, kp: 0.0, kd: 0.0, tau_nm: 0.0 };
//! assert_eq!(zero.encode(&ranges), [0x80, 0x00, 0x80, 0x00, 0x00, 0x00, 0x08, 0x00]);
//! ```

/// Scaling ranges of one actuator model (symmetric position, velocity and torque; kp and kd
/// from zero).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorRanges {
    pub pos_rad: f64,
    pub vel_rad_s: f64,
    pub effort_nm: f64,
    pub kp_max: f64,
    pub kd_max: f64,
}

impl From<&eatr_rt_config::ActuatorModel> for ActuatorRanges {
    fn from(model: &eatr_rt_config::ActuatorModel) -> Self {
        Self {
            pos_rad: model.pos_range_rad,
            vel_rad_s: model.vel_range_rad_s,
            effort_nm: model.effort_range_nm,
            kp_max: model.kp_max_nm_per_rad,
            kd_max: model.kd_max_nm_s_per_rad,
        }
    }
}

/// Code of `value` in `[min, max]` on `bits` bits, rounded, saturated (NaN maps to `min`).
pub fn float_to_uint(value: f64, min: f64, max: f64, bits: u32) -> u32 {
    let top = ((1u64 << bits) - 1) as f64;
    let x = if value.is_nan() {
        min
    } else {
        value.clamp(min, max)
    };
    ((x - min) * top / (max - min)).round() as u32
}

/// Value of `code` on `bits` bits over `[min, max]`.
pub fn uint_to_float(code: u32, min: f64, max: f64, bits: u32) -> f64 {
    let top = ((1u64 << bits) - 1) as f64;
    min + f64::from(code) * (max - min) / top
}

/// Why a frame could not be decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("{kind} frame needs {expected} data bytes, got {found}")]
    WrongLength {
        kind: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("IMU quaternion is not unit length (norm {norm_milli}/1000)")]
    NotUnitQuaternion { norm_milli: u32 },
}

/// A special frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpecialFrame {
    Enter,
    Exit,
    Zero,
}

impl SpecialFrame {
    pub fn encode(self) -> [u8; 8] {
        let last = match self {
            SpecialFrame::Enter => 0xFC,
            SpecialFrame::Exit => 0xFD,
            SpecialFrame::Zero => 0xFE,
        };
        [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, last]
    }

    /// The special frame `data` is, if it is one.
    pub fn decode(data: &[u8]) -> Option<Self> {
        match data {
            [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFC] => Some(SpecialFrame::Enter),
            [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFD] => Some(SpecialFrame::Exit),
            [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFE] => Some(SpecialFrame::Zero),
            _ => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            SpecialFrame::Enter => "enter",
            SpecialFrame::Exit => "exit",
            SpecialFrame::Zero => "zero",
        }
    }
}

/// An MIT-mode command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MitCommand {
    pub q_rad: f64,
    pub dq_rad_s: f64,
    /// N·m/rad.
    pub kp: f64,
    /// N·m·s/rad.
    pub kd: f64,
    pub tau_nm: f64,
}

impl MitCommand {
    /// How many fields lie outside the ranges (or are NaN) and will be saturated by
    /// [`MitCommand::encode`]; the bridge counts them so a clipped command is never silent.
    pub fn out_of_range_fields(&self, r: &ActuatorRanges) -> u32 {
        let outside = |value: f64, min: f64, max: f64| u32::from(!(min..=max).contains(&value));
        outside(self.q_rad, -r.pos_rad, r.pos_rad)
            + outside(self.dq_rad_s, -r.vel_rad_s, r.vel_rad_s)
            + outside(self.kp, 0.0, r.kp_max)
            + outside(self.kd, 0.0, r.kd_max)
            + outside(self.tau_nm, -r.effort_nm, r.effort_nm)
    }

    pub fn encode(&self, r: &ActuatorRanges) -> [u8; 8] {
        let p = float_to_uint(self.q_rad, -r.pos_rad, r.pos_rad, 16);
        let v = float_to_uint(self.dq_rad_s, -r.vel_rad_s, r.vel_rad_s, 12);
        let kp = float_to_uint(self.kp, 0.0, r.kp_max, 12);
        let kd = float_to_uint(self.kd, 0.0, r.kd_max, 12);
        let mut t = float_to_uint(self.tau_nm, -r.effort_nm, r.effort_nm, 12);
        // A command with every field at its maximum would read as a special frame: keep the
        // torque code one below the special codes (a 2-code change at full torque).
        if p == 0xFFFF && v == 0xFFF && kp == 0xFFF && kd == 0xFFF && t >= 0xFFC {
            t = 0xFFB;
        }
        [
            (p >> 8) as u8,
            p as u8,
            (v >> 4) as u8,
            (((v & 0xF) << 4) | (kp >> 8)) as u8,
            kp as u8,
            (kd >> 4) as u8,
            (((kd & 0xF) << 4) | (t >> 8)) as u8,
            t as u8,
        ]
    }

    /// Decodes a command frame (not a special frame: check [`SpecialFrame::decode`] first).
    pub fn decode(data: &[u8], r: &ActuatorRanges) -> Result<Self, DecodeError> {
        let d: &[u8; 8] = data.try_into().map_err(|_| DecodeError::WrongLength {
            kind: "MIT command",
            expected: 8,
            found: data.len(),
        })?;
        let p = u32::from(d[0]) << 8 | u32::from(d[1]);
        let v = u32::from(d[2]) << 4 | u32::from(d[3]) >> 4;
        let kp = (u32::from(d[3]) & 0xF) << 8 | u32::from(d[4]);
        let kd = u32::from(d[5]) << 4 | u32::from(d[6]) >> 4;
        let t = (u32::from(d[6]) & 0xF) << 8 | u32::from(d[7]);
        Ok(Self {
            q_rad: uint_to_float(p, -r.pos_rad, r.pos_rad, 16),
            dq_rad_s: uint_to_float(v, -r.vel_rad_s, r.vel_rad_s, 12),
            kp: uint_to_float(kp, 0.0, r.kp_max, 12),
            kd: uint_to_float(kd, 0.0, r.kd_max, 12),
            tau_nm: uint_to_float(t, -r.effort_nm, r.effort_nm, 12),
        })
    }
}

/// An actuator's reply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MitReply {
    pub motor_id: u8,
    pub q_rad: f64,
    pub dq_rad_s: f64,
    pub tau_nm: f64,
}

impl MitReply {
    pub fn encode(&self, r: &ActuatorRanges) -> [u8; 6] {
        let p = float_to_uint(self.q_rad, -r.pos_rad, r.pos_rad, 16);
        let v = float_to_uint(self.dq_rad_s, -r.vel_rad_s, r.vel_rad_s, 12);
        let t = float_to_uint(self.tau_nm, -r.effort_nm, r.effort_nm, 12);
        [
            self.motor_id,
            (p >> 8) as u8,
            p as u8,
            (v >> 4) as u8,
            (((v & 0xF) << 4) | (t >> 8)) as u8,
            t as u8,
        ]
    }

    /// The motor id of a reply frame, before its ranges are known.
    pub fn motor_id(data: &[u8]) -> Result<u8, DecodeError> {
        Self::check_len(data).map(|d| d[0])
    }

    fn check_len(data: &[u8]) -> Result<&[u8; 6], DecodeError> {
        data.try_into().map_err(|_| DecodeError::WrongLength {
            kind: "MIT reply",
            expected: 6,
            found: data.len(),
        })
    }

    pub fn decode(data: &[u8], r: &ActuatorRanges) -> Result<Self, DecodeError> {
        let d = Self::check_len(data)?;
        let p = u32::from(d[1]) << 8 | u32::from(d[2]);
        let v = u32::from(d[3]) << 4 | u32::from(d[4]) >> 4;
        let t = (u32::from(d[4]) & 0xF) << 8 | u32::from(d[5]);
        Ok(Self {
            motor_id: d[0],
            q_rad: uint_to_float(p, -r.pos_rad, r.pos_rad, 16),
            dq_rad_s: uint_to_float(v, -r.vel_rad_s, r.vel_rad_s, 12),
            tau_nm: uint_to_float(t, -r.effort_nm, r.effort_nm, 12),
        })
    }
}

/// The IMU's base-orientation frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuFrame {
    pub quat_wxyz: [f64; 4],
}

/// Scale of the IMU's `i16` quaternion components.
pub const IMU_SCALE: f64 = 32767.0;

impl ImuFrame {
    pub fn encode(&self) -> [u8; 8] {
        let mut out = [0u8; 8];
        for (i, c) in self.quat_wxyz.iter().enumerate() {
            let code = (c.clamp(-1.0, 1.0) * IMU_SCALE).round() as i16;
            out[2 * i..2 * i + 2].copy_from_slice(&code.to_be_bytes());
        }
        out
    }

    /// Decodes and checks the norm (within 1% of 1: a corrupt frame is refused, not used).
    pub fn decode(data: &[u8]) -> Result<Self, DecodeError> {
        let d: &[u8; 8] = data.try_into().map_err(|_| DecodeError::WrongLength {
            kind: "IMU",
            expected: 8,
            found: data.len(),
        })?;
        let mut quat_wxyz = [0.0; 4];
        for (i, q) in quat_wxyz.iter_mut().enumerate() {
            *q = f64::from(i16::from_be_bytes([d[2 * i], d[2 * i + 1]])) / IMU_SCALE;
        }
        let norm = quat_wxyz.iter().map(|c| c * c).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > 0.01 {
            return Err(DecodeError::NotUnitQuaternion {
                norm_milli: (norm * 1000.0).round() as u32,
            });
        }
        Ok(Self { quat_wxyz })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const LARGE: ActuatorRanges = ActuatorRanges {
        pos_rad: 12.5,
        vel_rad_s: 30.0,
        effort_nm: 150.0,
        kp_max: 500.0,
        kd_max: 10.0,
    };

    #[test]
    fn hand_computed_command_frames() {
        // Minimum of every field: all codes 0.
        let min = MitCommand {
            q_rad: -12.5,
            dq_rad_s: -30.0,
            kp: 0.0,
            kd: 0.0,
            tau_nm: -150.0,
        };
        assert_eq!(min.encode(&LARGE), [0; 8]);
        // q = 6.25 rad: (18.75 / 25) * 65535 = 49151.25 -> 49151 = 0xBFFF.
        // dq = 15 rad/s: (45 / 60) * 4095 = 3071.25 -> 3071 = 0xBFF.
        // kp = 250: 2047.5 -> 2048 = 0x800.  kd = 10: 0xFFF.  tau = -150: 0.
        let cmd = MitCommand {
            q_rad: 6.25,
            dq_rad_s: 15.0,
            kp: 250.0,
            kd: 10.0,
            tau_nm: -150.0,
        };
        assert_eq!(
            cmd.encode(&LARGE),
            [0xBF, 0xFF, 0xBF, 0xF8, 0x00, 0xFF, 0xF0, 0x00]
        );
    }

    #[test]
    fn hand_computed_reply_and_imu_frames() {
        let reply = MitReply {
            motor_id: 7,
            q_rad: 0.0,
            dq_rad_s: 30.0,
            tau_nm: 150.0,
        };
        assert_eq!(reply.encode(&LARGE), [7, 0x80, 0x00, 0xFF, 0xFF, 0xFF]);
        let imu = ImuFrame {
            quat_wxyz: [1.0, 0.0, 0.0, -0.0],
        };
        assert_eq!(imu.encode(), [0x7F, 0xFF, 0, 0, 0, 0, 0, 0]);
        let tilted = ImuFrame {
            quat_wxyz: [0.0, -1.0, 0.0, 0.0],
        };
        assert_eq!(tilted.encode(), [0, 0, 0x80, 0x01, 0, 0, 0, 0]);
    }

    #[test]
    fn special_frames_are_recognised_and_never_produced_by_commands() {
        for special in [SpecialFrame::Enter, SpecialFrame::Exit, SpecialFrame::Zero] {
            assert_eq!(SpecialFrame::decode(&special.encode()), Some(special));
        }
        let max = MitCommand {
            q_rad: 99.0,
            dq_rad_s: 99.0,
            kp: 1e9,
            kd: 1e9,
            tau_nm: 1e9,
        };
        let frame = max.encode(&LARGE);
        assert_eq!(SpecialFrame::decode(&frame), None);
        assert_eq!(frame[7], 0xFB);
    }

    #[test]
    fn out_of_range_inputs_saturate_are_counted_and_never_wrap() {
        // Exactly at the range edges: in range, extreme codes.
        let edge = MitCommand {
            q_rad: 12.5,
            dq_rad_s: -30.0,
            kp: 500.0,
            kd: 0.0,
            tau_nm: 150.0,
        };
        assert_eq!(edge.out_of_range_fields(&LARGE), 0);
        assert_eq!(
            edge.encode(&LARGE),
            [0xFF, 0xFF, 0x00, 0x0F, 0xFF, 0x00, 0x0F, 0xFF]
        );
        // 13 rad would wrap to a small code with a modulo packing; it must pin at 0xFFFF.
        let beyond = MitCommand {
            q_rad: 13.0,
            dq_rad_s: -31.0,
            kp: -1.0,
            kd: 11.0,
            tau_nm: f64::NAN,
        };
        assert_eq!(beyond.out_of_range_fields(&LARGE), 5);
        assert_eq!(
            beyond.encode(&LARGE),
            [0xFF, 0xFF, 0x00, 0x00, 0x00, 0xFF, 0xF0, 0x00]
        );
        let back = MitCommand::decode(&beyond.encode(&LARGE), &LARGE).unwrap();
        assert_eq!(back.q_rad, 12.5);
        assert_eq!(back.dq_rad_s, -30.0);
        assert_eq!(back.kp, 0.0);
        assert_eq!(back.kd, 10.0);
        assert_eq!(back.tau_nm, -150.0, "NaN torque maps to the range minimum");
    }

    #[test]
    fn bad_lengths_and_corrupt_imu_frames_are_errors() {
        assert_eq!(
            MitCommand::decode(&[0; 7], &LARGE),
            Err(DecodeError::WrongLength {
                kind: "MIT command",
                expected: 8,
                found: 7
            })
        );
        assert!(MitReply::decode(&[0; 8], &LARGE).is_err());
        assert!(matches!(
            ImuFrame::decode(&[0; 8]),
            Err(DecodeError::NotUnitQuaternion { norm_milli: 0 })
        ));
    }

    proptest! {
        #[test]
        fn commands_round_trip_within_half_a_step(
            q in -12.5f64..12.5, dq in -30.0f64..30.0, kp in 0.0f64..500.0, kd in 0.0f64..10.0, tau in -150.0f64..150.0,
        ) {
            let cmd = MitCommand { q_rad: q, dq_rad_s: dq, kp, kd, tau_nm: tau };
            let back = MitCommand::decode(&cmd.encode(&LARGE), &LARGE).unwrap();
            prop_assert!((back.q_rad - q).abs() <= 25.0 / 65535.0 / 2.0 + 1e-12);
            prop_assert!((back.dq_rad_s - dq).abs() <= 60.0 / 4095.0 / 2.0 + 1e-12);
            prop_assert!((back.kp - kp).abs() <= 500.0 / 4095.0 / 2.0 + 1e-12);
            prop_assert!((back.kd - kd).abs() <= 10.0 / 4095.0 / 2.0 + 1e-12);
            prop_assert!((back.tau_nm - tau).abs() <= 300.0 / 4095.0 / 2.0 + 1e-12);
        }

        #[test]
        fn replies_round_trip(id in 0u8..=255, q in -12.5f64..12.5, dq in -30.0f64..30.0, tau in -150.0f64..150.0) {
            let reply = MitReply { motor_id: id, q_rad: q, dq_rad_s: dq, tau_nm: tau };
            let back = MitReply::decode(&reply.encode(&LARGE), &LARGE).unwrap();
            prop_assert_eq!(back.motor_id, id);
            prop_assert!((back.q_rad - q).abs() <= 25.0 / 65535.0 / 2.0 + 1e-12);
            prop_assert!((back.tau_nm - tau).abs() <= 300.0 / 4095.0 / 2.0 + 1e-12);
        }

        #[test]
        fn codes_round_trip_exactly(p in 0u32..65536, v in 0u32..4096, kp in 0u32..4096, kd in 0u32..4096, t in 0u32..4096) {
            // Decoding then encoding any command frame gives the same bytes (unless it is one
            // of the three special patterns).
            let frame = [
                (p >> 8) as u8, p as u8, (v >> 4) as u8, (((v & 0xF) << 4) | (kp >> 8)) as u8,
                kp as u8, (kd >> 4) as u8, (((kd & 0xF) << 4) | (t >> 8)) as u8, t as u8,
            ];
            prop_assume!(SpecialFrame::decode(&frame).is_none());
            let cmd = MitCommand::decode(&frame, &LARGE).unwrap();
            prop_assert_eq!(cmd.encode(&LARGE), frame);
        }

        #[test]
        fn unit_quaternions_round_trip(w in -1.0f64..1.0, x in -1.0f64..1.0, y in -1.0f64..1.0, z in -1.0f64..1.0) {
            let n = (w * w + x * x + y * y + z * z).sqrt();
            prop_assume!(n > 0.1);
            let q = [w / n, x / n, y / n, z / n];
            let back = ImuFrame::decode(&ImuFrame { quat_wxyz: q }.encode()).unwrap();
            for i in 0..4 {
                prop_assert!((back.quat_wxyz[i] - q[i]).abs() <= 0.5 / IMU_SCALE + 1e-12);
            }
        }
    }
}
