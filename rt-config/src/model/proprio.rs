//! `[proprio]` and `[[proprio.buses]]`: the CAN bridge, its timing, its CAN ids and its buses.

use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::path::PathBuf;

use crate::validate::{Cross, Problems, MAX_BUSES};

/// How frames reach a bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BusTransport {
    /// Kernel SocketCAN on `interface`.
    Socketcan,
    /// eatr's shared-memory simulation transport (`--sim` selects it).
    Sim,
}

/// One CAN bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    /// Name joints refer to (`robot.joints[].bus`).
    pub name: String,
    /// Kernel interface, e.g. `can0`.
    pub interface: String,
    #[serde(default = "default_bitrate")]
    pub bitrate_bps: u32,
    #[serde(default = "default_transport")]
    pub transport: BusTransport,
}

fn default_bitrate() -> u32 {
    1_000_000
}
fn default_transport() -> BusTransport {
    BusTransport::Socketcan
}

/// The proprioception role (CAN bridge).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProprioConfig {
    /// Replay the proprioception of this recording (`eatrctl record`) instead of running the
    /// CAN bridge: offline debugging of the policy on a recorded run (nothing is commanded).
    /// Relative paths are relative to the config file; `--replay FILE` sets it.
    #[serde(default)]
    pub replay: Option<PathBuf>,
    /// Command/reply cycles per second on every bus, in Hz.
    #[serde(default = "default_bus_rate")]
    pub bus_rate_hz: f64,
    /// A joint whose last reply is older than this is invalid, in ms.
    #[serde(default = "default_joint_timeout")]
    pub joint_timeout_ms: f64,
    /// How long after sending a cycle's commands the bridge waits for that cycle's replies
    /// before it publishes the state without the missing ones, in ms (less than a cycle).
    #[serde(default = "default_reply_window")]
    pub reply_window_ms: f64,
    /// An executor command older than this is stale: the bridge sends the damping hold
    /// instead (the executor died or hangs), in ms.
    #[serde(default = "default_command_timeout")]
    pub command_timeout_ms: f64,
    /// After a bus-off or a dead interface, the bridge tries the bus again this often, in ms.
    #[serde(default = "default_bus_retry")]
    pub bus_retry_ms: f64,
    /// Rate of the IMU's unsolicited quaternion frames, in Hz.
    #[serde(default = "default_imu_rate")]
    pub imu_rate_hz: f64,
    /// Bus the IMU is on.
    pub imu_bus: String,
    /// CAN id of the IMU's frames.
    #[serde(default = "default_imu_id")]
    pub imu_id: u16,
    /// CAN id actuators reply on.
    #[serde(default)]
    pub feedback_id: u16,
    /// Highest acceptable estimated bus load, in percent of the bit rate.
    #[serde(default = "default_max_load")]
    pub max_bus_load_pct: f64,
    pub buses: Vec<BusConfig>,
}

fn default_bus_rate() -> f64 {
    200.0
}
fn default_joint_timeout() -> f64 {
    50.0
}
fn default_reply_window() -> f64 {
    2.0
}
fn default_command_timeout() -> f64 {
    300.0
}
fn default_bus_retry() -> f64 {
    500.0
}
fn default_imu_rate() -> f64 {
    200.0
}
fn default_imu_id() -> u16 {
    0x07A
}
fn default_max_load() -> f64 {
    80.0
}

impl ProprioConfig {
    /// Problems of `[proprio]` and its buses; `cross` adds the checks against the executor's
    /// rate and the joints' bus load, each where it has always been reported.
    pub(crate) fn validate(&self, cross: &Cross, p: &mut Problems) {
        self.validate_timing(cross, p);
        self.validate_can_ids(p);
        self.validate_buses(p);
        cross.bus_loads(p);
    }

