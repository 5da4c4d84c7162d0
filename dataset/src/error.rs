//! Everything that can go wrong writing or reading a dataset, each naming the file (or episode,
//! frame and column) and what to do about it.

use std::path::PathBuf;

/// Why a dataset could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The [`DatasetSpec`](crate::DatasetSpec) handed to the writer (or rebuilt from a
    /// dataset's meta) is unusable.
    #[error("dataset spec for {dir}: {reason}; fix the spec before writing")]
    InvalidSpec { dir: PathBuf, reason: String },

    /// The writer's directory already holds something.
    #[error(
        "{dir} exists and is not an empty directory: pick a new directory for the dataset \
         (or remove this one)"
    )]
    NotEmpty { dir: PathBuf },

    /// A file or directory could not be created, read, written or renamed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// An episode handed to the writer as a whole is unusable (empty, bad task, too long).
    #[error("episode {episode}: {reason}; nothing of it was written")]
    InvalidEpisode { episode: u64, reason: String },

    /// One frame handed to the writer is unusable (wrong width, non-finite value, bad image).
    #[error("episode {episode}, frame {frame}, column `{column}`: {reason}; nothing of the episode was written")]
    InvalidFrame {
        episode: u64,
        frame: usize,
        column: String,
        reason: String,
    },

    /// The directory has no `meta/info.json`: it is not a finished dataset.
    #[error(
        "{dir} is not a LeRobot dataset: {dir}/meta/info.json is missing (was the writer \
         finished? `DatasetWriter::finish` writes the meta files)"
    )]
    NotADataset { dir: PathBuf },

    /// A meta file is not valid JSON (or JSON Lines) of the expected form.
    #[error("{path}{}: {reason}; the file is damaged or not LeRobot v2.1 meta", line_suffix(*line))]
    Json {
        path: PathBuf,
        /// 1-based line of a JSON Lines file.
        line: Option<usize>,
        reason: String,
    },

    /// A meta file parses but says something this dataset cannot be (wrong version, totals
    /// that disagree, a feature of the wrong type, a number out of range, a missing file).
    #[error("{path}: {reason}")]
    Meta { path: PathBuf, reason: String },

    /// An episode's Parquet file could not be decoded, or its schema is not the dataset's.
    #[error("{path}: {reason}; the episode file is damaged or was not written for this dataset")]
    Parquet { path: PathBuf, reason: String },

    /// An episode's Parquet file could not be encoded.
    #[error("{path}: cannot write the episode file ({reason})")]
    ParquetWrite { path: PathBuf, reason: String },

    /// A value inside an episode's Parquet file is wrong.
    #[error("{path}, row {row}, column `{column}`: {reason}")]
    Column {
        path: PathBuf,
        row: usize,
        column: String,
        reason: String,
    },

    /// A view's video could not be encoded or decoded (ffmpeg missing or failing, a file
    /// with other frames than its episode).
    #[error("{path}: {reason}")]
    Video { path: PathBuf, reason: String },

    /// `read_episode` was asked for an episode the dataset does not have.
    #[error("{dir} has episodes 0..{episodes}, not episode {episode_index}")]
    NoSuchEpisode {
        dir: PathBuf,
        episode_index: u64,
        episodes: u64,
    },
}

fn line_suffix(line: Option<usize>) -> String {
    match line {
        Some(line) => format!(" line {line}"),
        None => String::new(),
    }
}

impl DatasetError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        DatasetError::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn meta(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        DatasetError::Meta {
            path: path.into(),
            reason: reason.into(),
        }
    }

    pub(crate) fn parquet(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        DatasetError::Parquet {
            path: path.into(),
            reason: reason.into(),
        }
    }
}
