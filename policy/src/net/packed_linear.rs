//! `y = act(x W^T + b)` on an AVX-512 CPU with the weights packed once, at load.
//!
//! Why not candle's matmul: the expert multiplies 31-row inputs by 256x256 ... 256x1024
//! weights, hundreds of times per control step. `gemm` re-packs a weight matrix on every
//! call and walks it one 4 KiB row apart per k (stride `out_dim`), so a product that is hot
//! in the cache at ~110 GFLOP/s ran at ~50 when its weights came from L3, as they do in a
//! step that touches 37 MB of them. Here each weight matrix is stored once as panels of
//! [`PANEL`] output columns, `(in_dim x PANEL)` each and contiguous, so a product streams its
//! weights exactly once, front to back, and every row block of the input reuses the panel
//! from L1. The bias add and the activation happen while the result is still in registers
//! or L1 instead of in two more passes over the output.
//!
//! Threads: the panels are split into as many contiguous ranges as candle uses threads
//! (`CANDLE_NUM_THREADS`, else `RAYON_NUM_THREADS`), run on candle's barrier pool, whose
//! workers spin for a while between calls: a step issues a product every few tens of µs,
//! and a rayon pool put its idle workers to sleep in between (5800 context switches per
//! second and a slower step than on one thread, measured).
//!
//! Elsewhere (no AVX-512, another device) [`PackedWeights::pack`] returns `None` and the
//! caller keeps candle's matmul.
//!
//! ```
//! use eatr_policy::net::packed_linear::{Activation, PackedWeights};
//! // W (out = 2, in = 3) in PyTorch's (out, in) layout, and b.
//! let weight = [1.0, 0.0, 0.0, 0.0, 1.0, 1.0];
//! let bias = [0.5, -1.0];
//! if let Some(packed) = PackedWeights::pack(&weight, &bias, 3, 2) {
//!     let x = [1.0, 2.0, 3.0];
//!     let mut y = [0.0; 2];
//!     packed.forward(&x, 1, &mut y, Activation::None, 1);
//!     assert_eq!(y, [1.5, 4.0]);
//! }
//! ```

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use std::sync::Arc;

/// Output columns per packed panel: two AVX-512 registers of f32.
pub const PANEL: usize = 32;
/// Input rows per register block: 12 rows x 2 registers of accumulators, plus the two
/// weight registers and a broadcast, fit the 32 vector registers.
const ROW_BLOCK: usize = 12;
/// Below this many multiply-adds a product stays on one thread (a split costs a few µs).
const SPLIT_MIN_MACS: usize = 1 << 20;

/// What is applied to `x W^T + b` before it is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    None,
    /// GELU, tanh approximation ([`super::fast_ops::gelu_tanh`]).
    Gelu,
    Relu,
}

impl Activation {
    #[inline(always)]
    fn apply(self, values: &mut [f32]) {
        match self {
            Activation::None => {}
            Activation::Gelu => {
                for v in values {
                    *v = super::fast_ops::gelu_tanh(*v);
                }
            }
            Activation::Relu => {
                for v in values {
                    *v = v.max(0.0);
                }
            }
        }
    }
}

/// A weight matrix and bias in the panel layout, ready for [`PackedWeights::forward`].
pub struct PackedWeights {
    /// `ceil(out_dim / PANEL)` panels of `(in_dim, PANEL)`, zero-padded past `out_dim`.
    panels: Vec<f32>,
    /// `out_dim` values, zero-padded to whole panels.
    bias: Vec<f32>,
    in_dim: usize,
    out_dim: usize,
}

impl std::fmt::Debug for PackedWeights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedWeights")
            .field("in_dim", &self.in_dim)
            .field("out_dim", &self.out_dim)
            .finish_non_exhaustive()
    }
}

