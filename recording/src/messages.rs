//! The JSON messages of a recording, one struct per channel, with their JSON schemas.
//!
//! Each struct converts from its shared-memory payload (`from_payload`) and, where a replay
//! needs it, back into one (`fill`). Arrays hold only the used joints or rows.

use base64::Engine as _;
use eatr_shm_schema::{
    read_name, ActionChunk, ExecutorState, JointCommand, Mode, ProprioState, StereoFrame,
    TaskInstruction, TaskPhase, TaskState, MAX_DOF,
};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

fn used<T: Copy>(values: &[T], n: u32) -> Vec<T> {
    values[..(n as usize).min(values.len())].to_vec()
}

fn number_array(description: &str) -> Value {
    json!({"type": "array", "items": {"type": "number"}, "description": description})
}

/// `foxglove.CompressedImage`, the schema Foxglove's image panel reads.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CompressedImage {
    pub timestamp: Timestamp,
    pub frame_id: String,
    /// PNG bytes, base64 (JSON has no bytes).
    pub data: String,
    pub format: String,
}

/// Seconds and nanoseconds of wall-clock time.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Timestamp {
    pub sec: u64,
    pub nsec: u32,
}

impl Timestamp {
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

impl CompressedImage {
    pub const SCHEMA: &'static str = "foxglove.CompressedImage";

    pub fn png(wall_ns: u64, frame_id: &str, png: &[u8]) -> Self {
        Self {
            timestamp: Timestamp::from_ns(wall_ns),
            frame_id: frame_id.to_string(),
            data: base64::engine::general_purpose::STANDARD.encode(png),
            format: "png".to_string(),
        }
    }

    /// The image bytes; `Err` names what is wrong with the base64.
    pub fn bytes(&self) -> Result<Vec<u8>, String> {
        base64::engine::general_purpose::STANDARD
            .decode(&self.data)
            .map_err(|e| format!("image data is not base64: {e}"))
    }

    pub fn schema() -> Value {
        json!({
            "title": "foxglove.CompressedImage",
            "type": "object",
            "properties": {
                "timestamp": {"type": "object", "properties": {
                    "sec": {"type": "integer", "minimum": 0},
                    "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}},
                "frame_id": {"type": "string"},
                "data": {"type": "string", "contentEncoding": "base64"},
                "format": {"type": "string"}
            }
        })
    }
}

/// `/camera/stereo`: the pair's sizes and stamps (the pixels are on the image channels).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StereoFrameInfo {
    pub t_ns: u64,
    pub seq: u64,
    pub width_px: u32,
    pub height_px: u32,
    pub left_t_ns: u64,
    pub right_t_ns: u64,
    pub dropped_frames: u64,
}

impl StereoFrameInfo {
    pub const SCHEMA: &'static str = "eatr.StereoFrameInfo";

    pub fn from_payload(f: &StereoFrame) -> Self {
        Self {
            t_ns: f.header.t_ns,
            seq: f.header.seq,
            width_px: f.width_px,
            height_px: f.height_px,
            left_t_ns: f.left_t_ns,
            right_t_ns: f.right_t_ns,
            dropped_frames: f.dropped_frames,
        }
    }

    pub fn schema() -> Value {
        json!({"title": Self::SCHEMA, "type": "object", "properties": {
            "t_ns": {"type": "integer"}, "seq": {"type": "integer"},
            "width_px": {"type": "integer"}, "height_px": {"type": "integer"},
            "left_t_ns": {"type": "integer"}, "right_t_ns": {"type": "integer"},
            "dropped_frames": {"type": "integer"}}})
    }
}

/// `/proprio/state`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Proprio {
    pub t_ns: u64,
    pub seq: u64,
    pub valid_mask: u64,
    pub q_rad: Vec<f32>,
    pub dq_rad_s: Vec<f32>,
    pub tau_nm: Vec<f32>,
    pub joint_age_us: Vec<u32>,
    pub base_quat_wxyz: [f32; 4],
    pub imu_age_us: u32,
    pub imu_valid: u32,
    /// Joints the bridge held in damping that cycle, and since when (recordings before
    /// schema 4 have neither: read as 0).
    #[serde(default)]
    pub held_mask: u64,
    #[serde(default)]
    pub hold_since_ns: u64,
}

impl Proprio {
    pub const SCHEMA: &'static str = "eatr.ProprioState";

    pub fn from_payload(s: &ProprioState) -> Self {
        Self {
            t_ns: s.header.t_ns,
            seq: s.header.seq,
            valid_mask: s.valid_mask,
            q_rad: used(&s.q_rad, s.n_joints),
            dq_rad_s: used(&s.dq_rad_s, s.n_joints),
            tau_nm: used(&s.tau_nm, s.n_joints),
            joint_age_us: used(&s.joint_age_us, s.n_joints),
            base_quat_wxyz: s.base_quat_wxyz,
            imu_age_us: s.imu_age_us,
            imu_valid: s.imu_valid,
            held_mask: s.held_mask,
            hold_since_ns: s.hold_since_ns,
        }
    }

