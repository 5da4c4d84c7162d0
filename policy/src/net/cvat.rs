//! Cross-View Auxiliary Tokens (`cvat.`): every primary-view token queries the auxiliary
//! view, so the result is aligned with the primary tokens one to one.

use candle_core::{Module, Result, Tensor};

use super::kernels::attention::{attention, KeyValues};
use super::layers::{LayerNorm, Linear, Mlp};
use super::tensors::{Scope, WeightError};

#[derive(Debug, Clone)]
pub struct Cvat {
    ln_q: LayerNorm,
    ln_kv: LayerNorm,
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    ln_ff: LayerNorm,
    ff: Mlp,
    heads: usize,
}

impl Cvat {
    /// `scope` is `cvat`.
    pub fn load(
        scope: &Scope,
        width: usize,
        heads: usize,
    ) -> std::result::Result<Self, WeightError> {
        let attn = scope.pp("attn");
        Ok(Self {
            ln_q: LayerNorm::load(&scope.pp("ln_q"), width)?,
            ln_kv: LayerNorm::load(&scope.pp("ln_kv"), width)?,
            q: Linear::load(&attn.pp("q"), width, width)?,
            k: Linear::load(&attn.pp("k"), width, width)?,
            v: Linear::load(&attn.pp("v"), width, width)?,
            o: Linear::load(&attn.pp("o"), width, width)?,
            ln_ff: LayerNorm::load(&scope.pp("ln_ff"), width)?,
            ff: Mlp::load(&scope.pp("ff"), width, 4 * width, width)?,
            heads,
        })
    }

    /// `C (B, N, d)` from primary `m (B, N, d)` and auxiliary `a (B, N_a, d)`. No residual
    /// from `m`: the stream carries auxiliary evidence only.
    pub fn forward(&self, m: &Tensor, a: &Tensor) -> Result<Tensor> {
        let mq = self.ln_q.forward(m)?;
        let akv = self.ln_kv.forward(a)?;
        let q = self.q.forward(&mq)?;
        let k = self.k.forward(&akv)?;
        let v = self.v.forward(&akv)?;
        let c0 = self.o.forward(&attention(
            &q,
            KeyValues::Merged { k: &k, v: &v },
            self.heads,
        )?)?;
        &c0 + self.ff.forward(&self.ln_ff.forward(&c0)?)?
    }
}
