//! One loaded policy: frozen backbone + network + normalisation + sampler noise, turning raw
//! observations (two RGB views, the instruction, the last K raw states) into a chunk of raw
//! joint targets.

use candle_core::{Device, Tensor};
use std::collections::BTreeMap;
use std::path::Path;

use super::backbone::{side_by_side, Backbone, BackboneConfig, Image, SeededBackbone};
use super::config::NetConfig;
use super::file::{FileError, Normalisation, WeightsFile, BACKBONE_KEY, NETWORK_KEY};
use super::kernels::KernelPath;
use super::model::{BuildError, EatrStereo, Observation};
use super::rng::SplitMix64;
use super::tensors::Scope;

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Kernels(#[from] super::kernels::KernelsError),
    #[error(transparent)]
    File(#[from] FileError),
    #[error("{path}: {source}")]
    Build {
        path: String,
        source: Box<BuildError>,
    },
    #[error("{path}: the file has no `{key}` metadata; write it with `eatrctl model init` or give --variant and --preset")]
    NoMetadata { path: String, key: &'static str },
    #[error("{0}")]
    Backbone(String),
    #[error("inference: {0}")]
    Inference(#[from] candle_core::Error),
    #[error("observation: {0}")]
    Observation(String),
}

/// Everything `init` writes: tensors and metadata of a complete weights file.
pub struct InitialWeights {
    pub tensors: BTreeMap<String, Tensor>,
    pub metadata: BTreeMap<String, String>,
}

/// Draws every tensor of `config` from `seed` (bit-identical for the same seed), with the
/// given backbone and normalisation.
pub fn init_weights(
    config: &NetConfig,
    backbone: &BackboneConfig,
    normalisation: &Normalisation,
    seed: u64,
) -> Result<InitialWeights, PolicyError> {
    let device = Device::Cpu;
    let scope = Scope::seeded(seed, &device);
    EatrStereo::load(config, &scope).map_err(|source| PolicyError::Build {
        path: "<init>".into(),
        source: Box::new(source),
    })?;
    if let BackboneConfig::Pretrained { stride, .. } = backbone {
        super::pretrained::Adapters::load(&scope, *stride, config.token_width)
            .map_err(|e| PolicyError::Backbone(e.to_string()))?;
    }
    let mut tensors = scope.created();
    tensors.extend(normalisation.tensors(&device)?);
    let mut metadata = BTreeMap::new();
    metadata.insert(
        NETWORK_KEY.to_string(),
        serde_json::to_string(config).expect("config serialises"),
    );
    metadata.insert(
        BACKBONE_KEY.to_string(),
        serde_json::to_string(backbone).expect("backbone config serialises"),
    );
    Ok(InitialWeights { tensors, metadata })
}

/// A loaded EATR-Stereo policy.
pub struct EatrPolicy {
    net: EatrStereo,
    backbone: Box<dyn Backbone>,
    normalisation: Normalisation,
    noise: SplitMix64,
    text: Option<(String, Tensor)>,
    device: Device,
    model_id: String,
    kernels: KernelPath,
}

impl EatrPolicy {
    /// Loads a weights file with its metadata; `noise_seed` seeds the sampler's noise;
    /// `encoders_dir` holds the pretrained encoders (used only by a `pretrained` backbone).
    pub fn load(path: &Path, noise_seed: u64, encoders_dir: &Path) -> Result<Self, PolicyError> {
        // First: a bad EATR_POLICY_KERNELS is the error, not a tensor that failed to load.
        let kernels = super::kernels::selected()?;
        let device = Device::Cpu;
        let file = WeightsFile::read(path, &device)?;
        let shown = path.display().to_string();
        let config = file
            .network
            .clone()
            .ok_or_else(|| PolicyError::NoMetadata {
                path: shown.clone(),
                key: NETWORK_KEY,
            })?;
        let backbone_config: BackboneConfig = match file.metadata.get(BACKBONE_KEY) {
            Some(json) => serde_json::from_str(json).map_err(|e| {
                PolicyError::File(FileError::Metadata {
                    path: path.into(),
                    key: BACKBONE_KEY,
                    reason: e.to_string(),
                })
            })?,
            None => {
                return Err(PolicyError::NoMetadata {
                    path: shown,
                    key: BACKBONE_KEY,
                })
            }
        };
        // The metadata is checked before anything is sized by it.
        let problems = backbone_config.problems();
        if !problems.is_empty() {
            return Err(PolicyError::File(FileError::Metadata {
                path: path.into(),
                key: BACKBONE_KEY,
                reason: problems.join("; "),
            }));
        }
        let problems = config.problems();
        if !problems.is_empty() {
            return Err(PolicyError::Build {
                path: shown,
                source: Box::new(BuildError::Config(problems)),
            });
        }
        let normalisation = Normalisation::from_file(&file, config.state_dim, config.action_dim)?;
        let scope = Scope::from_tensors(file.tensors, &device);
        let net = EatrStereo::load(&config, &scope).map_err(|source| PolicyError::Build {
            path: shown.clone(),
            source: Box::new(source),
        })?;
        let backbone: Box<dyn Backbone> = match backbone_config {
            BackboneConfig::Seeded {
                seed,
                patch_px,
                max_text_tokens,
            } => Box::new(
                SeededBackbone::new(seed, patch_px, max_text_tokens, config.token_width, &device)
                    .map_err(|e| PolicyError::Backbone(e.to_string()))?,
            ),
            BackboneConfig::Pretrained {
                stride,
                max_text_tokens,
            } => Box::new(
                super::pretrained::PretrainedBackbone::load(
                    &scope,
                    encoders_dir,
                    stride,
                    max_text_tokens,
                    config.token_width,
                    &device,
                )
                .map_err(|e| PolicyError::Backbone(format!("{shown}: {e}")))?,
            ),
        };
        let preset = config
            .preset
            .map_or("custom".to_string(), |p| p.to_string());
        let model_id = format!("{}-{preset}", config.variant);
        Ok(Self {
            net,
            backbone,
            normalisation,
            noise: SplitMix64::new(noise_seed),
            text: None,
            device,
            model_id,
            kernels,
        })
    }

    /// Restarts the sampler's noise from `noise_seed`: an episode run again from the same
    /// seed then draws the same chunks.
    pub fn reseed_noise(&mut self, noise_seed: u64) {
        self.noise = SplitMix64::new(noise_seed);
    }

    /// `<variant>-<preset>`, for health and chunk stamps.
    pub fn model_id(&self) -> &str {
        &self.model_id
    }

    /// The kernels the network runs on (for the start-up log and status).
    pub fn kernels(&self) -> KernelPath {
        self.kernels
    }

    pub fn backbone_name(&self) -> String {
        self.backbone.name()
    }

    pub fn config(&self) -> &NetConfig {
        self.net.config()
    }

    /// Tokenises `instruction` unless it is the one already cached; true when it did.
    pub fn set_instruction(&mut self, instruction: &str) -> Result<bool, PolicyError> {
        if self.text.as_ref().is_some_and(|(t, _)| t == instruction) {
            return Ok(false);
        }
        let tokens = self.backbone.encode_text(instruction)?;
        self.text = Some((instruction.to_string(), tokens));
        Ok(true)
    }

    /// A chunk of raw targets, `horizon` rows of `action_dim`, row-major. `history` holds
    /// the last K raw states, oldest first, each `state_dim` long.
    pub fn infer(
        &mut self,
        primary: &Image<'_>,
        auxiliary: &Image<'_>,
        history: &[Vec<f32>],
        out: &mut [f32],
    ) -> Result<(), PolicyError> {
        let config = self.net.config();
        let (k, ds, h, da) = (
            config.history,
            config.state_dim,
            config.horizon,
            config.action_dim,
        );
        if history.len() != k || history.iter().any(|s| s.len() != ds) {
            return Err(PolicyError::Observation(format!(
                "history must be {k} states of {ds} values"
            )));
        }
        if out.len() != h * da {
            return Err(PolicyError::Observation(format!(
                "output buffer holds {} values, the chunk has {}",
                out.len(),
                h * da
            )));
        }
        let l = match &self.text {
            Some((_, tokens)) => tokens.clone(),
            None => {
                return Err(PolicyError::Observation(
                    "no instruction set (call set_instruction first)".into(),
                ))
            }
        };
        // Inside candle's own rayon pool: the products still left to candle's matmul (the
        // backbone's) split over rayon, and from a worker of that pool a split is a steal,
        // not a wake-up of a sleeping pool. (The network's own kernels use the barrier pool.)
        let device = self.device.clone();
        let this = &mut *self;
        let chunk = device.with_context(move || this.run_step(primary, auxiliary, l, history))?;
        let norm = &self.normalisation;
        for (i, (dst, v)) in out.iter_mut().zip(chunk).enumerate() {
            let j = i % da;
            *dst = v * norm.action_std[j] + norm.action_mean[j];
        }
        Ok(())
    }

    /// Backbone, context and sampler for one step; the chunk still normalised.
    fn run_step(
        &mut self,
        primary: &Image<'_>,
        auxiliary: &Image<'_>,
        l: Tensor,
        history: &[Vec<f32>],
    ) -> Result<Vec<f32>, PolicyError> {
        let config = self.net.config();
        let (k, ds, h, da, variant) = (
            config.history,
            config.state_dim,
            config.horizon,
            config.action_dim,
            config.variant,
        );
        let (m, a) = if variant.wide_image() {
            let wide = side_by_side(primary, auxiliary);
            let image = Image::new(primary.width_px, primary.height_px, &wide)
                .expect("side_by_side keeps the primary's size");
            let w = self.backbone.encode_image(&image)?;
            (w.clone(), w)
        } else {
            let m = self.backbone.encode_image(primary)?;
            let a = if variant.uses_auxiliary() {
                self.backbone.encode_image(auxiliary)?
            } else {
                m.clone()
            };
            (m, a)
        };
        let norm = &self.normalisation;
        let mut states = Vec::with_capacity(k * ds);
        for state in history {
            for (i, v) in state.iter().enumerate() {
                states.push((v - norm.state_mean[i]) / norm.state_std[i]);
            }
        }
        let s = Tensor::from_vec(states, (1, k, ds), &self.device)?;
        let noise: Vec<f32> = (0..h * da).map(|_| self.noise.normal_f32()).collect();
        let noise = Tensor::from_vec(noise, (1, h, da), &self.device)?;
        let obs = Observation {
            m: &m,
            a: &a,
            l: &l,
            s: &s,
        };
        self.net.check(&obs).map_err(PolicyError::Observation)?;
        let ctx = self.net.step_context(&obs)?;
        Ok(self
            .net
            .sample(&ctx, &noise)?
            .flatten_all()?
            .to_vec1::<f32>()?)
    }
}
