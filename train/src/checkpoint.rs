//! Checkpoints and trained weights: both are weights files (`eatr-stereo/1`: the network's
//! tensors, `norm.*`, `eatr.network`, `eatr.backbone`), so `eatrd policy` and `eatrctl model`
//! load either unchanged. A checkpoint also holds AdamW's moments (`adamw.m.*`, `adamw.v.*`)
//! and, like the weights, the run's record under `eatr.train`: steps done, the run's settings
//! and the dataset's fingerprint — a resume refuses other settings or other data, so that
//! the continued run is the run it continues.

use candle_core::{Device, Tensor};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use eatr_policy::net::file::WeightsFile;

use crate::optimizer::{FIRST_MOMENT_PREFIX, SECOND_MOMENT_PREFIX};
use crate::trainer::{TrainConfig, TrainError, Trainer};

/// Metadata key of the run record.
pub const TRAIN_KEY: &str = "eatr.train";

/// What data a run trained on: enough to refuse resuming on other data.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DatasetFingerprint {
    pub episodes: u64,
    pub frames: u64,
    /// sha256 over every normalised state and action (little-endian f32) in order, hex.
    pub digest: String,
}

/// How the weights were made.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunRecord {
    pub steps_done: u64,
    pub config: TrainConfig,
    pub dataset: DatasetFingerprint,
    /// The weights the run started from (a file, or `seed N`).
    pub init: String,
    /// Wall time of the run so far, s (summed over resumed parts).
    pub wall_s: f64,
}

/// A checkpoint read back.
pub struct Checkpoint {
    /// Every tensor but the optimizer's (network, `norm.*`).
    pub weights: HashMap<String, Tensor>,
    pub optimizer: BTreeMap<String, Tensor>,
    pub record: RunRecord,
    /// The file's metadata (network, backbone, run record).
    pub metadata: HashMap<String, String>,
}

/// Writes the trainer's weights with `extra` tensors (`norm.*`) and `metadata`, and the run
/// record; with `with_optimizer`, AdamW's moments too (a checkpoint).
pub fn write(
    path: &Path,
    trainer: &Trainer,
    extra: &BTreeMap<String, Tensor>,
    metadata: &BTreeMap<String, String>,
    record: &RunRecord,
    with_optimizer: bool,
) -> Result<(), TrainError> {
    let mut tensors = trainer.weights()?;
    tensors.extend(extra.iter().map(|(k, v)| (k.clone(), v.clone())));
    if with_optimizer {
        tensors.extend(trainer.optimizer_state()?);
    }
    let mut metadata = metadata.clone();
    metadata.insert(
        TRAIN_KEY.to_string(),
        serde_json::to_string(record).expect("the run record serialises"),
    );
    WeightsFile::write(path, &tensors, &metadata)
        .map_err(|e| TrainError::Data(format!("writing {}: {e}", path.display())))
}

/// Reads a checkpoint; an error names the file and what is missing.
pub fn read(path: &Path) -> Result<Checkpoint, String> {
    let file = WeightsFile::read(path, &Device::Cpu).map_err(|e| e.to_string())?;
    let record_json = file.metadata.get(TRAIN_KEY).ok_or_else(|| {
        format!(
            "{}: no `{TRAIN_KEY}` metadata: not a checkpoint of `eatrctl train`",
            path.display()
        )
    })?;
    let record: RunRecord = serde_json::from_str(record_json)
        .map_err(|e| format!("{}: `{TRAIN_KEY}` is not a run record: {e}", path.display()))?;
    let mut weights = HashMap::new();
    let mut optimizer = BTreeMap::new();
    for (name, tensor) in file.tensors {
        if name.starts_with(FIRST_MOMENT_PREFIX) || name.starts_with(SECOND_MOMENT_PREFIX) {
            optimizer.insert(name, tensor);
        } else {
            weights.insert(name, tensor);
        }
    }
    if optimizer.is_empty() {
        return Err(format!(
            "{}: holds no optimizer state (trained weights, not a checkpoint): resume from a \
             checkpoint file of --checkpoint-dir",
            path.display()
        ));
    }
    Ok(Checkpoint {
        weights,
        optimizer,
        record,
        metadata: file.metadata,
    })
}

/// The fingerprint of normalised `states` and `actions` (frame order).
pub fn fingerprint<'a>(
    episodes: u64,
    frames: impl Iterator<Item = (&'a [f32], &'a [f32])>,
) -> DatasetFingerprint {
    use sha2::Digest;
    let mut hash = sha2::Sha256::new();
    let mut count = 0u64;
    for (state, action) in frames {
        for v in state.iter().chain(action) {
            hash.update(v.to_le_bytes());
        }
        count += 1;
    }
    let digest = hash.finalize().iter().map(|b| format!("{b:02x}")).collect();
    DatasetFingerprint {
        episodes,
        frames: count,
        digest,
    }
}
