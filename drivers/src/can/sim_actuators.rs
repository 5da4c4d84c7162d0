//! The simulated robot's actuators and IMU as CAN devices (the `simrobot` role's logic, free of
//! I/O): each motor answers MIT-mode frames from the joint dynamics of [`crate::sim::SimRobot`],
//! honours enter/exit/zero, and misbehaves on request ([`FaultSettings`]).
//!
//! A motor starts in rest (unpowered, coasting) and tracks commands only after *enter*; *exit*
//! returns it to rest; *zero* makes its current position read 0 from then on. Like a real
//! actuator it answers every frame addressed to it, special frames included.

use eatr_rt_config::Config;

use super::bridge::CanLayout;
use super::frame::{BusError, CanFrame};
use super::mit::{ImuFrame, MitCommand, MitReply, SpecialFrame};
use crate::sim::{ActuatorCommand, JointPhysics, SimRobot};

/// Faults the simulated robot injects (all off by default).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultSettings {
    /// Probability that a motor does not answer a frame, 0..=1.
    pub drop_rate: f64,
    /// Probability that an answer is corrupted (wrong length or unknown motor id), 0..=1.
    pub corrupt_rate: f64,
    /// Bit j set: joint j's motor is dead (no answer, no torque).
    pub dead_joints: u64,
    /// Per bus: bus-off until this time (ns, `CLOCK_MONOTONIC`); 0 = no bus-off.
    pub bus_off_until_ns: Vec<u64>,
}

impl FaultSettings {
    /// One line for the log and the fault service's answer.
    pub fn describe(&self, config: &Config, now_ns: u64) -> String {
        let dead: Vec<&str> = config
            .robot
            .joints
            .iter()
            .enumerate()
            .filter(|(j, _)| self.dead_joints & (1 << j) != 0)
            .map(|(_, joint)| joint.name.as_str())
            .collect();
        let off: Vec<String> = self
            .bus_off_until_ns
            .iter()
            .enumerate()
            .filter(|(_, &until)| until > now_ns)
            .map(|(b, &until)| {
                format!(
                    "{} for {} ms",
                    config.proprio.buses[b].name,
                    (until - now_ns) / 1_000_000
                )
            })
            .collect();
        format!(
            "drop={} corrupt={} dead=[{}] bus_off=[{}]",
            self.drop_rate,
            self.corrupt_rate,
            dead.join(","),
            off.join(",")
        )
    }
}

/// Why a fault request was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("fault spec {spec:?}: {reason}")]
pub struct FaultSpecError {
    pub spec: String,
    pub reason: String,
}

/// Applies a fault request to `faults`. The request is space-separated words: `clear` (every
/// fault off), `drop=P`, `corrupt=P` (probabilities 0..=1), `dead=JOINT`, `alive=JOINT`,
/// `bus_off=BUS:MS` (bus-off for MS milliseconds, then a restart). Words apply in order; an
/// invalid word refuses the whole request and changes nothing.
pub fn apply_fault_spec(
    spec: &str,
    config: &Config,
    faults: &mut FaultSettings,
    now_ns: u64,
) -> Result<(), FaultSpecError> {
    let err = |reason: String| FaultSpecError {
        spec: spec.to_string(),
        reason,
    };
    let mut next = faults.clone();
    next.bus_off_until_ns.resize(config.proprio.buses.len(), 0);
    if spec.split_whitespace().next().is_none() {
        return Err(err("empty request; see `eatrctl sim-fault --help`".into()));
    }
    let joint = |name: &str| {
        config
            .robot
            .joints
            .iter()
            .position(|j| j.name == name)
            .ok_or_else(|| err(format!("no joint named {name:?} in the config")))
    };
    let probability = |key: &str, value: &str| {
        value
            .parse::<f64>()
            .ok()
            .filter(|p| (0.0..=1.0).contains(p))
            .ok_or_else(|| {
                err(format!(
                    "{key} must be a probability in 0..=1, got {value:?}"
                ))
            })
    };
    for word in spec.split_whitespace() {
        if word == "clear" {
            next = FaultSettings {
                bus_off_until_ns: vec![0; config.proprio.buses.len()],
                ..FaultSettings::default()
            };
            continue;
        }
        let Some((key, value)) = word.split_once('=') else {
            return Err(err(format!("{word:?} is not KEY=VALUE or `clear`")));
        };
        match key {
            "drop" => next.drop_rate = probability(key, value)?,
            "corrupt" => next.corrupt_rate = probability(key, value)?,
            "dead" => next.dead_joints |= 1 << joint(value)?,
            "alive" => next.dead_joints &= !(1 << joint(value)?),
            "bus_off" => {
                let (bus, ms) = value
                    .split_once(':')
                    .ok_or_else(|| err(format!("bus_off wants BUS:MS, got {value:?}")))?;
                let index = config
                    .proprio
                    .buses
                    .iter()
                    .position(|b| b.name == bus)
                    .ok_or_else(|| err(format!("no bus named {bus:?} in the config")))?;
                let ms: u64 = ms
                    .parse()
                    .map_err(|_| err(format!("bus_off duration {ms:?} is not whole ms")))?;
                next.bus_off_until_ns[index] = now_ns + ms * 1_000_000;
            }
            other => {
                return Err(err(format!(
                    "unknown key {other:?} (drop, corrupt, dead, alive, bus_off, clear)"
                )))
            }
        }
    }
    *faults = next;
    Ok(())
}

