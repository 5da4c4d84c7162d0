//! Reading a recording back (replay, plots).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use eatr_shm_schema::{ProprioState, SampleHeader, ZeroValid};
use serde::de::DeserializeOwned;

use crate::messages::{
    Chunk, Command, CompressedImage, Executor, Instruction, Proprio, StereoFrameInfo, Task,
};
use crate::{channel, METADATA_NAME};

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Folder {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path} is not a readable MCAP file: {message}")]
    Mcap { path: PathBuf, message: String },
    #[error("{path}: message {index} on {channel}: {message}")]
    Message {
        path: PathBuf,
        channel: String,
        index: usize,
        message: String,
    },
}

/// A message of a recording decoded by its channel ([`Reader::visit`]).
#[derive(Debug, Clone)]
pub enum Message {
    CameraLeft(CompressedImage),
    CameraRight(CompressedImage),
    CameraInfo(StereoFrameInfo),
    Proprio(Proprio),
    Chunk(Chunk),
    Command(Command),
    Executor(Executor),
    Instruction(Instruction),
    Task(Task),
}

/// One recorded message.
#[derive(Debug, Clone)]
pub struct Recorded<T> {
    /// Wall-clock ns.
    pub log_time_ns: u64,
    pub message: T,
}

/// A stereo pair of a recording, views still PNG.
#[derive(Debug, Clone)]
pub struct RecordedFrame {
    pub info: StereoFrameInfo,
    pub left_png: Vec<u8>,
    pub right_png: Vec<u8>,
}

/// Where a recording that was cut short (its recorder killed, the power lost) ends: what is
/// read is every message up to the last complete chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct Truncation {
    /// Messages readable before the cut.
    pub messages: u64,
    /// Size of the file, bytes.
    pub file_bytes: u64,
    /// Why reading stopped (the MCAP reader's words).
    pub reason: String,
}

impl std::fmt::Display for Truncation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cut short (no summary and end marker; a recorder killed or the power lost): {} messages \
             readable of {} bytes, then {}",
            self.messages, self.file_bytes, self.reason
        )
    }
}

/// A recording in memory.
pub struct Reader {
    path: PathBuf,
    data: Vec<u8>,
    joint_names: Vec<String>,
    truncation: Option<Truncation>,
}

/// The offset after the last whole top-level record of `data` (an opcode byte, a 64-bit
/// little-endian length, that many bytes), starting after the magic. A chunk counts as whole
/// only when the records inside it are whole too.
fn whole_records_end(data: &[u8]) -> usize {
    let mut at = mcap::MAGIC.len();
    while let Some((opcode, body)) = next_record(data, at) {
        if opcode == CHUNK_OPCODE && !chunk_records_whole(body) {
            break;
        }
        at += 9 + body.len();
    }
    at
}

/// MCAP's opcode of a chunk record.
const CHUNK_OPCODE: u8 = 0x06;

/// The record at `at` of `data`: its opcode and body, when all of it is there.
fn next_record(data: &[u8], at: usize) -> Option<(u8, &[u8])> {
    let header = data.get(at..at.checked_add(9)?)?;
    let len = u64::from_le_bytes(header[1..9].try_into().ok()?);
    let left = (data.len() - at - 9) as u64;
    (len <= left).then(|| (header[0], &data[at + 9..at + 9 + len as usize]))
}

/// Whether the records of a chunk's body (start and end time, uncompressed size and CRC,
/// compression name, then the records) are whole. A compressed chunk is left to the library,
/// which cannot decompress (it is built without codecs) and says so.
fn chunk_records_whole(body: &[u8]) -> bool {
    let read_u32 = |at: usize| -> Option<usize> {
        Some(u32::from_le_bytes(body.get(at..at + 4)?.try_into().ok()?) as usize)
    };
    let read_u64 = |at: usize| -> Option<u64> {
        Some(u64::from_le_bytes(body.get(at..at + 8)?.try_into().ok()?))
    };
    let whole = || -> Option<bool> {
        let mut at = 8 + 8 + 8 + 4;
        let compression_len = read_u32(at)?;
        at = at.checked_add(4 + compression_len)?;
        let records_len = read_u64(at)?;
        at += 8;
        let records = body.get(at..at.checked_add(usize::try_from(records_len).ok()?)?)?;
        if compression_len > 0 {
            return Some(true);
        }
        let mut inner = 0;
        while inner < records.len() {
            let (_, record) = next_record(records, inner)?;
            inner += 9 + record.len();
        }
        Some(true)
    };
    whole().unwrap_or(false)
}

