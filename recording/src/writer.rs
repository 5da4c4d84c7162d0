//! Writing a recording.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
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
    #[error(
        "{partial} exists: a recording that was cut short (or one being written now); \
         recover it with `eatrctl record --recover {partial}` or remove it"
    )]
    PartialExists { partial: PathBuf },
    #[error("writing {path}: {message}")]
    Mcap { path: PathBuf, message: String },
    #[error("finishing {path}: {source}")]
    Finish {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{channel}: {source}")]
    Image {
        channel: &'static str,
        #[source]
        source: ImageError,
    },
}

/// How often the chunk being written is closed and the file synced, ns: a recording cut by
/// a kill or a power loss loses at most about this much.
pub const SYNC_PERIOD_NS: u64 = 1_000_000_000;

/// The file under the MCAP writer: `flush` (the writer's, once per [`SYNC_PERIOD_NS`] and at
/// the end) also syncs the data to the disk, so what was flushed survives a power loss.
pub(crate) struct SyncedFile(pub(crate) File);

impl Write for SyncedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.flush()?;
        self.0.sync_data()
    }
}

impl Seek for SyncedFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.0.seek(pos)
    }
}

/// An MCAP writer on a file being written (`<name>.partial`).
pub(crate) type McapFile = mcap::Writer<BufWriter<SyncedFile>>;

/// An MCAP writer on `file` as eatr writes recordings (no profile, uncompressed chunks:
/// views are PNG already), naming `library` as the writer.
pub(crate) fn open_mcap(file: File, library: &str) -> Result<McapFile, mcap::McapError> {
    mcap::WriteOptions::new()
        .profile("")
        .library(library)
        .compression(None)
        .create(BufWriter::with_capacity(1 << 20, SyncedFile(file)))
}

/// Writes `mcap`'s summary and index, syncs the file at `staging` and moves it to `path`.
pub(crate) fn finish_and_publish(
    mut mcap: McapFile,
    staging: &Path,
    path: &Path,
) -> Result<(), WriteError> {
    mcap.finish().map_err(|e| WriteError::Mcap {
        path: staging.to_path_buf(),
        message: e.to_string(),
    })?;
    let io_error = |source| WriteError::Finish {
        path: staging.to_path_buf(),
        source,
    };
    let file = mcap
        .into_inner()
        .into_inner()
        .map_err(|e| io_error(e.into_error()))?;
    file.0.sync_all().map_err(io_error)?;
    publish(staging, path)
}

/// `path` with `.partial` appended: where a recording is written until it is finished.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".partial");
    PathBuf::from(name)
}

/// Creates `partial` for writing: exclusively (a link or file already there is neither
/// followed nor replaced: it may be a recording to recover).
pub(crate) fn create_partial(partial: &Path) -> Result<File, WriteError> {
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(partial)
        .map_err(|source| {
            if source.kind() == std::io::ErrorKind::AlreadyExists {
                WriteError::PartialExists {
                    partial: partial.to_path_buf(),
                }
            } else {
                WriteError::Create {
                    path: partial.to_path_buf(),
                    source,
                }
            }
        })
}

/// Moves the finished `partial` to `path` (replacing what is there, never writing through a
/// link) and syncs the directory, so the name points at a complete file or at none.
pub(crate) fn publish(partial: &Path, path: &Path) -> Result<(), WriteError> {
    let finish_error = |source| WriteError::Finish {
        path: path.to_path_buf(),
        source,
    };
    std::fs::rename(partial, path).map_err(finish_error)?;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(finish_error)
}

/// An open recording. It is written to `<path>.partial` and, every [`SYNC_PERIOD_NS`], its
/// chunk closed and synced: a recorder killed mid-write leaves a `.partial` file that reads
/// up to its last complete chunk (`eatrctl record --recover` makes it whole).
/// [`Writer::finish`] writes the summary and index and moves the file to `path`.
pub struct Writer {
    mcap: McapFile,
    path: PathBuf,
    partial: PathBuf,
    last_sync_ns: u64,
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
    /// Starts a recording for `path` (written to `<path>.partial` until finished; an existing
    /// `.partial` is refused: it may be a recording to recover) with every channel and the
    /// `eatr` metadata (joint names in order).
    pub fn create(path: &Path, joint_names: &[String]) -> Result<Writer, WriteError> {
        if path.is_dir() {
            return Err(WriteError::Create {
                path: path.to_path_buf(),
                source: std::io::Error::other("it is a directory; give a file name, e.g. run.mcap"),
            });
        }
        let partial = partial_path(path);
        let file = create_partial(&partial)?;
        let mcap_error = |e: mcap::McapError| WriteError::Mcap {
            path: partial.clone(),
            message: e.to_string(),
        };
        let mut mcap = open_mcap(file, concat!("eatr-recording ", env!("CARGO_PKG_VERSION")))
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
        // The header, schemas, channels and metadata on the disk before the first message.
        mcap.flush().map_err(mcap_error)?;
        Ok(Writer {
            mcap,
            path: path.to_path_buf(),
            partial,
            last_sync_ns: eatr_shm_schema::ipc::monotonic_ns(),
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
        let mcap_error = |e: mcap::McapError| WriteError::Mcap {
            path: self.partial.clone(),
            message: e.to_string(),
        };
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(mcap_error)?;
        let now_ns = eatr_shm_schema::ipc::monotonic_ns();
        if now_ns.saturating_sub(self.last_sync_ns) >= SYNC_PERIOD_NS {
            self.mcap.flush().map_err(mcap_error)?;
            self.last_sync_ns = now_ns;
        }
        Ok(())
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

    /// The file being written until [`Writer::finish`].
    pub fn partial(&self) -> &Path {
        &self.partial
    }

    /// Writes the summary and index, syncs the file and moves it to its name.
    pub fn finish(self) -> Result<BTreeMap<&'static str, u32>, WriteError> {
        let counts = self.counts();
        let Writer {
            mcap,
            path,
            partial,
            ..
        } = self;
        finish_and_publish(mcap, &partial, &path)?;
        Ok(counts)
    }
}
