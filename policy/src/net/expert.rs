//! The GR00T-style flow-matching action expert (`expert.`): a DiT over `[state token;
//! action tokens]` with timestep-conditioned adaptive LayerNorm, even blocks cross-attending
//! to the context `E`, odd blocks self-attending, and a 4-step Euler sampler.

use candle_core::{DType, Module, Result, Tensor, D};

use super::kernels::attention::{attention, KeyValues};
use super::kernels::linear::Activation;
use super::layers::{action_time_code, silu, split_heads, timestep_code, LayerNorm, Linear, Mlp};
use super::tensors::{Init, Scope, WeightError};

#[derive(Debug, Clone)]
struct Block {
    norm1: Linear,
    to_q: Linear,
    to_k: Linear,
    to_v: Linear,
    to_out: Linear,
    ff: Mlp,
    cross: bool,
}

/// Sizes the expert needs.
#[derive(Debug, Clone, Copy)]
pub struct ExpertShape {
    pub context_width: usize,
    pub width: usize,
    pub heads: usize,
    pub layers: usize,
    pub horizon: usize,
    pub action_dim: usize,
    pub history: usize,
    pub state_dim: usize,
    /// The sampler's step count: its time buckets' conditioning is computed at load.
    pub euler_steps: usize,
}

#[derive(Debug, Clone)]
pub struct ActionExpert {
    state_fc1: Linear,
    state_fc2: Linear,
    act_w1: Linear,
    act_w2: Linear,
    act_w3: Linear,
    pos_embed: Tensor,
    time_1: Linear,
    time_2: Linear,
    blocks: Vec<Block>,
    out_1: Linear,
    out_2: Linear,
    dec_fc1: Linear,
    dec_fc2: Linear,
    shape: ExpertShape,
    /// [`TimeConditioning`] of the sampler's buckets `floor(1000 k / euler_steps)`: it
    /// depends on the weights and the bucket only, so no control step recomputes it.
    sampler_conditioning: Vec<TimeConditioning>,
}

/// Everything the timestep decides: per block and for the output, the adaptive LayerNorm's
/// `(1 + scale, shift)`, each `(B, 1, w)` (batch 1 broadcasts over any batch).
#[derive(Debug, Clone)]
struct TimeConditioning {
    blocks: Vec<(Tensor, Tensor)>,
    out: (Tensor, Tensor),
}

/// The sampler's time bucket of Euler step `k` of `steps`.
fn bucket(k: usize, steps: usize) -> f32 {
    ((1000 * k) / steps) as f32
}

/// What one control step computes once and every Euler step reuses: the state token and
/// the cross-attention keys and values of the context.
#[derive(Debug, Clone)]
pub struct ExpertContext {
    state_token: Tensor,
    /// Per block: split-head `(K^T, V)` of the context for cross-attention blocks.
    context_kv: Vec<Option<(Tensor, Tensor)>>,
}

impl ActionExpert {
    /// `scope` is `expert`.
    pub fn load(scope: &Scope, shape: ExpertShape) -> std::result::Result<Self, WeightError> {
        let w = shape.width;
        let blocks = (0..shape.layers)
            .map(|i| {
                let bs = scope.pp("blocks").pp(i);
                let attn = bs.pp("attn");
                let cross = i % 2 == 0;
                let kv_in = if cross { shape.context_width } else { w };
                Ok(Block {
                    norm1: Linear::load(&bs.pp("norm1").pp("linear"), w, 2 * w)?,
                    to_q: Linear::load(&attn.pp("to_q"), w, w)?,
                    to_k: Linear::load(&attn.pp("to_k"), kv_in, w)?,
                    to_v: Linear::load(&attn.pp("to_v"), kv_in, w)?,
                    to_out: Linear::load(&attn.pp("to_out"), w, w)?,
                    ff: Mlp::load(&bs.pp("ff"), w, 4 * w, w)?,
                    cross,
                })
            })
            .collect::<std::result::Result<_, WeightError>>()?;
        let mut expert = Self {
            state_fc1: Linear::load(
                &scope.pp("state_enc").pp("fc1"),
                shape.history * shape.state_dim,
                w,
            )?,
            state_fc2: Linear::load(&scope.pp("state_enc").pp("fc2"), w, w)?,
            act_w1: Linear::load(&scope.pp("act_enc").pp("w1"), shape.action_dim, w)?,
            act_w2: Linear::load(&scope.pp("act_enc").pp("w2"), 2 * w, w)?,
            act_w3: Linear::load(&scope.pp("act_enc").pp("w3"), w, w)?,
            pos_embed: scope.pp("pos_embed").get(
                &[super::config::POS_EMBED_ROWS, w],
                "weight",
                Init::Uniform(0.1),
            )?,
            time_1: Linear::load(&scope.pp("time").pp("linear_1"), 256, w)?,
            time_2: Linear::load(&scope.pp("time").pp("linear_2"), w, w)?,
            blocks,
            out_1: Linear::load(&scope.pp("out").pp("proj_1"), w, 2 * w)?,
            out_2: Linear::load(&scope.pp("out").pp("proj_2"), w, w)?,
            dec_fc1: Linear::load(&scope.pp("dec").pp("fc1"), w, w)?,
            dec_fc2: Linear::load(&scope.pp("dec").pp("fc2"), w, shape.action_dim)?,
            shape,
            sampler_conditioning: Vec::new(),
        };
        let device = expert.pos_embed.device().clone();
        expert.sampler_conditioning = (0..shape.euler_steps)
            .map(|k| {
                let tau = Tensor::full(bucket(k, shape.euler_steps), 1, &device)?;
                expert.time_conditioning(&tau)
            })
            .collect::<Result<_>>()
            .map_err(|source| WeightError::Candle {
                name: scope.path("time"),
                source,
            })?;
        Ok(expert)
    }

