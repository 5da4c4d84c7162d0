//! `y = act(x W^T + b)` on the CPU with the weights packed once, at load.
//!
//! Why not candle's matmul: the expert multiplies 31-row inputs by 256x256 ... 256x1024
//! weights, hundreds of times per control step. `gemm` re-packs a weight matrix on every
//! call and walks it one 4 KiB row apart per k (stride `out_dim`), so a product that is hot
//! in the cache at ~110 GFLOP/s ran at ~50 when its weights came from L3, as they do in a
//! step that touches 37 MB of them. Here each weight matrix is stored once as panels of
//! [`KernelPath`]-dependent width ([`panel_width`]: two vector registers of output columns),
//! `(in_dim x panel)` each and contiguous, so a product streams its weights exactly once,
//! front to back, and every row block of the input reuses the panel from L1. The bias add
//! and the activation happen while the result is still in registers or L1 instead of in two
//! more passes over the output.
//!
//! The per-ISA register blocks are in `linear_avx512.rs` (12 rows x 32 columns),
//! `linear_avx2.rs` (6 x 16) and `linear_neon.rs` (6 x 16); packing, shape checks and the
//! thread split are here, shared.
//!
//! Threads: the panels are split into as many contiguous ranges as candle uses threads
//! (`CANDLE_NUM_THREADS`, else `RAYON_NUM_THREADS`), run on candle's barrier pool, whose
//! workers spin for a while between calls: a step issues a product every few tens of µs,
//! and a rayon pool put its idle workers to sleep in between (5800 context switches per
//! second and a slower step than on one thread, measured).
//!
//! For [`KernelPath::Candle`], or a path this CPU cannot run, [`PackedWeights::pack`]
//! returns `None` and the caller keeps candle's matmul.
//!
//! ```
//! use eatr_policy::net::kernels::{linear::{Activation, PackedWeights}, KernelPath};
//! // W (out = 2, in = 3) in PyTorch's (out, in) layout, and b.
//! let weight = [1.0, 0.0, 0.0, 0.0, 1.0, 1.0];
//! let bias = [0.5, -1.0];
//! if let Some(packed) = PackedWeights::pack(&weight, &bias, 3, 2, KernelPath::best_here()) {
//!     let x = [1.0, 2.0, 3.0];
//!     let mut y = [0.0; 2];
//!     packed.forward(&x, 1, &mut y, Activation::None, 1);
//!     assert_eq!(y, [1.5, 4.0]);
//! }
//! ```

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use std::sync::Arc;

use super::KernelPath;

/// Below this many multiply-adds a product stays on one thread (a split costs a few µs).
const SPLIT_MIN_MACS: usize = 1 << 20;

/// Output columns per packed panel of `path` (two vector registers), `None` for candle.
pub fn panel_width(path: KernelPath) -> Option<usize> {
    match path {
        KernelPath::Avx512 => Some(32),
        KernelPath::Avx2 | KernelPath::Neon => Some(16),
        KernelPath::Candle => None,
    }
}

/// What is applied to `x W^T + b` before it is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    None,
    /// GELU, tanh approximation ([`super::elementwise::gelu_tanh`]).
    Gelu,
    Relu,
}

