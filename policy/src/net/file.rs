//! Weights files: safetensors with the network's configuration in the metadata
//! (`eatr.network`, JSON of [`NetConfig`]), the frozen backbone's (`eatr.backbone`) and the
//! normalisation statistics as tensors (`norm.state.mean`, `norm.state.std`,
//! `norm.action.mean`, `norm.action.std`).

use candle_core::safetensors::Load;
use candle_core::{DType, Device, Tensor};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use super::config::NetConfig;

/// Metadata key of the network configuration.
pub const NETWORK_KEY: &str = "eatr.network";
/// Metadata key of the backbone configuration.
pub const BACKBONE_KEY: &str = "eatr.backbone";
/// Metadata key of the file format.
pub const FORMAT_KEY: &str = "eatr.format";
/// The format this build writes and reads.
pub const FORMAT: &str = "eatr-stereo/1";

#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a safetensors file: {source}")]
    Format {
        path: PathBuf,
        source: safetensors::SafeTensorError,
    },
    #[error("{path}: metadata `{key}`: {reason}")]
    Metadata {
        path: PathBuf,
        key: &'static str,
        reason: String,
    },
    #[error("{path}: tensor `{name}`: {reason}")]
    Tensor {
        path: PathBuf,
        name: String,
        reason: String,
    },
}

/// A weights file in memory.
#[derive(Debug)]
pub struct WeightsFile {
    pub path: PathBuf,
    /// The network configuration, when the file carries one.
    pub network: Option<NetConfig>,
    /// Every metadata entry.
    pub metadata: HashMap<String, String>,
    /// Every tensor, floats converted to f32.
    pub tensors: HashMap<String, Tensor>,
}

/// Longest safetensors header [`WeightsFile::read_network`] reads (the format's own limit).
const MAX_HEADER_BYTES: u64 = 100_000_000;

impl WeightsFile {
    /// The network configuration of the file at `path` from its header alone (no tensor is
    /// read): what a pre-start check needs. `None` when the file carries none.
    pub fn read_network(path: &Path) -> Result<Option<NetConfig>, FileError> {
        let read_error = |source| FileError::Read {
            path: path.into(),
            source,
        };
        let mut file = std::fs::File::open(path).map_err(read_error)?;
        let file_bytes = file.metadata().map_err(read_error)?.len();
        Self::read_network_from(path, &mut file, file_bytes)
    }

    /// [`Self::read_network`] of a file of `file_bytes` read from `source` (`path` names it).
    pub fn read_network_from(
        path: &Path,
        source: &mut impl std::io::Read,
        file_bytes: u64,
    ) -> Result<Option<NetConfig>, FileError> {
        let read_error = |source| FileError::Read {
            path: path.into(),
            source,
        };
        let bad = |reason: String| FileError::Metadata {
            path: path.into(),
            key: NETWORK_KEY,
            reason,
        };
        let mut length = [0u8; 8];
        source.read_exact(&mut length).map_err(read_error)?;
        let header_bytes = u64::from_le_bytes(length);
        if header_bytes > MAX_HEADER_BYTES || header_bytes.saturating_add(8) > file_bytes {
            return Err(bad(format!(
                "the header claims {header_bytes} bytes of a {file_bytes}-byte file: not a safetensors file"
            )));
        }
        let mut header = vec![0u8; header_bytes as usize];
        source.read_exact(&mut header).map_err(read_error)?;
        let header: serde_json::Value = serde_json::from_slice(&header)
            .map_err(|e| bad(format!("the header is not JSON: {e}")))?;
        let Some(json) = header
            .get("__metadata__")
            .and_then(|m| m.get(NETWORK_KEY))
            .and_then(|v| v.as_str())
        else {
            return Ok(None);
        };
        let network: NetConfig = serde_json::from_str(json).map_err(|e| bad(e.to_string()))?;
        let problems = network.problems();
        if !problems.is_empty() {
            return Err(bad(problems.join("; ")));
        }
        Ok(Some(network))
    }

    pub fn read(path: &Path, device: &Device) -> Result<Self, FileError> {
        let bytes = std::fs::read(path).map_err(|source| FileError::Read {
            path: path.into(),
            source,
        })?;
        Self::from_bytes(path, &bytes, device)
    }

