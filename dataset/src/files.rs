//! Where things lie in a dataset directory, and the two ways files are touched: written whole
//! through a temporary file and a rename, read whole with a size bound.

use std::fs::{self, File};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use crate::DatasetError;

pub(crate) const META_DIR: &str = "meta";
pub(crate) const INFO: &str = "meta/info.json";
pub(crate) const EPISODES: &str = "meta/episodes.jsonl";
pub(crate) const TASKS: &str = "meta/tasks.jsonl";
pub(crate) const STATS: &str = "meta/stats.json";
pub(crate) const EPISODES_STATS: &str = "meta/episodes_stats.jsonl";
pub(crate) const MODALITY: &str = "meta/modality.json";
/// `info.json`'s `data_path`, the only layout this crate writes and reads (a template from a
/// file is never expanded into a path: it could point outside the dataset).
pub(crate) const DATA_PATH: &str =
    "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet";

/// `info.json`'s `video_path` of a video dataset (the only one this crate writes and reads).
pub(crate) const VIDEO_PATH: &str =
    "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4";

/// `videos/chunk-CCC/<view key>/episode_EEEEEE.mp4`, relative to the dataset directory.
pub(crate) fn video_file(chunks_size: u64, episode_index: u64, video_key: &str) -> PathBuf {
    let chunk = episode_index / chunks_size.max(1);
    PathBuf::from(format!(
        "videos/chunk-{chunk:03}/{video_key}/episode_{episode_index:06}.mp4"
    ))
}

/// `data/chunk-CCC/episode_EEEEEE.parquet`, relative to the dataset directory.
pub(crate) fn episode_file(chunks_size: u64, episode_index: u64) -> PathBuf {
    let chunk = episode_index / chunks_size.max(1);
    PathBuf::from(format!(
        "data/chunk-{chunk:03}/episode_{episode_index:06}.parquet"
    ))
}

/// Writes `bytes` to `path` whole: into a hidden temporary file beside it, synced, then renamed
/// over `path`, so a reader sees the old file or the new one, never half of one.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    write_atomic_with(path, |file| {
        file.write_all(bytes).map_err(|e| DatasetError::io(path, e))
    })
}

/// [`write_atomic`] with the content written by `fill` into the temporary file.
pub(crate) fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut File) -> Result<(), DatasetError>,
) -> Result<(), DatasetError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    let result = (|| {
        let mut file = File::create(&tmp).map_err(|e| DatasetError::io(&tmp, e))?;
        fill(&mut file)?;
        file.sync_all().map_err(|e| DatasetError::io(&tmp, e))?;
        drop(file);
        fs::rename(&tmp, path).map_err(|e| DatasetError::io(path, e))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Reads a whole text file, refusing one over `max_bytes` before reading it.
pub(crate) fn read_text(path: &Path, max_bytes: u64) -> Result<String, DatasetError> {
    let file = File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let len = file
        .metadata()
        .map_err(|e| DatasetError::io(path, e))?
        .len();
    if len > max_bytes {
        return Err(DatasetError::meta(
            path,
            format!("the file is {len} bytes, more than the {max_bytes} a meta file may have"),
        ));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(max_bytes + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| DatasetError::io(path, e))?;
    if bytes.len() as u64 > max_bytes {
        return Err(DatasetError::meta(
            path,
            "the file grew past its size limit while read",
        ));
    }
    String::from_utf8(bytes).map_err(|e| DatasetError::Json {
        path: path.to_path_buf(),
        line: None,
        reason: format!("not UTF-8 text ({e})"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_files_follow_lerobots_template() {
        assert_eq!(
            episode_file(1000, 7),
            PathBuf::from("data/chunk-000/episode_000007.parquet")
        );
        assert_eq!(
            episode_file(1000, 2345),
            PathBuf::from("data/chunk-002/episode_002345.parquet")
        );
    }
}
