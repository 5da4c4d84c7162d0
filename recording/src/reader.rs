//! Reading a recording back (replay, plots).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use eatr_shm_schema::{ProprioState, SampleHeader, ZeroValid};
use serde::de::DeserializeOwned;

use crate::messages::{CompressedImage, Proprio, StereoFrameInfo};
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

/// A recording in memory.
pub struct Reader {
    path: PathBuf,
    data: Vec<u8>,
    joint_names: Vec<String>,
}

impl Reader {
    /// Reads `path` and its `eatr` metadata.
    pub fn open(path: &Path) -> Result<Reader, ReadError> {
        let data = std::fs::read(path).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut joint_names = Vec::new();
        let records = mcap::read::LinearReader::new(&data).map_err(|e| ReadError::Mcap {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        for record in records {
            let record = record.map_err(|e| ReadError::Mcap {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
            if let mcap::records::Record::Metadata(m) = record {
                if m.name == METADATA_NAME {
                    if let Some(names) = m.metadata.get("joint_names") {
                        joint_names = serde_json::from_str(names).map_err(|e| ReadError::Mcap {
                            path: path.to_path_buf(),
                            message: format!("metadata joint_names: {e}"),
                        })?;
                    }
                }
            }
        }
        Ok(Reader {
            path: path.to_path_buf(),
            data,
            joint_names,
        })
    }

    /// Joint names in order, from the file's metadata (empty if absent).
    pub fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    /// Calls `visit` with every message of the file, in file order.
    fn for_each_message(
        &self,
        mut visit: impl FnMut(&mcap::Message) -> Result<(), ReadError>,
    ) -> Result<(), ReadError> {
        let mcap_error = |e: mcap::McapError| ReadError::Mcap {
            path: self.path.clone(),
            message: e.to_string(),
        };
        for message in mcap::MessageStream::new(&self.data).map_err(mcap_error)? {
            visit(&message.map_err(mcap_error)?)?;
        }
        Ok(())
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
