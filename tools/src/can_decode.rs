//! `eatrctl can-decode [--config F] [--iface vcan0=can0,...] [FILE|-]`: decodes `candump -L`
//! lines (`(T) IFACE ID#HEX`) with eatr's MIT-mode codec and the config's bus layout, one JSON
//! object per line. A line that cannot be decoded gives `{"kind": "error", "line": N,
//! "error": ".."}` and decoding goes on.
//!
//! A frame is a reply when it arrives on `proprio.feedback_id` with 6 data bytes (motor id in
//! byte 0); an 8-byte frame on a joint's `motor_id` is a command (or a special frame); an
//! 8-byte frame on `proprio.imu_id` of the IMU's bus is the IMU.

use eatr_drivers::can::{ActuatorRanges, ImuFrame, MitCommand, MitReply, SpecialFrame};
use eatr_rt_config::Config;
use serde_json::{json, Value};
use std::collections::HashMap;

/// The config's view of the buses.
pub struct Decoder {
    /// Log interface name → bus name.
    interfaces: HashMap<String, String>,
    /// (bus, motor id) → (joint name, ranges).
    joints: HashMap<(String, u16), (String, ActuatorRanges)>,
    feedback_id: u16,
    imu: (String, u16),
}

impl Decoder {
    /// `overrides` maps log interface names to bus names (`vcan0=can0`), replacing the
    /// config's interface names for those interfaces.
    pub fn new(config: &Config, overrides: &[(String, String)]) -> Result<Self, String> {
        let mut interfaces: HashMap<String, String> = config
            .proprio
            .buses
            .iter()
            .map(|b| (b.interface.clone(), b.name.clone()))
            .collect();
        for (iface, bus) in overrides {
            if !config.proprio.buses.iter().any(|b| &b.name == bus) {
                return Err(format!(
                    "--iface {iface}={bus}: the config has no bus {bus:?}"
                ));
            }
            interfaces.insert(iface.clone(), bus.clone());
        }
        let models: HashMap<&str, ActuatorRanges> = config
            .robot
            .actuator_models
            .iter()
            .map(|m| (m.name.as_str(), ActuatorRanges::from(m)))
            .collect();
        let joints = config
            .robot
            .joints
            .iter()
            .map(|j| {
                (
                    (j.bus.clone(), j.motor_id),
                    (j.name.clone(), models[j.actuator.as_str()]),
                )
            })
            .collect();
        Ok(Self {
            interfaces,
            joints,
            feedback_id: config.proprio.feedback_id,
            imu: (config.proprio.imu_bus.clone(), config.proprio.imu_id),
        })
    }

    /// Decodes line `number` (1-based) of a log.
    pub fn line(&self, number: usize, line: &str) -> Value {
        self.decode(line)
            .unwrap_or_else(|error| json!({"kind": "error", "line": number, "error": error}))
    }

    fn decode(&self, line: &str) -> Result<Value, String> {
        let mut parts = line.split_whitespace();
        let (Some(stamp), Some(iface), Some(frame), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return Err(format!("expected `(T) IFACE ID#HEX`, got {line:?}"));
        };
        let t: f64 = stamp
            .strip_prefix('(')
            .and_then(|s| s.strip_suffix(')'))
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| format!("bad timestamp {stamp:?}"))?;
        let bus = self.interfaces.get(iface).ok_or_else(|| {
            format!("interface {iface:?} is not a configured bus; map it with --iface {iface}=BUS")
        })?;
        let (id_hex, data_hex) = frame
            .split_once('#')
            .ok_or_else(|| format!("frame {frame:?} has no '#'"))?;
        if data_hex.starts_with('R') {
            return Err("remote frames carry no data".into());
        }
        if id_hex.len() > 3 {
            return Err(format!("extended id {id_hex} is not used by eatr"));
        }
        let id = u16::from_str_radix(id_hex, 16).map_err(|_| format!("bad CAN id {id_hex:?}"))?;
        if data_hex.len() % 2 != 0 || data_hex.len() > 16 {
            return Err(format!("bad data {data_hex:?}"));
        }
        let data: Vec<u8> = (0..data_hex.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&data_hex[i..i + 2], 16))
            .collect::<Result<_, _>>()
            .map_err(|_| format!("bad data {data_hex:?}"))?;

        if id == self.feedback_id && data.len() == 6 {
            let motor = MitReply::motor_id(&data).map_err(|e| e.to_string())?;
            let (joint, ranges) = self
                .joints
                .get(&(bus.clone(), u16::from(motor)))
                .ok_or_else(|| {
                    format!("reply from motor {motor} on bus {bus}, which the config does not have")
                })?;
            let reply = MitReply::decode(&data, ranges).map_err(|e| e.to_string())?;
            return Ok(
                json!({"t": t, "bus": bus, "id": motor, "kind": "joint_reply", "joint": joint,
                "q": reply.q_rad, "dq": reply.dq_rad_s, "tau": reply.tau_nm}),
            );
        }
        if (bus, id) == (&self.imu.0, self.imu.1) {
            let imu = ImuFrame::decode(&data).map_err(|e| e.to_string())?;
            return Ok(json!({"t": t, "bus": bus, "id": id, "kind": "imu", "quat": imu.quat_wxyz}));
        }
        let (joint, ranges) = self.joints.get(&(bus.clone(), id)).ok_or_else(|| {
            if id == self.feedback_id {
                format!(
                    "a reply on the feedback id {id:#x} needs 6 data bytes, this one has {}",
                    data.len()
                )
            } else {
                format!("CAN id {id:#x} on bus {bus} is no joint, IMU or feedback id of the config")
            }
        })?;
        if let Some(special) = SpecialFrame::decode(&data) {
            return Ok(
                json!({"t": t, "bus": bus, "id": id, "kind": "special", "joint": joint, "op": special.as_str()}),
            );
        }
        let cmd = MitCommand::decode(&data, ranges).map_err(|e| e.to_string())?;
        Ok(
            json!({"t": t, "bus": bus, "id": id, "kind": "joint_command", "joint": joint,
            "q": cmd.q_rad, "dq": cmd.dq_rad_s, "kp": cmd.kp, "kd": cmd.kd, "tau": cmd.tau_nm}),
        )
    }
}

/// Parses `vcan0=can0,vcan1=can1`.
pub fn parse_overrides(text: &str) -> Result<Vec<(String, String)>, String> {
    text.split(',')
        .filter(|s| !s.is_empty())
        .map(|pair| {
            pair.split_once('=')
                .map(|(a, b)| (a.to_string(), b.to_string()))
                .ok_or_else(|| format!("--iface: {pair:?} is not IFACE=BUS"))
        })
        .collect()
}
