//! The robot's CAN layout: which joint sits on which bus under which motor id, what a
//! received frame means ([`CanLayout::decode`]) and which frame each joint gets
//! ([`CanLayout::command_frame`]). The rest of the bridge's logic: [`super::assembler`] (replies
//! into a state), [`super::monitor`] (each bus's health) and [`super::cycle`] (one bus cycle).

use eatr_rt_config::Config;
use eatr_shm_schema::JointCommand;

use super::frame::{BusError, BusItem, CanFrame};
use super::mit::{ActuatorRanges, ImuFrame, MitCommand, MitReply, SpecialFrame};

/// One joint on its bus.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSlot {
    /// Index in the config's joint order (and the state vector).
    pub joint_index: usize,
    pub motor_id: u8,
    pub ranges: ActuatorRanges,
}

/// The joints of one bus, in config order.
#[derive(Debug, Clone, PartialEq)]
pub struct BusLayout {
    pub name: String,
    pub interface: String,
    pub bitrate_bps: u32,
    pub joints: Vec<JointSlot>,
    pub carries_imu: bool,
    /// Joint slot of each motor id (index into `joints`).
    by_motor: [Option<u8>; 256],
}

impl BusLayout {
    /// The slot of `motor_id` on this bus.
    pub fn slot(&self, motor_id: u8) -> Option<&JointSlot> {
        self.by_motor[usize::from(motor_id)].map(|i| &self.joints[usize::from(i)])
    }

    /// Bit mask of this bus's joints in the state's joint order.
    pub fn joint_mask(&self) -> u64 {
        self.joints
            .iter()
            .fold(0, |mask, j| mask | (1u64 << j.joint_index))
    }
}

/// Why the config's layout cannot drive a bus.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LayoutError {
    #[error(
        "robot.joints[{joint}].motor_id = {motor_id}: a reply carries the motor id in one byte, \
         so ids above 255 cannot be told apart"
    )]
    MotorIdTooLarge { joint: usize, motor_id: u16 },
    #[error("robot.joints[{joint}]: bus {bus:?} or actuator {actuator:?} is not configured")]
    Unknown {
        joint: usize,
        bus: String,
        actuator: String,
    },
}

/// Every bus, the reply and IMU ids: what the bridge and the simulated actuators agree on.
#[derive(Debug, Clone, PartialEq)]
pub struct CanLayout {
    pub buses: Vec<BusLayout>,
    pub dof: usize,
    pub feedback_id: u16,
    pub imu_id: u16,
    /// Index of the bus carrying the IMU.
    pub imu_bus: usize,
}

/// What a received frame means to the bridge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decoded {
    Reply {
        joint_index: usize,
        q_rad: f64,
        dq_rad_s: f64,
        tau_nm: f64,
    },
    Imu {
        quat_wxyz: [f64; 4],
    },
    Error(BusError),
    /// A frame of the protocol this bridge does not consume (a command seen on the bus).
    Ignored,
    /// A frame on a protocol id that could not be decoded.
    Invalid(InvalidFrame),
}

/// Why a frame on a protocol id was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InvalidFrame {
    WrongLength { id: u16, len: u8 },
    UnknownMotor { motor_id: u8 },
    ImuNotUnit,
    Malformed,
}

impl CanLayout {
    pub fn from_config(config: &Config) -> Result<Self, LayoutError> {
        let mut buses: Vec<BusLayout> = config
            .proprio
            .buses
            .iter()
            .map(|b| BusLayout {
                name: b.name.clone(),
                interface: b.interface.clone(),
                bitrate_bps: b.bitrate_bps,
                joints: Vec::new(),
                carries_imu: b.name == config.proprio.imu_bus,
                by_motor: [None; 256],
            })
            .collect();
        for (index, joint) in config.robot.joints.iter().enumerate() {
            let unknown = || LayoutError::Unknown {
                joint: index,
                bus: joint.bus.clone(),
                actuator: joint.actuator.clone(),
            };
            let model = config
                .robot
                .actuator_models
                .iter()
                .find(|m| m.name == joint.actuator)
                .ok_or_else(unknown)?;
            let bus = buses
                .iter_mut()
                .find(|b| b.name == joint.bus)
                .ok_or_else(unknown)?;
            let motor_id =
                u8::try_from(joint.motor_id).map_err(|_| LayoutError::MotorIdTooLarge {
                    joint: index,
                    motor_id: joint.motor_id,
                })?;
            bus.by_motor[usize::from(motor_id)] = Some(bus.joints.len() as u8);
            bus.joints.push(JointSlot {
                joint_index: index,
                motor_id,
                ranges: ActuatorRanges::from(model),
            });
        }
        let imu_bus = buses.iter().position(|b| b.carries_imu).unwrap_or(0);
        Ok(Self {
            buses,
            dof: config.robot.joints.len(),
            feedback_id: config.proprio.feedback_id,
            imu_id: config.proprio.imu_id,
            imu_bus,
        })
    }

    /// The ids the bridge's receiver on `bus` needs.
    pub fn bridge_rx_ids(&self, bus: usize) -> Vec<u16> {
        let mut ids = vec![self.feedback_id];
        if self.buses[bus].carries_imu {
            ids.push(self.imu_id);
        }
        ids
    }

