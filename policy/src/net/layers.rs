//! Building blocks in POLICY-SPEC's conventions: `Linear(a->b)` in the PyTorch layout,
//! `LN(n)` with eps 1e-5, `MLP(a->h->b)` with tanh-GELU, multi-head attention.

use candle_core::{DType, Module, Result, Tensor, D};
use std::sync::Arc;

use super::kernels::KernelPath;

use super::kernels::linear::{self as packed_linear, Activation, PackedWeights};

use super::tensors::{Init, Scope, WeightError};

/// `y = x W^T + b`, `W: (out, in)`.
#[derive(Debug, Clone)]
pub struct Linear {
    weights: LinearWeights,
}

#[derive(Debug, Clone)]
enum LinearWeights {
    /// Packed for the hand-written kernels ([`super::kernels::linear`]) of the selected
    /// path ([`super::kernels::selected`]).
    Packed(Arc<PackedWeights>),
    /// Candle's matmul everywhere else (`weight` for training, where the layer is one
    /// differentiable node: [`super::kernels::linear_train`]).
    Tensors { weight: Tensor, bias: Tensor },
}

impl Linear {
    pub fn load(
        scope: &Scope,
        in_dim: usize,
        out_dim: usize,
    ) -> std::result::Result<Self, WeightError> {
        let bound = 1.0 / (in_dim as f32).sqrt();
        let weight = scope.get(&[out_dim, in_dim], "weight", Init::Uniform(bound))?;
        let bias = scope.get(&[out_dim], "bias", Init::Uniform(bound))?;
        let candle = |name: &str| {
            let name = scope.path(name);
            move |source| WeightError::Candle { name, source }
        };
        // The one check of EATR_POLICY_KERNELS: a bad value fails every load here, with
        // the variable's own error, before any weight is packed.
        let path = super::kernels::selected().map_err(WeightError::Kernels)?;
        // A trainable weight stays a tensor: the packed kernel has no backward pass and
        // would keep a copy that the optimizer's updates never reach.
        if weight.device().is_cpu()
            && weight.dtype() == DType::F32
            && path != KernelPath::Candle
            && !weight.is_variable()
        {
            let host_weight = weight
                .flatten_all()
                .and_then(|w| w.to_vec1::<f32>())
                .map_err(candle("weight"))?;
            let host_bias = bias.to_vec1::<f32>().map_err(candle("bias"))?;
            if let Some(packed) =
                PackedWeights::pack(&host_weight, &host_bias, in_dim, out_dim, path)
            {
                return Ok(Self {
                    weights: LinearWeights::Packed(Arc::new(packed)),
                });
            }
        }
        Ok(Self {
            weights: LinearWeights::Tensors { weight, bias },
        })
    }

    /// `act(x W^T + b)`: on the packed kernel the activation is applied while the result is
    /// in the cache.
    pub fn forward_act(&self, x: &Tensor, activation: Activation) -> Result<Tensor> {
        match &self.weights {
            // A gradient would stop here without a word: refuse instead.
            LinearWeights::Packed(_) if x.track_op() => candle_core::bail!(
                "a packed (frozen) linear layer got an input that tracks gradients: load \
                 the network from a trainable scope"
            ),
            LinearWeights::Packed(packed) if x.device().is_cpu() && x.dtype() == DType::F32 => {
                packed_linear::apply(x, packed, activation)
            }
            LinearWeights::Packed(_) => candle_core::bail!(
                "packed weights are for f32 CPU tensors, got {:?} on {:?}",
                x.dtype(),
                x.device()
            ),
            LinearWeights::Tensors { weight, bias } => {
                let trains = x.track_op() || weight.track_op() || bias.track_op();
                let y = if trains
                    && [x, weight, bias]
                        .iter()
                        .all(|t| super::kernels::elementwise::on_cpu_f32(t))
                {
                    super::kernels::linear_train::linear(x, weight, bias)?
                } else {
                    // A transposed view, not a copy: gemm's AVX2 kernel packed it faster
                    // than a materialised (in, out) copy, measured (`candle` path, other
                    // devices).
                    let weight_t = weight.t()?;
                    let y = match x.dims() {
                        [b, t, k] => {
                            x.reshape((b * t, *k))?
                                .matmul(&weight_t)?
                                .reshape((*b, *t, ()))?
                        }
                        _ => x.matmul(&weight_t)?,
                    };
                    if trains {
                        super::kernels::elementwise::differentiable::bias_add(&y, bias)?
                    } else {
                        y.broadcast_add(bias)?
                    }
                };
                match activation {
                    Activation::None => Ok(y),
                    Activation::Gelu => super::kernels::elementwise::gelu(&y),
                    Activation::Relu => y.relu(),
                }
            }
        }
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_act(x, Activation::None)
    }
}

/// LayerNorm over the last axis; `LN0` (no affine) when built with [`LayerNorm::plain`].
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Option<Tensor>,
    bias: Option<Tensor>,
    /// Host copies of `weight` and `bias` for the CPU kernel.
    affine: Option<(Vec<f32>, Vec<f32>)>,
    eps: f64,
}