    /// Writes the recorded state into `s` (bus counters are not recorded: zero). `Err` when
    /// the message has more joints than a sample holds or its arrays disagree in length.
    pub fn fill(&self, s: &mut ProprioState) -> Result<(), String> {
        let n = self.q_rad.len();
        if n > MAX_DOF {
            return Err(format!("{n} joints, at most {MAX_DOF} fit"));
        }
        for (name, len) in [
            ("dq_rad_s", self.dq_rad_s.len()),
            ("tau_nm", self.tau_nm.len()),
            ("joint_age_us", self.joint_age_us.len()),
        ] {
            if len != n {
                return Err(format!("{name} has {len} values, q_rad has {n}"));
            }
        }
        s.n_joints = n as u32;
        s.valid_mask = self.valid_mask;
        s.q_rad[..n].copy_from_slice(&self.q_rad);
        s.dq_rad_s[..n].copy_from_slice(&self.dq_rad_s);
        s.tau_nm[..n].copy_from_slice(&self.tau_nm);
        s.joint_age_us[..n].copy_from_slice(&self.joint_age_us);
        s.base_quat_wxyz = self.base_quat_wxyz;
        s.imu_age_us = self.imu_age_us;
        s.imu_valid = self.imu_valid;
        s.held_mask = self.held_mask;
        s.hold_since_ns = self.hold_since_ns;
        Ok(())
    }

    pub fn schema() -> Value {
        json!({"title": Self::SCHEMA, "type": "object", "properties": {
            "t_ns": {"type": "integer"}, "seq": {"type": "integer"},
            "valid_mask": {"type": "integer", "description": "bit i: joint i has a fresh reply"},
            "q_rad": number_array("measured position per joint, rad"),
            "dq_rad_s": number_array("measured velocity per joint, rad/s"),
            "tau_nm": number_array("measured torque per joint, N m"),
            "joint_age_us": number_array("age of each joint's last reply, us"),
            "base_quat_wxyz": number_array("base orientation from the IMU"),
            "imu_age_us": {"type": "integer"}, "imu_valid": {"type": "integer"},
            "held_mask": {"type": "integer", "description": "bit i: the bridge held joint i in damping instead of the executor's command"},
            "hold_since_ns": {"type": "integer", "description": "when the bridge's current damping hold began, ns; 0 while it follows the executor"}}})
    }
}

/// `/policy/chunk`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Chunk {
    pub t_ns: u64,
    pub seq: u64,
    pub obs_tick: u64,
    pub t_obs_ns: u64,
    pub t_ready_ns: u64,
    pub frame_seq: u64,
    pub state_seq: u64,
    pub epoch: u32,
    pub instruction_id: u32,
    pub model_id: String,
    /// `horizon` rows of `dof` joint targets, rad.
    pub targets_rad: Vec<Vec<f32>>,
}

impl Chunk {
    pub const SCHEMA: &'static str = "eatr.ActionChunk";

    pub fn from_payload(c: &ActionChunk) -> Self {
        let rows = (c.horizon as usize).min(c.targets_rad.len());
        Self {
            t_ns: c.header.t_ns,
            seq: c.header.seq,
            obs_tick: c.obs_tick,
            t_obs_ns: c.t_obs_ns,
            t_ready_ns: c.t_ready_ns,
            frame_seq: c.frame_seq,
            state_seq: c.state_seq,
            epoch: c.epoch,
            instruction_id: c.instruction_id,
            model_id: read_name(&c.model_id).to_string(),
            targets_rad: c.targets_rad[..rows]
                .iter()
                .map(|row| used(row, c.dof))
                .collect(),
        }
    }

    pub fn schema() -> Value {
        json!({"title": Self::SCHEMA, "type": "object", "properties": {
            "t_ns": {"type": "integer"}, "seq": {"type": "integer"},
            "obs_tick": {"type": "integer"}, "t_obs_ns": {"type": "integer"},
            "t_ready_ns": {"type": "integer"}, "frame_seq": {"type": "integer"},
            "state_seq": {"type": "integer"}, "epoch": {"type": "integer"},
            "instruction_id": {"type": "integer"}, "model_id": {"type": "string"},
            "targets_rad": {"type": "array", "items": number_array("joint targets of one tick, rad")}}})
    }
}

/// `/executor/command`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Command {
    pub t_ns: u64,
    pub seq: u64,
    pub tick: u64,
    pub sub_tick: u32,
    pub epoch: u32,
    pub mode: String,
    pub q_target_rad: Vec<f32>,
    pub dq_ff_rad_s: Vec<f32>,
    pub kp_nm_per_rad: Vec<f32>,
    pub kd_nm_s_per_rad: Vec<f32>,
}

fn mode_name(raw: u32) -> String {
    Mode::try_from(raw).map_or_else(|_| format!("unknown({raw})"), |m| m.as_str().to_string())
}

impl Command {
    pub const SCHEMA: &'static str = "eatr.JointCommand";