    /// What `item`, received on `bus`, means to the bridge.
    pub fn decode(&self, bus: usize, item: &BusItem) -> Decoded {
        let frame = match item {
            BusItem::Frame(frame) => frame,
            BusItem::Error(error) => return Decoded::Error(*error),
            BusItem::Foreign { .. } => return Decoded::Ignored,
            BusItem::Malformed { .. } => return Decoded::Invalid(InvalidFrame::Malformed),
        };
        let layout = &self.buses[bus];
        let data = frame.data();
        if frame.id() == self.feedback_id {
            if data.len() != 6 {
                return Decoded::Invalid(InvalidFrame::WrongLength {
                    id: frame.id(),
                    len: data.len() as u8,
                });
            }
            let Some(slot) = layout.slot(data[0]) else {
                return Decoded::Invalid(InvalidFrame::UnknownMotor { motor_id: data[0] });
            };
            return match MitReply::decode(data, &slot.ranges) {
                Ok(reply) => Decoded::Reply {
                    joint_index: slot.joint_index,
                    q_rad: reply.q_rad,
                    dq_rad_s: reply.dq_rad_s,
                    tau_nm: reply.tau_nm,
                },
                Err(_) => Decoded::Invalid(InvalidFrame::WrongLength {
                    id: frame.id(),
                    len: data.len() as u8,
                }),
            };
        }
        if layout.carries_imu && frame.id() == self.imu_id {
            return match ImuFrame::decode(data) {
                Ok(imu) => Decoded::Imu {
                    quat_wxyz: imu.quat_wxyz,
                },
                Err(super::mit::DecodeError::NotUnitQuaternion { .. }) => {
                    Decoded::Invalid(InvalidFrame::ImuNotUnit)
                }
                Err(_) => Decoded::Invalid(InvalidFrame::WrongLength {
                    id: frame.id(),
                    len: data.len() as u8,
                }),
            };
        }
        Decoded::Ignored
    }

    /// The MIT command of `slot` this cycle: the executor's target when `command` is fresh,
    /// otherwise a damping hold (zero stiffness, `hold_kd` damping, zero torque, aimed at the
    /// measured `hold_q_rad` so no spring pulls anywhere). `(frame, out_of_range_fields,
    /// held_for_non_finite)`.
    pub fn command_frame(
        slot: &JointSlot,
        command: Option<&JointCommand>,
        hold_q_rad: f64,
        hold_kd: f64,
    ) -> (CanFrame, u32, bool) {
        let j = slot.joint_index;
        let hold = MitCommand {
            q_rad: if hold_q_rad.is_finite() {
                hold_q_rad
            } else {
                0.0
            },
            dq_rad_s: 0.0,
            kp: 0.0,
            kd: hold_kd,
            tau_nm: 0.0,
        };
        let (mit, non_finite) = match command {
            Some(c) => {
                let mit = MitCommand {
                    q_rad: f64::from(c.q_target_rad[j]),
                    dq_rad_s: f64::from(c.dq_ff_rad_s[j]),
                    kp: f64::from(c.kp_nm_per_rad[j]),
                    kd: f64::from(c.kd_nm_s_per_rad[j]),
                    tau_nm: 0.0,
                };
                let finite = [mit.q_rad, mit.dq_rad_s, mit.kp, mit.kd]
                    .iter()
                    .all(|v| v.is_finite());
                // A NaN would saturate to a range end: never send it, damp this joint instead.
                if finite {
                    (mit, false)
                } else {
                    (hold, true)
                }
            }
            None => (hold, false),
        };
        let out_of_range = mit.out_of_range_fields(&slot.ranges);
        let frame = CanFrame::new(u16::from(slot.motor_id), &mit.encode(&slot.ranges))
            .expect("motor ids are below 0x100 and commands 8 bytes");
        (frame, out_of_range, non_finite)
    }

