//! Elementwise kernels for the CPU that the compiler can vectorise: candle's CPU GELU and
//! softmax call libm's scalar `tanhf`/`expf` per element, which made them a quarter of a
//! `cpu`-preset step. The exponential here is a range-reduced degree-6 polynomial (relative
//! error below 3e-7 over f32's range), well inside POLICY-SPEC's parity tolerance. Other
//! devices use candle's own ops.
//!
//! The build targets plain x86-64 (SSE2, 4 lanes), so on the AVX2 and AVX-512 paths each
//! op's loop runs in a copy compiled with AVX2+FMA ([`multiversion!`]): 8 lanes. The
//! reductions run over eight explicit lanes and Rust never contracts `a * b + c` into an
//! FMA, so both copies give the same bits.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

/// Whether the AVX2+FMA copies run: on the AVX2 and AVX-512 kernel paths (so `candle`
/// keeps what a CPU without the kernels runs).
#[cfg(target_arch = "x86_64")]
fn avx2_copies() -> bool {
    matches!(
        super::selected(),
        Ok(super::KernelPath::Avx2 | super::KernelPath::Avx512)
    )
}

/// `fn $name(args)` calling `$body(args)`, through a copy of `$body` compiled with
/// AVX2+FMA where [`avx2_copies`] says so. `$body` must be `#[inline(always)]`, so the copy
/// really holds its loops.
macro_rules! multiversion {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),*) => $body:ident) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            if avx2_copies() {
                #[target_feature(enable = "avx2,fma")]
                fn wide($($arg: $ty),*) {
                    $body($($arg),*)
                }
                // SAFETY: the selected kernel path is AVX2 or AVX-512, which
                // `KernelPath::runs_here` only allows on a CPU with AVX2 and FMA.
                return unsafe { wide($($arg),*) };
            }
            $body($($arg),*)
        }
    };
}

const LOG2E: f32 = std::f32::consts::LOG2_E;
const LN2_HI: f32 = 0.693_145_75;
const LN2_LO: f32 = 1.428_606_8e-6;
/// 1.5 * 2^23: adding and subtracting it rounds an f32 to the nearest integer.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// `e^x`, branch-free.
#[inline(always)]
pub fn exp_approx(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2E + ROUND_MAGIC;
    // The rounded integer sits in the low mantissa bits of `shifted`: integer arithmetic on
    // the bits (no float-to-int conversion) keeps the loop vectorisable.
    let n_int = shifted.to_bits().wrapping_sub(ROUND_MAGIC.to_bits()) as i32;
    let n = shifted - ROUND_MAGIC;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    p * f32::from_bits((n_int.wrapping_add(127) << 23) as u32)
}

/// GELU with the tanh approximation: `0.5 x (1 + tanh(z)) = x * sigmoid(2 z)`,
/// `z = sqrt(2/pi) (x + 0.044715 x^3)`.
#[inline(always)]
pub fn gelu_tanh(x: f32) -> f32 {
    const SQRT_2_OVER_PI: f32 = 0.797_884_6;
    let z = SQRT_2_OVER_PI * (x + 0.044_715 * x * x * x);
    x / (1.0 + exp_approx(-2.0 * z))
}

/// The f32 values of a contiguous CPU tensor's storage, or an error naming `op`.
pub(crate) fn contiguous_f32<'a>(
    storage: &'a CpuStorage,
    layout: &Layout,
    op: &str,
) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        candle_core::bail!("{op}: only f32 is supported");
    };
    let Some((start, end)) = layout.contiguous_offsets() else {
        candle_core::bail!("{op}: input must be contiguous");
    };
    Ok(&data[start..end])
}

/// The f32 values of a contiguous CPU tensor's storage (held by `storage`, from
/// `Tensor::storage_and_layout`), or an error naming `what`: how a backward pass reads the
/// tensors candle hands it.
pub(crate) fn cpu_values<'a>(
    storage: &'a candle_core::Storage,
    layout: &Layout,
    what: &str,
) -> Result<&'a [f32]> {
    match storage {
        candle_core::Storage::Cpu(cpu) => contiguous_f32(cpu, layout, what),
        _ => candle_core::bail!("{what}: a CPU tensor is needed here"),
    }
}

/// GELU; its backward pass is taken by [`differentiable::gelu`] (inference applies it
/// without one).
struct Gelu;

impl CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        "eatr-gelu-tanh"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let input = contiguous_f32(storage, layout, self.name())?;
        let mut output = vec![0f32; input.len()];
        gelu_rows(input, &mut output);
        Ok((CpuStorage::F32(output), layout.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        differentiable::gelu_backward(arg, grad).map(Some)
    }
}

#[inline(always)]
fn gelu_body(input: &[f32], output: &mut [f32]) {
    for (o, &x) in output.iter_mut().zip(input) {
        *o = gelu_tanh(x);
    }
}

multiversion!(fn gelu_rows(input: &[f32], output: &mut [f32]) => gelu_body);

/// A reduction over eight independent lanes, so the compiler can use vector registers
/// (a single running value forces one element at a time).
#[inline(always)]
pub(crate) fn lane_reduce(values: &[f32], init: f32, op: impl Fn(f32, f32) -> f32) -> f32 {
    let mut lanes = [init; 8];
    let mut chunks = values.chunks_exact(8);
    for chunk in &mut chunks {
        for (lane, &v) in lanes.iter_mut().zip(chunk) {
            *lane = op(*lane, v);
        }
    }
    let mut acc = chunks.remainder().iter().fold(init, |a, &v| op(a, v));
    for lane in lanes {
        acc = op(acc, lane);
    }
    acc
}

/// `sum(x^2)` over eight lanes, like [`lane_reduce`], without a temporary of the squares.
#[inline(always)]
fn sum_of_squares(values: &[f32]) -> f32 {
    let mut lanes = [0f32; 8];
    let mut chunks = values.chunks_exact(8);
    for chunk in &mut chunks {
        for (lane, &v) in lanes.iter_mut().zip(chunk) {
            *lane += v * v;
        }
    }
    chunks.remainder().iter().map(|v| v * v).sum::<f32>() + lanes.iter().sum::<f32>()
}

/// Softmax over the last axis; backward pass as for [`Gelu`].
struct SoftmaxLastDim;