    /// Rates and timeouts, and a reply window inside one bus cycle.
    fn validate_timing(&self, cross: &Cross, p: &mut Problems) {
        let proprio = self;
        p.rate_hz("proprio.bus_rate_hz", proprio.bus_rate_hz);
        p.duration_ms("proprio.joint_timeout_ms", proprio.joint_timeout_ms);
        p.duration_ms("proprio.reply_window_ms", proprio.reply_window_ms);
        p.duration_ms("proprio.command_timeout_ms", proprio.command_timeout_ms);
        p.duration_ms("proprio.bus_retry_ms", proprio.bus_retry_ms);
        cross.command_timeout_outlasts_command_period(p);
        let cycle_ms = 1000.0 / proprio.bus_rate_hz;
        if proprio.reply_window_ms.is_finite() && proprio.reply_window_ms >= cycle_ms {
            p.push(
                "proprio.reply_window_ms",
                format!(
                    "must be shorter than one bus cycle ({cycle_ms:.2} ms at {} Hz), got {}",
                    proprio.bus_rate_hz, proprio.reply_window_ms
                ),
            );
        }
        p.rate_hz("proprio.imu_rate_hz", proprio.imu_rate_hz);
        p.positive("proprio.max_bus_load_pct", proprio.max_bus_load_pct);
    }

    /// The feedback and IMU CAN ids: standard ids, apart from each other.
    fn validate_can_ids(&self, p: &mut Problems) {
        let proprio = self;
        if proprio.feedback_id > 0x7FF {
            p.push(
                "proprio.feedback_id",
                format!(
                    "must be a standard CAN id <= 0x7FF, got {}",
                    proprio.feedback_id
                ),
            );
        }
        if proprio.imu_id == 0 || proprio.imu_id > 0x7FF || proprio.imu_id == proprio.feedback_id {
            p.push(
                "proprio.imu_id",
                format!(
                    "must be a standard CAN id in 1..=0x7FF other than feedback_id, got {}",
                    proprio.imu_id
                ),
            );
        }
    }

    /// `[[proprio.buses]]`: at least one, within capacity, each unique and valid, and the IMU's
    /// bus among them.
    fn validate_buses(&self, p: &mut Problems) {
        let proprio = self;
        if proprio.buses.is_empty() {
            p.push("proprio.buses", "must list at least one bus");
        }
        if proprio.buses.len() > MAX_BUSES {
            p.push(
                "proprio.buses",
                format!(
                    "{} buses exceed the schema capacity MAX_BUSES = {MAX_BUSES}",
                    proprio.buses.len()
                ),
            );
        }
        let mut names = HashSet::new();
        let mut interfaces = HashSet::new();
        for (i, bus) in proprio.buses.iter().enumerate() {
            let path = format!("proprio.buses[{i}]");
            p.name(format!("{path}.name"), &bus.name);
            if !names.insert(bus.name.as_str()) {
                p.push(
                    format!("{path}.name"),
                    format!("duplicate bus {:?}", bus.name),
                );
            }
            if bus.interface.is_empty() || bus.interface.len() > 15 {
                p.push(
                    format!("{path}.interface"),
                    format!(
                        "must be a kernel interface name of 1..=15 bytes, got {:?}",
                        bus.interface
                    ),
                );
            }
            if !interfaces.insert(bus.interface.as_str()) {
                p.push(
                    format!("{path}.interface"),
                    format!("interface {:?} is used by two buses", bus.interface),
                );
            }
            if bus.bitrate_bps == 0 || bus.bitrate_bps > 1_000_000 {
                p.push(
                    format!("{path}.bitrate_bps"),
                    format!(
                        "must be in 1..=1000000 for classic CAN, got {}",
                        bus.bitrate_bps
                    ),
                );
            }
        }
        if !names.contains(proprio.imu_bus.as_str()) {
            p.push(
                "proprio.imu_bus",
                format!(
                    "unknown bus {:?}; proprio.buses has no such name",
                    proprio.imu_bus
                ),
            );
        }
    }
}