    /// The special frame `op` for `slot`.
    pub fn special_frame(slot: &JointSlot, op: SpecialFrame) -> CanFrame {
        CanFrame::new(u16::from(slot.motor_id), &op.encode()).expect("8 bytes, small id")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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
    fn the_default_layout_is_the_documented_bus_table() {
        let layout = CanLayout::from_config(&config()).unwrap();
        let names: Vec<&str> = layout.buses.iter().map(|b| b.name.as_str()).collect();
        assert_eq!(names, ["can0", "can1", "can2", "can3"]);
        let counts: Vec<usize> = layout.buses.iter().map(|b| b.joints.len()).collect();
        assert_eq!(counts, [12, 8, 8, 5]);
        // can0: the 12 leg joints in state order, ids 1..12.
        for (i, slot) in layout.buses[0].joints.iter().enumerate() {
            assert_eq!((slot.joint_index, slot.motor_id), (i, i as u8 + 1));
            assert_eq!(slot.ranges.vel_rad_s, 45.0);
        }
        // can1: left arm 12..18 then the left hand (26) as id 8, with the hand's ranges.
        let can1 = &layout.buses[1];
        assert_eq!(can1.slot(8).unwrap().joint_index, 26);
        assert_eq!(can1.slot(8).unwrap().ranges.effort_nm, 5.0);
        assert_eq!(can1.slot(1).unwrap().ranges.effort_nm, 18.0);
        // can3: head yaw/pitch (28, 29), waist (30..32) and the IMU at 0x7A.
        let can3: Vec<usize> = layout.buses[3]
            .joints
            .iter()
            .map(|s| s.joint_index)
            .collect();
        assert_eq!(can3, [28, 29, 30, 31, 32]);
        assert_eq!(layout.imu_bus, 3);
        assert_eq!(layout.imu_id, 0x7A);
        assert_eq!(layout.bridge_rx_ids(3), [0x000, 0x7A]);
        assert_eq!(layout.bridge_rx_ids(0), [0x000]);
        let all = layout.buses.iter().fold(0u64, |m, b| m | b.joint_mask());
        assert_eq!(all, (1u64 << 33) - 1);
    }

    #[test]
    fn replies_imu_and_bad_frames_decode_to_what_they_are() {
        let layout = CanLayout::from_config(&config()).unwrap();
        match layout.decode(1, &reply_frame(&layout, 1, 4, 0.75)) {
            Decoded::Reply {
                joint_index, q_rad, ..
            } => {
                assert_eq!(joint_index, 15, "can1 id 4 is the left elbow");
                assert!((q_rad - 0.75).abs() < 2e-4);
            }
            other => panic!("reply expected, got {other:?}"),
        }
        // The same id on another bus is another joint.
        assert!(matches!(
            layout.decode(2, &reply_frame(&layout, 2, 4, 0.0)),
            Decoded::Reply {
                joint_index: 22,
                ..
            }
        ));
        let imu = ImuFrame {
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
        }
        .encode();
        let imu_item = BusItem::Frame(CanFrame::new(0x7A, &imu).unwrap());
        assert!(matches!(layout.decode(3, &imu_item), Decoded::Imu { .. }));
        // The IMU id on a bus without the IMU is not the IMU.
        assert_eq!(layout.decode(0, &imu_item), Decoded::Ignored);
        let short = BusItem::Frame(CanFrame::new(0, &[1, 2, 3]).unwrap());
        assert_eq!(
            layout.decode(0, &short),
            Decoded::Invalid(InvalidFrame::WrongLength { id: 0, len: 3 })
        );
        let unknown = BusItem::Frame(CanFrame::new(0, &[99, 0, 0, 0, 0, 0]).unwrap());
        assert_eq!(
            layout.decode(0, &unknown),
            Decoded::Invalid(InvalidFrame::UnknownMotor { motor_id: 99 })
        );
        let bad_imu = BusItem::Frame(CanFrame::new(0x7A, &[0; 8]).unwrap());
        assert_eq!(
            layout.decode(3, &bad_imu),
            Decoded::Invalid(InvalidFrame::ImuNotUnit)
        );
        let error = BusItem::Error(BusError::bus_off());
        assert_eq!(
            layout.decode(0, &error),
            Decoded::Error(BusError::bus_off())
        );
    }

    #[test]
    fn commands_forward_targets_hold_without_one_and_never_send_nan() {
        let layout = CanLayout::from_config(&config()).unwrap();
        let slot = &layout.buses[0].joints[3]; // left knee
        let mut cmd = JointCommand::zeroed_box();
        cmd.n_joints = 33;
        cmd.q_target_rad[3] = 0.6;
        cmd.kp_nm_per_rad[3] = 200.0;
        cmd.kd_nm_s_per_rad[3] = 4.0;
        let (frame, out_of_range, held) = CanLayout::command_frame(slot, Some(&cmd), 0.1, 2.0);
        assert_eq!((frame.id(), out_of_range, held), (4, 0, false));
        let sent = MitCommand::decode(frame.data(), &slot.ranges).unwrap();
        assert!((sent.q_rad - 0.6).abs() < 2e-4 && (sent.kp - 200.0).abs() < 0.1);

        // No command: zero stiffness, damping, aimed at the measured position.
        let (frame, _, _) = CanLayout::command_frame(slot, None, 0.1, 2.0);
        let hold = MitCommand::decode(frame.data(), &slot.ranges).unwrap();
        assert_eq!(hold.kp, 0.0);
        assert!((hold.kd - 2.0).abs() < 2e-3 && (hold.q_rad - 0.1).abs() < 2e-4);

        // A NaN target would saturate to -12.5 rad: the joint is damped instead, and counted.
        cmd.q_target_rad[3] = f32::NAN;
        let (frame, _, held) = CanLayout::command_frame(slot, Some(&cmd), 0.1, 2.0);
        assert!(held);
        assert_eq!(
            MitCommand::decode(frame.data(), &slot.ranges).unwrap().kp,
            0.0
        );

        // Out of the actuator's range: saturated and counted.
        cmd.q_target_rad[3] = 0.6;
        cmd.kp_nm_per_rad[3] = 900.0;
        let (_, out_of_range, _) = CanLayout::command_frame(slot, Some(&cmd), 0.1, 2.0);
        assert_eq!(out_of_range, 1);
    }
}
