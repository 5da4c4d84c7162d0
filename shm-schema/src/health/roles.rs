//! Each role's own health fields, typed. The scalar counters serialise by their field names
//! (the `counters` object of `eatrctl status --json`); per-joint and per-bus counters travel
//! by index and are named from the config ([`HealthNames`]) when shown: `clamp_vel.left_knee`,
//! `can1.frames_tx`, `guard_clamp.right_elbow`, `restarts.policy`.

use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;
use serde_json::{Map, Value};

use super::common::HealthNames;
use crate::{Role, MAX_BUSES, MAX_DOF};

/// Counters shown as JSON.
pub trait CountersJson {
    fn to_json(&self, names: &HealthNames) -> Map<String, Value>;
}

/// The scalar fields of `counters`, by name.
fn scalars(counters: &impl Serialize) -> Map<String, Value> {
    match serde_json::to_value(counters) {
        Ok(Value::Object(map)) => map,
        _ => Map::new(),
    }
}

/// Inserts `<prefix><name>` for every nonzero value of `values` (by the index of `names`).
fn named_nonzero(map: &mut Map<String, Value>, prefix: &str, names: &[String], values: &[u64]) {
    for (name, &value) in names.iter().zip(values) {
        if value > 0 {
            map.insert(format!("{prefix}{name}"), Value::from(value));
        }
    }
}

/// The executor's counters (`eatr-executor`'s core and the shell's).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("eatr::ExecutorCounters")]
pub struct ExecutorCounters {
    pub buffer_depth_ticks: u64,
    pub chunks_accepted: u64,
    pub chunks_stale_epoch: u64,
    pub chunks_invalid: u64,
    pub chunks_too_late: u64,
    pub chunks_too_soon: u64,
    /// Rows dropped from accepted chunks because their ticks had passed or were committed.
    pub rows_skipped: u64,
    pub safety_trips: u64,
    pub mode_changes: u64,
    /// Re-anchors at the measured pose after a gap in the commands.
    pub gap_reanchors: u64,
    /// Times the bridge was seen holding the robot in damping while the executor commanded.
    pub bridge_holds: u64,
    /// Times SAFE was latched because it was left on its own too often
    /// (`executor.max_safe_recoveries`); the executor's `detail` says why while it holds.
    pub safe_latches: u64,
    pub command_send_failures: u64,
    pub control_requests: u64,
    pub instruction_id: u64,
    pub log_records_dropped: u64,
    /// Clamps of the safety chain, every joint: position, velocity, acceleration.
    pub clamps_pos: u64,
    pub clamps_vel: u64,
    pub clamps_acc: u64,
    /// Per joint (robot order): position, velocity, acceleration clamps.
    #[serde(skip)]
    pub clamps_by_joint: [[u64; 3]; MAX_DOF],
}

impl CountersJson for ExecutorCounters {
    fn to_json(&self, names: &HealthNames) -> Map<String, Value> {
        let mut map = scalars(self);
        for (kind, label) in ["pos", "vel", "acc"].iter().enumerate() {
            let values: Vec<u64> = self.clamps_by_joint.iter().map(|c| c[kind]).collect();
            named_nonzero(&mut map, &format!("clamp_{label}."), &names.joints, &values);
        }
        map
    }
}

/// One bus of the CAN bridge.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("eatr::BusHealth")]
pub struct BusHealth {
    pub frames_tx: u64,
    pub frames_rx: u64,
    pub error_frames: u64,
    pub decode_errors: u64,
    pub reply_timeouts: u64,
    pub load_permille: u64,
    /// 0 = error-active, 1 = error-passive, 2 = bus-off, 3 = down.
    pub bus_state: u64,
    pub recoveries: u64,
    pub tx_queue_full: u64,
}

/// The proprio role's counters: the CAN bridge's, or the replay's (`replaying`).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("eatr::ProprioCounters")]
pub struct ProprioCounters {
    /// 1: the role replays a recording; only the replay's counters apply.
    #[serde(skip)]
    pub replaying: u64,
    pub states_published: u64,
    pub commands_received: u64,
    pub commands_wrong_dof: u64,
    /// Cycles that sent the damping hold because no fresh command was there.
    pub hold_cycles: u64,
    pub out_of_range_fields: u64,
    pub non_finite_holds: u64,
    /// E-stop alarms taken, and cycles damped by one before the executor took over.
    pub estop_alarms: u64,
    pub estop_hold_cycles: u64,
    /// Executor targets the bridge's guard had to clamp (the executor broke its invariant).
    pub guard_clamps: u64,
    pub guard_refused: u64,
    pub rx_queue_overflow: u64,
    pub valid_joints: u64,
    pub cycle_cost_us_p50: u64,
    pub cycle_cost_us_p99: u64,
    pub transmit_us_p50: u64,
    pub transmit_us_p99: u64,
    pub reply_latency_us_p50: u64,
    pub reply_latency_us_p99: u64,
    #[serde(skip)]
    pub guard_clamps_by_joint: [u64; MAX_DOF],
    #[serde(skip)]
    pub buses: [BusHealth; MAX_BUSES],
    /// Replay: states sent, skipped because late, send failures, laps.
    #[serde(skip)]
    pub states_sent: u64,
    #[serde(skip)]
    pub states_skipped_late: u64,
    #[serde(skip)]
    pub send_failures: u64,
    #[serde(skip)]
    pub laps: u64,
}