/// Whether `data` ends as a finished MCAP file does: a footer record and the closing magic.
fn is_finished(data: &[u8]) -> bool {
    data.ends_with(mcap::MAGIC) && mcap::read::footer(data).is_ok()
}

/// Runs one call into the MCAP library, turning a panic of the library on a crafted file into
/// an error: no input may take a reader down (the library is third-party code).
fn guarded<T>(call: impl FnOnce() -> Result<T, String>) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(call)).unwrap_or_else(|panic| {
        let what = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        Err(format!("the MCAP library failed on this file ({what})"))
    })
}

impl Reader {
    /// Reads `path` and its `eatr` metadata. A file cut short (no summary: its recorder was
    /// killed) opens too, up to its last complete chunk: see [`Reader::truncation`].
    pub fn open(path: &Path) -> Result<Reader, ReadError> {
        let data = std::fs::read(path).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(path, data)
    }

    /// A recording already in memory (`path` names it in errors), as [`Reader::open`] reads it.
    pub fn from_bytes(path: &Path, data: Vec<u8>) -> Result<Reader, ReadError> {
        let mcap_error = |message: String| ReadError::Mcap {
            path: path.to_path_buf(),
            message,
        };
        if !data.starts_with(mcap::MAGIC) {
            return Err(mcap_error(
                "it does not start with the MCAP magic bytes (is it a recording?)".to_string(),
            ));
        }
        let mut data = data;
        let file_bytes = data.len() as u64;
        let finished = is_finished(&data);
        // Every top-level record's length is checked here, before the MCAP library sees it
        // (mcap 0.26 panics on a length near 2^64: 17 bytes were enough).
        let records_end = whole_records_end(&data);
        if finished && records_end != data.len() - mcap::MAGIC.len() {
            return Err(mcap_error(format!(
                "the record at byte {records_end} claims more bytes than the file has: it is damaged"
            )));
        }
        if !finished {
            // A cut file: what was written of its last record cannot be read.
            data.truncate(records_end);
        }
        let joint_names = guarded(|| read_joint_names(&data, finished)).map_err(mcap_error)?;
        let mut reader = Reader {
            path: path.to_path_buf(),
            data,
            joint_names,
            truncation: None,
        };
        if !finished {
            let mut messages = 0u64;
            let reason = match reader.walk(false, |_| {
                messages += 1;
                Ok(())
            })? {
                Some(reason) => reason,
                None => "the file ends between records".to_string(),
            };
            reader.truncation = Some(Truncation {
                messages,
                file_bytes,
                reason,
            });
        }
        Ok(reader)
    }

    /// `Some` when the file was cut short: everything read ends where it stops.
    /// `eatrctl record --recover` rewrites such a file whole.
    pub fn truncation(&self) -> Option<&Truncation> {
        self.truncation.as_ref()
    }

    /// The path this reader read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Joint names in order, from the file's metadata (empty if absent).
    pub fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    /// Calls `visit` with every message of the file, in file order; a file cut short ends
    /// quietly at its cut (opening it said so).
    pub(crate) fn for_each_message(
        &self,
        visit: impl FnMut(&mcap::Message) -> Result<(), ReadError>,
    ) -> Result<(), ReadError> {
        self.walk(self.truncation.is_none(), visit).map(|_| ())
    }

