//! A disk cache of what the frozen encoder makes of each episode's views
//! (`eatrctl train --feature-cache DIR`), so a run that is stopped, resumed or repeated does
//! not decode and encode every frame again: on the pretrained backbone at stride 16 that took
//! 1792 s of two cores for 29 000 frames, read back from the cache 38 s (BENCHMARKS.md).
//!
//! One directory per (dataset, encoder): its name is a digest of every file of the dataset
//! (relative path, size, modification time) and of the caller's description of the encoder,
//! so a rebuilt dataset or another backbone, stride, token width or view layout never reads
//! another's tokens. In it, one file per episode, written whole under a temporary name and
//! renamed: an interrupted featurisation keeps the episodes it finished.
//!
//! An episode file is `EATRFEAT1\n`, four little-endian u64 (frames, views, tokens a view,
//! values a token) and then the f32 values, frame by frame, view by view. A file whose header
//! or length is not what the episode needs is not read: the episode is encoded again and the
//! file replaced, and the count says so.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

const MAGIC: &[u8; 10] = b"EATRFEAT1\n";
const HEADER_BYTES: u64 = MAGIC.len() as u64 + 4 * 8;

/// Where one (dataset, encoder)'s episode files live.
#[derive(Debug, Clone)]
pub struct FeatureCache {
    dir: PathBuf,
}

/// What a featurisation did with the cache.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CacheCounts {
    /// Episodes read from the cache.
    pub read: u64,
    /// Episodes encoded and written to it.
    pub written: u64,
    /// Episode files that did not fit the episode (replaced).
    pub refused: u64,
}

/// The tokens of one episode: per frame, the primary view's and (where the variant has
/// one) the auxiliary view's.
pub type EpisodeTokens = (Vec<Vec<f32>>, Vec<Vec<f32>>);

/// The shape an episode file must have.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeShape {
    pub frames: u64,
    /// 1 (primary only, or the `wide` image) or 2.
    pub views: u64,
    pub tokens: u64,
    pub width: u64,
}

impl EpisodeShape {
    fn values_per_view(&self) -> usize {
        (self.tokens * self.width) as usize
    }

    fn bytes(&self) -> u64 {
        HEADER_BYTES + self.frames * self.views * self.tokens * self.width * 4
    }
}

