//! The CAN bridge's logic, free of I/O: which frame each joint gets, what a received frame
//! means, how replies become a [`ProprioState`], and each bus's health.
//!
//! The proprio role wires it to transports: the cycle thread calls [`CanLayout::command_frame`]
//! for every joint and [`StateAssembler`] for what came back; one receive thread per bus calls
//! [`CanLayout::decode`]. [`BusMonitor`] decides when a bus may transmit after a bus-off or a
//! dead interface.

use eatr_rt_config::Config;
use eatr_shm_schema::{BusCounters, JointCommand, ProprioState, MAX_DOF};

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

/// Where a bus stands, as [`BusCounters::bus_state`] reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum BusState {
    Active = 0,
    ErrorPassive = 1,
    BusOff = 2,
    Down = 3,
}

/// One bus's health: state transitions, retry timing after a failure, counters and load.
#[derive(Debug, Clone)]
pub struct BusMonitor {
    pub state: BusState,
    retry_ns: u64,
    retry_at_ns: u64,
    bitrate_bps: u32,
    /// Bits on the wire in the current load window and when it began.
    window_bits: u64,
    window_start_ns: u64,
    pub counters: BusCounters,
    /// Times the bus came back after a bus-off or an outage.
    pub recoveries: u64,
    /// Times the bus went bus-off or down.
    pub failures: u64,
    /// Sends refused because the transmit queue was full.
    pub tx_queue_full: u64,
}

/// What happened to a bus in one event, for the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusTransition {
    None,
    Failed(BusState),
    Recovered,
}

impl BusMonitor {
    pub fn new(bitrate_bps: u32, retry_ms: f64, now_ns: u64) -> Self {
        Self {
            state: BusState::Active,
            retry_ns: (retry_ms * 1e6) as u64,
            retry_at_ns: 0,
            bitrate_bps,
            window_bits: 0,
            window_start_ns: now_ns,
            counters: BusCounters::default(),
            recoveries: 0,
            failures: 0,
            tx_queue_full: 0,
        }
    }

    /// Whether this cycle should transmit: always when the bus works, once per retry period
    /// after a failure (the probe that finds out whether it is back).
    pub fn should_transmit(&mut self, now_ns: u64) -> bool {
        match self.state {
            BusState::Active | BusState::ErrorPassive => true,
            BusState::BusOff | BusState::Down => {
                if now_ns >= self.retry_at_ns {
                    self.retry_at_ns = now_ns + self.retry_ns;
                    true
                } else {
                    false
                }
            }
        }
    }

    fn fail(&mut self, state: BusState, now_ns: u64) -> BusTransition {
        let was_failed = matches!(self.state, BusState::BusOff | BusState::Down);
        self.state = state;
        self.retry_at_ns = now_ns + self.retry_ns;
        if was_failed {
            BusTransition::None
        } else {
            self.failures += 1;
            BusTransition::Failed(state)
        }
    }

    fn recover(&mut self) -> BusTransition {
        if matches!(self.state, BusState::BusOff | BusState::Down) {
            self.state = BusState::Active;
            self.recoveries += 1;
            BusTransition::Recovered
        } else {
            self.state = BusState::Active;
            BusTransition::None
        }
    }

    /// A frame of `data_bytes` went out.
    pub fn sent(&mut self, data_bytes: usize) {
        self.counters.frames_tx += 1;
        self.window_bits += u64::from(eatr_rt_config::busload::frame_bits(data_bytes as u32));
    }

    /// The interface refused a send.
    pub fn send_failed(&mut self, error: &super::TxError, now_ns: u64) -> BusTransition {
        match error {
            super::TxError::QueueFull => {
                self.tx_queue_full += 1;
                BusTransition::None
            }
            super::TxError::Down(_) | super::TxError::Other(_) => self.fail(BusState::Down, now_ns),
        }
    }

    /// The receive side lost the interface.
    pub fn receive_failed(&mut self, now_ns: u64) -> BusTransition {
        self.fail(BusState::Down, now_ns)
    }