impl CustomOp1 for SoftmaxLastDim {
    fn name(&self) -> &'static str {
        "eatr-softmax-last-dim"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let input = contiguous_f32(storage, layout, self.name())?;
        let width = layout.shape().dims().last().copied().unwrap_or(1).max(1);
        let mut output = vec![0f32; input.len()];
        softmax_rows(input, &mut output, width);
        Ok((CpuStorage::F32(output), layout.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        differentiable::softmax_backward(res, grad).map(Some)
    }
}

#[inline(always)]
fn softmax_body(input: &[f32], output: &mut [f32], width: usize) {
    for (src, dst) in input
        .chunks_exact(width)
        .zip(output.chunks_exact_mut(width))
    {
        let max = lane_reduce(src, f32::NEG_INFINITY, f32::max);
        for (d, &s) in dst.iter_mut().zip(src) {
            *d = exp_approx(s - max);
        }
        let inv = 1.0 / lane_reduce(dst, 0.0, |a, b| a + b);
        for d in dst.iter_mut() {
            *d *= inv;
        }
    }
}

multiversion!(fn softmax_rows(input: &[f32], output: &mut [f32], width: usize) => softmax_body);

/// One block of the attention's backward pass ([`super::attention_backward`]), per row of
/// `keys` scores: `probs` holds `scale q K^T` and becomes `p = softmax`, `d_scores` holds
/// `dO V^T` and becomes `dS = p ⊙ (dP - delta)`, with `deltas[r] = rowsum(dO ⊙ O)`.
#[inline(always)]
fn attention_score_grads_body(
    probs: &mut [f32],
    d_scores: &mut [f32],
    keys: usize,
    deltas: &[f32],
) {
    for ((p, ds), &delta) in probs
        .chunks_exact_mut(keys)
        .zip(d_scores.chunks_exact_mut(keys))
        .zip(deltas)
    {
        // The forward kernel's own softmax (inlined: it runs in this copy's width).
        let inv_sum = super::attention::softmax_row(p);
        for (p_j, ds_j) in p.iter_mut().zip(ds.iter_mut()) {
            *p_j *= inv_sum;
            *ds_j = *p_j * (*ds_j - delta);
        }
    }
}

multiversion!(pub(super) fn attention_score_grads(probs: &mut [f32], d_scores: &mut [f32], keys: usize, deltas: &[f32]) => attention_score_grads_body);

/// A depthwise (one filter per channel) convolution of a `(1, C, H, W)` input with
/// TensorFlow's "SAME" zero padding taken implicitly (no padded copy), then the per-channel
/// bias and optionally ReLU6, all in one pass over the output: candle runs `groups = C` as C
/// separate convolutions, about 100x slower here, and the padding, the bias and the clamp
/// were four more passes over every feature map of the backbone.
struct Depthwise<'a> {
    /// `(C, k, k)`, row-major.
    weight: &'a [f32],
    /// `(C)`.
    bias: &'a [f32],
    kernel: usize,
    stride: usize,
    relu6: bool,
}

/// Rows or columns of output and the zeros before the first input one and after the last,
/// for TensorFlow's "SAME" padding.
fn same_padding(input: usize, kernel: usize, stride: usize) -> (usize, usize, usize) {
    let out = input.div_ceil(stride);
    let total = (out.saturating_sub(1) * stride + kernel).saturating_sub(input);
    (out, total / 2, total - total / 2)
}

impl CustomOp1 for Depthwise<'_> {
    fn name(&self) -> &'static str {
        "eatr-depthwise-conv2d"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let input = contiguous_f32(storage, layout, self.name())?;
        let &[batch, channels, height, width] = layout.shape().dims() else {
            candle_core::bail!("{}: input must be (1, C, H, W)", self.name());
        };
        let k = self.kernel;
        if batch != 1
            || channels * k * k != self.weight.len()
            || channels != self.bias.len()
            || height == 0
            || width == 0
            || self.stride == 0
        {
            candle_core::bail!(
                "{}: input {:?} does not fit {} channels of {k}x{k} (bias {}, stride {})",
                self.name(),
                layout.shape().dims(),
                self.weight.len() / (k * k).max(1),
                self.bias.len(),
                self.stride
            );
        }
        let (out_h, ..) = same_padding(height, k, self.stride);
        let (out_w, ..) = same_padding(width, k, self.stride);
        let mut output = vec![0f32; channels * out_h * out_w];
        depthwise_planes(self, input, &mut output, channels, height, width);
        Ok((
            CpuStorage::F32(output),
            Shape::from((1, channels, out_h, out_w)),
        ))
    }
}

#[inline(always)]
fn depthwise_body(
    op: &Depthwise<'_>,
    input: &[f32],
    output: &mut [f32],
    channels: usize,
    height: usize,
    width: usize,
) {
    let (k, s) = (op.kernel, op.stride);
    let (out_h, pad_top, _) = same_padding(height, k, s);
    let (out_w, pad_left, _) = same_padding(width, k, s);
    // Per tap column, the output columns whose input column lies inside the row: those
    // before `lo` or from `hi` on read the padding's zeros and are skipped.
    let columns: Vec<(usize, usize)> = (0..k)
        .map(|kx| {
            let lo = pad_left.saturating_sub(kx).div_ceil(s);
            let hi = (width + pad_left).saturating_sub(kx).div_ceil(s).min(out_w);
            (lo, hi.max(lo))
        })
        .collect();
    // With stride 2 each input row is split into its even columns, then its odd ones: the
    // taps then read contiguous runs, as with stride 1, instead of every other value.
    let evens = width.div_ceil(2);
    let mut split = if s == 2 {
        vec![0f32; height * width]
    } else {
        Vec::new()
    };
    for c in 0..channels {
        let mut plane = &input[c * height * width..(c + 1) * height * width];
        if s == 2 {
            for (dst, src) in split.chunks_exact_mut(width).zip(plane.chunks_exact(width)) {
                let (even, odd) = dst.split_at_mut(evens);
                for (e, &v) in even.iter_mut().zip(src.iter().step_by(2)) {
                    *e = v;
                }
                for (o, &v) in odd.iter_mut().zip(src.iter().skip(1).step_by(2)) {
                    *o = v;
                }
            }
            plane = &split;
        }
        let taps = &op.weight[c * k * k..(c + 1) * k * k];
        let bias = op.bias[c];
        let out = &mut output[c * out_h * out_w..(c + 1) * out_h * out_w];
        for (oy, out_row) in out.chunks_exact_mut(out_w).enumerate() {
            for ky in 0..k {
                let Some(iy) = (oy * s + ky).checked_sub(pad_top).filter(|&y| y < height) else {
                    continue;
                };
                let row = &plane[iy * width..(iy + 1) * width];
                for (kx, &(lo, hi)) in columns.iter().enumerate() {
                    if lo == hi {
                        continue;
                    }
                    let w = taps[ky * k + kx];
                    // The input column of output column `lo`: `lo * s + kx - pad_left`.
                    let first = lo * s + kx - pad_left;
                    let run = match s {
                        1 => &row[first..],
                        2 => {
                            let half = first / 2;
                            if first % 2 == 0 {
                                &row[half..evens]
                            } else {
                                &row[evens + half..]
                            }
                        }
                        _ => {
                            for (ox, o) in out_row.iter_mut().enumerate().take(hi).skip(lo) {
                                *o += w * row[ox * s + kx - pad_left];
                            }
                            continue;
                        }
                    };
                    for (o, &v) in out_row[lo..hi].iter_mut().zip(run) {
                        *o += w * v;
                    }
                }
            }
            epilogue(out_row, bias, op.relu6);
        }
    }
}

multiversion!(fn depthwise_planes(
    op: &Depthwise<'_>, input: &[f32], output: &mut [f32], channels: usize, height: usize, width: usize
) => depthwise_body);

