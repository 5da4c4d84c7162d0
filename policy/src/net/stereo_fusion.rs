//! The StereoPolicy-style fusion transformer (`stereo.`), used by the `stereopolicy` and
//! `stereo-route` variants: per layer, self-attention within each view, left↔right
//! cross-attention, then an MLP, all pre-LayerNorm with residuals, weights shared by the two
//! views. Queries and keys carry a 2-D rotary position code of the token grid.
//!
//! Names per layer `l`: `stereo.layers.{l}.{ln1, self_attn.{q,k,v,o}, ln2,
//! cross_attn.{q,k,v,o}, ln3, ff.{fc1,fc2}}`. 2-D RoPE: each head's width is split in two
//! halves (rows, then columns); within a half `[x1; x2]` of width `w`, frequency
//! `100^(-j/(w/2))`, `x1' = x1 cos - x2 sin`, `x2' = x2 cos + x1 sin`.

use candle_core::{Device, Module, Result, Tensor, D};

use super::layers::{attend, merge_heads, split_heads, LayerNorm, Linear, Mlp};
use super::tensors::{Scope, WeightError};

#[derive(Debug, Clone)]
struct Attention {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
}

impl Attention {
    fn load(scope: &Scope, width: usize) -> std::result::Result<Self, WeightError> {
        Ok(Self {
            q: Linear::load(&scope.pp("q"), width, width)?,
            k: Linear::load(&scope.pp("k"), width, width)?,
            v: Linear::load(&scope.pp("v"), width, width)?,
            o: Linear::load(&scope.pp("o"), width, width)?,
        })
    }

    fn forward(&self, x: &Tensor, kv: &Tensor, heads: usize, rope: &Rope) -> Result<Tensor> {
        let q = rope.apply(&split_heads(&self.q.forward(x)?, heads)?)?;
        let k = rope.apply(&split_heads(&self.k.forward(kv)?, heads)?)?;
        let v = split_heads(&self.v.forward(kv)?, heads)?;
        self.o.forward(&merge_heads(&attend(&q, &k, &v)?)?)
    }
}

#[derive(Debug, Clone)]
struct FusionLayer {
    ln1: LayerNorm,
    self_attn: Attention,
    ln2: LayerNorm,
    cross_attn: Attention,
    ln3: LayerNorm,
    ff: Mlp,
}

/// Cosine and sine tables `(N, head_width)` of the 2-D rotary code.
#[derive(Debug, Clone)]
pub struct Rope {
    cos: Tensor,
    sin: Tensor,
}

impl Rope {
    /// Tables for `tokens` tokens on a `grid` of (rows, columns); any other token count is
    /// one row.
    pub fn new(
        tokens: usize,
        grid: (usize, usize),
        head_width: usize,
        device: &Device,
    ) -> Result<Self> {
        let (_, cols) = if grid.0 * grid.1 == tokens {
            grid
        } else {
            (1, tokens)
        };
        let half = head_width / 2;
        let quarter = half / 2;
        let mut cos = vec![0f32; tokens * head_width];
        let mut sin = vec![0f32; tokens * head_width];
        for i in 0..tokens {
            let (row, col) = ((i / cols) as f64, (i % cols) as f64);
            for j in 0..quarter {
                let freq = 100f64.powf(-(j as f64) / quarter as f64);
                for (base, pos) in [(0, row), (half, col)] {
                    let angle = pos * freq;
                    for offset in [j, j + quarter] {
                        cos[i * head_width + base + offset] = angle.cos() as f32;
                        sin[i * head_width + base + offset] = angle.sin() as f32;
                    }
                }
            }
        }
        Ok(Self {
            cos: Tensor::from_vec(cos, (tokens, head_width), device)?,
            sin: Tensor::from_vec(sin, (tokens, head_width), device)?,
        })
    }

    /// `x (B, heads, N, w)` rotated.
    pub fn apply(&self, x: &Tensor) -> Result<Tensor> {
        let width = x.dim(D::Minus1)?;
        let quarter = width / 4;
        let part = |i: usize| x.narrow(D::Minus1, i * quarter, quarter);
        let (a, b, c, d) = (part(0)?, part(1)?, part(2)?, part(3)?);
        let rotated = Tensor::cat(&[&b.neg()?, &a, &d.neg()?, &c], D::Minus1)?;
        x.broadcast_mul(&self.cos)? + rotated.broadcast_mul(&self.sin)?
    }
}

#[derive(Debug, Clone)]
pub struct StereoFusion {
    layers: Vec<FusionLayer>,
    heads: usize,
    grid: (usize, usize),
}

impl StereoFusion {
    /// `scope` is `stereo`.
    pub fn load(
        scope: &Scope,
        width: usize,
        heads: usize,
        layers: usize,
        grid: (usize, usize),
    ) -> std::result::Result<Self, WeightError> {
        let layers = (0..layers)
            .map(|l| {
                let ls = scope.pp("layers").pp(l);
                Ok(FusionLayer {
                    ln1: LayerNorm::load(&ls.pp("ln1"), width)?,
                    self_attn: Attention::load(&ls.pp("self_attn"), width)?,
                    ln2: LayerNorm::load(&ls.pp("ln2"), width)?,
                    cross_attn: Attention::load(&ls.pp("cross_attn"), width)?,
                    ln3: LayerNorm::load(&ls.pp("ln3"), width)?,
                    ff: Mlp::load(&ls.pp("ff"), width, 4 * width, width)?,
                })
            })
            .collect::<std::result::Result<_, WeightError>>()?;
        Ok(Self {
            layers,
            heads,
            grid,
        })
    }

    /// Fused `(M', A')` from the two views' tokens, both `(B, N, d)`.
    pub fn forward(&self, m: &Tensor, a: &Tensor) -> Result<(Tensor, Tensor)> {
        let (_, tokens, width) = m.dims3()?;
        if a.dim(1)? != tokens {
            candle_core::bail!(
                "stereo fusion needs the same token count in both views, got {tokens} and {}",
                a.dim(1)?
            );
        }
        let rope = Rope::new(tokens, self.grid, width / self.heads, m.device())?;
        let (mut x, mut y) = (m.clone(), a.clone());
        for layer in &self.layers {
            let (xn, yn) = (layer.ln1.forward(&x)?, layer.ln1.forward(&y)?);
            x = (&x + layer.self_attn.forward(&xn, &xn, self.heads, &rope)?)?;
            y = (&y + layer.self_attn.forward(&yn, &yn, self.heads, &rope)?)?;
            let (xn, yn) = (layer.ln2.forward(&x)?, layer.ln2.forward(&y)?);
            let x_cross = layer.cross_attn.forward(&xn, &yn, self.heads, &rope)?;
            let y_cross = layer.cross_attn.forward(&yn, &xn, self.heads, &rope)?;
            x = (&x + x_cross)?;
            y = (&y + y_cross)?;
            x = (&x + layer.ff.forward(&layer.ln3.forward(&x)?)?)?;
            y = (&y + layer.ff.forward(&layer.ln3.forward(&y)?)?)?;
        }
        Ok((x, y))
    }
}