    /// The adaptive LayerNorms' scales and shifts at time buckets `tau (B)` (f32).
    fn time_conditioning(&self, tau: &Tensor) -> Result<TimeConditioning> {
        let w = self.shape.width;
        let temb = self
            .time_2
            .forward(&silu(&self.time_1.forward(&timestep_code(tau)?)?)?)?;
        let temb_act = silu(&temb)?;
        let blocks = self
            .blocks
            .iter()
            .map(|block| {
                let modulation = block.norm1.forward(&temb_act)?.unsqueeze(1)?;
                let scale = (modulation.narrow(D::Minus1, 0, w)? + 1.0)?;
                let shift = modulation.narrow(D::Minus1, w, w)?.contiguous()?;
                Ok((scale, shift))
            })
            .collect::<Result<_>>()?;
        let modulation = self.out_1.forward(&temb_act)?.unsqueeze(1)?;
        let shift = modulation.narrow(D::Minus1, 0, w)?.contiguous()?;
        let scale = (modulation.narrow(D::Minus1, w, w)? + 1.0)?;
        Ok(TimeConditioning {
            blocks,
            out: (scale, shift),
        })
    }

    /// The per-step cache from the context `e (B, T, d)` and state history `s (B, K, D_s)`.
    pub fn prepare(&self, e: &Tensor, s: &Tensor) -> Result<ExpertContext> {
        let flat = s.flatten_from(1)?;
        let state_token = self
            .state_fc2
            .forward(&self.state_fc1.forward_act(&flat, Activation::Relu)?)?
            .unsqueeze(1)?;
        let context_kv = self
            .blocks
            .iter()
            .map(|block| {
                if block.cross {
                    let k = split_heads(&block.to_k.forward(e)?, self.shape.heads)?;
                    let v = split_heads(&block.to_v.forward(e)?, self.shape.heads)?;
                    Ok(Some((k.t()?.contiguous()?, v)))
                } else {
                    Ok(None)
                }
            })
            .collect::<Result<_>>()?;
        Ok(ExpertContext {
            state_token,
            context_kv,
        })
    }

    /// The velocity `v (B, H, D_a)` at actions `x (B, H, D_a)` and time buckets `tau (B)`
    /// (i64 or f32).
    pub fn velocity(&self, ctx: &ExpertContext, x: &Tensor, tau: &Tensor) -> Result<Tensor> {
        let tau = tau.to_dtype(DType::F32)?;
        let conditioning = self.time_conditioning(&tau)?;
        self.velocity_conditioned(ctx, x, &tau, &conditioning)
    }

    fn velocity_conditioned(
        &self,
        ctx: &ExpertContext,
        x: &Tensor,
        tau: &Tensor,
        conditioning: &TimeConditioning,
    ) -> Result<Tensor> {
        let w = self.shape.width;
        let horizon = x.dim(1)?;

        let enc = action_time_code(tau, w)?.unsqueeze(1)?;
        let u = self.act_w1.forward(x)?;
        let (b, _, _) = u.dims3()?;
        let enc = enc.broadcast_as((b, horizon, w))?.contiguous()?;
        let u = silu(&self.act_w2.forward(&Tensor::cat(&[&u, &enc], D::Minus1)?)?)?;
        let u = self
            .act_w3
            .forward(&u)?
            .broadcast_add(&self.pos_embed.narrow(0, 0, horizon)?)?;
        let mut hidden = Tensor::cat(&[&ctx.state_token, &u], 1)?;

        let ln = LayerNorm::plain(1e-5);
        for ((block, kv), (scale, shift)) in self
            .blocks
            .iter()
            .zip(&ctx.context_kv)
            .zip(&conditioning.blocks)
        {
            let y = ln
                .forward(&hidden)?
                .broadcast_mul(scale)?
                .broadcast_add(shift)?;
            let q = block.to_q.forward(&y)?;
            let attended = match kv {
                Some((k_t, v)) => attention(&q, KeyValues::Split { k_t, v }, self.shape.heads)?,
                None => {
                    let k = block.to_k.forward(&y)?;
                    let v = block.to_v.forward(&y)?;
                    attention(&q, KeyValues::Merged { k: &k, v: &v }, self.shape.heads)?
                }
            };
            hidden = (hidden + block.to_out.forward(&attended)?)?;
            hidden = (&hidden + block.ff.forward(&ln.forward(&hidden)?)?)?;
        }
        let (scale, shift) = &conditioning.out;
        let hidden = LayerNorm::plain(1e-6)
            .forward(&hidden)?
            .broadcast_mul(scale)?
            .broadcast_add(shift)?;
        let hidden = self.out_2.forward(&hidden)?;
        let actions = hidden.narrow(1, 1, horizon)?;
        self.dec_fc2
            .forward(&self.dec_fc1.forward_act(&actions, Activation::Relu)?)
    }

    /// The Euler sampler: `x = noise`; for k in 0..steps: `tau = floor(1000 k / steps)`,
    /// `x += v(x, tau) / steps`.
    pub fn sample(&self, ctx: &ExpertContext, noise: &Tensor, steps: usize) -> Result<Tensor> {
        let batch = noise.dim(0)?;
        let mut x = noise.clone();
        for k in 0..steps {
            let tau = Tensor::full(bucket(k, steps), batch, noise.device())?;
            let v = if steps == self.shape.euler_steps {
                self.velocity_conditioned(ctx, &x, &tau, &self.sampler_conditioning[k])?
            } else {
                self.velocity(ctx, &x, &tau)?
            };
            x = (x + (v / steps as f64)?)?;
        }
        Ok(x)
    }
}