    /// Accounts for one received item.
    pub fn received(&mut self, decoded: &Decoded, data_bytes: usize, now_ns: u64) -> BusTransition {
        match decoded {
            Decoded::Error(error) => {
                self.counters.error_frames += 1;
                if error.is_bus_off() {
                    self.fail(BusState::BusOff, now_ns)
                } else if error.is_restarted() {
                    self.recover()
                } else if error.is_error_passive() {
                    if self.state == BusState::Active {
                        self.state = BusState::ErrorPassive;
                    }
                    BusTransition::None
                } else {
                    BusTransition::None
                }
            }
            Decoded::Invalid(_) => {
                self.counters.frames_rx += 1;
                self.counters.decode_errors += 1;
                self.window_bits +=
                    u64::from(eatr_rt_config::busload::frame_bits(data_bytes as u32));
                BusTransition::None
            }
            Decoded::Reply { .. } | Decoded::Imu { .. } | Decoded::Ignored => {
                self.counters.frames_rx += 1;
                self.window_bits +=
                    u64::from(eatr_rt_config::busload::frame_bits(data_bytes as u32));
                // A reply proves the bus carries traffic again.
                if matches!(decoded, Decoded::Reply { .. }) {
                    self.recover()
                } else {
                    BusTransition::None
                }
            }
        }
    }

    /// Closes the load window once a second; returns the counters to publish.
    pub fn counters(&mut self, now_ns: u64) -> BusCounters {
        let elapsed_ns = now_ns.saturating_sub(self.window_start_ns);
        if elapsed_ns >= 1_000_000_000 {
            let capacity_bits = f64::from(self.bitrate_bps.max(1)) * elapsed_ns as f64 / 1e9;
            self.counters.load_permille =
                (1000.0 * self.window_bits as f64 / capacity_bits).round() as u32;
            self.window_bits = 0;
            self.window_start_ns = now_ns;
        }
        self.counters.bus_state = self.state as u32;
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::frame::err_class;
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

    #[test]
    fn a_failed_bus_is_probed_each_retry_period_and_recovers_on_a_reply() {
        let layout = CanLayout::from_config(&config()).unwrap();
        let ms = 1_000_000u64;
        let mut monitor = BusMonitor::new(1_000_000, 500.0, 0);
        assert!(monitor.should_transmit(0));
        let off = Decoded::Error(BusError::bus_off());
        assert_eq!(
            monitor.received(&off, 8, 10 * ms),
            BusTransition::Failed(BusState::BusOff)
        );
        assert_eq!(monitor.counters.error_frames, 1);
        assert!(!monitor.should_transmit(20 * ms));
        assert!(
            monitor.should_transmit(510 * ms),
            "probe after the retry period"
        );
        assert!(!monitor.should_transmit(520 * ms), "one probe per period");
        let reply = layout.decode(0, &reply_frame(&layout, 0, 1, 0.0));
        assert_eq!(
            monitor.received(&reply, 6, 600 * ms),
            BusTransition::Recovered
        );
        assert_eq!(
            (monitor.state, monitor.recoveries, monitor.failures),
            (BusState::Active, 1, 1)
        );
        // A dead interface: down, then back with a restart frame.
        assert_eq!(
            monitor.send_failed(&crate::can::TxError::Down("gone".into()), 700 * ms),
            BusTransition::Failed(BusState::Down)
        );
        assert_eq!(monitor.counters(800 * ms).bus_state, BusState::Down as u32);
        let restarted = Decoded::Error(BusError {
            class: err_class::RESTARTED,
            data: [0; 8],
        });
        assert_eq!(
            monitor.received(&restarted, 8, 900 * ms),
            BusTransition::Recovered
        );
        // A full queue is counted, not a failure.
        assert_eq!(
            monitor.send_failed(&crate::can::TxError::QueueFull, 950 * ms),
            BusTransition::None
        );
        assert_eq!(monitor.tx_queue_full, 1);
    }

    #[test]
    fn bus_load_is_measured_over_one_second_windows() {
        let mut monitor = BusMonitor::new(1_000_000, 500.0, 0);
        // 12 commands and 12 replies per cycle at 200 Hz, as can0 of the default layout.
        let layout = CanLayout::from_config(&config()).unwrap();
        let reply = layout.decode(0, &reply_frame(&layout, 0, 1, 0.0));
        for _ in 0..200 * 12 {
            monitor.sent(8);
            monitor.received(&reply, 6, 0);
        }
        let counters = monitor.counters(1_000_000_000);
        // (135 + 115) bits x 2400 = 600 kbit/s.
        assert_eq!(counters.load_permille, 600);
        assert_eq!(counters.frames_tx, 2400);
    }
}