#[derive(Debug, Clone, Copy, Default)]
struct Motor {
    enabled: bool,
    zero_offset_rad: f64,
    command: Option<ActuatorCommand>,
}

/// Counters of what the simulated devices did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeviceCounters {
    pub commands: u64,
    pub specials: u64,
    pub replies: u64,
    pub dropped: u64,
    pub corrupted: u64,
    pub undecodable: u64,
}

/// Every simulated actuator and the IMU, on the joints of physics `P`.
pub struct SimActuators<P: JointPhysics = SimRobot> {
    layout: CanLayout,
    robot: P,
    motors: Vec<Motor>,
    pub faults: FaultSettings,
    /// Per bus: whether the bus-off state has been announced.
    announced_off: Vec<bool>,
    rng: u64,
    pub counters: DeviceCounters,
}

impl SimActuators<SimRobot> {
    /// The actuators on the first-order joints of `config`.
    pub fn new(config: &Config, layout: CanLayout) -> Self {
        Self::with_physics(config, layout, SimRobot::new(config))
    }
}

impl<P: JointPhysics> SimActuators<P> {
    /// The actuators on the joints of `physics` (config order, `layout.dof` of them).
    pub fn with_physics(config: &Config, layout: CanLayout, physics: P) -> Self {
        let buses = layout.buses.len();
        Self {
            motors: vec![Motor::default(); layout.dof],
            robot: physics,
            layout,
            faults: FaultSettings {
                bus_off_until_ns: vec![0; buses],
                ..FaultSettings::default()
            },
            announced_off: vec![false; buses],
            rng: config.simrobot.seed.wrapping_mul(0x2545_F491_4F6C_DD1D) | 1,
            counters: DeviceCounters::default(),
        }
    }

    pub fn layout(&self) -> &CanLayout {
        &self.layout
    }

    /// The physics the actuators move.
    pub fn robot(&self) -> &P {
        &self.robot
    }

    fn chance(&mut self, p: f64) -> bool {
        if p <= 0.0 {
            return false;
        }
        self.rng ^= self.rng << 13;
        self.rng ^= self.rng >> 7;
        self.rng ^= self.rng << 17;
        ((self.rng >> 11) as f64 / (1u64 << 53) as f64) < p
    }

    /// Whether `bus` is bus-off at `now_ns`.
    pub fn bus_off(&self, bus: usize, now_ns: u64) -> bool {
        self.faults
            .bus_off_until_ns
            .get(bus)
            .is_some_and(|&until| until > now_ns)
    }

    /// The error frame `bus` must report now, if its bus-off state changed: bus-off when a
    /// bus-off fault starts, restarted when it ends.
    pub fn bus_error_due(&mut self, bus: usize, now_ns: u64) -> Option<BusError> {
        let off = self.bus_off(bus, now_ns);
        if off != self.announced_off[bus] {
            self.announced_off[bus] = off;
            Some(if off {
                BusError::bus_off()
            } else {
                BusError::restarted()
            })
        } else {
            None
        }
    }