impl CountersJson for ProprioCounters {
    fn to_json(&self, names: &HealthNames) -> Map<String, Value> {
        if self.replaying != 0 {
            let mut map = Map::new();
            for (key, value) in [
                ("states_sent", self.states_sent),
                ("states_skipped_late", self.states_skipped_late),
                ("send_failures", self.send_failures),
                ("laps", self.laps),
            ] {
                map.insert(key.into(), Value::from(value));
            }
            return map;
        }
        let mut map = scalars(self);
        named_nonzero(
            &mut map,
            "guard_clamp.",
            &names.joints,
            &self.guard_clamps_by_joint,
        );
        for (name, bus) in names.buses.iter().zip(&self.buses) {
            for (key, value) in scalars(bus) {
                map.insert(format!("{name}.{key}"), value);
            }
        }
        map
    }
}

/// Observations the policy refused, by reason (`eatr_policy::gate::Refusal`).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("eatr::PolicyCounters")]
pub struct PolicyCounters {
    pub chunks: u64,
    pub refused_no_executor_state: u64,
    pub refused_no_state: u64,
    pub refused_no_frame: u64,
    pub refused_stale_state: u64,
    pub refused_stale_frame: u64,
    pub refused_frame_state_skew: u64,
    /// 1: the network runs (the next two apply).
    #[serde(skip)]
    pub model: u64,
    #[serde(skip)]
    pub instruction_changes: u64,
    #[serde(skip)]
    pub inference_errors: u64,
}

impl CountersJson for PolicyCounters {
    fn to_json(&self, _names: &HealthNames) -> Map<String, Value> {
        let mut map = scalars(self);
        if self.model != 0 {
            map.insert(
                "instruction_changes".into(),
                Value::from(self.instruction_changes),
            );
            map.insert(
                "inference_errors".into(),
                Value::from(self.inference_errors),
            );
        }
        map
    }
}

/// Which stereo source capture runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum CaptureSourceKind {
    Sim = 0,
    V4l2 = 1,
    Replay = 2,
}

/// Capture's counters: the loop's, and those of its source (`source`).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("eatr::CaptureCounters")]
pub struct CaptureCounters {
    /// [`CaptureSourceKind`] as `u64`.
    #[serde(skip)]
    pub source: u64,
    pub frames_sent: u64,
    pub send_failures: u64,
    /// Sim: whether the occluder is in view now.
    #[serde(skip)]
    pub occluded: u64,
    /// V4L2: frames lost by the devices, duplicates, stale, unpaired; decode errors (also
    /// replay); outages (the device went away).
    #[serde(skip)]
    pub frames_dropped: u64,
    #[serde(skip)]
    pub frames_duplicate: u64,
    #[serde(skip)]
    pub frames_stale: u64,
    #[serde(skip)]
    pub pairing_failures: u64,
    #[serde(skip)]
    pub decode_errors: u64,
    #[serde(skip)]
    pub outages: u64,
    /// Replay: pairs skipped because late, laps.
    #[serde(skip)]
    pub frames_skipped_late: u64,
    #[serde(skip)]
    pub laps: u64,
}

impl CountersJson for CaptureCounters {
    fn to_json(&self, _names: &HealthNames) -> Map<String, Value> {
        let mut map = scalars(self);
        let fields: &[(&str, u64)] = match self.source {
            0 => &[("occluded", self.occluded)],
            1 => &[
                ("frames_dropped", self.frames_dropped),
                ("frames_duplicate", self.frames_duplicate),
                ("frames_stale", self.frames_stale),
                ("pairing_failures", self.pairing_failures),
                ("decode_errors", self.decode_errors),
                ("outages", self.outages),
            ],
            _ => &[
                ("frames_skipped_late", self.frames_skipped_late),
                ("decode_errors", self.decode_errors),
                ("laps", self.laps),
            ],
        };
        for &(key, value) in fields {
            map.insert(key.into(), Value::from(value));
        }
        map
    }
}

