//! The network's shape: presets (POLICY-SPEC's table), the nine variants of the method's
//! study, and the body-group index lists.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Width presets of POLICY-SPEC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// d = 64: unit and parity tests.
    Tiny,
    /// d = 256: the default on a workstation CPU.
    Cpu,
    /// GR00T-scale widths (d = 2048, D = 1536, 16 layers): for a GPU.
    Paper,
}

impl Preset {
    pub const ALL: [Preset; 3] = [Preset::Tiny, Preset::Cpu, Preset::Paper];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Cpu => "cpu",
            Preset::Paper => "paper",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown preset `{s}`; expected one of tiny, cpu, paper"))
    }
}

/// The nine configurations of the method's study. Each one differs only in what context it
/// hands the action expert (and which modules it therefore has); the expert is the same.
///
/// Notation: `L` text tokens, `M` primary-view tokens, `A` auxiliary-view tokens, `C` the
/// Cross-View Auxiliary Tokens (CVAT of `M` querying `A`), `r` the router's per-token gate,
/// `LN_ctx` the context LayerNorm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// GR00T1.7-Mono: the primary view only. Context `LN_ctx([L; M])`; the auxiliary tokens
    /// are not used.
    Mono,
    /// GR00T-Wide: both views side by side as one wide image, resized to one view's size
    /// before the frozen encoder, so each view keeps half its horizontal resolution. Context
    /// `LN_ctx([L; W])` with `W` the wide image's tokens, which arrive in the `M` slot (the
    /// backbone builds them); `A` is not used.
    Wide,
    /// GR00T with its default two-image input: the two views' tokens concatenated, no
    /// cross-view module. Context `LN_ctx([L; M; A])`.
    Gr00t,
    /// StereoPolicy adapted to the backbone: a shared 2-layer stereo transformer
    /// (`stereo.`: self-attention, left↔right cross-attention with 2-D RoPE on queries and
    /// keys, MLP) fuses the two views and its outputs replace the visual tokens. Context
    /// `LN_ctx([L; M'; A'])`.
    Stereopolicy,
    /// Main-XAttn: the primary stream itself is updated by cross-attention to the auxiliary
    /// view (the `cvat.` module with a residual into `M`). Context `LN_ctx([L; M + C])`; the
    /// native primary tokens are not kept.
    MainXattn,
    /// CVAT: native primary tokens kept, the CVAT stream appended without state routing.
    /// Context `LN_ctx([L; M; C])`.
    Cvat,
    /// CVAT-Flat: CVAT gated by the router conditioned on a flat encoding of the whole K x D_s
    /// history (`flat.`). Context `LN_ctx([L; M; r * C])`.
    CvatFlat,
    /// Stereo-Route: the router and body-segmented state encoder of EATR-Stereo, but the
    /// auxiliary stream is the StereoPolicy fusion's primary-aligned output `M'` instead of
    /// CVAT. Context `LN_ctx([L; M; r * M'])`.
    StereoRoute,
    /// EATR-Stereo: CVAT gated per token by the router conditioned on the body-segmented
    /// state encoding (`seg.`). Context `LN_ctx([L; M; r * C])`.
    Eatr,
}

impl Variant {
    pub const ALL: [Variant; 9] = [
        Variant::Mono,
        Variant::Wide,
        Variant::Gr00t,
        Variant::Stereopolicy,
        Variant::MainXattn,
        Variant::Cvat,
        Variant::CvatFlat,
        Variant::StereoRoute,
        Variant::Eatr,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Variant::Mono => "mono",
            Variant::Wide => "wide",
            Variant::Gr00t => "gr00t",
            Variant::Stereopolicy => "stereopolicy",
            Variant::MainXattn => "main-xattn",
            Variant::Cvat => "cvat",
            Variant::CvatFlat => "cvat-flat",
            Variant::StereoRoute => "stereo-route",
            Variant::Eatr => "eatr",
        }
    }

    /// Has the `cvat.` module.
    pub fn has_cvat(self) -> bool {
        matches!(
            self,
            Variant::MainXattn | Variant::Cvat | Variant::CvatFlat | Variant::Eatr
        )
    }

    /// Has the `stereo.` fusion transformer.
    pub fn has_stereo_fusion(self) -> bool {
        matches!(self, Variant::Stereopolicy | Variant::StereoRoute)
    }

    /// Has the router (`router.`) and a state encoder for it.
    pub fn has_router(self) -> bool {
        matches!(
            self,
            Variant::CvatFlat | Variant::StereoRoute | Variant::Eatr
        )
    }

    /// Which state encoder feeds the router.
    pub fn state_encoder(self) -> Option<StateEncoderKind> {
        match self {
            Variant::CvatFlat => Some(StateEncoderKind::Flat),
            Variant::StereoRoute | Variant::Eatr => Some(StateEncoderKind::Segmented),
            _ => None,
        }
    }

    /// Uses the auxiliary view's tokens at all.
    pub fn uses_auxiliary(self) -> bool {
        !matches!(self, Variant::Mono | Variant::Wide)
    }

    /// Reads its visual tokens from one side-by-side image instead of two views.
    pub fn wide_image(self) -> bool {
        self == Variant::Wide
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Variant {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Variant::ALL
            .into_iter()
            .find(|v| v.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Variant::ALL.iter().map(|v| v.name()).collect();
                format!(
                    "unknown variant `{s}`; expected one of {}",
                    names.join(", ")
                )
            })
    }
}