    /// The answer of the motors on `bus` to `frame` (a command or special frame addressed by
    /// motor id), or `None` when nobody answers.
    pub fn on_frame(&mut self, bus: usize, frame: &CanFrame, now_ns: u64) -> Option<CanFrame> {
        if self.bus_off(bus, now_ns) {
            return None;
        }
        let motor_id = u8::try_from(frame.id()).ok()?;
        let slot = self.layout.buses[bus].slot(motor_id)?.clone();
        let j = slot.joint_index;
        if self.faults.dead_joints & (1 << j) != 0 {
            self.motors[j].command = None;
            return None;
        }
        let motor = &mut self.motors[j];
        if let Some(op) = SpecialFrame::decode(frame.data()) {
            self.counters.specials += 1;
            match op {
                SpecialFrame::Enter => motor.enabled = true,
                SpecialFrame::Exit => {
                    motor.enabled = false;
                    motor.command = None;
                }
                SpecialFrame::Zero => motor.zero_offset_rad = self.robot.joint(j).0,
            }
        } else {
            match MitCommand::decode(frame.data(), &slot.ranges) {
                Ok(cmd) => {
                    self.counters.commands += 1;
                    if motor.enabled {
                        motor.command = Some(ActuatorCommand {
                            q_rad: cmd.q_rad + motor.zero_offset_rad,
                            dq_rad_s: cmd.dq_rad_s,
                            kp_nm_per_rad: cmd.kp,
                            kd_nm_s_per_rad: cmd.kd,
                            tau_ff_nm: cmd.tau_nm,
                        });
                    }
                }
                Err(_) => {
                    // A real motor ignores a frame it cannot parse.
                    self.counters.undecodable += 1;
                    return None;
                }
            }
        }
        if self.chance(self.faults.drop_rate) {
            self.counters.dropped += 1;
            return None;
        }
        let offset = self.motors[j].zero_offset_rad;
        let (q, dq, tau) = self.robot.joint(j);
        let reply = MitReply {
            motor_id,
            q_rad: q - offset,
            dq_rad_s: dq,
            tau_nm: tau,
        }
        .encode(&slot.ranges);
        let feedback_id = self.layout.feedback_id;
        if self.chance(self.faults.corrupt_rate) {
            self.counters.corrupted += 1;
            // Alternate between the two corruptions a bridge can detect.
            return Some(if self.rng & 1 == 0 {
                CanFrame::new(feedback_id, &reply[..3]).expect("3 bytes")
            } else {
                let mut wrong = reply;
                wrong[0] = 0xEE;
                CanFrame::new(feedback_id, &wrong).expect("6 bytes")
            });
        }
        self.counters.replies += 1;
        Some(CanFrame::new(feedback_id, &reply).expect("6 bytes"))
    }

    /// Advances the physics by `dt_s`: enabled, live motors track their last command; the
    /// others coast.
    pub fn step(&mut self, dt_s: f64) {
        let motors = &self.motors;
        let dead = self.faults.dead_joints;
        self.robot.step(dt_s, &mut |j| {
            let m = &motors[j];
            if dead & (1 << j) != 0 || !m.enabled {
                None
            } else {
                m.command
            }
        });
    }

    /// The IMU's frame now, or `None` while the IMU's bus is bus-off.
    pub fn imu_frame(&self, now_ns: u64) -> Option<CanFrame> {
        if self.bus_off(self.layout.imu_bus, now_ns) {
            return None;
        }
        let quat = self.robot.base_quat_wxyz();
        Some(
            CanFrame::new(self.layout.imu_id, &ImuFrame { quat_wxyz: quat }.encode())
                .expect("8 bytes"),
        )
    }

