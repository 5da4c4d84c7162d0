//! Writing a recording.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use eatr_shm_schema::{
    ActionChunk, ExecutorState, JointCommand, ProprioState, StereoFrame, TaskInstruction, TaskState,
};
use serde::Serialize;

use crate::messages::{
    Chunk, Command, CompressedImage, Executor, Instruction, Proprio, StereoFrameInfo, Task,
};
use crate::{channel, encode_png_rgb, ImageError, METADATA_NAME};

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("cannot create {path}: {source}")]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("writing {path}: {message}")]
    Mcap { path: PathBuf, message: String },
    #[error("{channel}: {source}")]
    Image {
        channel: &'static str,
        #[source]
        source: ImageError,
    },
}

/// An open recording; [`Writer::finish`] writes its summary (an unfinished file still has
/// every message written before, but no index).
pub struct Writer {
    mcap: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    channels: BTreeMap<&'static str, (u16, u32)>,
    /// `CLOCK_REALTIME - CLOCK_MONOTONIC` at creation, ns: turns sample stamps into the wall
    /// time viewers show.
    wall_offset_ns: i128,
}

/// `CLOCK_REALTIME - CLOCK_MONOTONIC` now, in ns.
fn wall_offset_ns() -> i128 {
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i128);
    wall - eatr_shm_schema::ipc::monotonic_ns() as i128
}

impl Writer {
    /// Creates `path` with every channel and the `eatr` metadata (joint names in order).
    pub fn create(path: &Path, joint_names: &[String]) -> Result<Writer, WriteError> {
        let file = File::create(path).map_err(|source| WriteError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let mcap_error = |e: mcap::McapError| WriteError::Mcap {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let mut mcap = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("eatr-recording ", env!("CARGO_PKG_VERSION")))
            .compression(None)
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mcap_error)?;
        let schemas = [
            (
                channel::CAMERA_LEFT,
                CompressedImage::SCHEMA,
                CompressedImage::schema(),
            ),
            (
                channel::CAMERA_RIGHT,
                CompressedImage::SCHEMA,
                CompressedImage::schema(),
            ),
            (
                channel::CAMERA_INFO,
                StereoFrameInfo::SCHEMA,
                StereoFrameInfo::schema(),
            ),
            (channel::PROPRIO, Proprio::SCHEMA, Proprio::schema()),
            (channel::CHUNK, Chunk::SCHEMA, Chunk::schema()),
            (channel::COMMAND, Command::SCHEMA, Command::schema()),
            (channel::EXECUTOR, Executor::SCHEMA, Executor::schema()),
            (
                channel::INSTRUCTION,
                Instruction::SCHEMA,
                Instruction::schema(),
            ),
            (channel::TASK, Task::SCHEMA, Task::schema()),
        ];
        let mut channels = BTreeMap::new();
        for (topic, name, schema) in schemas {
            let schema_id = mcap
                .add_schema(name, "jsonschema", schema.to_string().as_bytes())
                .map_err(mcap_error)?;
            let id = mcap
                .add_channel(schema_id, topic, "json", &BTreeMap::new())
                .map_err(mcap_error)?;
            channels.insert(topic, (id, 0u32));
        }
        let metadata = mcap::records::Metadata {
            name: METADATA_NAME.to_string(),
            metadata: BTreeMap::from([(
                "joint_names".to_string(),
                serde_json::to_string(joint_names).expect("names serialise"),
            )]),
        };
        mcap.write_metadata(&metadata).map_err(mcap_error)?;
        Ok(Writer {
            mcap,
            path: path.to_path_buf(),
            channels,
            wall_offset_ns: wall_offset_ns(),
        })
    }

    fn wall_ns(&self, monotonic_ns: u64) -> u64 {
        (monotonic_ns as i128 + self.wall_offset_ns).max(0) as u64
    }