/// A convolution's epilogue on one row of a channel: its bias, then ReLU6 when asked.
#[inline(always)]
fn epilogue(row: &mut [f32], bias: f32, relu6: bool) {
    if relu6 {
        for o in row.iter_mut() {
            *o = (*o + bias).clamp(0.0, 6.0);
        }
    } else {
        for o in row.iter_mut() {
            *o += bias;
        }
    }
}

/// Depthwise convolution of `x (1, C, H, W)` with `weight (C, 1, k, k)` and TensorFlow's
/// "SAME" zero padding, plus `bias (C)` and, when `relu6`, a clamp to `[0, 6]`. `weight` and
/// `bias` are also given as their values (`weight_values`, `bias_values`), read once at load.
#[allow(clippy::too_many_arguments)]
pub fn depthwise_conv2d_same(
    x: &Tensor,
    weight: &Tensor,
    weight_values: &[f32],
    bias: &Tensor,
    bias_values: &[f32],
    stride: usize,
    relu6: bool,
) -> Result<Tensor> {
    let (channels, _, kernel, _) = weight.dims4()?;
    if on_cpu_f32(x) && x.dim(0)? == 1 {
        let op = Depthwise {
            weight: weight_values,
            bias: bias_values,
            kernel,
            stride,
            relu6,
        };
        return x.contiguous()?.apply_op1_no_bwd(&op);
    }
    let padded = pad_same(x, kernel, stride)?;
    let y = padded
        .conv2d(weight, 0, stride, 1, channels)?
        .broadcast_add(&bias.reshape((1, (), 1, 1))?)?;
    if relu6 {
        y.clamp(0f32, 6f32)
    } else {
        Ok(y)
    }
}

/// TensorFlow "SAME" zero padding of an NCHW tensor for a `kernel` x `kernel` convolution.
pub fn pad_same(x: &Tensor, kernel: usize, stride: usize) -> Result<Tensor> {
    let mut x = x.clone();
    for axis in [2, 3] {
        let (_, before, after) = same_padding(x.dim(axis)?, kernel, stride);
        if before + after > 0 {
            x = x.pad_with_zeros(axis, before, after)?;
        }
    }
    Ok(x)
}

/// Adds a per-channel bias to `(1, C, H, W)` in one pass, clamping to `[0, 6]` when `relu6`.
struct BiasRelu6<'a> {
    bias: &'a [f32],
    relu6: bool,
}

impl CustomOp1 for BiasRelu6<'_> {
    fn name(&self) -> &'static str {
        "eatr-bias-relu6"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let input = contiguous_f32(storage, layout, self.name())?;
        let &[1, channels, height, width] = layout.shape().dims() else {
            candle_core::bail!("{}: input must be (1, C, H, W)", self.name());
        };
        if channels != self.bias.len() {
            candle_core::bail!(
                "{}: {channels} channels, {} biases",
                self.name(),
                self.bias.len()
            );
        }
        let mut output = input.to_vec();
        bias_planes(self, &mut output, height * width);
        Ok((CpuStorage::F32(output), layout.shape().clone()))
    }
}

#[inline(always)]
fn bias_body(op: &BiasRelu6<'_>, planes: &mut [f32], plane: usize) {
    if plane == 0 {
        return;
    }
    for (row, &b) in planes.chunks_exact_mut(plane).zip(op.bias) {
        epilogue(row, b, op.relu6);
    }
}

multiversion!(fn bias_planes(op: &BiasRelu6<'_>, planes: &mut [f32], plane: usize) => bias_body);

/// `x (B, C, H, W) + bias (C)`, clamped to `[0, 6]` when `relu6`: one pass on the CPU.
pub fn bias_relu6(x: &Tensor, bias: &Tensor, bias_values: &[f32], relu6: bool) -> Result<Tensor> {
    if on_cpu_f32(x) && !x.track_op() && x.dim(0)? == 1 {
        return x.contiguous()?.apply_op1_no_bwd(&BiasRelu6 {
            bias: bias_values,
            relu6,
        });
    }
    let y = x.broadcast_add(&bias.reshape((1, (), 1, 1))?)?;
    if relu6 {
        y.clamp(0f32, 6f32)
    } else {
        Ok(y)
    }
}

/// LayerNorm over the last axis, one pass per row for the statistics (candle's CPU kernel
/// took ~95 µs for a 31 x 256 input, most of a block's non-matmul time).
struct LayerNormOp<'a> {
    weight: Option<&'a [f32]>,
    bias: Option<&'a [f32]>,
    eps: f32,
}

impl CustomOp1 for LayerNormOp<'_> {
    fn name(&self) -> &'static str {
        "eatr-layer-norm"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let input = contiguous_f32(storage, layout, self.name())?;
        let width = layout.shape().dims().last().copied().unwrap_or(1).max(1);
        let mut output = vec![0f32; input.len()];
        layer_norm_rows(self, input, &mut output, width);
        Ok((CpuStorage::F32(output), layout.shape().clone()))
    }

    /// LN0's backward pass ([`differentiable::layer_norm`] applies the affine part as
    /// tensors, so their gradients reach the weights).
    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        if self.weight.is_some() || self.bias.is_some() {
            candle_core::bail!("{}: the affine form has no backward pass", self.name());
        }
        differentiable::layer_norm0_backward(arg, grad, self.eps).map(Some)
    }
}

#[inline(always)]
fn layer_norm_body(op: &LayerNormOp<'_>, input: &[f32], output: &mut [f32], width: usize) {
    let n = width as f32;
    for (src, dst) in input
        .chunks_exact(width)
        .zip(output.chunks_exact_mut(width))
    {
        let mean = lane_reduce(src, 0.0, |a, b| a + b) / n;
        for (d, &s) in dst.iter_mut().zip(src) {
            *d = s - mean;
        }
        let inv = 1.0 / (sum_of_squares(dst) / n + op.eps).sqrt();
        match (op.weight, op.bias) {
            (Some(w), Some(b)) => {
                for ((d, &w), &b) in dst.iter_mut().zip(w).zip(b) {
                    *d = *d * inv * w + b;
                }
            }
            _ => {
                for d in dst.iter_mut() {
                    *d *= inv;
                }
            }
        }
    }
}

multiversion!(fn layer_norm_rows(
    op: &LayerNormOp<'_>, input: &[f32], output: &mut [f32], width: usize
) => layer_norm_body);

/// LayerNorm over the last axis with optional affine `weight`/`bias` (host copies of the
/// tensors, for the CPU kernel) — `tensors` are used on other devices.
pub fn layer_norm(
    x: &Tensor,
    affine: Option<(&[f32], &[f32])>,
    tensors: Option<(&Tensor, &Tensor)>,
    eps: f64,
) -> Result<Tensor> {
    let width = x.dim(candle_core::D::Minus1)?;
    let tracked = x.track_op() || tensors.is_some_and(|(w, b)| w.track_op() || b.track_op());
    if tracked {
        return differentiable::layer_norm(x, tensors, eps);
    }
    if on_cpu_f32(x) {
        if let Some((w, b)) = affine {
            if w.len() != width || b.len() != width {
                candle_core::bail!("layer norm of width {width} with {} weights", w.len());
            }
        }
        let op = LayerNormOp {
            weight: affine.map(|(w, _)| w),
            bias: affine.map(|(_, b)| b),
            eps: eps as f32,
        };
        return x.contiguous()?.apply_op1_no_bwd(&op);
    }
    match tensors {
        Some((w, b)) => candle_nn::ops::layer_norm(&x.contiguous()?, w, b, eps as f32),
        None => {
            let ones = Tensor::ones(width, x.dtype(), x.device())?;
            let zeros = Tensor::zeros(width, x.dtype(), x.device())?;
            candle_nn::ops::layer_norm(&x.contiguous()?, &ones, &zeros, eps as f32)
        }
    }
}