/// The router's state encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateEncoderKind {
    /// `seg.`: one MLP per body group, attention pooling over the groups.
    Segmented,
    /// `flat.`: one MLP over the flattened history.
    Flat,
}

/// One body group of the state vector.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BodyGroup {
    pub name: String,
    /// Indices into the state vector, in the order the encoder reads them.
    pub state_indices: Vec<usize>,
}

/// Every size the network has. Stored as JSON in the weights file's metadata
/// (`eatr.network`), so a file says what it is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetConfig {
    pub variant: Variant,
    /// The preset these widths came from, when they did.
    pub preset: Option<Preset>,
    /// Token width d.
    pub token_width: usize,
    /// CVAT (and stereo fusion) heads n_h.
    pub cvat_heads: usize,
    /// Segment width d_s.
    pub segment_width: usize,
    /// Proprio condition width d_h.
    pub condition_width: usize,
    /// Router hidden width d_r.
    pub router_width: usize,
    /// Expert width D.
    pub expert_width: usize,
    /// Expert heads n_e.
    pub expert_heads: usize,
    /// Expert layers n_l.
    pub expert_layers: usize,
    /// Horizon H (steps per chunk).
    pub horizon: usize,
    /// Action width D_a.
    pub action_dim: usize,
    /// History length K.
    pub history: usize,
    /// State width D_s.
    pub state_dim: usize,
    /// Body groups G, in the segmented encoder's order.
    pub groups: Vec<BodyGroup>,
    /// Layers of the StereoPolicy fusion transformer (`stereo.`).
    pub stereo_layers: usize,
    /// Token grid (rows, columns) of one view, for the fusion's 2-D RoPE; a sequence of any
    /// other length is treated as one row.
    pub token_grid: (usize, usize),
    /// Euler steps of the flow-matching sampler.
    pub euler_steps: usize,
}

/// Rows of `expert.pos_embed.weight` (POLICY-SPEC: `(64, D)`); the horizon cannot exceed it.
pub const POS_EMBED_ROWS: usize = 64;

/// Widest token, segment, condition, router or expert width a file may declare (the `paper`
/// preset's widest is 2048): beyond it a single weight would need gigabytes.
pub const MAX_WIDTH: usize = 8192;
/// Most attention heads of the CVAT, the fusion or the expert.
pub const MAX_HEADS: usize = 128;
/// Most layers of the expert or of the stereo fusion.
pub const MAX_LAYERS: usize = 64;
/// Most Euler steps of the sampler: each one is a full pass of the expert.
pub const MAX_EULER_STEPS: usize = 64;
/// Longest proprio history K.
pub const MAX_HISTORY: usize = 64;
/// Most body groups of the segmented state encoder.
pub const MAX_GROUPS: usize = 64;
/// Largest token grid side of one view.
pub const MAX_GRID_SIDE: usize = 256;

/// The default robot's body groups (POLICY-SPEC): legs 0..11, arms 12..27, head 28..29,
/// waist 30..32, pose 33..36.
pub fn default_groups() -> Vec<BodyGroup> {
    let group = |name: &str, range: std::ops::Range<usize>| BodyGroup {
        name: name.into(),
        state_indices: range.collect(),
    };
    vec![
        group("legs", 0..12),
        group("arms", 12..28),
        group("head", 28..30),
        group("waist", 30..33),
        group("pose", 33..37),
    ]
}

impl NetConfig {
    /// The preset's widths for `variant`, with the default robot's groups.
    pub fn preset(variant: Variant, preset: Preset) -> Self {
        let (d, n_h, d_s, d_h, d_r, big_d, n_e, n_l) = match preset {
            Preset::Tiny => (64, 4, 32, 64, 64, 64, 4, 4),
            Preset::Cpu => (256, 8, 128, 256, 256, 256, 4, 8),
            Preset::Paper => (2048, 16, 256, 512, 1024, 1536, 32, 16),
        };
        Self {
            variant,
            preset: Some(preset),
            token_width: d,
            cvat_heads: n_h,
            segment_width: d_s,
            condition_width: d_h,
            router_width: d_r,
            expert_width: big_d,
            expert_heads: n_e,
            expert_layers: n_l,
            horizon: 30,
            action_dim: 33,
            history: 6,
            state_dim: 37,
            groups: default_groups(),
            stereo_layers: 2,
            token_grid: (15, 20),
            euler_steps: 4,
        }
    }