impl PackedWeights {
    /// Packs `weight (out_dim, in_dim)` (row-major, PyTorch's layout) and `bias (out_dim)`;
    /// `None` where the CPU lacks AVX-512 or the sizes do not match.
    pub fn pack(weight: &[f32], bias: &[f32], in_dim: usize, out_dim: usize) -> Option<Self> {
        if !super::simd::avx512_available()
            || in_dim == 0
            || out_dim == 0
            || weight.len() != in_dim * out_dim
            || bias.len() != out_dim
        {
            return None;
        }
        let panel_count = out_dim.div_ceil(PANEL);
        let mut panels = vec![0f32; panel_count * in_dim * PANEL];
        for (row, weights) in weight.chunks_exact(in_dim).enumerate() {
            let (panel, lane) = (row / PANEL, row % PANEL);
            let base = panel * in_dim * PANEL;
            for (k, &w) in weights.iter().enumerate() {
                panels[base + k * PANEL + lane] = w;
            }
        }
        let mut padded_bias = vec![0f32; panel_count * PANEL];
        padded_bias[..out_dim].copy_from_slice(bias);
        Some(Self {
            panels,
            bias: padded_bias,
            in_dim,
            out_dim,
        })
    }

    fn panel_count(&self) -> usize {
        self.bias.len() / PANEL
    }

    /// `y (rows, out_dim) = act(x (rows, in_dim) W^T + b)`, on up to `threads` threads.
    ///
    /// # Panics
    /// If `x` or `y` do not hold `rows` rows.
    pub fn forward(
        &self,
        x: &[f32],
        rows: usize,
        y: &mut [f32],
        activation: Activation,
        threads: usize,
    ) {
        assert_eq!(x.len(), rows * self.in_dim, "input rows");
        assert_eq!(y.len(), rows * self.out_dim, "output rows");
        if rows == 0 {
            return;
        }
        let panels = self.panel_count();
        let macs = rows * self.in_dim * self.out_dim;
        let parts = if macs >= SPLIT_MIN_MACS {
            threads.clamp(1, panels)
        } else {
            1
        };
        let out = OutPtr(y.as_mut_ptr());
        if parts == 1 {
            // SAFETY: `y` holds rows x out_dim values (asserted) and nothing else writes it.
            unsafe { self.panel_range(x, rows, out, activation, 0, panels) };
            return;
        }
        let pool = candle_core::utils::barrier_pool();
        let parts = parts.min(pool.n_workers() + 1);
        pool.execute(|part| {
            if part < parts {
                let (start, end) = (panels * part / parts, panels * (part + 1) / parts);
                // SAFETY: each part writes only the output columns of its own panels
                // [start, end); the parts' column ranges are disjoint and `execute` returns
                // only after every part has finished.
                unsafe { self.panel_range(x, rows, out, activation, start, end) }
            }
        });
    }

    /// Panels `[start, end)` of the product into `out`.
    ///
    /// # Safety
    /// `out` points to `rows x out_dim` writable values that no one else touches in those
    /// panels' columns.
    unsafe fn panel_range(
        &self,
        x: &[f32],
        rows: usize,
        out: OutPtr,
        activation: Activation,
        start: usize,
        end: usize,
    ) {
        #[cfg(target_arch = "x86_64")]
        for panel in start..end {
            kernel::panel(self, x, rows, out.0, activation, panel);
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = (x, rows, out, activation, start, end);
            unreachable!("PackedWeights::pack returns None without AVX-512");
        }
    }
}

/// The output pointer shared by the threads of one product (disjoint columns each).
#[derive(Clone, Copy)]
struct OutPtr(*mut f32);
// SAFETY: the threads of `forward` write disjoint column ranges through it, inside a scope
// that ends before `forward` returns.
unsafe impl Send for OutPtr {}
unsafe impl Sync for OutPtr {}

#[cfg(target_arch = "x86_64")]
mod kernel {
    use super::super::simd::{lane_mask, LANES};
    use super::{Activation, PackedWeights, PANEL, ROW_BLOCK};
    use std::arch::x86_64::*;
    /// How many k steps (128 bytes each) ahead the weights are prefetched.
    const PREFETCH_K: usize = 16;