/// The simulated robot's counters.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("eatr::SimrobotCounters")]
pub struct SimrobotCounters {
    pub commands: u64,
    pub special_frames: u64,
    pub replies: u64,
    pub replies_dropped: u64,
    pub replies_corrupted: u64,
    pub frames_undecodable: u64,
    pub imu_frames: u64,
    pub imu_send_errors: u64,
    pub fault_requests: u64,
}

impl CountersJson for SimrobotCounters {
    fn to_json(&self, _names: &HealthNames) -> Map<String, Value> {
        scalars(self)
    }
}

/// The task sequencer's counters.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("eatr::TaskCounters")]
pub struct TaskCounters {
    pub subtask: u64,
    pub switches: u64,
    pub progress_requests: u64,
    pub progress_refused: u64,
    pub instruction_requests: u64,
    pub instruction_refusals: u64,
    pub receive_errors: u64,
}

impl CountersJson for TaskCounters {
    fn to_json(&self, _names: &HealthNames) -> Map<String, Value> {
        scalars(self)
    }
}

/// The remote link's counters (`eatrd remote`): what crossed the link, what was lost or
/// refused, the peer's clock and the link's state.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("eatr::RemoteCounters")]
pub struct RemoteCounters {
    /// 1 while the peer answers pings within `remote.peer_timeout_ms`.
    pub peer_up: u64,
    /// Times the peer went silent (the link was lost or the peer stopped).
    pub link_losses: u64,
    /// Times the peer answered again after being silent.
    pub reconnects: u64,
    /// Times the peer's samples started again from seq 1 (a restarted role or host).
    pub peer_restarts: u64,
    pub messages_sent: u64,
    pub messages_received: u64,
    pub bytes_sent: u64,
    pub bytes_received: u64,
    /// Bytes sent and received over the last second.
    pub bytes_sent_per_s: u64,
    pub bytes_received_per_s: u64,
    /// Robot side: stereo pairs sent, and their bytes on the wire (envelope and both encoded
    /// views): `stereo_bytes_sent / stereo_sent` is what one pair costs at `remote.views` and
    /// `remote.jpeg_quality`.
    pub stereo_sent: u64,
    pub stereo_bytes_sent: u64,
    /// Samples the peer sent that never arrived (sequence gaps).
    pub messages_lost: u64,
    /// Messages older than one already republished (reordered, duplicated): dropped.
    pub messages_stale: u64,
    /// Messages refused as malformed (the log names the first of each burst).
    pub decode_errors: u64,
    /// Sends the link refused (congestion: the newest frame replaces a waiting one).
    pub send_errors: u64,
    /// Stereo pairs the policy host never acknowledged within 1 s (the next was sent anyway).
    pub frame_ack_timeouts: u64,
    /// TLS handshakes this host's listener refused (a certificate no configured authority
    /// signed, none, the wrong name).
    pub peers_refused: u64,
    /// Received samples not republished because the peer's clock is not known yet.
    pub held_for_clock: u64,
    pub pings_sent: u64,
    pub pongs_received: u64,
    /// Round trips refused by the clock estimator (impossible stamps).
    pub clock_rejected: u64,
    /// The newest round-trip time, in µs.
    pub rtt_us: u64,
    /// The round-trip time of the trip the clock offset comes from, in µs.
    pub rtt_min_us: u64,
    /// Peer clock minus this host's clock, in µs (0 until known).
    pub clock_offset_us: i64,
    /// Robot side: from the policy's observation (its `t_obs_ns`, in this host's clock) to the
    /// chunk in this host's shared memory, µs, since the role started (0 before a chunk): a
    /// local policy's `latency_ms` plus the way back.
    pub obs_to_chunk_us_p50: u64,
    pub obs_to_chunk_us_p99: u64,
}

impl CountersJson for RemoteCounters {
    fn to_json(&self, _names: &HealthNames) -> Map<String, Value> {
        scalars(self)
    }
}

/// Roles a supervisor can run, by their wire value (index = `Role as u32`).
pub const ROLE_SLOTS: usize = 9;

/// The supervisor's restarts per role it runs.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("eatr::SupervisorCounters")]
pub struct SupervisorCounters {
    /// Bit `Role as u32` set: the supervisor runs that role.
    #[serde(skip)]
    pub running_mask: u64,
    #[serde(skip)]
    pub restarts: [u64; ROLE_SLOTS],
}

impl CountersJson for SupervisorCounters {
    fn to_json(&self, _names: &HealthNames) -> Map<String, Value> {
        let mut map = Map::new();
        for &role in Role::ALL {
            let slot = u32::from(role) as usize;
            if slot < ROLE_SLOTS && self.running_mask & (1 << slot) != 0 {
                map.insert(
                    format!("restarts.{}", role.as_str()),
                    Value::from(self.restarts[slot]),
                );
            }
        }
        map
    }
}
