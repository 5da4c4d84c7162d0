//! The router (`router.`): one gate in (0, 1) per auxiliary token, from the token, its
//! primary partner, their relation and the proprioceptive condition `h`.

use candle_core::{Module, Result, Tensor, D};

use super::layers::{LayerNorm, Mlp};
use super::tensors::{Scope, WeightError};

#[derive(Debug, Clone)]
pub struct Router {
    ln_m: LayerNorm,
    ln_c: LayerNorm,
    mlp: Mlp,
}

impl Router {
    /// `scope` is `router`.
    pub fn load(
        scope: &Scope,
        width: usize,
        condition_width: usize,
        hidden_width: usize,
    ) -> std::result::Result<Self, WeightError> {
        Ok(Self {
            ln_m: LayerNorm::load(&scope.pp("ln_m"), width)?,
            ln_c: LayerNorm::load(&scope.pp("ln_c"), width)?,
            mlp: Mlp::load(
                &scope.pp("mlp"),
                4 * width + condition_width,
                hidden_width,
                1,
            )?,
        })
    }

    /// `r (B, N)` from `m, c (B, N, d)` and `h (B, d_h)`.
    pub fn forward(&self, m: &Tensor, c: &Tensor, h: &Tensor) -> Result<Tensor> {
        let mb = self.ln_m.forward(m)?;
        let cb = self.ln_c.forward(c)?;
        let (b, n, _) = mb.dims3()?;
        let h = h.unsqueeze(1)?.broadcast_as((b, n, h.dim(1)?))?;
        let q = Tensor::cat(
            &[
                &mb,
                &cb,
                &(&mb - &cb)?.abs()?,
                &(&mb * &cb)?,
                &h.contiguous()?,
            ],
            D::Minus1,
        )?;
        candle_nn::ops::sigmoid(&self.mlp.forward(&q)?)?.squeeze(D::Minus1)
    }
}
