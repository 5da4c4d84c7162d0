//! Making a recording that was cut short whole again (`eatrctl record --recover`).
//!
//! A recorder killed mid-write (or a power loss) leaves `<name>.partial`: every message up to
//! its last synced chunk, but no summary, index or end marker, so tools that seek by the index
//! (Foxglove, `mcap` readers) refuse it. [`recover`] reads it as far as it reads and writes
//! the same messages, channels, schemas and `eatr` metadata to a finished file: `<name>` for a
//! `.partial` input, the input itself otherwise.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::reader::Truncation;
use crate::writer::{create_partial, finish_and_publish, open_mcap, partial_path};
use crate::{ReadError, Reader, WriteError, METADATA_NAME};

/// Why a recording could not be recovered.
#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error(
        "{output} exists; the recovered recording would replace it: move it away, then recover again"
    )]
    OutputExists { output: PathBuf },
}

/// What [`recover`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovery {
    /// The finished recording.
    pub output: PathBuf,
    /// Messages it holds.
    pub messages: u64,
    /// Where the input had been cut; `None`: it was already finished and nothing was written.
    pub cut: Option<Truncation>,
}

/// The finished file a recovery of `input` writes: `input` without its `.partial`, or
/// `input` itself.
pub fn recovered_path(input: &Path) -> PathBuf {
    match input.to_str().and_then(|s| s.strip_suffix(".partial")) {
        Some(stem) if !stem.is_empty() => PathBuf::from(stem),
        _ => input.to_path_buf(),
    }
}

/// Rewrites the recording `input` with its summary and index (see the module docs).
pub fn recover(input: &Path) -> Result<Recovery, RecoverError> {
    let reader = Reader::open(input)?;
    let output = recovered_path(input);
    let Some(cut) = reader.truncation().cloned() else {
        let mut messages = 0;
        reader.for_each_message(|_| {
            messages += 1;
            Ok(())
        })?;
        return Ok(Recovery {
            output: input.to_path_buf(),
            messages,
            cut: None,
        });
    };
    if output != input && std::fs::symlink_metadata(&output).is_ok() {
        return Err(RecoverError::OutputExists { output });
    }
    // Written beside the output and moved over it at the end: an input under its final name
    // is replaced only by a finished file.
    let staging = if output == input {
        partial_path(input)
    } else {
        partial_path(&PathBuf::from(format!("{}.recovering", output.display())))
    };
    let file = create_partial(&staging)?;
    let mcap_error = |e: mcap::McapError| WriteError::Mcap {
        path: staging.clone(),
        message: e.to_string(),
    };
    let mut writer = open_mcap(
        file,
        concat!("eatr-recording ", env!("CARGO_PKG_VERSION"), " (recovered)"),
    )
    .map_err(mcap_error)?;
    if !reader.joint_names().is_empty() {
        let names = serde_json::to_string(reader.joint_names()).expect("names serialise");
        writer
            .write_metadata(&mcap::records::Metadata {
                name: METADATA_NAME.to_string(),
                metadata: BTreeMap::from([("joint_names".to_string(), names)]),
            })
            .map_err(mcap_error)?;
    }
    let mut messages = 0u64;
    let mut write_failure = None;
    reader.for_each_message(|message| {
        if write_failure.is_none() {
            match writer.write(message) {
                Ok(()) => messages += 1,
                Err(e) => write_failure = Some(e),
            }
        }
        Ok(())
    })?;
    if let Some(e) = write_failure {
        return Err(mcap_error(e).into());
    }
    finish_and_publish(writer, &staging, &output)?;
    if output != input {
        std::fs::remove_file(input).map_err(|source| WriteError::Finish {
            path: input.to_path_buf(),
            source,
        })?;
    }
    Ok(Recovery {
        output,
        messages,
        cut: Some(cut),
    })
}
