//! `[policy]`, `[policy.model]` and `[policy.scripted]`: which policy runs and how.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use crate::validate::Problems;

/// Which policy the `policy` role runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// Chunks from a trajectory file or a generated reaching motion; no network. Read
    /// under its old name `"replay"` too.
    #[serde(alias = "replay")]
    Scripted,
    /// The EATR-Stereo network.
    Model,
    /// The scripted expert of the MuJoCo task world (`eatr-sim`): reads the task truth
    /// (privileged) and plans with MuJoCo's kinematics. Simulation only (`simrobot.engine =
    /// "mujoco"`).
    Expert,
}

impl PolicyKind {
    pub const ALL: [PolicyKind; 3] = [PolicyKind::Model, PolicyKind::Scripted, PolicyKind::Expert];

    /// The name the config uses.
    pub fn as_str(self) -> &'static str {
        match self {
            PolicyKind::Scripted => "scripted",
            PolicyKind::Model => "model",
            PolicyKind::Expert => "expert",
        }
    }
}

impl std::str::FromStr for PolicyKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        PolicyKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| format!("unknown policy kind {s:?}: one of model, scripted, expert"))
    }
}

/// The policy role.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    #[serde(default = "default_policy_kind")]
    pub kind: PolicyKind,
    /// Inference rate, in Hz.
    #[serde(default = "default_policy_rate")]
    pub rate_hz: f64,
    /// A frame older than this is stale and the policy does not infer on it, in ms.
    #[serde(default = "default_camera_timeout")]
    pub camera_timeout_ms: f64,
    /// A state older than this is stale, in ms.
    #[serde(default = "default_state_timeout")]
    pub state_timeout_ms: f64,
    /// Largest allowed capture-time difference between the frame and the state used, in ms.
    #[serde(default = "default_max_skew")]
    pub max_skew_ms: f64,
    /// Instruction used until one arrives on `<prefix>/task/instruction` when no task runs
    /// (with a task, its first subtask's instruction: [`crate::Config::initial_instruction`]).
    #[serde(default = "default_instruction")]
    pub instruction: String,
    /// `[policy.scripted]` (read under its old name `[policy.replay]` too).
    #[serde(default, alias = "replay")]
    pub scripted: ScriptedConfig,
    #[serde(default)]
    pub model: ModelConfig,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            kind: default_policy_kind(),
            rate_hz: default_policy_rate(),
            camera_timeout_ms: default_camera_timeout(),
            state_timeout_ms: default_state_timeout(),
            max_skew_ms: default_max_skew(),
            instruction: default_instruction(),
            scripted: ScriptedConfig::default(),
            model: ModelConfig::default(),
        }
    }
}

/// Variants of the EATR-Stereo network (POLICY-SPEC; the method's nine configurations).
pub const MODEL_VARIANTS: [&str; 9] = [
    "mono",
    "wide",
    "gr00t",
    "stereopolicy",
    "main-xattn",
    "cvat",
    "cvat-flat",
    "stereo-route",
    "eatr",
];

/// Width presets of the network.
pub const MODEL_PRESETS: [&str; 3] = ["tiny", "cpu", "paper"];

/// Frozen backbone of the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackboneKind {
    /// A deterministic random frozen patch encoder and hashed word embedding: no download.
    Seeded,
    /// EfficientNet-Lite0 ImageNet features and all-MiniLM-L6-v2 text tokens (fetched
    /// by `tools/fetch-encoders.sh`).
    Pretrained,
}

/// The EATR-Stereo network of `policy.kind = "model"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// One of [`MODEL_VARIANTS`].
    #[serde(default = "default_model_variant")]
    pub variant: String,
    /// One of [`MODEL_PRESETS`].
    #[serde(default = "default_model_preset")]
    pub preset: String,
    #[serde(default = "default_backbone")]
    pub backbone: BackboneKind,
    /// A weights file (`eatrctl model init` writes one); relative paths are relative to the
    /// config file. Unset: weights are initialised from `seed` on first run and kept in
    /// `cache_dir`, so every run with the same seed uses the same network.
    #[serde(default)]
    pub weights: Option<PathBuf>,
    /// Seed of the initial weights and of the seeded backbone.
    #[serde(default)]
    pub seed: u64,
    /// Where initialised weights are cached. Unset: `$EATR_CACHE_DIR`, else
    /// `$XDG_CACHE_HOME/eatr`, else `~/.cache/eatr`.
    #[serde(default)]
    pub cache_dir: Option<PathBuf>,
    /// Directory of the pretrained encoders (`tools/fetch-encoders.sh`). Unset:
    /// `$EATR_ENCODERS_DIR`, else `<cache_dir>/encoders`.
    #[serde(default)]
    pub encoders_dir: Option<PathBuf>,
    /// Seed of the sampler's noise (each inference draws fresh noise from this stream).
    #[serde(default)]
    pub noise_seed: u64,
    /// Feature-map stride of the pretrained image encoder: 16 (300 tokens per 240 x 320
    /// view) or 32 (80 tokens).
    #[serde(default = "default_feature_stride")]
    pub feature_stride: usize,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            variant: default_model_variant(),
            preset: default_model_preset(),
            backbone: default_backbone(),
            weights: None,
            seed: 0,
            cache_dir: None,
            encoders_dir: None,
            noise_seed: 0,
            feature_stride: default_feature_stride(),
        }
    }
}