impl Activation {
    /// Inlined into each ISA's kernel, where the compiler vectorises it at that width.
    #[inline(always)]
    pub(super) fn apply(self, values: &mut [f32]) {
        match self {
            Activation::None => {}
            Activation::Gelu => {
                for v in values {
                    *v = super::elementwise::gelu_tanh(*v);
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

/// A weight matrix and bias in the panel layout of one [`KernelPath`], ready for
/// [`PackedWeights::forward`]. Only [`PackedWeights::pack`] makes one, and only for a path
/// this CPU runs: holding one is the proof the kernels' instructions exist here.
pub struct PackedWeights {
    /// `ceil(out_dim / panel)` panels of `(in_dim, panel)`, zero-padded past `out_dim`.
    pub(super) panels: Vec<f32>,
    /// `out_dim` values, zero-padded to whole panels.
    pub(super) bias: Vec<f32>,
    pub(super) in_dim: usize,
    pub(super) out_dim: usize,
    pub(super) panel: usize,
    path: KernelPath,
}

impl std::fmt::Debug for PackedWeights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedWeights")
            .field("in_dim", &self.in_dim)
            .field("out_dim", &self.out_dim)
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl PackedWeights {
    /// Packs `weight (out_dim, in_dim)` (row-major, PyTorch's layout) and `bias (out_dim)`
    /// for `path`; `None` for [`KernelPath::Candle`], a path this CPU cannot run, or sizes
    /// that do not match.
    pub fn pack(
        weight: &[f32],
        bias: &[f32],
        in_dim: usize,
        out_dim: usize,
        path: KernelPath,
    ) -> Option<Self> {
        let panel = panel_width(path)?;
        if !path.runs_here()
            || in_dim == 0
            || out_dim == 0
            || weight.len() != in_dim * out_dim
            || bias.len() != out_dim
        {
            return None;
        }
        let panel_count = out_dim.div_ceil(panel);
        let mut panels = vec![0f32; panel_count * in_dim * panel];
        for (row, weights) in weight.chunks_exact(in_dim).enumerate() {
            let (index, lane) = (row / panel, row % panel);
            let base = index * in_dim * panel;
            for (k, &w) in weights.iter().enumerate() {
                panels[base + k * panel + lane] = w;
            }
        }
        let mut padded_bias = vec![0f32; panel_count * panel];
        padded_bias[..out_dim].copy_from_slice(bias);
        Some(Self {
            panels,
            bias: padded_bias,
            in_dim,
            out_dim,
            panel,
            path,
        })
    }

    /// The kernels this was packed for.
    pub fn path(&self) -> KernelPath {
        self.path
    }

    fn panel_count(&self) -> usize {
        self.bias.len() / self.panel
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
    /// panels' columns; `x` holds `rows x in_dim` values.
    unsafe fn panel_range(
        &self,
        x: &[f32],
        rows: usize,
        out: OutPtr,
        activation: Activation,
        start: usize,
        end: usize,
    ) {
        for panel in start..end {
            let block = Block::for_panel(self, x, out.0, panel);
            // SAFETY: `pack` made `self` only for a path that `runs_here` (the CPU has the
            // instructions each kernel is compiled for); the caller's guarantees on `out`
            // and `x` are the kernels' own.
            match self.path {
                #[cfg(target_arch = "x86_64")]
                KernelPath::Avx512 => unsafe {
                    super::linear_avx512::panel(block, rows, activation)
                },
                #[cfg(target_arch = "x86_64")]
                KernelPath::Avx2 => unsafe { super::linear_avx2::panel(block, rows, activation) },
                #[cfg(target_arch = "aarch64")]
                KernelPath::Neon => unsafe { super::linear_neon::panel(block, rows, activation) },
                other => unreachable!("PackedWeights::pack made no {other} panels on this CPU"),
            }
        }
    }
}

/// One panel of one product, as the ISA kernels see it: row 0 of everything.
#[derive(Clone, Copy)]
pub(super) struct Block {
    /// Input row 0, `k` values per row.
    pub x: *const f32,
    pub k: usize,
    /// This panel's `(k, panel)` weights.
    pub panel: *const f32,
    /// This panel's bias, zero-padded to the panel width (a full vector load is in bounds).
    pub bias: *const f32,
    /// Output row 0, column of this panel's first lane; `n` values per row.
    pub y: *mut f32,
    pub n: usize,
    /// Valid columns of this panel (the last one may be partial).
    pub width: usize,
}

impl Block {
    fn for_panel(weights: &PackedWeights, x: &[f32], y: *mut f32, panel: usize) -> Self {
        let (k, n, p) = (weights.in_dim, weights.out_dim, weights.panel);
        let col0 = panel * p;
        Self {
            x: x.as_ptr(),
            k,
            panel: weights.panels[panel * k * p..].as_ptr(),
            bias: weights.bias[col0..].as_ptr(),
            y: y.wrapping_add(col0),
            n,
            width: (n - col0).min(p),
        }
    }

    /// The same panel for input/output rows from `row` on.
    ///
    /// # Safety
    /// `row` is below the product's row count.
    #[inline(always)]
    pub unsafe fn at_row(self, row: usize) -> Self {
        Self {
            // SAFETY: row < rows, and x / y hold rows x k / rows x n values.
            x: unsafe { self.x.add(row * self.k) },
            y: unsafe { self.y.add(row * self.n) },
            ..self
        }
    }

    /// Applies `activation` to rows `[0, rows)` of this panel's output columns.
    ///
    /// # Safety
    /// Those rows are written and belong to the caller.
    #[inline(always)]
    pub unsafe fn activate(self, rows: usize, activation: Activation) {
        if activation == Activation::None {
            return;
        }
        for r in 0..rows {
            // SAFETY: row r of this panel's columns, inside the caller's output.
            let out = unsafe { std::slice::from_raw_parts_mut(self.y.add(r * self.n), self.width) };
            activation.apply(out);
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
        let input = super::elementwise::contiguous_f32(storage, layout, self.name())?;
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
    use super::super::simd_paths_here;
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
        let mut rng = crate::net::rng::SplitMix64::new(seed);
        (0..len).map(|_| rng.uniform_f32(-1.0, 1.0)).collect()
    }

    #[test]
    fn every_simd_path_this_cpu_runs_packs() {
        // Guards the property tests below against passing vacuously on a CPU where they
        // should run: x86-64 CI machines have AVX2, aarch64 always has NEON.
        #[cfg(target_arch = "aarch64")]
        assert!(simd_paths_here().contains(&KernelPath::Neon));
        for path in simd_paths_here() {
            assert!(
                PackedWeights::pack(&[1.0; 6], &[0.0; 2], 3, 2, path).is_some(),
                "{path}"
            );
        }
        assert!(PackedWeights::pack(&[1.0; 6], &[0.0; 2], 3, 2, KernelPath::Candle).is_none());
        for path in KernelPath::ALL.into_iter().filter(|p| !p.runs_here()) {
            assert!(
                PackedWeights::pack(&[1.0; 6], &[0.0; 2], 3, 2, path).is_none(),
                "{path} packed on a CPU without it"
            );
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Every size, including partial panels, partial row blocks, one row, one input;
        /// every activation; one and several threads; every SIMD path this CPU runs.
        #[test]
        fn matches_the_plain_product(
            rows in 1usize..40, in_dim in 1usize..70, out_dim in 1usize..80,
            threads in 1usize..4, seed in 0u64..1000, act in 0usize..3,
        ) {
            let activation = [Activation::None, Activation::Gelu, Activation::Relu][act];
            let weight = values(in_dim * out_dim, seed);
            let bias = values(out_dim, seed + 1);
            let x = values(rows * in_dim, seed + 2);
            let want = reference(&weight, &bias, &x, rows, in_dim, out_dim);
            for path in simd_paths_here() {
                let packed = PackedWeights::pack(&weight, &bias, in_dim, out_dim, path)
                    .expect("a path this CPU runs packs");
                let mut y = vec![f32::NAN; rows * out_dim];
                packed.forward(&x, rows, &mut y, activation, threads);
                for (i, (&got, &want)) in y.iter().zip(&want).enumerate() {
                    let mut want = [want as f32];
                    activation.apply(&mut want);
                    prop_assert!((got - want[0]).abs() <= 1e-5 * (1.0 + in_dim as f32),
                        "{path} element {i}: {got} vs {}", want[0]);
                }
            }
        }
    }

    #[test]
    fn a_large_product_split_over_threads_equals_one_thread() {
        let (rows, in_dim, out_dim) = (31, 256, 1024);
        let weight = values(in_dim * out_dim, 7);
        let bias = values(out_dim, 8);
        let x = values(rows * in_dim, 9);
        let want = reference(&weight, &bias, &x, rows, in_dim, out_dim);
        for path in simd_paths_here() {
            let packed = PackedWeights::pack(&weight, &bias, in_dim, out_dim, path).unwrap();
            let mut one = vec![0f32; rows * out_dim];
            let mut three = vec![0f32; rows * out_dim];
            packed.forward(&x, rows, &mut one, Activation::Gelu, 1);
            packed.forward(&x, rows, &mut three, Activation::Gelu, 3);
            assert_eq!(one, three, "{path}");
            for (got, want) in one.iter().zip(&want) {
                let gelu = super::super::elementwise::gelu_tanh(*want as f32);
                assert!((got - gelu).abs() < 1e-4, "{path}: {got} vs {gelu}");
            }
        }
    }

    #[test]
    fn activations_apply_after_the_bias() {
        let weight = [1.0f32, -1.0];
        let bias = [-0.5f32, 0.25];
        for path in simd_paths_here() {
            let packed = PackedWeights::pack(&weight, &bias, 1, 2, path).unwrap();
            let mut y = [0f32; 2];
            packed.forward(&[1.0], 1, &mut y, Activation::Relu, 1);
            assert_eq!(y, [0.5, 0.0], "{path}");
        }
    }

    #[test]
    fn mismatched_sizes_are_not_packed() {
        for path in simd_paths_here() {
            assert!(PackedWeights::pack(&[1.0; 5], &[0.0; 2], 3, 2, path).is_none());
            assert!(PackedWeights::pack(&[1.0; 6], &[0.0; 3], 3, 2, path).is_none());
        }
    }
}