    pub fn from_bytes(path: &Path, bytes: &[u8], device: &Device) -> Result<Self, FileError> {
        let st =
            safetensors::SafeTensors::deserialize(bytes).map_err(|source| FileError::Format {
                path: path.into(),
                source,
            })?;
        let (_, header) =
            safetensors::SafeTensors::read_metadata(bytes).map_err(|source| FileError::Format {
                path: path.into(),
                source,
            })?;
        let metadata = header.metadata().clone().unwrap_or_default();
        let network = match metadata.get(NETWORK_KEY) {
            Some(json) => Some(serde_json::from_str(json).map_err(|e| FileError::Metadata {
                path: path.into(),
                key: NETWORK_KEY,
                reason: e.to_string(),
            })?),
            None => None,
        };
        if let Some(format) = metadata.get(FORMAT_KEY) {
            if format != FORMAT {
                return Err(FileError::Metadata {
                    path: path.into(),
                    key: FORMAT_KEY,
                    reason: format!("`{format}` is not `{FORMAT}`, the format this build reads"),
                });
            }
        }
        let mut tensors = HashMap::new();
        for (name, view) in st.tensors() {
            let tensor_error = |reason: String| FileError::Tensor {
                path: path.into(),
                name: name.clone(),
                reason,
            };
            let tensor = view.load(device).map_err(|e| tensor_error(e.to_string()))?;
            let tensor = match tensor.dtype() {
                // Re-allocated one by one after loading: used straight from the load, the
                // expert's products ran ~20 % slower (measured, `examples/step_breakdown.rs`
                // with a file; the cause is the placement of candle's copies, not the values).
                DType::F32 => Tensor::from_vec(
                    tensor
                        .flatten_all()
                        .and_then(|t| t.to_vec1::<f32>())
                        .map_err(|e| tensor_error(e.to_string()))?,
                    tensor.dims(),
                    device,
                )
                .map_err(|e| tensor_error(e.to_string()))?,
                DType::I64 | DType::U32 | DType::U8 => tensor,
                DType::F16 | DType::BF16 | DType::F64 => tensor
                    .to_dtype(DType::F32)
                    .map_err(|e| tensor_error(e.to_string()))?,
                other => {
                    return Err(tensor_error(format!(
                        "dtype {other:?} is not supported (f32, f16, bf16, f64 or i64)"
                    )))
                }
            };
            tensors.insert(name, tensor);
        }
        Ok(Self {
            path: path.into(),
            network,
            metadata,
            tensors,
        })
    }

    /// Writes `tensors` with `metadata` (the format key is added).
    pub fn write(
        path: &Path,
        tensors: &BTreeMap<String, Tensor>,
        metadata: &BTreeMap<String, String>,
    ) -> Result<(), FileError> {
        let mut info = metadata.clone();
        info.insert(FORMAT_KEY.into(), FORMAT.into());
        write_tensors(path, tensors, &info)
    }

    /// A tensor by name, or an error naming it and the file.
    pub fn tensor(&self, name: &str) -> Result<&Tensor, FileError> {
        self.tensors.get(name).ok_or_else(|| FileError::Tensor {
            path: self.path.clone(),
            name: name.into(),
            reason: "missing".into(),
        })
    }
}

/// Writes any tensors as safetensors (with optional metadata), through a temporary file
/// renamed into place so a reader never sees half a file.
pub fn write_tensors(
    path: &Path,
    tensors: &BTreeMap<String, Tensor>,
    metadata: &BTreeMap<String, String>,
) -> Result<(), FileError> {
    let info: HashMap<String, String> = metadata
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let data: Vec<(&String, &Tensor)> = tensors.iter().collect();
    let bytes =
        safetensors::serialize(data, (!info.is_empty()).then_some(info)).map_err(|source| {
            FileError::Format {
                path: path.into(),
                source,
            }
        })?;
    let mut partial = path.as_os_str().to_owned();
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    write_new(&partial, &bytes)
        .and_then(|()| std::fs::rename(&partial, path))
        .map_err(|source| FileError::Write {
            path: path.into(),
            source,
        })
}