    /// Every inconsistency, each as one sentence naming the field.
    pub fn problems(&self) -> Vec<String> {
        let mut problems = Vec::new();
        let mut need = |ok: bool, what: String| {
            if !ok {
                problems.push(what)
            }
        };
        // Every count a file declares, in a range a step can run (weights metadata is input
        // like any other: a billion Euler steps would never return).
        for (field, value, min, max) in [
            ("token_width", self.token_width, 1, MAX_WIDTH),
            ("segment_width", self.segment_width, 1, MAX_WIDTH),
            ("condition_width", self.condition_width, 1, MAX_WIDTH),
            ("router_width", self.router_width, 1, MAX_WIDTH),
            ("expert_width", self.expert_width, 1, MAX_WIDTH),
            ("cvat_heads", self.cvat_heads, 1, MAX_HEADS),
            ("expert_heads", self.expert_heads, 1, MAX_HEADS),
            ("expert_layers", self.expert_layers, 1, MAX_LAYERS),
            ("stereo_layers", self.stereo_layers, 0, MAX_LAYERS),
            ("euler_steps", self.euler_steps, 1, MAX_EULER_STEPS),
            ("history", self.history, 1, MAX_HISTORY),
            ("action_dim", self.action_dim, 1, eatr_rt_config::MAX_DOF),
            ("state_dim", self.state_dim, 1, eatr_rt_config::MAX_STATE),
            ("groups", self.groups.len(), 1, MAX_GROUPS),
            ("token_grid rows", self.token_grid.0, 1, MAX_GRID_SIDE),
            ("token_grid columns", self.token_grid.1, 1, MAX_GRID_SIDE),
        ] {
            need(
                (min..=max).contains(&value),
                format!("{field} must be in {min}..={max}, got {value}"),
            );
        }
        let d = self.token_width;
        need(
            self.cvat_heads > 0 && d.is_multiple_of(self.cvat_heads),
            format!(
                "token_width {d} is not divisible by cvat_heads {}",
                self.cvat_heads
            ),
        );
        if self.variant.has_stereo_fusion() && self.cvat_heads > 0 {
            need(
                (d / self.cvat_heads).is_multiple_of(4),
                format!(
                    "the stereo fusion's 2-D RoPE needs a head width divisible by 4, got {}",
                    d / self.cvat_heads.max(1)
                ),
            );
        }
        let big_d = self.expert_width;
        need(
            big_d > 0 && big_d.is_multiple_of(2),
            format!("expert_width {big_d} must be positive and even"),
        );
        need(
            self.expert_heads > 0 && big_d.is_multiple_of(self.expert_heads),
            format!(
                "expert_width {big_d} is not divisible by expert_heads {}",
                self.expert_heads
            ),
        );
        need(
            self.horizon > 0 && self.horizon <= POS_EMBED_ROWS,
            format!("horizon {} must be in 1..={POS_EMBED_ROWS}", self.horizon),
        );
        for group in &self.groups {
            need(
                !group.state_indices.is_empty(),
                format!("group `{}` has no state indices", group.name),
            );
            for &i in &group.state_indices {
                need(
                    i < self.state_dim,
                    format!(
                        "group `{}` reads state index {i}, beyond state_dim {}",
                        group.name, self.state_dim
                    ),
                );
            }
        }
        problems
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_a_step_cannot_run_are_named_with_their_range() {
        let mut config = NetConfig::preset(Variant::Eatr, Preset::Cpu);
        assert!(config.problems().is_empty(), "{:?}", config.problems());
        config.euler_steps = 1_000_000_000;
        config.expert_width = 1 << 40;
        config.history = 0;
        let problems = config.problems().join("\n");
        assert!(problems.contains("euler_steps must be in 1..=64, got 1000000000"));
        assert!(problems.contains("expert_width must be in 1..=8192"));
        assert!(problems.contains("history must be in 1..=64, got 0"));
        for preset in Preset::ALL {
            for variant in Variant::ALL {
                let config = NetConfig::preset(variant, preset);
                assert!(config.problems().is_empty(), "{variant:?} {preset:?}");
            }
        }
    }

    #[test]
    fn the_config_crate_lists_the_same_variants_and_presets() {
        // rt-config validates `policy.model.*` without depending on this crate.
        let variants: Vec<&str> = Variant::ALL.iter().map(|v| v.name()).collect();
        assert_eq!(variants, eatr_rt_config::MODEL_VARIANTS);
        let presets: Vec<&str> = Preset::ALL.iter().map(|p| p.name()).collect();
        assert_eq!(presets, eatr_rt_config::MODEL_PRESETS);
        for name in variants {
            assert_eq!(name.parse::<Variant>().unwrap().name(), name);
        }
    }
}