fn default_feature_stride() -> usize {
    16
}
fn default_model_variant() -> String {
    "eatr".into()
}
fn default_model_preset() -> String {
    "cpu".into()
}
fn default_backbone() -> BackboneKind {
    BackboneKind::Seeded
}
fn default_policy_kind() -> PolicyKind {
    PolicyKind::Scripted
}
fn default_policy_rate() -> f64 {
    10.0
}
fn default_camera_timeout() -> f64 {
    200.0
}
fn default_state_timeout() -> f64 {
    50.0
}
fn default_max_skew() -> f64 {
    100.0
}
fn default_instruction() -> String {
    "search for the bottle and put it in the red basket".into()
}

/// Where a scripted policy takes its motion from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScriptedSource {
    /// A smooth periodic reaching motion of both arms, started from the measured pose.
    Reach,
    /// `scripted.file`: one row of joint targets per executor tick (CSV or JSON).
    File,
}

/// The scripted policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScriptedConfig {
    #[serde(default = "default_scripted_source")]
    pub source: ScriptedSource,
    /// Trajectory file for `source = "file"`; relative paths are relative to the config file.
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// Start again from the first row after the last one (otherwise hold the last row).
    #[serde(default = "default_true")]
    pub loop_file: bool,
    /// Period of one reach out and back, in s.
    #[serde(default = "default_reach_period")]
    pub reach_period_s: f64,
    /// Peak shoulder/elbow excursion of the reach, in rad.
    #[serde(default = "default_reach_amplitude")]
    pub reach_amplitude_rad: f64,
    /// Time over which the motion fades in from the measured pose, in s.
    #[serde(default = "default_reach_ramp")]
    pub ramp_in_s: f64,
    /// Artificial delay between assembling an observation and publishing its chunk, in ms,
    /// so the robot loop sees a model's latency.
    #[serde(default)]
    pub latency_ms: f64,
    /// CPU time burnt per inference, in ms, so the robot loop can be tested next to a busy
    /// policy process (0 = none).
    #[serde(default)]
    pub compute_ms: f64,
}

impl Default for ScriptedConfig {
    fn default() -> Self {
        Self {
            source: default_scripted_source(),
            file: None,
            loop_file: true,
            reach_period_s: default_reach_period(),
            reach_amplitude_rad: default_reach_amplitude(),
            ramp_in_s: default_reach_ramp(),
            latency_ms: 0.0,
            compute_ms: 0.0,
        }
    }
}

fn default_scripted_source() -> ScriptedSource {
    ScriptedSource::Reach
}
fn default_true() -> bool {
    true
}
fn default_reach_period() -> f64 {
    8.0
}
fn default_reach_amplitude() -> f64 {
    0.5
}
fn default_reach_ramp() -> f64 {
    3.0
}

impl PolicyConfig {
    /// Problems of `[policy]` and its sub-tables.
    pub(crate) fn validate(&self, p: &mut Problems) {
        let policy = self;
        p.rate_hz("policy.rate_hz", policy.rate_hz);
        p.duration_ms("policy.camera_timeout_ms", policy.camera_timeout_ms);
        p.duration_ms("policy.state_timeout_ms", policy.state_timeout_ms);
        p.duration_ms("policy.max_skew_ms", policy.max_skew_ms);
        if policy.instruction.len() > 256 {
            p.push(
                "policy.instruction",
                format!(
                    "must be at most 256 bytes of UTF-8, got {}",
                    policy.instruction.len()
                ),
            );
        }
        let model = &policy.model;
        if !MODEL_VARIANTS.contains(&model.variant.as_str()) {
            p.push(
                "policy.model.variant",
                format!(
                    "unknown variant {:?}; expected one of {}",
                    model.variant,
                    MODEL_VARIANTS.join(", ")
                ),
            );
        }
        if !MODEL_PRESETS.contains(&model.preset.as_str()) {
            p.push(
                "policy.model.preset",
                format!(
                    "unknown preset {:?}; expected one of {}",
                    model.preset,
                    MODEL_PRESETS.join(", ")
                ),
            );
        }
        if ![16, 32].contains(&model.feature_stride) {
            p.push(
                "policy.model.feature_stride",
                format!("must be 16 or 32, got {}", model.feature_stride),
            );
        }
        let scripted = &policy.scripted;
        if scripted.source == ScriptedSource::File && scripted.file.is_none() {
            p.push(
                "policy.scripted.file",
                "required when policy.scripted.source = \"file\"",
            );
        }
        p.duration_s("policy.scripted.reach_period_s", scripted.reach_period_s);
        p.non_negative(
            "policy.scripted.reach_amplitude_rad",
            scripted.reach_amplitude_rad,
        );
        p.duration_s("policy.scripted.ramp_in_s", scripted.ramp_in_s);
        p.delay_ms("policy.scripted.latency_ms", scripted.latency_ms);
        p.delay_ms("policy.scripted.compute_ms", scripted.compute_ms);
    }
}