impl LayerNorm {
    pub fn load(scope: &Scope, width: usize) -> std::result::Result<Self, WeightError> {
        Self::load_with_eps(scope, width, 1e-5)
    }

    /// [`LayerNorm::load`] with another eps (BERT's is 1e-12).
    pub fn load_with_eps(
        scope: &Scope,
        width: usize,
        eps: f64,
    ) -> std::result::Result<Self, WeightError> {
        let weight = scope.get(&[width], "weight", Init::NearOne)?;
        let bias = scope.get(&[width], "bias", Init::Uniform(0.1))?;
        let host = |t: &Tensor, name: &str| {
            t.to_vec1::<f32>().map_err(|source| WeightError::Candle {
                name: scope.path(name),
                source,
            })
        };
        // Trainable weights get no host copies: they would go stale at the first update
        // (and the forward pass takes the differentiable path for them anyway).
        let affine = if weight.is_variable() || bias.is_variable() {
            None
        } else {
            Some((host(&weight, "weight")?, host(&bias, "bias")?))
        };
        Ok(Self {
            affine,
            weight: Some(weight),
            bias: Some(bias),
            eps,
        })
    }

    /// `LN0` with the given eps.
    pub fn plain(eps: f64) -> Self {
        Self {
            weight: None,
            bias: None,
            affine: None,
            eps,
        }
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let affine = self
            .affine
            .as_ref()
            .map(|(w, b)| (w.as_slice(), b.as_slice()));
        let tensors = self.weight.as_ref().zip(self.bias.as_ref());
        super::kernels::elementwise::layer_norm(x, affine, tensors, self.eps)
    }
}

/// `MLP(a->h->b)`: `fc2(GELU_tanh(fc1(x)))`.
#[derive(Debug, Clone)]
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    pub fn load(
        scope: &Scope,
        a: usize,
        h: usize,
        b: usize,
    ) -> std::result::Result<Self, WeightError> {
        Ok(Self {
            fc1: Linear::load(&scope.pp("fc1"), a, h)?,
            fc2: Linear::load(&scope.pp("fc2"), h, b)?,
        })
    }
}

impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2
            .forward(&self.fc1.forward_act(x, Activation::Gelu)?)
    }
}

/// `(B, T, heads * w)` → `(B, heads, T, w)`.
pub fn split_heads(x: &Tensor, heads: usize) -> Result<Tensor> {
    let (b, t, width) = x.dims3()?;
    x.reshape((b, t, heads, width / heads))?
        .transpose(1, 2)?
        .contiguous()
}

/// `(B, heads, T, w)` → `(B, T, heads * w)`.
pub fn merge_heads(x: &Tensor) -> Result<Tensor> {
    let (b, heads, t, width) = x.dims4()?;
    x.transpose(1, 2)?.reshape((b, t, heads * width))
}

/// `softmax(Q K^T / sqrt(w)) V` per head, on split heads.
pub fn attend(q: &Tensor, k: &Tensor, v: &Tensor) -> Result<Tensor> {
    attend_transposed(q, &k.t()?.contiguous()?, v)
}

/// [`attend`] with the keys already transposed, `(B, heads, w, T)`: the context's keys are
/// transposed once per control step, not once per Euler step.
pub fn attend_transposed(q: &Tensor, k_t: &Tensor, v: &Tensor) -> Result<Tensor> {
    let width = q.dim(D::Minus1)?;
    let scores = (q.matmul(k_t)? * (1.0 / (width as f64).sqrt()))?;
    super::kernels::elementwise::softmax_last_dim(&scores)?.matmul(v)
}

/// `x * sigmoid(x)`.
pub fn silu(x: &Tensor) -> Result<Tensor> {
    x.silu()
}

/// `[sin(tau f); cos(tau f)]` with `f_i = exp(-i ln(10000) / (width/2))` (the action
/// encoder's time code), for `tau: (B,)` as f32; returns `(B, width)`.
pub fn action_time_code(tau: &Tensor, width: usize) -> Result<Tensor> {
    let half = width / 2;
    let freqs: Vec<f32> = (0..half)
        .map(|i| (-(i as f64) * 10000f64.ln() / half as f64).exp() as f32)
        .collect();
    let freqs = Tensor::from_vec(freqs, (1, half), tau.device())?;
    let angles = tau.unsqueeze(1)?.broadcast_mul(&freqs)?;
    Tensor::cat(&[angles.sin()?, angles.cos()?], 1)
}

/// `[cos(tau g); sin(tau g)]` with `g_i = exp(-ln(10000) i / 127)`, i < 128 (the expert's
/// timestep code); returns `(B, 256)`.
pub fn timestep_code(tau: &Tensor) -> Result<Tensor> {
    let freqs: Vec<f32> = (0..128)
        .map(|i| (-(10000f64.ln()) * i as f64 / 127.0).exp() as f32)
        .collect();
    let freqs = Tensor::from_vec(freqs, (1, 128), tau.device())?;
    let angles = tau.unsqueeze(1)?.broadcast_mul(&freqs)?;
    Tensor::cat(&[angles.cos()?, angles.sin()?], 1)
}