    /// One panel of output columns for every input row.
    ///
    /// # Safety
    /// AVX-512F must be available (it is whenever a `PackedWeights` exists) and `y` must
    /// hold `rows x out_dim` values.
    // AVX-512 here too, so the activation loops (inlined) are vectorised 16 wide.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn panel(
        weights: &PackedWeights,
        x: &[f32],
        rows: usize,
        y: *mut f32,
        activation: Activation,
        panel: usize,
    ) {
        let k = weights.in_dim;
        let n = weights.out_dim;
        let col0 = panel * PANEL;
        let width = (n - col0).min(PANEL);
        let panel_ptr = weights.panels.as_ptr().add(panel * k * PANEL);
        let bias_ptr = weights.bias.as_ptr().add(col0);
        let mut row = 0;
        while row < rows {
            let block = (rows - row).min(ROW_BLOCK);
            let args = Block {
                x: x.as_ptr().add(row * k),
                k,
                panel: panel_ptr,
                bias: bias_ptr,
                y: y.add(row * n + col0),
                n,
                width,
            };
            match block {
                12 => rows_block::<12>(args),
                11 => rows_block::<11>(args),
                10 => rows_block::<10>(args),
                9 => rows_block::<9>(args),
                8 => rows_block::<8>(args),
                7 => rows_block::<7>(args),
                6 => rows_block::<6>(args),
                5 => rows_block::<5>(args),
                4 => rows_block::<4>(args),
                3 => rows_block::<3>(args),
                2 => rows_block::<2>(args),
                _ => rows_block::<1>(args),
            }
            if activation != Activation::None {
                for r in 0..block {
                    let start = (row + r) * n + col0;
                    activation.apply(std::slice::from_raw_parts_mut(y.add(start), width));
                }
            }
            row += block;
        }
    }

    #[derive(Clone, Copy)]
    struct Block {
        x: *const f32,
        k: usize,
        panel: *const f32,
        bias: *const f32,
        y: *mut f32,
        n: usize,
        /// Valid columns of this panel (the last one may be partial).
        width: usize,
    }

    /// `R` input rows times one panel: 2R accumulators held in registers over all of k.
    #[target_feature(enable = "avx512f")]
    unsafe fn rows_block<const R: usize>(b: Block) {
        let mut lo = [_mm512_setzero_ps(); R];
        let mut hi = [_mm512_setzero_ps(); R];
        for kk in 0..b.k {
            // The panel streams from L3 or memory on the first row block: asking for it
            // PREFETCH_K steps ahead keeps more lines in flight than the L2 streamer does.
            let ahead = b.panel.wrapping_add((kk + PREFETCH_K) * PANEL) as *const i8;
            _mm_prefetch::<_MM_HINT_T0>(ahead);
            _mm_prefetch::<_MM_HINT_T0>(ahead.wrapping_add(64));
            let w_lo = _mm512_loadu_ps(b.panel.add(kk * PANEL));
            let w_hi = _mm512_loadu_ps(b.panel.add(kk * PANEL + LANES));
            for r in 0..R {
                let xv = _mm512_set1_ps(*b.x.add(r * b.k + kk));
                lo[r] = _mm512_fmadd_ps(xv, w_lo, lo[r]);
                hi[r] = _mm512_fmadd_ps(xv, w_hi, hi[r]);
            }
        }
        let mask_lo = lane_mask(b.width);
        let mask_hi = lane_mask(b.width.saturating_sub(LANES));
        // The bias is zero-padded to whole panels, so a full load is in bounds.
        let bias_lo = _mm512_loadu_ps(b.bias);
        let bias_hi = _mm512_loadu_ps(b.bias.add(LANES));
        for r in 0..R {
            let out = b.y.add(r * b.n);
            _mm512_mask_storeu_ps(out, mask_lo, _mm512_add_ps(lo[r], bias_lo));
            _mm512_mask_storeu_ps(out.add(LANES), mask_hi, _mm512_add_ps(hi[r], bias_hi));
        }
    }
}

/// [`PackedWeights::forward`] as a candle op on a contiguous f32 CPU tensor `(..., in_dim)`.
struct PackedLinearOp<'a> {
    weights: &'a PackedWeights,
    activation: Activation,
}

impl CustomOp1 for PackedLinearOp<'_> {
    fn name(&self) -> &'static str {
        "eatr-packed-linear"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let input = super::fast_ops::contiguous_f32(storage, layout, self.name())?;
        let dims = layout.shape().dims();
        let in_dim = dims.last().copied().unwrap_or(0);
        if in_dim != self.weights.in_dim {
            candle_core::bail!(
                "{}: input {dims:?} has width {in_dim}, the weights take {}",
                self.name(),
                self.weights.in_dim
            );
        }
        let rows = input.len() / in_dim;
        let mut output = vec![0f32; rows * self.weights.out_dim];
        self.weights.forward(
            input,
            rows,
            &mut output,
            self.activation,
            candle_core::utils::get_num_threads(),
        );
        let mut out_dims = dims.to_vec();
        *out_dims.last_mut().expect("rank >= 1") = self.weights.out_dim;
        Ok((CpuStorage::F32(output), Shape::from(out_dims)))
    }
}