    fn write_bytes(
        &mut self,
        topic: &'static str,
        t_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let wall = self.wall_ns(t_ns);
        let (id, sequence) = self
            .channels
            .get_mut(topic)
            .expect("channel added at create");
        *sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: *id,
            sequence: *sequence,
            log_time: wall,
            publish_time: t_ns,
        };
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(|e| WriteError::Mcap {
                path: self.path.clone(),
                message: e.to_string(),
            })
    }

    fn write_json<T: Serialize>(
        &mut self,
        topic: &'static str,
        t_ns: u64,
        message: &T,
    ) -> Result<(), WriteError> {
        let data = serde_json::to_vec(message).expect("messages serialise");
        self.write_bytes(topic, t_ns, &data)
    }

    /// A stereo pair: both views as PNG plus its info.
    pub fn frame(&mut self, frame: &StereoFrame) -> Result<(), WriteError> {
        self.frame_views(
            &StereoFrameInfo::from_payload(frame),
            frame.left(),
            frame.right(),
        )
    }

    /// A stereo pair from its info and its views' RGB bytes.
    pub fn frame_views(
        &mut self,
        info: &StereoFrameInfo,
        left_rgb: &[u8],
        right_rgb: &[u8],
    ) -> Result<(), WriteError> {
        let (w, h) = (info.width_px, info.height_px);
        let left = encode_png_rgb(left_rgb, w, h).map_err(|source| WriteError::Image {
            channel: channel::CAMERA_LEFT,
            source,
        })?;
        let right = encode_png_rgb(right_rgb, w, h).map_err(|source| WriteError::Image {
            channel: channel::CAMERA_RIGHT,
            source,
        })?;
        self.write_json(channel::CAMERA_INFO, info.t_ns, info)?;
        let wall = self.wall_ns(info.left_t_ns.max(info.t_ns));
        self.write_json(
            channel::CAMERA_LEFT,
            info.t_ns,
            &CompressedImage::png(wall, "eatr_camera_left", &left),
        )?;
        self.write_json(
            channel::CAMERA_RIGHT,
            info.t_ns,
            &CompressedImage::png(wall, "eatr_camera_right", &right),
        )
    }

    pub fn proprio(&mut self, state: &ProprioState) -> Result<(), WriteError> {
        self.write_json(
            channel::PROPRIO,
            state.header.t_ns,
            &Proprio::from_payload(state),
        )
    }

    pub fn chunk(&mut self, chunk: &ActionChunk) -> Result<(), WriteError> {
        self.write_json(
            channel::CHUNK,
            chunk.header.t_ns,
            &Chunk::from_payload(chunk),
        )
    }

    pub fn command(&mut self, command: &JointCommand) -> Result<(), WriteError> {
        self.write_json(
            channel::COMMAND,
            command.header.t_ns,
            &Command::from_payload(command),
        )
    }

    pub fn executor(&mut self, state: &ExecutorState) -> Result<(), WriteError> {
        self.write_json(
            channel::EXECUTOR,
            state.header.t_ns,
            &Executor::from_payload(state),
        )
    }

    pub fn instruction(&mut self, instruction: &TaskInstruction) -> Result<(), WriteError> {
        self.write_json(
            channel::INSTRUCTION,
            instruction.header.t_ns,
            &Instruction::from_payload(instruction),
        )
    }

    pub fn task(&mut self, state: &TaskState) -> Result<(), WriteError> {
        self.write_json(channel::TASK, state.header.t_ns, &Task::from_payload(state))
    }

    /// Messages written per channel so far.
    pub fn counts(&self) -> BTreeMap<&'static str, u32> {
        self.channels.iter().map(|(k, (_, n))| (*k, *n)).collect()
    }

    /// Writes the summary and index and closes the file.
    pub fn finish(mut self) -> Result<BTreeMap<&'static str, u32>, WriteError> {
        let counts = self.counts();
        self.mcap.finish().map_err(|e| WriteError::Mcap {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        Ok(counts)
    }
}