    /// Whether joint `j`'s motor is enabled (entered motor mode).
    pub fn enabled(&self, j: usize) -> bool {
        self.motors[j].enabled
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn devices() -> (Config, SimActuators) {
        let config = Config::load(None).expect("built-in config");
        let layout = CanLayout::from_config(&config).unwrap();
        let devices = SimActuators::new(&config, layout);
        (config, devices)
    }

    fn command(devices: &SimActuators, motor_id: u8, q_rad: f64, kp: f64) -> CanFrame {
        let slot = devices.layout().buses[0].slot(motor_id).unwrap();
        let data = MitCommand {
            q_rad,
            dq_rad_s: 0.0,
            kp,
            kd: 2.0,
            tau_nm: 0.0,
        }
        .encode(&slot.ranges);
        CanFrame::new(u16::from(motor_id), &data).unwrap()
    }

    fn enter(motor_id: u8) -> CanFrame {
        CanFrame::new(u16::from(motor_id), &SpecialFrame::Enter.encode()).unwrap()
    }

    fn reply_q(devices: &SimActuators, reply: &CanFrame) -> f64 {
        let slot = devices.layout().buses[0].slot(reply.data()[0]).unwrap();
        MitReply::decode(reply.data(), &slot.ranges).unwrap().q_rad
    }

    #[test]
    fn motors_track_only_after_enter_and_answer_every_frame() {
        let (config, mut devices) = devices();
        let home = config.robot.joints[3].home_rad;
        let start = devices.robot().joint(3).0;
        // Before enter: answered, not obeyed.
        let reply = devices
            .on_frame(0, &command(&devices, 4, home + 0.3, 200.0), 0)
            .unwrap();
        assert_eq!(reply.id(), 0x000);
        assert_eq!(reply.data()[0], 4);
        for _ in 0..400 {
            devices.step(1.0 / 400.0);
        }
        assert!(
            (devices.robot().joint(3).0 - start).abs() < 1e-6,
            "rest: no motion"
        );
        assert!(
            devices.on_frame(0, &enter(4), 0).is_some(),
            "special frames are answered"
        );
        assert!(devices.enabled(3));
        devices.on_frame(0, &command(&devices, 4, home + 0.3, 200.0), 0);
        for _ in 0..400 {
            devices.step(1.0 / 400.0);
        }
        let reply = devices
            .on_frame(0, &command(&devices, 4, home + 0.3, 200.0), 0)
            .unwrap();
        assert!((reply_q(&devices, &reply) - (home + 0.3)).abs() < 5e-3);
        // Exit: rest again, the joint coasts.
        let exit = CanFrame::new(4, &SpecialFrame::Exit.encode()).unwrap();
        devices.on_frame(0, &exit, 0);
        assert!(!devices.enabled(3));
        // A frame for a motor on another bus, or no motor, gets no answer.
        assert!(devices
            .on_frame(0, &command(&devices, 4, 0.0, 0.0).with_id(13), 0)
            .is_none());
    }

    #[test]
    fn zero_makes_the_current_position_read_zero() {
        let (_, mut devices) = devices();
        let zero = CanFrame::new(1, &SpecialFrame::Zero.encode()).unwrap();
        let reply = devices.on_frame(0, &zero, 0).unwrap();
        assert!(reply_q(&devices, &reply).abs() < 2e-4);
        let physical = devices.robot().joint(0).0;
        assert!(
            physical.abs() > 0.01,
            "the joint did not move, only its zero did"
        );
    }

    #[test]
    fn faults_kill_drop_corrupt_and_take_buses_off() {
        let (config, mut devices) = devices();
        let mut faults = devices.faults.clone();
        apply_fault_spec("dead=left_knee", &config, &mut faults, 0).unwrap();
        devices.faults = faults.clone();
        assert!(
            devices.on_frame(0, &enter(4), 0).is_none(),
            "a dead motor is silent"
        );
        assert!(devices.on_frame(0, &enter(5), 0).is_some());

        apply_fault_spec("clear corrupt=1", &config, &mut faults, 0).unwrap();
        devices.faults = faults.clone();
        let layout = devices.layout().clone();
        for _ in 0..20 {
            let reply = devices.on_frame(0, &enter(1), 0).unwrap();
            let decoded = layout.decode(0, &crate::can::BusItem::Frame(reply));
            assert!(
                matches!(decoded, crate::can::Decoded::Invalid(_)),
                "{decoded:?}"
            );
        }
        assert_eq!(devices.counters.corrupted, 20);

        apply_fault_spec("clear drop=1", &config, &mut faults, 0).unwrap();
        devices.faults = faults.clone();
        assert!(devices.on_frame(0, &enter(1), 0).is_none());

        let ms = 1_000_000;
        apply_fault_spec("clear bus_off=can1:100", &config, &mut faults, 0).unwrap();
        devices.faults = faults;
        assert_eq!(devices.bus_error_due(1, ms), Some(BusError::bus_off()));
        assert_eq!(devices.bus_error_due(1, 2 * ms), None, "announced once");
        assert!(devices.on_frame(1, &enter(1), 50 * ms).is_none());
        assert!(
            devices.on_frame(0, &enter(1), 50 * ms).is_some(),
            "other buses go on"
        );
        assert_eq!(
            devices.bus_error_due(1, 101 * ms),
            Some(BusError::restarted())
        );
        assert!(devices.on_frame(1, &enter(1), 101 * ms).is_some());
    }

    #[test]
    fn bad_fault_requests_change_nothing_and_say_why() {
        let (config, devices) = devices();
        let mut faults = devices.faults.clone();
        let before = faults.clone();
        for (spec, why) in [
            ("drop=0.5 dead=elbow", "no joint named \"elbow\""),
            ("drop=2", "drop must be a probability"),
            ("bus_off=can9:10", "no bus named \"can9\""),
            ("bus_off=can1", "bus_off wants BUS:MS"),
            ("explode=1", "unknown key \"explode\""),
            ("", "empty request"),
        ] {
            let e = apply_fault_spec(spec, &config, &mut faults, 0).unwrap_err();
            assert!(e.to_string().contains(why), "{spec:?}: {e}");
            assert_eq!(faults, before, "{spec:?} changed the faults");
        }
    }
}