pub(crate) fn on_cpu_f32(x: &Tensor) -> bool {
    x.device().is_cpu() && x.dtype() == candle_core::DType::F32
}

/// GELU (tanh approximation).
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    if x.track_op() {
        differentiable::gelu(x)
    } else if on_cpu_f32(x) {
        x.contiguous()?.apply_op1_no_bwd(&Gelu)
    } else {
        x.gelu()
    }
}

/// Softmax over the last axis.
pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    if x.track_op() {
        differentiable::softmax_last_dim(x)
    } else if on_cpu_f32(x) {
        x.contiguous()?.apply_op1_no_bwd(&SoftmaxLastDim)
    } else {
        candle_nn::ops::softmax_last_dim(x)
    }
}

/// GELU, softmax and LayerNorm for tensors that track gradients (a trainable weight, or
/// anything computed from one): the forward kernels above wrapped with a backward pass, so
/// training runs at the kernels' speed (`apply_op1_no_bwd` would silently cut the graph).
/// On other devices, or for other dtypes, candle's composed ops (`composed`) do the same.
pub mod differentiable {
    use super::{
        contiguous_f32, cpu_values, exp_approx, lane_reduce, on_cpu_f32, sum_of_squares,
        LayerNormOp,
    };
    use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor};

    /// GELU (tanh approximation), with its derivative as the backward pass.
    pub fn gelu(x: &Tensor) -> Result<Tensor> {
        if on_cpu_f32(x) {
            x.contiguous()?.apply_op1(super::Gelu)
        } else {
            x.gelu()
        }
    }

    /// Softmax over the last axis, backward `y (g - sum(g y))` per row.
    pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
        if on_cpu_f32(x) {
            x.contiguous()?.apply_op1(super::SoftmaxLastDim)
        } else {
            composed::softmax_last_dim(x)
        }
    }

    /// LayerNorm over the last axis, one graph node with its backward pass: the gradients
    /// of the input, `weight` and `bias` in one pass over the rows (two nodes, the
    /// normalisation and the affine part, each paid candle's gradient accumulation).
    pub fn layer_norm(x: &Tensor, affine: Option<(&Tensor, &Tensor)>, eps: f64) -> Result<Tensor> {
        if !on_cpu_f32(x) {
            return composed::layer_norm(x, affine, eps);
        }
        if let Some((w, b)) = affine {
            if on_cpu_f32(w) && on_cpu_f32(b) {
                return x.contiguous()?.apply_op3(
                    &w.contiguous()?,
                    &b.contiguous()?,
                    AffineLayerNorm { eps: eps as f32 },
                );
            }
        }
        let normed = x.contiguous()?.apply_op1(LayerNormOp {
            weight: None,
            bias: None,
            eps: eps as f32,
        })?;
        match affine {
            Some((w, b)) => scale_shift(&normed, w, b),
            None => Ok(normed),
        }
    }

    /// `y + b` over the last axis (`b: (D)`), with the bias gradient summed over rows by a
    /// contiguous loop (candle's backward pass of a broadcast sums over the leading axes
    /// element by element: a quarter of a training step).
    pub fn bias_add(y: &Tensor, bias: &Tensor) -> Result<Tensor> {
        if on_cpu_f32(y) && on_cpu_f32(bias) {
            y.contiguous()?.apply_op2(&bias.contiguous()?, BiasAdd)
        } else {
            y.broadcast_add(bias)
        }
    }

    /// `x * w + b` over the last axis (`w, b: (D)`): LayerNorm's affine part, its weight and
    /// bias gradients summed over rows as in [`bias_add`].
    pub fn scale_shift(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
        if on_cpu_f32(x) && on_cpu_f32(weight) && on_cpu_f32(bias) {
            x.contiguous()?
                .apply_op3(&weight.contiguous()?, &bias.contiguous()?, ScaleShift)
        } else {
            x.broadcast_mul(weight)?.broadcast_add(bias)
        }
    }

    /// Sums over every axis but the last, `(.., D) -> (D)`: a per-column parameter's
    /// gradient, in one contiguous pass.
    pub fn column_sums_of(values: &Tensor) -> Result<Tensor> {
        values.contiguous()?.apply_op1_no_bwd(&ColumnSums)
    }

    /// Column sums of a row-major `(rows, D)` view of `values` (times `other` elementwise,
    /// when given): the gradient of a per-column parameter.
    fn column_sums(values: &[f32], other: Option<&[f32]>, width: usize) -> Vec<f32> {
        let mut sums = vec![0f32; width];
        match other {
            Some(other) => {
                for (row, orow) in values.chunks_exact(width).zip(other.chunks_exact(width)) {
                    for ((s, &v), &o) in sums.iter_mut().zip(row).zip(orow) {
                        *s += v * o;
                    }
                }
            }
            None => {
                for row in values.chunks_exact(width) {
                    for (s, &v) in sums.iter_mut().zip(row) {
                        *s += v;
                    }
                }
            }
        }
        sums
    }

    /// `(grad (N, D), x (N, D)) -> sum_rows(grad * x) (D)`, or `sum_rows(grad)` with one
    /// input.
    struct ColumnSums;

    impl CustomOp1 for ColumnSums {
        fn name(&self) -> &'static str {
            "eatr-column-sums"
        }

        fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
            let values = contiguous_f32(storage, layout, CustomOp1::name(self))?;
            let width = width_of(layout);
            Ok((
                CpuStorage::F32(column_sums(values, None, width)),
                Shape::from(width),
            ))
        }
    }

    impl CustomOp2 for ColumnSums {
        fn name(&self) -> &'static str {
            "eatr-column-sums-of-products"
        }

        fn cpu_fwd(
            &self,
            s1: &CpuStorage,
            l1: &Layout,
            s2: &CpuStorage,
            l2: &Layout,
        ) -> Result<(CpuStorage, Shape)> {
            let (a, b) = pair(CustomOp2::name(self), s1, l1, s2, l2)?;
            let width = width_of(l1);
            Ok((
                CpuStorage::F32(column_sums(a, Some(b), width)),
                Shape::from(width),
            ))
        }
    }

    /// `LN(x) * w + b` over the last axis, `w, b (D)`.
    struct AffineLayerNorm {
        eps: f32,
    }

    impl candle_core::CustomOp3 for AffineLayerNorm {
        fn name(&self) -> &'static str {
            "eatr-affine-layer-norm"
        }

        fn cpu_fwd(
            &self,
            s1: &CpuStorage,
            l1: &Layout,
            s2: &CpuStorage,
            l2: &Layout,
            s3: &CpuStorage,
            l3: &Layout,
        ) -> Result<(CpuStorage, Shape)> {
            let AffineInputs { x, w, b, width } =
                affine_inputs(self.name(), (s1, l1), (s2, l2), (s3, l3))?;
            let op = LayerNormOp {
                weight: Some(w),
                bias: Some(b),
                eps: self.eps,
            };
            let mut out = vec![0f32; x.len()];
            super::layer_norm_rows(&op, x, &mut out, width);
            Ok((CpuStorage::F32(out), l1.shape().clone()))
        }

        /// Per row, with `y = (x - mean) inv` and `h = g w`:
        /// `dx = inv (h - mean(h) - y mean(h y))`, `dw += g y`, `db += g`.
        fn bwd(
            &self,
            x: &Tensor,
            w: &Tensor,
            _b: &Tensor,
            _res: &Tensor,
            grad: &Tensor,
        ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
            let grad = grad.contiguous()?;
            if grad.dims() != x.dims() {
                candle_core::bail!(
                    "{}: a gradient of {:?} for an input of {:?}",
                    self.name(),
                    grad.dims(),
                    x.dims()
                );
            }
            let (xs, xl) = x.storage_and_layout();
            let (ws, wl) = w.storage_and_layout();
            let (gs, gl) = grad.storage_and_layout();
            let x_values = cpu_values(&xs, xl, self.name())?;
            let w_values = cpu_values(&ws, wl, self.name())?;
            let g_values = cpu_values(&gs, gl, self.name())?;
            let width = w_values.len().max(1);
            let n = width as f32;
            let mut dx = vec![0f32; x_values.len()];
            let mut dw = vec![0f32; width];
            let mut db = vec![0f32; width];
            let mut h = vec![0f32; width];
            for ((xr, gr), out) in x_values
                .chunks_exact(width)
                .zip(g_values.chunks_exact(width))
                .zip(dx.chunks_exact_mut(width))
            {
                let mean = lane_reduce(xr, 0.0, |a, b| a + b) / n;
                // `out` holds the normalised row y first, then the input's gradient.
                for (o, &v) in out.iter_mut().zip(xr) {
                    *o = v - mean;
                }
                let inv = 1.0 / (sum_of_squares(out) / n + self.eps).sqrt();
                let (mut mean_h, mut mean_hy) = (0f32, 0f32);
                for (((o, &g), &wv), hv) in out.iter_mut().zip(gr).zip(w_values).zip(h.iter_mut()) {
                    *o *= inv;
                    *hv = g * wv;
                    mean_h += *hv;
                    mean_hy += *hv * *o;
                }
                mean_h /= n;
                mean_hy /= n;
                for ((((o, &g), &hv), dwv), dbv) in out
                    .iter_mut()
                    .zip(gr)
                    .zip(h.iter())
                    .zip(dw.iter_mut())
                    .zip(db.iter_mut())
                {
                    *dwv += g * *o;
                    *dbv += g;
                    *o = inv * (hv - mean_h - *o * mean_hy);
                }
            }
            let device = x.device();
            Ok((
                Some(Tensor::from_vec(dx, x.shape(), device)?),
                Some(Tensor::from_vec(dw, w.shape(), device)?),
                Some(Tensor::from_vec(db, w.shape(), device)?),
            ))
        }
    }

    /// `x + b`, `b (D)` broadcast over the rows.
    struct BiasAdd;

    impl CustomOp2 for BiasAdd {
        fn name(&self) -> &'static str {
            "eatr-bias-add"
        }

        fn cpu_fwd(
            &self,
            s1: &CpuStorage,
            l1: &Layout,
            s2: &CpuStorage,
            l2: &Layout,
        ) -> Result<(CpuStorage, Shape)> {
            let x = contiguous_f32(s1, l1, self.name())?;
            let b = contiguous_f32(s2, l2, self.name())?;
            let width = width_of(l1);
            if b.len() != width {
                candle_core::bail!("{}: a bias of {} for rows of {width}", self.name(), b.len());
            }
            let mut out = x.to_vec();
            for row in out.chunks_exact_mut(width) {
                for (o, &bv) in row.iter_mut().zip(b) {
                    *o += bv;
                }
            }
            Ok((CpuStorage::F32(out), l1.shape().clone()))
        }

        fn bwd(
            &self,
            _x: &Tensor,
            _b: &Tensor,
            _res: &Tensor,
            grad: &Tensor,
        ) -> Result<(Option<Tensor>, Option<Tensor>)> {
            let grad = grad.contiguous()?;
            let bias_grad = grad.apply_op1_no_bwd(&ColumnSums)?;
            Ok((Some(grad), Some(bias_grad)))
        }
    }

    /// `x * w + b`, `w, b (D)` broadcast over the rows.
    struct ScaleShift;

    impl candle_core::CustomOp3 for ScaleShift {
        fn name(&self) -> &'static str {
            "eatr-scale-shift"
        }

        fn cpu_fwd(
            &self,
            s1: &CpuStorage,
            l1: &Layout,
            s2: &CpuStorage,
            l2: &Layout,
            s3: &CpuStorage,
            l3: &Layout,
        ) -> Result<(CpuStorage, Shape)> {
            let AffineInputs { x, w, b, width } =
                affine_inputs(self.name(), (s1, l1), (s2, l2), (s3, l3))?;
            let mut out = vec![0f32; x.len()];
            for (o, xr) in out.chunks_exact_mut(width).zip(x.chunks_exact(width)) {
                for (((o, &xv), &wv), &bv) in o.iter_mut().zip(xr).zip(w).zip(b) {
                    *o = xv * wv + bv;
                }
            }
            Ok((CpuStorage::F32(out), l1.shape().clone()))
        }

        fn bwd(
            &self,
            x: &Tensor,
            w: &Tensor,
            _b: &Tensor,
            _res: &Tensor,
            grad: &Tensor,
        ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
            let grad = grad.contiguous()?;
            let x_grad = grad.broadcast_mul(w)?;
            let w_grad = grad.apply_op2_no_bwd(x, &ColumnSums)?;
            let b_grad = grad.apply_op1_no_bwd(&ColumnSums)?;
            Ok((Some(x_grad), Some(w_grad), Some(b_grad)))
        }
    }

    /// Rows `x (.., D)` and per-column `w, b (D)`, contiguous f32, and D.
    struct AffineInputs<'a> {
        x: &'a [f32],
        w: &'a [f32],
        b: &'a [f32],
        width: usize,
    }

    fn affine_inputs<'a>(
        name: &str,
        (s1, l1): (&'a CpuStorage, &Layout),
        (s2, l2): (&'a CpuStorage, &Layout),
        (s3, l3): (&'a CpuStorage, &Layout),
    ) -> Result<AffineInputs<'a>> {
        let x = contiguous_f32(s1, l1, name)?;
        let w = contiguous_f32(s2, l2, name)?;
        let b = contiguous_f32(s3, l3, name)?;
        let width = width_of(l1);
        if w.len() != width || b.len() != width {
            candle_core::bail!(
                "{name}: weight {} and bias {} for rows of {width}",
                w.len(),
                b.len()
            );
        }
        Ok(AffineInputs { x, w, b, width })
    }

    fn width_of(layout: &Layout) -> usize {
        layout.shape().dims().last().copied().unwrap_or(1).max(1)
    }

    /// Two contiguous f32 inputs of one shape.
    fn pair<'a>(
        name: &str,
        s1: &'a CpuStorage,
        l1: &Layout,
        s2: &'a CpuStorage,
        l2: &Layout,
    ) -> Result<(&'a [f32], &'a [f32])> {
        if l1.shape() != l2.shape() {
            candle_core::bail!(
                "{name}: shapes {:?} and {:?} differ",
                l1.shape(),
                l2.shape()
            );
        }
        Ok((contiguous_f32(s1, l1, name)?, contiguous_f32(s2, l2, name)?))
    }

    /// `g * gelu'(x)`: the backward pass of [`super::Gelu`].
    pub(super) fn gelu_backward(x: &Tensor, grad: &Tensor) -> Result<Tensor> {
        grad.contiguous()?.apply_op2_no_bwd(x, &GeluGrad)
    }

    /// `y (g - sum(g y))` per row: the backward pass of [`super::SoftmaxLastDim`].
    pub(super) fn softmax_backward(y: &Tensor, grad: &Tensor) -> Result<Tensor> {
        y.contiguous()?
            .apply_op2_no_bwd(&grad.contiguous()?, &SoftmaxGrad)
    }

    /// The backward pass of LN0 ([`super::LayerNormOp`] without affine).
    pub(super) fn layer_norm0_backward(x: &Tensor, grad: &Tensor, eps: f32) -> Result<Tensor> {
        x.contiguous()?
            .apply_op2_no_bwd(&grad.contiguous()?, &LayerNorm0Grad { eps })
    }

    /// `g * gelu'(x)`: with `z = c (x + a x^3)`, `gelu = x s`, `s = sigmoid(2 z)`,
    /// `gelu' = s + 2 x s (1 - s) c (1 + 3 a x^2)`.
    struct GeluGrad;

    impl CustomOp2 for GeluGrad {
        fn name(&self) -> &'static str {
            "eatr-gelu-tanh-grad"
        }

        fn cpu_fwd(
            &self,
            s1: &CpuStorage,
            l1: &Layout,
            s2: &CpuStorage,
            l2: &Layout,
        ) -> Result<(CpuStorage, Shape)> {
            let (grad, x) = pair(self.name(), s1, l1, s2, l2)?;
            const C: f32 = 0.797_884_6;
            const A: f32 = 0.044_715;
            let output = grad
                .iter()
                .zip(x)
                .map(|(&g, &x)| {
                    let z = C * (x + A * x * x * x);
                    let s = 1.0 / (1.0 + exp_approx(-2.0 * z));
                    g * (s + 2.0 * x * s * (1.0 - s) * C * (1.0 + 3.0 * A * x * x))
                })
                .collect();
            Ok((CpuStorage::F32(output), l1.shape().clone()))
        }
    }

    /// `y (g - sum(g y))` per row, from the softmax's output `y` and the incoming `g`.
    struct SoftmaxGrad;

    impl CustomOp2 for SoftmaxGrad {
        fn name(&self) -> &'static str {
            "eatr-softmax-grad"
        }

        fn cpu_fwd(
            &self,
            s1: &CpuStorage,
            l1: &Layout,
            s2: &CpuStorage,
            l2: &Layout,
        ) -> Result<(CpuStorage, Shape)> {
            let (y, grad) = pair(self.name(), s1, l1, s2, l2)?;
            let width = width_of(l1);
            let mut output = vec![0f32; y.len()];
            for ((y, g), out) in y
                .chunks_exact(width)
                .zip(grad.chunks_exact(width))
                .zip(output.chunks_exact_mut(width))
            {
                let mut lanes = [0f32; 8];
                let mut dot_tail = 0f32;
                let mut chunks = y.chunks_exact(8).zip(g.chunks_exact(8));
                for (yc, gc) in &mut chunks {
                    for ((lane, &a), &b) in lanes.iter_mut().zip(yc).zip(gc) {
                        *lane += a * b;
                    }
                }
                let tail = width - width % 8;
                for (a, b) in y[tail..].iter().zip(&g[tail..]) {
                    dot_tail += a * b;
                }
                let dot = dot_tail + lanes.iter().sum::<f32>();
                for ((o, &a), &b) in out.iter_mut().zip(y).zip(g) {
                    *o = a * (b - dot);
                }
            }
            Ok((CpuStorage::F32(output), l1.shape().clone()))
        }
    }

    /// `(g - mean(g) - y mean(g y)) / sqrt(var + eps)` per row, `y` the normalised `x`.
    struct LayerNorm0Grad {
        eps: f32,
    }

    impl CustomOp2 for LayerNorm0Grad {
        fn name(&self) -> &'static str {
            "eatr-layer-norm0-grad"
        }

        fn cpu_fwd(
            &self,
            s1: &CpuStorage,
            l1: &Layout,
            s2: &CpuStorage,
            l2: &Layout,
        ) -> Result<(CpuStorage, Shape)> {
            let (x, grad) = pair(self.name(), s1, l1, s2, l2)?;
            let width = width_of(l1);
            let n = width as f32;
            let mut output = vec![0f32; x.len()];
            for ((x, g), out) in x
                .chunks_exact(width)
                .zip(grad.chunks_exact(width))
                .zip(output.chunks_exact_mut(width))
            {
                let mean = lane_reduce(x, 0.0, |a, b| a + b) / n;
                // `out` holds the centred row first, then the gradient.
                for (o, &v) in out.iter_mut().zip(x) {
                    *o = v - mean;
                }
                let inv = 1.0 / (sum_of_squares(out) / n + self.eps).sqrt();
                let mean_g = lane_reduce(g, 0.0, |a, b| a + b) / n;
                let mut mean_gy = 0f32;
                for (&c, &gv) in out.iter().zip(g) {
                    mean_gy += c * inv * gv;
                }
                mean_gy /= n;
                for (o, &gv) in out.iter_mut().zip(g) {
                    let y = *o * inv;
                    *o = inv * (gv - mean_g - y * mean_gy);
                }
            }
            Ok((CpuStorage::F32(output), l1.shape().clone()))
        }
    }

    /// The same functions composed of candle ops: other devices, and the reference the
    /// kernels' backward passes are tested against.
    pub mod composed {
        use candle_core::{Result, Tensor, D};

        /// LayerNorm over the last axis, `(x - mean) / sqrt(var + eps) * w + b` (biased
        /// variance).
        pub fn layer_norm(
            x: &Tensor,
            affine: Option<(&Tensor, &Tensor)>,
            eps: f64,
        ) -> Result<Tensor> {
            let width = x.dim(D::Minus1)? as f64;
            let centred = x.broadcast_sub(&(x.sum_keepdim(D::Minus1)? / width)?)?;
            let variance = (centred.sqr()?.sum_keepdim(D::Minus1)? / width)?;
            let normed = centred.broadcast_div(&(variance + eps)?.sqrt()?)?;
            match affine {
                Some((w, b)) => normed.broadcast_mul(w)?.broadcast_add(b),
                None => Ok(normed),
            }
        }

        /// Softmax over the last axis. The row maximum is subtracted for range and
        /// detached: softmax does not depend on it, so no gradient should flow through it.
        pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
            let shifted = x.broadcast_sub(&x.max_keepdim(D::Minus1)?.detach())?;
            let exp = shifted.exp()?;
            exp.broadcast_div(&exp.sum_keepdim(D::Minus1)?)
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use candle_core::{Device, Var};

        /// d/dx of `sum(f(x) * w)` by the kernel's backward pass and by candle's composed
        /// ops.
        fn gradients(
            f: impl Fn(&Tensor) -> Result<Tensor>,
            reference: impl Fn(&Tensor) -> Result<Tensor>,
        ) -> (Vec<f32>, Vec<f32>, f32) {
            let device = Device::Cpu;
            let x = Var::from_tensor(&(Tensor::randn(0f32, 2.0, (3, 5, 37), &device).unwrap()))
                .unwrap();
            let w = Tensor::randn(0f32, 1.0, (3, 5, 37), &device).unwrap();
            let grad = |f: &dyn Fn(&Tensor) -> Result<Tensor>| {
                let y = f(x.as_tensor()).unwrap();
                let loss = (y * &w).unwrap().sum_all().unwrap();
                let g = loss.backward().unwrap();
                g.get(x.as_tensor())
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
            };
            let (a, b) = (grad(&f), grad(&reference));
            let worst = a
                .iter()
                .zip(&b)
                .map(|(p, q)| (p - q).abs())
                .fold(0f32, f32::max);
            (a, b, worst)
        }

        #[test]
        fn the_kernels_backward_passes_match_candles_composed_ops() {
            let (_, _, worst) = gradients(gelu, |x| x.gelu());
            assert!(worst < 1e-5, "GELU: {worst}");
            let (_, _, worst) = gradients(softmax_last_dim, composed::softmax_last_dim);
            assert!(worst < 1e-5, "softmax: {worst}");
            let (_, _, worst) = gradients(
                |x| layer_norm(x, None, 1e-5),
                |x| composed::layer_norm(x, None, 1e-5),
            );
            assert!(worst < 1e-4, "LayerNorm: {worst}");
        }

        /// The affine LayerNorm as one node: output and the gradients of x, w and b against
        /// candle's composed ops.
        #[test]
        fn the_affine_layer_norm_node_matches_candles_composed_ops() {
            let device = Device::Cpu;
            let x = Var::from_tensor(&Tensor::randn(0.5f32, 2.0, (3, 11, 37), &device).unwrap())
                .unwrap();
            let w = Var::from_tensor(&Tensor::randn(1f32, 0.3, 37, &device).unwrap()).unwrap();
            let b = Var::from_tensor(&Tensor::randn(0f32, 0.3, 37, &device).unwrap()).unwrap();
            let probe = Tensor::randn(0f32, 1.0, (3, 11, 37), &device).unwrap();
            let (xt, wt, bt) = (x.as_tensor(), w.as_tensor(), b.as_tensor());
            let ours = layer_norm(xt, Some((wt, bt)), 1e-5).unwrap();
            let theirs = composed::layer_norm(xt, Some((wt, bt)), 1e-5).unwrap();
            let diff = (&ours - &theirs)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(diff < 1e-5, "output: {diff}");
            let grads = |y: &Tensor| {
                let g = (y * &probe).unwrap().sum_all().unwrap().backward().unwrap();
                [xt, wt, bt].map(|t| {
                    let grad = g.get(t).expect("a gradient");
                    assert!(!grad.track_op());
                    grad.flatten_all().unwrap().to_vec1::<f32>().unwrap()
                })
            };
            for (name, (a, c)) in ["x", "w", "b"]
                .iter()
                .zip(grads(&ours).iter().zip(&grads(&theirs)))
            {
                let worst = a
                    .iter()
                    .zip(c)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0f32, f32::max);
                assert!(worst < 1e-4, "d{name}: {worst}");
            }
        }

        #[test]
        fn bias_and_affine_gradients_are_the_column_sums_candle_computes() {
            let device = Device::Cpu;
            let x =
                Var::from_tensor(&Tensor::randn(0f32, 1.0, (4, 7, 19), &device).unwrap()).unwrap();
            let w = Var::from_tensor(&Tensor::randn(1f32, 0.1, 19, &device).unwrap()).unwrap();
            let b = Var::from_tensor(&Tensor::randn(0f32, 0.1, 19, &device).unwrap()).unwrap();
            let probe = Tensor::randn(0f32, 1.0, (4, 7, 19), &device).unwrap();
            let grads = |y: Tensor| {
                let g = (y * &probe).unwrap().sum_all().unwrap().backward().unwrap();
                [x.as_tensor(), w.as_tensor(), b.as_tensor()].map(|t| {
                    g.get(t)
                        .unwrap()
                        .flatten_all()
                        .unwrap()
                        .to_vec1::<f32>()
                        .unwrap()
                })
            };
            let (xt, wt, bt) = (x.as_tensor(), w.as_tensor(), b.as_tensor());
            let ours = grads(scale_shift(xt, wt, bt).unwrap());
            let theirs = grads(xt.broadcast_mul(wt).unwrap().broadcast_add(bt).unwrap());
            for (a, c) in ours.iter().zip(&theirs) {
                let worst = a
                    .iter()
                    .zip(c)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0f32, f32::max);
                assert!(worst < 1e-4, "{worst}");
            }
            let g = (bias_add(xt, bt).unwrap() * &probe)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let sums = probe.sum((0, 1)).unwrap().to_vec1::<f32>().unwrap();
            let got = g.get(bt).unwrap().to_vec1::<f32>().unwrap();
            for (p, q) in got.iter().zip(&sums) {
                assert!((p - q).abs() < 1e-4, "{got:?} vs {sums:?}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::max_abs_diff;
    use super::*;

    /// The AVX2+FMA copies (taken here when the selected path is AVX2 or AVX-512) give the
    /// same bits as the plain x86-64 loops: the docs promise it, the parity rests on it.
    #[test]
    fn the_wide_copies_equal_the_plain_loops_bit_for_bit() {
        let x = Tensor::randn(0f32, 3.0, (7, 37), &candle_core::Device::Cpu).unwrap();
        let input = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let (mut plain, mut wide) = (vec![0f32; input.len()], vec![0f32; input.len()]);
        gelu_body(&input, &mut plain);
        gelu_rows(&input, &mut wide);
        assert_eq!(plain, wide, "gelu");
        softmax_body(&input, &mut plain, 37);
        softmax_rows(&input, &mut wide, 37);
        assert_eq!(plain, wide, "softmax");
        let gains: Vec<f32> = (0..37).map(|i| 1.0 + i as f32 * 0.01).collect();
        let op = LayerNormOp {
            weight: Some(&gains),
            bias: Some(&gains),
            eps: 1e-5,
        };
        layer_norm_body(&op, &input, &mut plain, 37);
        layer_norm_rows(&op, &input, &mut wide, 37);
        assert_eq!(plain, wide, "layer norm");
        let image: Vec<f32> = (0..7 * 6 * 11)
            .map(|i| (i % 13) as f32 * 0.3 - 1.0)
            .collect();
        for (stride, out) in [(1, 7 * 6 * 11), (2, 7 * 3 * 6)] {
            let conv = Depthwise {
                weight: &input[..7 * 9],
                bias: &gains[..7],
                kernel: 3,
                stride,
                relu6: stride == 2,
            };
            let (mut plain, mut wide) = (vec![0f32; out], vec![0f32; out]);
            depthwise_body(&conv, &image, &mut plain, 7, 6, 11);
            depthwise_planes(&conv, &image, &mut wide, 7, 6, 11);
            assert_eq!(plain, wide, "depthwise, stride {stride}");
        }
        let op = BiasRelu6 {
            bias: &gains[..7],
            relu6: true,
        };
        let (mut plain, mut wide) = (image.clone(), image.clone());
        bias_body(&op, &mut plain, 6 * 11);
        bias_planes(&op, &mut wide, 6 * 11);
        assert_eq!(plain, wide, "bias and relu6");
    }

    #[test]
    fn exp_matches_libm() {
        let mut worst = 0f64;
        let mut x = -80.0f32;
        while x < 80.0 {
            let exact = (x as f64).exp();
            let rel = ((exp_approx(x) as f64 - exact) / exact).abs();
            worst = worst.max(rel);
            x += 0.0137;
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        // Inputs below the clamp saturate at e^-87 instead of underflowing to garbage.
        let floor = (-87f64).exp();
        assert!(((exp_approx(-1000.0) as f64 - floor) / floor).abs() < 3e-7);
    }

    #[test]
    fn gelu_matches_tanh_form() {
        let mut x = -12.0f32;
        while x < 12.0 {
            let xf = x as f64;
            let exact = 0.5
                * xf
                * (1.0
                    + ((2.0 / std::f64::consts::PI).sqrt() * (xf + 0.044715 * xf.powi(3))).tanh());
            assert!(
                (gelu_tanh(x) as f64 - exact).abs() < 1e-6 * (1.0 + exact.abs()),
                "x {x}: {} vs {exact}",
                gelu_tanh(x)
            );
            x += 0.01;
        }
    }

    #[test]
    fn depthwise_matches_candles_grouped_convolution_of_the_padded_input() {
        let device = candle_core::Device::Cpu;
        // Odd and even sizes, both strides, both kernels: every way "SAME" pads.
        for (kernel, stride, h, w) in [
            (3, 1, 9, 11),
            (5, 2, 12, 10),
            (3, 2, 7, 8),
            (5, 1, 6, 5),
            (5, 2, 7, 9),
            (3, 2, 1, 2),
        ] {
            let x = Tensor::randn(0f32, 1.0, (1, 6, h, w), &device).unwrap();
            let weight = Tensor::randn(0f32, 1.0, (6, 1, kernel, kernel), &device).unwrap();
            let bias = Tensor::randn(0f32, 1.0, 6, &device).unwrap();
            let wv = weight.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let bv = bias.to_vec1::<f32>().unwrap();
            for relu6 in [false, true] {
                let ours =
                    depthwise_conv2d_same(&x, &weight, &wv, &bias, &bv, stride, relu6).unwrap();
                let theirs = pad_same(&x, kernel, stride)
                    .unwrap()
                    .conv2d(&weight, 0, stride, 1, 6)
                    .unwrap()
                    .broadcast_add(&bias.reshape((1, 6, 1, 1)).unwrap())
                    .unwrap();
                let theirs = if relu6 {
                    theirs.clamp(0f32, 6f32).unwrap()
                } else {
                    theirs
                };
                assert_eq!(ours.dims(), theirs.dims(), "k{kernel} s{stride} {h}x{w}");
                let diff = max_abs_diff(&ours, &theirs);
                assert!(
                    diff < 1e-5,
                    "k{kernel} s{stride} {h}x{w} relu6 {relu6}: max diff {diff}"
                );
            }
        }
    }

    #[test]
    fn the_bias_and_relu6_epilogue_matches_candles_ops() {
        let device = candle_core::Device::Cpu;
        let x = Tensor::randn(0f32, 4.0, (1, 5, 3, 7), &device).unwrap();
        let bias = Tensor::randn(0f32, 2.0, 5, &device).unwrap();
        let bv = bias.to_vec1::<f32>().unwrap();
        for relu6 in [false, true] {
            let ours = bias_relu6(&x, &bias, &bv, relu6).unwrap();
            let added = x
                .broadcast_add(&bias.reshape((1, 5, 1, 1)).unwrap())
                .unwrap();
            let theirs = if relu6 {
                added.clamp(0f32, 6f32).unwrap()
            } else {
                added
            };
            assert_eq!(max_abs_diff(&ours, &theirs), 0.0, "relu6 {relu6}");
        }
        // A bias of the wrong length is an error, not a read past its end.
        assert!(bias_relu6(&x, &bias, &bv[..4], true).is_err());
    }

    #[test]
    fn layer_norm_matches_candle() {
        let device = candle_core::Device::Cpu;
        let x = Tensor::randn(1f32, 3.0, (2, 5, 37), &device).unwrap();
        let w = Tensor::randn(1f32, 0.1, 37, &device).unwrap();
        let b = Tensor::randn(0f32, 0.1, 37, &device).unwrap();
        let (wv, bv) = (w.to_vec1::<f32>().unwrap(), b.to_vec1::<f32>().unwrap());
        let ours = layer_norm(&x, Some((&wv, &bv)), Some((&w, &b)), 1e-5).unwrap();
        let theirs = candle_nn::ops::layer_norm(&x, &w, &b, 1e-5).unwrap();
        let plain = layer_norm(&x, None, None, 1e-6).unwrap();
        let ones = Tensor::ones(37, candle_core::DType::F32, &device).unwrap();
        let zeros = Tensor::zeros(37, candle_core::DType::F32, &device).unwrap();
        let plain_theirs = candle_nn::ops::layer_norm(&x, &ones, &zeros, 1e-6).unwrap();
        for (a, b) in [(ours, theirs), (plain, plain_theirs)] {
            let diff = max_abs_diff(&a, &b);
            assert!(diff < 1e-5, "max diff {diff}");
        }
    }

    #[test]
    fn softmax_rows_sum_to_one_and_match_candle() {
        let x = Tensor::randn(0f32, 3.0, (4, 7, 33), &candle_core::Device::Cpu).unwrap();
        let ours = softmax_last_dim(&x).unwrap();
        let theirs = candle_nn::ops::softmax_last_dim(&x).unwrap();
        let diff = max_abs_diff(&ours, &theirs);
        assert!(diff < 1e-6, "max diff {diff}");
    }
}