    /// Calls `visit` with every message in file order. `strict`: an unreadable record is an
    /// error; otherwise reading stops there and its reason is returned (a file cut short).
    fn walk(
        &self,
        strict: bool,
        mut visit: impl FnMut(&mcap::Message) -> Result<(), ReadError>,
    ) -> Result<Option<String>, ReadError> {
        let mcap_error = |message: String| ReadError::Mcap {
            path: self.path.clone(),
            message,
        };
        let options = read_options(strict);
        let mut stream = guarded(|| {
            mcap::MessageStream::new_with_options(&self.data, options).map_err(|e| e.to_string())
        })
        .map_err(mcap_error)?;
        loop {
            match guarded(|| Ok(stream.next())).map_err(mcap_error)? {
                None => return Ok(None),
                Some(Ok(message)) => visit(&message)?,
                Some(Err(e)) if strict => return Err(mcap_error(e.to_string())),
                Some(Err(e)) => return Ok(Some(e.to_string())),
            }
        }
    }

    /// Calls `visit` with every message of the channels in `topics` (of
    /// [`crate::channel::ALL`]), decoded, in file order: one pass, nothing kept (a dataset
    /// build streams a long recording through it). An error from `visit` ends the pass with it.
    pub fn visit(
        &self,
        topics: &[&str],
        mut visit: impl FnMut(Recorded<Message>) -> Result<(), ReadError>,
    ) -> Result<(), ReadError> {
        // Messages seen per requested topic: the index a decoding error names.
        let mut counts = vec![0usize; topics.len()];
        self.for_each_message(|message| {
            let topic = message.channel.topic.as_str();
            let Some(slot) = topics.iter().position(|t| *t == topic) else {
                return Ok(());
            };
            let at = counts[slot];
            counts[slot] += 1;
            let log_time_ns = message.log_time;
            let decoded = match topic {
                channel::CAMERA_LEFT => Message::CameraLeft(self.decode(message, at)?.message),
                channel::CAMERA_RIGHT => Message::CameraRight(self.decode(message, at)?.message),
                channel::CAMERA_INFO => Message::CameraInfo(self.decode(message, at)?.message),
                channel::PROPRIO => Message::Proprio(self.decode(message, at)?.message),
                channel::CHUNK => Message::Chunk(self.decode(message, at)?.message),
                channel::COMMAND => Message::Command(self.decode(message, at)?.message),
                channel::EXECUTOR => Message::Executor(self.decode(message, at)?.message),
                channel::INSTRUCTION => Message::Instruction(self.decode(message, at)?.message),
                channel::TASK => Message::Task(self.decode(message, at)?.message),
                _ => return Ok(()),
            };
            visit(Recorded {
                log_time_ns,
                message: decoded,
            })
        })
    }

    /// `message`, the `index`-th of its channel, decoded as `T`.
    fn decode<T: DeserializeOwned>(
        &self,
        message: &mcap::Message,
        index: usize,
    ) -> Result<Recorded<T>, ReadError> {
        let decoded = serde_json::from_slice(&message.data).map_err(|e| ReadError::Message {
            path: self.path.clone(),
            channel: message.channel.topic.clone(),
            index,
            message: e.to_string(),
        })?;
        Ok(Recorded {
            log_time_ns: message.log_time,
            message: decoded,
        })
    }