    pub fn from_payload(c: &JointCommand) -> Self {
        Self {
            t_ns: c.header.t_ns,
            seq: c.header.seq,
            tick: c.tick,
            sub_tick: c.sub_tick,
            epoch: c.epoch,
            mode: mode_name(c.mode),
            q_target_rad: used(&c.q_target_rad, c.n_joints),
            dq_ff_rad_s: used(&c.dq_ff_rad_s, c.n_joints),
            kp_nm_per_rad: used(&c.kp_nm_per_rad, c.n_joints),
            kd_nm_s_per_rad: used(&c.kd_nm_s_per_rad, c.n_joints),
        }
    }

    pub fn schema() -> Value {
        json!({"title": Self::SCHEMA, "type": "object", "properties": {
            "t_ns": {"type": "integer"}, "seq": {"type": "integer"},
            "tick": {"type": "integer"}, "sub_tick": {"type": "integer"},
            "epoch": {"type": "integer"}, "mode": {"type": "string"},
            "q_target_rad": number_array("commanded position per joint, rad"),
            "dq_ff_rad_s": number_array("velocity feed-forward per joint, rad/s"),
            "kp_nm_per_rad": number_array("position gain per joint, N m/rad"),
            "kd_nm_s_per_rad": number_array("damping gain per joint, N m s/rad")}})
    }
}

/// `/executor/state`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Executor {
    pub t_ns: u64,
    pub seq: u64,
    pub tick: u64,
    pub epoch: u32,
    pub mode: String,
    pub buffer_depth_ticks: u32,
    pub last_chunk_obs_tick: u64,
    pub last_chunk_seq: u64,
}

impl Executor {
    pub const SCHEMA: &'static str = "eatr.ExecutorState";

    pub fn from_payload(s: &ExecutorState) -> Self {
        Self {
            t_ns: s.header.t_ns,
            seq: s.header.seq,
            tick: s.tick,
            epoch: s.epoch,
            mode: mode_name(s.mode),
            buffer_depth_ticks: s.buffer_depth_ticks,
            last_chunk_obs_tick: s.last_chunk_obs_tick,
            last_chunk_seq: s.last_chunk_seq,
        }
    }

    pub fn schema() -> Value {
        json!({"title": Self::SCHEMA, "type": "object", "properties": {
            "t_ns": {"type": "integer"}, "seq": {"type": "integer"},
            "tick": {"type": "integer"}, "epoch": {"type": "integer"},
            "mode": {"type": "string"}, "buffer_depth_ticks": {"type": "integer"},
            "last_chunk_obs_tick": {"type": "integer"}, "last_chunk_seq": {"type": "integer"}}})
    }
}

/// `/task/instruction`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Instruction {
    pub t_ns: u64,
    pub seq: u64,
    pub epoch: u32,
    pub id: u32,
    pub text: String,
}

impl Instruction {
    pub const SCHEMA: &'static str = "eatr.TaskInstruction";

    pub fn from_payload(i: &TaskInstruction) -> Self {
        Self {
            t_ns: i.header.t_ns,
            seq: i.header.seq,
            epoch: i.epoch,
            id: i.id,
            text: i.text().unwrap_or("<invalid utf-8>").to_string(),
        }
    }

    pub fn schema() -> Value {
        json!({"title": Self::SCHEMA, "type": "object", "properties": {
            "t_ns": {"type": "integer"}, "seq": {"type": "integer"},
            "epoch": {"type": "integer"}, "id": {"type": "integer"},
            "text": {"type": "string"}}})
    }
}

/// `/task/state`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Task {
    pub t_ns: u64,
    pub seq: u64,
    pub task: String,
    pub subtask: u32,
    pub subtask_count: u32,
    pub subtask_name: String,
    pub phase: String,
    pub epoch: u32,
    pub subtask_started_ns: u64,
    pub switches: u64,
}

impl Task {
    pub const SCHEMA: &'static str = "eatr.TaskState";

    pub fn from_payload(s: &TaskState) -> Self {
        Self {
            t_ns: s.header.t_ns,
            seq: s.header.seq,
            task: s.task_name().unwrap_or("?").to_string(),
            subtask: s.subtask,
            subtask_count: s.subtask_count,
            subtask_name: s.subtask_name().unwrap_or("?").to_string(),
            phase: TaskPhase::try_from(s.phase)
                .map_or_else(|_| format!("unknown({})", s.phase), |p| p.as_str().into()),
            epoch: s.epoch,
            subtask_started_ns: s.subtask_started_ns,
            switches: s.switches,
        }
    }

    pub fn schema() -> Value {
        json!({"title": Self::SCHEMA, "type": "object", "properties": {
            "t_ns": {"type": "integer"}, "seq": {"type": "integer"},
            "task": {"type": "string"}, "subtask": {"type": "integer"},
            "subtask_count": {"type": "integer"}, "subtask_name": {"type": "string"},
            "phase": {"type": "string"}, "epoch": {"type": "integer"},
            "subtask_started_ns": {"type": "integer"}, "switches": {"type": "integer"}}})
    }
}
