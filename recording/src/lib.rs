//! MCAP recordings of eatr runs.
//!
//! One channel per eatr stream, JSON messages with a JSON schema each (so Foxglove and the
//! `mcap` Python package read them without eatr), stereo views as `foxglove.CompressedImage`
//! PNG (lossless: a replayed run feeds the policy the pixels it saw). Every message's
//! `log_time` is wall-clock ns (`CLOCK_REALTIME`, what viewers show) and its `publish_time` the
//! sample's own `CLOCK_MONOTONIC` stamp (`t_ns`, what eatr's deadlines use); each JSON message
//! also carries `t_ns` and `seq`.
//!
//! | channel | schema | from |
//! |---|---|---|
//! | `/camera/left`, `/camera/right` | `foxglove.CompressedImage` | `camera/stereo` |
//! | `/camera/stereo` | `eatr.StereoFrameInfo` | `camera/stereo` (sizes, stamps, drops) |
//! | `/proprio/state` | `eatr.ProprioState` | `proprio/state` |
//! | `/policy/chunk` | `eatr.ActionChunk` | `policy/chunk` |
//! | `/executor/command` | `eatr.JointCommand` | `executor/command` |
//! | `/executor/state` | `eatr.ExecutorState` | `executor/state` (modes) |
//! | `/task/instruction` | `eatr.TaskInstruction` | `task/instruction` |
//! | `/task/state` | `eatr.TaskState` | `task/state` |
//!
//! The file's `eatr` metadata record holds the joint names in order, so a reader can name
//! joints without the config.
//!
//! ```
//! use eatr_recording::{Reader, Writer};
//! use eatr_shm_schema::{ProprioState, SampleHeader, ZeroValid};
//! let path = std::env::temp_dir().join(format!("eatr-doc-{}.mcap", std::process::id()));
//! let mut writer = Writer::create(&path, &["hip".to_string()]).unwrap();
//! let mut state = ProprioState::zeroed_box();
//! state.header = SampleHeader::new(1, 5_000);
//! state.n_joints = 1;
//! state.q_rad[0] = 0.25;
//! writer.proprio(&state).unwrap();
//! writer.finish().unwrap();
//! let reader = Reader::open(&path).unwrap();
//! assert_eq!(reader.joint_names(), ["hip"]);
//! let states = reader.proprio_states().unwrap();
//! assert_eq!((states[0].header.t_ns, states[0].q_rad[0]), (5_000, 0.25));
//! # std::fs::remove_file(&path).unwrap();
//! ```

mod folder;
mod image;
pub mod messages;
mod reader;
pub mod recover;
pub mod replay;
mod writer;

pub use folder::{read_png_folder, TIMESTAMPS_FILE};
pub use image::{decode_png_rgb, encode_png_rgb, ImageError};
pub use reader::{Message, ReadError, Reader, Recorded, RecordedFrame, Truncation};
pub use recover::{recover, RecoverError, Recovery};
pub use writer::{partial_path, WriteError, Writer, SYNC_PERIOD_NS};

/// Channels of a recording, in the order they are added.
pub mod channel {
    pub const CAMERA_LEFT: &str = "/camera/left";
    pub const CAMERA_RIGHT: &str = "/camera/right";
    pub const CAMERA_INFO: &str = "/camera/stereo";
    pub const PROPRIO: &str = "/proprio/state";
    pub const CHUNK: &str = "/policy/chunk";
    pub const COMMAND: &str = "/executor/command";
    pub const EXECUTOR: &str = "/executor/state";
    pub const INSTRUCTION: &str = "/task/instruction";
    pub const TASK: &str = "/task/state";
    /// Every channel.
    pub const ALL: [&str; 9] = [
        CAMERA_LEFT,
        CAMERA_RIGHT,
        CAMERA_INFO,
        PROPRIO,
        CHUNK,
        COMMAND,
        EXECUTOR,
        INSTRUCTION,
        TASK,
    ];
}

/// Name of the metadata record with the joint names.
pub const METADATA_NAME: &str = "eatr";