/// Writes `bytes` to a file `path` that this call creates: whatever is at `path` (a partial
/// file left by a crash, or a link planted there to have us overwrite its target) is removed
/// first — a link itself, never what it points to — and the file is created exclusively, so a
/// link planted in between makes the write fail instead of following it.
fn write_new(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    match std::fs::symlink_metadata(path) {
        Ok(_) => std::fs::remove_file(path)?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)?;
    file.write_all(bytes)?;
    file.sync_all()
}

/// Normalisation statistics of state and actions: the network sees `(x - mean) / std`.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalisation {
    pub state_mean: Vec<f32>,
    pub state_std: Vec<f32>,
    pub action_mean: Vec<f32>,
    pub action_std: Vec<f32>,
}

impl Normalisation {
    pub const NAMES: [&'static str; 4] = [
        "norm.state.mean",
        "norm.state.std",
        "norm.action.mean",
        "norm.action.std",
    ];

    /// Mean 0, std 1.
    pub fn identity(state_dim: usize, action_dim: usize) -> Self {
        Self {
            state_mean: vec![0.0; state_dim],
            state_std: vec![1.0; state_dim],
            action_mean: vec![0.0; action_dim],
            action_std: vec![1.0; action_dim],
        }
    }

    /// The statistics of a file, checked against the network's widths; a std must be
    /// finite and positive.
    pub fn from_file(
        file: &WeightsFile,
        state_dim: usize,
        action_dim: usize,
    ) -> Result<Self, FileError> {
        let read = |name: &str, len: usize| -> Result<Vec<f32>, FileError> {
            let tensor = file.tensor(name)?;
            let error = |reason: String| FileError::Tensor {
                path: file.path.clone(),
                name: name.into(),
                reason,
            };
            if tensor.dims() != [len] {
                return Err(error(format!(
                    "shape {:?}, expected [{len}]",
                    tensor.dims()
                )));
            }
            tensor.to_vec1::<f32>().map_err(|e| error(e.to_string()))
        };
        let stats = Self {
            state_mean: read(Self::NAMES[0], state_dim)?,
            state_std: read(Self::NAMES[1], state_dim)?,
            action_mean: read(Self::NAMES[2], action_dim)?,
            action_std: read(Self::NAMES[3], action_dim)?,
        };
        for (name, values) in [
            (Self::NAMES[1], &stats.state_std),
            (Self::NAMES[3], &stats.action_std),
        ] {
            if let Some((i, v)) = values
                .iter()
                .enumerate()
                .find(|(_, v)| !(v.is_finite() && **v > 0.0))
            {
                return Err(FileError::Tensor {
                    path: file.path.clone(),
                    name: name.into(),
                    reason: format!("entry {i} is {v}; a std must be finite and positive"),
                });
            }
        }
        Ok(stats)
    }

    /// The four tensors, for writing.
    pub fn tensors(&self, device: &Device) -> candle_core::Result<BTreeMap<String, Tensor>> {
        let mut out = BTreeMap::new();
        for (name, values) in Self::NAMES.iter().zip([
            &self.state_mean,
            &self.state_std,
            &self.action_mean,
            &self.action_std,
        ]) {
            out.insert(
                (*name).to_string(),
                Tensor::from_slice(values, values.len(), device)?,
            );
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_planted_at_the_partial_path_is_replaced_not_followed() {
        let dir = std::env::temp_dir().join(format!("eatr-weights-link-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let victim = dir.join("victim.txt");
        std::fs::write(&victim, "keep me").unwrap();
        let weights = dir.join("w.safetensors");
        std::os::unix::fs::symlink(&victim, dir.join("w.safetensors.partial")).unwrap();
        let device = Device::Cpu;
        let mut tensors = BTreeMap::new();
        tensors.insert(
            "x".to_string(),
            Tensor::from_vec(vec![1f32, 2.0], 2, &device).unwrap(),
        );
        write_tensors(&weights, &tensors, &BTreeMap::new()).unwrap();
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep me");
        let read = WeightsFile::read(&weights, &device).unwrap();
        assert_eq!(read.tensors["x"].to_vec1::<f32>().unwrap(), [1.0, 2.0]);
        assert!(!dir.join("w.safetensors.partial").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