impl FeatureCache {
    /// The cache under `root` for the dataset in `dataset_dir` as `encoder` (a description
    /// of everything that makes the tokens) encodes it; made if missing.
    pub fn open(root: &Path, dataset_dir: &Path, encoder: &str) -> Result<Self, String> {
        let mut files = Vec::new();
        list_files(dataset_dir, dataset_dir, &mut files)
            .map_err(|e| format!("{}: {e}", dataset_dir.display()))?;
        files.sort();
        let mut hash = Sha256::new();
        hash.update(encoder.as_bytes());
        for line in &files {
            hash.update([0u8]);
            hash.update(line.as_bytes());
        }
        let digest: String = hash
            .finalize()
            .iter()
            .take(12)
            .map(|b| format!("{b:02x}"))
            .collect();
        let dir = root.join(digest);
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        Ok(Self { dir })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path(&self, episode_index: u64) -> PathBuf {
        self.dir.join(format!("episode_{episode_index:06}.bin"))
    }

    /// The tokens of episode `episode_index` if its file is there; `Err` names what is
    /// wrong with a file that is there and does not fit `shape`.
    pub fn read(
        &self,
        episode_index: u64,
        shape: EpisodeShape,
    ) -> Result<Option<EpisodeTokens>, String> {
        let path = self.path(episode_index);
        let file = match std::fs::File::open(&path) {
            Ok(file) => file,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(format!("{}: {e}", path.display())),
        };
        let bad = |what: String| format!("{}: {what}", path.display());
        let len = file.metadata().map_err(|e| bad(e.to_string()))?.len();
        if len != shape.bytes() {
            return Err(bad(format!(
                "{len} bytes, the episode's tokens take {}",
                shape.bytes()
            )));
        }
        let mut reader = std::io::BufReader::with_capacity(1 << 20, file);
        let mut magic = [0u8; MAGIC.len()];
        reader
            .read_exact(&mut magic)
            .map_err(|e| bad(e.to_string()))?;
        if &magic != MAGIC {
            return Err(bad("not a feature cache file".into()));
        }
        let mut header = [0u64; 4];
        for value in &mut header {
            let mut bytes = [0u8; 8];
            reader
                .read_exact(&mut bytes)
                .map_err(|e| bad(e.to_string()))?;
            *value = u64::from_le_bytes(bytes);
        }
        let want = [shape.frames, shape.views, shape.tokens, shape.width];
        if header != want {
            return Err(bad(format!(
                "made for (frames, views, tokens, width) {header:?}, the episode needs {want:?}"
            )));
        }
        let per_view = shape.values_per_view();
        let mut bytes = vec![0u8; per_view * 4];
        let mut view = || -> Result<Vec<f32>, String> {
            reader
                .read_exact(&mut bytes)
                .map_err(|e| bad(e.to_string()))?;
            let values: Vec<f32> = bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            if values.iter().any(|v| !v.is_finite()) {
                return Err(bad("a NaN or infinity in the tokens".into()));
            }
            Ok(values)
        };
        let (mut primary, mut auxiliary) = (Vec::new(), Vec::new());
        for _ in 0..shape.frames {
            primary.push(view()?);
            if shape.views == 2 {
                auxiliary.push(view()?);
            }
        }
        Ok(Some((primary, auxiliary)))
    }

    /// Writes episode `episode_index`'s tokens (`auxiliary` empty for one view).
    pub fn write(
        &self,
        episode_index: u64,
        primary: &[Vec<f32>],
        auxiliary: &[Vec<f32>],
        shape: EpisodeShape,
    ) -> Result<(), String> {
        let path = self.path(episode_index);
        let tmp = path.with_extension(format!("bin.tmp-{}", std::process::id()));
        let bad = |e: std::io::Error| format!("{}: {e}", tmp.display());
        let views = if auxiliary.is_empty() { 1 } else { 2 };
        let per_view = shape.values_per_view();
        if shape.views != views
            || primary.len() as u64 != shape.frames
            || !(auxiliary.is_empty() || auxiliary.len() == primary.len())
            || primary
                .iter()
                .chain(auxiliary)
                .any(|tokens| tokens.len() != per_view)
        {
            return Err(format!(
                "episode {episode_index}: tokens not of the shape {shape:?}"
            ));
        }
        let file = std::fs::File::create(&tmp).map_err(bad)?;
        let mut out = std::io::BufWriter::with_capacity(1 << 20, file);
        out.write_all(MAGIC).map_err(bad)?;
        for value in [shape.frames, shape.views, shape.tokens, shape.width] {
            out.write_all(&value.to_le_bytes()).map_err(bad)?;
        }
        for (t, tokens) in primary.iter().enumerate() {
            for view in std::iter::once(tokens).chain(auxiliary.get(t)) {
                for v in view {
                    out.write_all(&v.to_le_bytes()).map_err(bad)?;
                }
            }
        }
        out.into_inner()
            .map_err(|e| bad(e.into_error()))?
            .sync_all()
            .map_err(bad)?;
        std::fs::rename(&tmp, &path).map_err(|e| format!("{}: {e}", path.display()))
    }
}

/// Every file under `dir` as `relative path, bytes, modified ns`.
fn list_files(base: &Path, dir: &Path, out: &mut Vec<String>) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let meta = entry.metadata()?;
        let path = entry.path();
        if meta.is_dir() {
            list_files(base, &path, out)?;
        } else {
            let modified = meta
                .modified()
                .ok()
                .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                .map_or(0, |d| d.as_nanos());
            let relative = path.strip_prefix(base).unwrap_or(&path);
            out.push(format!(
                "{}\t{}\t{modified}",
                relative.display(),
                meta.len()
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("eatr-cache-test-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn an_episode_written_reads_back_bit_for_bit_and_a_wrong_file_is_refused() {
        let root = temp_dir("roundtrip");
        let dataset = root.join("dataset");
        std::fs::create_dir_all(dataset.join("data")).unwrap();
        std::fs::write(dataset.join("data/episode_000000.parquet"), b"frames").unwrap();
        let cache = FeatureCache::open(&root.join("cache"), &dataset, "seeded;d=4").unwrap();
        let shape = EpisodeShape {
            frames: 3,
            views: 2,
            tokens: 2,
            width: 4,
        };
        let view = |t: usize, v: usize| -> Vec<f32> {
            (0..8)
                .map(|k| (t * 100 + v * 10 + k) as f32 * 0.5)
                .collect()
        };
        let primary: Vec<Vec<f32>> = (0..3).map(|t| view(t, 0)).collect();
        let auxiliary: Vec<Vec<f32>> = (0..3).map(|t| view(t, 1)).collect();
        assert_eq!(cache.read(7, shape).unwrap(), None, "nothing written yet");
        cache.write(7, &primary, &auxiliary, shape).unwrap();
        assert_eq!(
            cache.read(7, shape).unwrap(),
            Some((primary.clone(), auxiliary.clone()))
        );
        // Another shape: the file is not read.
        let err = cache
            .read(7, EpisodeShape { frames: 4, ..shape })
            .unwrap_err();
        assert!(err.contains("bytes, the episode's tokens take"), "{err}");
        let err = cache
            .read(
                7,
                EpisodeShape {
                    tokens: 4,
                    width: 2,
                    ..shape
                },
            )
            .unwrap_err();
        assert!(
            err.contains("made for (frames, views, tokens, width)"),
            "{err}"
        );
        // A truncated file.
        let path = cache.dir().join("episode_000007.bin");
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 4]).unwrap();
        assert!(cache.read(7, shape).is_err());
        // Tokens of the wrong shape are not written.
        assert!(cache.write(8, &primary[..2], &[], shape).is_err());
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn another_encoder_or_a_changed_dataset_has_its_own_directory() {
        let root = temp_dir("keys");
        let dataset = root.join("dataset");
        std::fs::create_dir_all(dataset.join("data")).unwrap();
        std::fs::write(dataset.join("data/episode_000000.parquet"), b"frames").unwrap();
        let cache_root = root.join("cache");
        let a = FeatureCache::open(&cache_root, &dataset, "seeded;d=4").unwrap();
        let again = FeatureCache::open(&cache_root, &dataset, "seeded;d=4").unwrap();
        assert_eq!(a.dir(), again.dir());
        let other = FeatureCache::open(&cache_root, &dataset, "pretrained;stride=16").unwrap();
        assert_ne!(a.dir(), other.dir());
        std::fs::write(dataset.join("data/episode_000000.parquet"), b"other frames").unwrap();
        let changed = FeatureCache::open(&cache_root, &dataset, "seeded;d=4").unwrap();
        assert_ne!(a.dir(), changed.dir());
        let _ = std::fs::remove_dir_all(&root);
    }
}