    /// Earliest and latest sample stamp (`t_ns`, `CLOCK_MONOTONIC` of the recording run) over
    /// every channel: the frame of a [`crate::replay::ReplaySchedule`].
    pub fn span_ns(&self) -> Result<Option<(u64, u64)>, ReadError> {
        let mut span: Option<(u64, u64)> = None;
        self.for_each_message(|message| {
            let t = message.publish_time;
            span = Some(span.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
            Ok(())
        })?;
        Ok(span)
    }

    /// Messages per channel.
    pub fn counts(&self) -> Result<BTreeMap<String, u64>, ReadError> {
        let mut counts = BTreeMap::new();
        self.for_each_message(|message| {
            *counts.entry(message.channel.topic.clone()).or_insert(0) += 1;
            Ok(())
        })?;
        Ok(counts)
    }

    /// Every message on `topic`, decoded as `T`, in file order.
    pub fn messages<T: DeserializeOwned>(
        &self,
        topic: &str,
    ) -> Result<Vec<Recorded<T>>, ReadError> {
        let mut out = Vec::new();
        self.for_each_message(|message| {
            if message.channel.topic == topic {
                out.push(self.decode(message, out.len())?);
            }
            Ok(())
        })?;
        Ok(out)
    }

    /// The recorded proprioception as samples (header `seq` and `t_ns` as recorded).
    pub fn proprio_states(&self) -> Result<Vec<Box<ProprioState>>, ReadError> {
        self.messages::<Proprio>(channel::PROPRIO)?
            .into_iter()
            .enumerate()
            .map(|(index, m)| {
                let mut state = ProprioState::zeroed_box();
                state.header = SampleHeader::new(m.message.seq, m.message.t_ns);
                m.message
                    .fill(&mut state)
                    .map_err(|message| ReadError::Message {
                        path: self.path.clone(),
                        channel: channel::PROPRIO.to_string(),
                        index,
                        message,
                    })?;
                Ok(state)
            })
            .collect()
    }

    /// The recorded stereo pairs (info and both views, paired in recording order).
    pub fn frames(&self) -> Result<Vec<RecordedFrame>, ReadError> {
        // One pass over the file for the three channels of a pair.
        let mut infos: Vec<Recorded<StereoFrameInfo>> = Vec::new();
        let mut lefts: Vec<Recorded<CompressedImage>> = Vec::new();
        let mut rights: Vec<Recorded<CompressedImage>> = Vec::new();
        self.for_each_message(|message| {
            match message.channel.topic.as_str() {
                channel::CAMERA_INFO => infos.push(self.decode(message, infos.len())?),
                channel::CAMERA_LEFT => lefts.push(self.decode(message, lefts.len())?),
                channel::CAMERA_RIGHT => rights.push(self.decode(message, rights.len())?),
                _ => {}
            }
            Ok(())
        })?;
        if infos.len() != lefts.len() || infos.len() != rights.len() {
            return Err(ReadError::Mcap {
                path: self.path.clone(),
                message: format!(
                    "{} stereo infos but {} left and {} right images: not a complete eatr recording",
                    infos.len(),
                    lefts.len(),
                    rights.len()
                ),
            });
        }
        infos
            .into_iter()
            .zip(lefts.into_iter().zip(rights))
            .enumerate()
            .map(|(index, (info, (left, right)))| {
                let bad = |message: String| ReadError::Message {
                    path: self.path.clone(),
                    channel: channel::CAMERA_LEFT.to_string(),
                    index,
                    message,
                };
                Ok(RecordedFrame {
                    info: info.message,
                    left_png: left.message.bytes().map_err(bad)?,
                    right_png: right.message.bytes().map_err(bad)?,
                })
            })
            .collect()
    }
}

/// The MCAP library's reading options: a finished file must end with its magic; a file cut
/// short may end anywhere.
fn read_options(finished: bool) -> enumset::EnumSet<mcap::read::Options> {
    if finished {
        enumset::EnumSet::empty()
    } else {
        enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic)
    }
}

/// The joint names of the file's `eatr` metadata record (empty if absent). `finished`: every
/// record must read; otherwise the scan ends at the first unreadable one (a file cut short).
fn read_joint_names(data: &[u8], finished: bool) -> Result<Vec<String>, String> {
    let options = read_options(finished);
    let records =
        mcap::read::LinearReader::new_with_options(data, options).map_err(|e| e.to_string())?;
    for record in records {
        let record = match record {
            Ok(record) => record,
            Err(e) if finished => return Err(e.to_string()),
            Err(_) => break,
        };
        if let mcap::records::Record::Metadata(m) = record {
            if m.name == METADATA_NAME {
                if let Some(names) = m.metadata.get("joint_names") {
                    return serde_json::from_str(names)
                        .map_err(|e| format!("metadata joint_names: {e}"));
                }
            }
        }
    }
    Ok(Vec::new())
}
