//! Proprioceptive condition `h` for the router: the body-segmented encoder (`seg.`) of
//! EATR-Stereo and the flat encoder (`flat.`) of the CVAT-Flat ablation.

use candle_core::{Module, Result, Tensor, D};

use super::config::BodyGroup;
use super::layers::{LayerNorm, Linear, Mlp};
use super::tensors::{Init, Scope, WeightError};

/// `(B, K, n)` → `(B, K*n)`, time-major: `[s_{t-K+1}, ..., s_t]`.
fn flatten_time_major(x: &Tensor) -> Result<Tensor> {
    x.flatten_from(1)
}

#[derive(Debug, Clone)]
struct GroupEncoder {
    indices: Tensor,
    ln: LayerNorm,
    mlp: Mlp,
}

/// One MLP per body group over that group's K-step history, a learned type embedding per
/// group, attention pooling over the groups, then a fusing MLP.
#[derive(Debug, Clone)]
pub struct SegmentedEncoder {
    groups: Vec<GroupEncoder>,
    type_embed: Tensor,
    attn: Linear,
    fuse: Mlp,
}

impl SegmentedEncoder {
    /// `scope` is `seg`.
    pub fn load(
        scope: &Scope,
        groups: &[BodyGroup],
        history: usize,
        segment_width: usize,
        condition_width: usize,
    ) -> std::result::Result<Self, WeightError> {
        let device = scope.device();
        let mut encoders = Vec::with_capacity(groups.len());
        for (g, group) in groups.iter().enumerate() {
            let gs = scope.pp("groups").pp(g);
            let width = history * group.state_indices.len();
            let indices: Vec<u32> = group.state_indices.iter().map(|&i| i as u32).collect();
            let count = indices.len();
            let indices = Tensor::from_vec(indices, count, &device).map_err(|source| {
                WeightError::Candle {
                    name: format!("{} (index list of group `{}`)", gs.path("ln"), group.name),
                    source,
                }
            })?;
            encoders.push(GroupEncoder {
                indices,
                ln: LayerNorm::load(&gs.pp("ln"), width)?,
                mlp: Mlp::load(&gs.pp("mlp"), width, segment_width, segment_width)?,
            });
        }
        Ok(Self {
            groups: encoders,
            type_embed: scope.pp("type_embed").get(
                &[groups.len(), segment_width],
                "weight",
                Init::Uniform(1.0),
            )?,
            attn: Linear::load(&scope.pp("attn"), segment_width, 1)?,
            fuse: Mlp::load(
                &scope.pp("fuse"),
                2 * segment_width,
                segment_width,
                condition_width,
            )?,
        })
    }

    /// `h (B, d_h)` from the state history `s (B, K, D_s)`.
    pub fn forward(&self, s: &Tensor) -> Result<Tensor> {
        let mut segments = Vec::with_capacity(self.groups.len());
        for (g, group) in self.groups.iter().enumerate() {
            let x = flatten_time_major(&s.index_select(&group.indices, 2)?)?;
            let z = group.mlp.forward(&group.ln.forward(&x)?)?;
            segments.push(z.broadcast_add(&self.type_embed.get(g)?)?);
        }
        let z = Tensor::stack(&segments, 1)?; // (B, G, d_s)
        let scores = self.attn.forward(&z)?; // (B, G, 1)
        let alpha = candle_nn::ops::softmax(&scores, 1)?;
        let pooled = z.broadcast_mul(&alpha)?.sum(1)?;
        let mean = z.mean(1)?;
        self.fuse.forward(&Tensor::cat(&[pooled, mean], D::Minus1)?)
    }
}

/// One MLP over the whole flattened K x D_s history.
#[derive(Debug, Clone)]
pub struct FlatEncoder {
    ln: LayerNorm,
    mlp: Mlp,
}

impl FlatEncoder {
    /// `scope` is `flat`.
    pub fn load(
        scope: &Scope,
        history: usize,
        state_dim: usize,
        segment_width: usize,
        condition_width: usize,
    ) -> std::result::Result<Self, WeightError> {
        let width = history * state_dim;
        Ok(Self {
            ln: LayerNorm::load(&scope.pp("ln"), width)?,
            mlp: Mlp::load(&scope.pp("mlp"), width, segment_width, condition_width)?,
        })
    }

    pub fn forward(&self, s: &Tensor) -> Result<Tensor> {
        self.mlp.forward(&self.ln.forward(&flatten_time_major(s)?)?)
    }
}

/// Either encoder.
#[derive(Debug, Clone)]
pub enum StateEncoder {
    Segmented(SegmentedEncoder),
    Flat(FlatEncoder),
}

impl StateEncoder {
    pub fn forward(&self, s: &Tensor) -> Result<Tensor> {
        match self {
            StateEncoder::Segmented(e) => e.forward(s),
            StateEncoder::Flat(e) => e.forward(s),
        }
    }
}