/// `act(x W^T + b)` for an f32 CPU tensor `x (..., in_dim)`.
pub fn apply(x: &Tensor, weights: &Arc<PackedWeights>, activation: Activation) -> Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&PackedLinearOp {
        weights: weights.as_ref(),
        activation,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The product in f64, the plain way.
    fn reference(
        weight: &[f32],
        bias: &[f32],
        x: &[f32],
        rows: usize,
        in_dim: usize,
        out_dim: usize,
    ) -> Vec<f64> {
        let mut y = vec![0f64; rows * out_dim];
        for r in 0..rows {
            for o in 0..out_dim {
                let mut acc = bias[o] as f64;
                for k in 0..in_dim {
                    acc += x[r * in_dim + k] as f64 * weight[o * in_dim + k] as f64;
                }
                y[r * out_dim + o] = acc;
            }
        }
        y
    }

    fn values(len: usize, seed: u64) -> Vec<f32> {
        let mut rng = super::super::rng::SplitMix64::new(seed);
        (0..len).map(|_| rng.uniform_f32(-1.0, 1.0)).collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Every size, including partial panels, partial row blocks, one row, one input.
        #[test]
        fn matches_the_plain_product(
            rows in 1usize..40, in_dim in 1usize..70, out_dim in 1usize..80,
            threads in 1usize..4, seed in 0u64..1000,
        ) {
            let weight = values(in_dim * out_dim, seed);
            let bias = values(out_dim, seed + 1);
            let x = values(rows * in_dim, seed + 2);
            let Some(packed) = PackedWeights::pack(&weight, &bias, in_dim, out_dim) else {
                return Ok(()); // no AVX-512 here: the callers use candle's matmul
            };
            let mut y = vec![f32::NAN; rows * out_dim];
            packed.forward(&x, rows, &mut y, Activation::None, threads);
            let want = reference(&weight, &bias, &x, rows, in_dim, out_dim);
            for (i, (&got, &want)) in y.iter().zip(&want).enumerate() {
                prop_assert!((got as f64 - want).abs() <= 1e-5 * (1.0 + in_dim as f64),
                    "element {i}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn a_large_product_split_over_threads_equals_one_thread() {
        let (rows, in_dim, out_dim) = (31, 256, 1024);
        let weight = values(in_dim * out_dim, 7);
        let bias = values(out_dim, 8);
        let x = values(rows * in_dim, 9);
        let Some(packed) = PackedWeights::pack(&weight, &bias, in_dim, out_dim) else {
            return;
        };
        let mut one = vec![0f32; rows * out_dim];
        let mut three = vec![0f32; rows * out_dim];
        packed.forward(&x, rows, &mut one, Activation::Gelu, 1);
        packed.forward(&x, rows, &mut three, Activation::Gelu, 3);
        assert_eq!(one, three);
        let want = reference(&weight, &bias, &x, rows, in_dim, out_dim);
        for (got, want) in one.iter().zip(&want) {
            let gelu = super::super::fast_ops::gelu_tanh(*want as f32);
            assert!((got - gelu).abs() < 1e-4, "{got} vs {gelu}");
        }
    }

    #[test]
    fn activations_apply_after_the_bias() {
        let weight = [1.0f32, -1.0];
        let bias = [-0.5f32, 0.25];
        let Some(packed) = PackedWeights::pack(&weight, &bias, 1, 2) else {
            return;
        };
        let mut y = [0f32; 2];
        packed.forward(&[1.0], 1, &mut y, Activation::Relu, 1);
        assert_eq!(y, [0.5, 0.0]);
    }

    #[test]
    fn mismatched_sizes_are_not_packed() {
        assert!(PackedWeights::pack(&[1.0; 5], &[0.0; 2], 3, 2).is_none());
        assert!(PackedWeights::pack(&[1.0; 6], &[0.0; 3], 3, 2).is_none());
    }
}
