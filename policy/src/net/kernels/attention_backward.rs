//! The backward pass of the fused attention ([`super::attention`]): `dQ`, `dK`, `dV` from
//! `dO`, recomputing the attention weights per block of queries instead of keeping them.
//!
//! Why: through candle's autograd one training attention call materialised its
//! `(B, heads, T_q, T_k)` scores four times in the forward direction (product, scale,
//! softmax, and the split-heads copies around them) and about as many again backward, and
//! candle's gradient store adds a `zeros` and an `add` of that size for every node. With
//! `T_q = T_k = 300` those tensors are ~19x the size of the tokens; moving them was most of
//! a `tiny` training step. Here, per (batch, head) pair and block of [`QUERY_BLOCK_ROWS`]
//! queries, the scores and their gradient live in two cache-sized buffers:
//!
//! ```text
//! P  = softmax(scale Q K^T)                 (recomputed, as the forward kernel did)
//! dP = dO V^T
//! dS = P ⊙ (dP - rowsum(dO ⊙ O))            (rowsum(dP ⊙ P) = rowsum(dO ⊙ O))
//! dQ = scale dS K,   dK += scale dS^T Q,   dV += P^T dO
//! ```
//!
//! The five products are `gemm` calls on strided views of the merged (or split) layouts, so
//! nothing is copied into head-major order; pairs are split over candle's barrier pool as
//! in the forward pass, each writing only its own head's columns.

use gemm::Parallelism;

use super::attention::split_pairs;
use super::elementwise::attention_score_grads;

/// Queries per block: their scores and score gradients (2 x 64 x T_k floats, 154 KB at
/// T_k = 300) stay in a core's L2.
const QUERY_BLOCK_ROWS: usize = 64;

/// Shapes of one backward call (as the forward pass checked them).
#[derive(Clone, Copy, Debug)]
pub(super) struct BackwardDims {
    pub batch: usize,
    pub heads: usize,
    pub queries: usize,
    pub keys: usize,
    pub head_width: usize,
    /// Keys given as `K^T (B, heads, w, T_k)` and values as `V (B, heads, T_k, w)`; else
    /// both merged `(B, T_k, heads * w)`.
    pub split: bool,
}

/// A row-major view's strides in elements: (row, column).
#[derive(Clone, Copy)]
struct Strides {
    row: isize,
    col: isize,
}

impl BackwardDims {
    fn width(&self) -> usize {
        self.heads * self.head_width
    }

    /// Offset of query row 0 of `pair` in a merged `(B, T_q, heads * w)` tensor.
    fn query_base(&self, pair: usize) -> usize {
        let (b, h) = (pair / self.heads, pair % self.heads);
        b * self.queries * self.width() + h * self.head_width
    }

    /// Offset of `K[0][0]` of `pair` and the strides of `K (T_k, w)` in the keys' layout.
    fn key_view(&self, pair: usize) -> (usize, Strides) {
        let (b, h) = (pair / self.heads, pair % self.heads);
        if self.split {
            // K^T (w, T_k) row-major: K[j][c] sits at c * T_k + j.
            let strides = Strides {
                row: 1,
                col: self.keys as isize,
            };
            (pair * self.head_width * self.keys, strides)
        } else {
            let strides = Strides {
                row: self.width() as isize,
                col: 1,
            };
            (b * self.keys * self.width() + h * self.head_width, strides)
        }
    }

    /// Offset of `V[0][0]` of `pair` and the strides of `V (T_k, w)`.
    fn value_view(&self, pair: usize) -> (usize, Strides) {
        let (b, h) = (pair / self.heads, pair % self.heads);
        if self.split {
            let strides = Strides {
                row: self.head_width as isize,
                col: 1,
            };
            (pair * self.keys * self.head_width, strides)
        } else {
            let strides = Strides {
                row: self.width() as isize,
                col: 1,
            };
            (b * self.keys * self.width() + h * self.head_width, strides)
        }
    }
}

/// The gradients of one call, in the layouts of `q`, `k` and `v`.
pub(super) struct Gradients {
    pub dq: Vec<f32>,
    pub dk: Vec<f32>,
    pub dv: Vec<f32>,
}

/// Disjoint per-pair writes into the three gradients from several threads.
#[derive(Clone, Copy)]
struct GradPtrs {
    dq: *mut f32,
    dk: *mut f32,
    dv: *mut f32,
}
// SAFETY: every (batch, head) pair writes only its own head's elements of dQ, dK and dV, and
// the threads end before `backward` returns.
unsafe impl Send for GradPtrs {}
unsafe impl Sync for GradPtrs {}

impl GradPtrs {
    /// Through a method, so closures capture the `Sync` wrapper, not its raw pointers.
    fn get(self) -> (*mut f32, *mut f32, *mut f32) {
        (self.dq, self.dk, self.dv)
    }
}

/// `dQ`, `dK`, `dV` of the attention `o = attention(q, k, v)` given `d_o`, on at most
/// `threads` threads. `q`, `o`, `d_o` are merged `(B, T_q, heads * w)`; `k`, `v` as
/// [`BackwardDims::split`] says.
pub(super) fn backward(
    dims: BackwardDims,
    threads: usize,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    o: &[f32],
    d_o: &[f32],
) -> Gradients {
    let pairs = dims.batch * dims.heads;
    let mut grads = Gradients {
        dq: vec![0f32; q.len()],
        dk: vec![0f32; k.len()],
        dv: vec![0f32; v.len()],
    };
    let ptrs = GradPtrs {
        dq: grads.dq.as_mut_ptr(),
        dk: grads.dk.as_mut_ptr(),
        dv: grads.dv.as_mut_ptr(),
    };
    let macs = 5 * pairs * dims.queries * dims.keys * dims.head_width;
    split_pairs(pairs, macs, threads, |range| {
        let rows = QUERY_BLOCK_ROWS.min(dims.queries);
        let mut probs = vec![0f32; rows * dims.keys];
        let mut d_scores = vec![0f32; rows * dims.keys];
        let (dq, dk, dv) = ptrs.get();
        for pair in range {
            // SAFETY: the slices hold the shapes `dims` describes (checked by the forward
            // pass and by `FusedAttention::bwd`); `pair` writes only its own head's elements
            // of the three gradients, whose lengths equal q's, k's and v's.
            unsafe {
                pair_backward(
                    dims,
                    pair,
                    q,
                    k,
                    v,
                    o,
                    d_o,
                    (dq, dk, dv),
                    &mut probs,
                    &mut d_scores,
                )
            };
        }
    });
    grads
}

/// The gradients of one (batch, head) pair.
///
/// # Safety
/// The slices have the shapes `dims` describes, the three gradient pointers point to
/// buffers of q's, k's and v's lengths, and no other thread writes this pair's head.
#[allow(clippy::too_many_arguments)]
unsafe fn pair_backward(
    dims: BackwardDims,
    pair: usize,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    o: &[f32],
    d_o: &[f32],
    (dq, dk, dv): (*mut f32, *mut f32, *mut f32),
    probs: &mut [f32],
    d_scores: &mut [f32],
) {
    let (tq, tk, w) = (dims.queries, dims.keys, dims.head_width);
    let width = dims.width() as isize;
    let scale = 1.0 / (w as f32).sqrt();
    let q_base = dims.query_base(pair);
    let (k_base, ks) = dims.key_view(pair);
    let (v_base, vs) = dims.value_view(pair);
    let tk_stride = tk as isize;
    let mut deltas = [0f32; QUERY_BLOCK_ROWS];
    let mut i0 = 0;
    while i0 < tq {
        let rows = (tq - i0).min(QUERY_BLOCK_ROWS);
        let q_blk = q_base + i0 * dims.width();
        // SAFETY (all products): every view stays inside its slice, by `dims`; `probs` and
        // `d_scores` hold `rows x T_k` values.
        unsafe {
            // P = scale Q K^T, then softmax per row.
            gemm::gemm(
                rows,
                tk,
                w,
                probs.as_mut_ptr(),
                1,
                tk_stride,
                false,
                q.as_ptr().add(q_blk),
                1,
                width,
                k.as_ptr().add(k_base),
                ks.row,
                ks.col,
                0.0,
                scale,
                false,
                false,
                false,
                Parallelism::None,
            );
            // dP = dO V^T.
            gemm::gemm(
                rows,
                tk,
                w,
                d_scores.as_mut_ptr(),
                1,
                tk_stride,
                false,
                d_o.as_ptr().add(q_blk),
                1,
                width,
                v.as_ptr().add(v_base),
                vs.row,
                vs.col,
                0.0,
                1.0,
                false,
                false,
                false,
                Parallelism::None,
            );
        }
        for (r, delta) in deltas[..rows].iter_mut().enumerate() {
            let row = q_blk + r * dims.width();
            *delta = o[row..row + w]
                .iter()
                .zip(&d_o[row..row + w])
                .map(|(a, b)| a * b)
                .sum();
        }
        attention_score_grads(
            &mut probs[..rows * tk],
            &mut d_scores[..rows * tk],
            tk,
            &deltas[..rows],
        );
        unsafe {
            // dQ = scale dS K (this block's rows, written once).
            gemm::gemm(
                rows,
                w,
                tk,
                dq.add(q_blk),
                1,
                width,
                false,
                d_scores.as_ptr(),
                1,
                tk_stride,
                k.as_ptr().add(k_base),
                ks.col,
                ks.row,
                0.0,
                scale,
                false,
                false,
                false,
                Parallelism::None,
            );
            // dK += scale dS^T Q, in the keys' own layout.
            gemm::gemm(
                tk,
                w,
                rows,
                dk.add(k_base),
                ks.col,
                ks.row,
                true,
                d_scores.as_ptr(),
                tk_stride,
                1,
                q.as_ptr().add(q_blk),
                1,
                width,
                1.0,
                scale,
                false,
                false,
                false,
                Parallelism::None,
            );
            // dV += P^T dO.
            gemm::gemm(
                tk,
                w,
                rows,
                dv.add(v_base),
                vs.col,
                vs.row,
                true,
                probs.as_ptr(),
                tk_stride,
                1,
                d_o.as_ptr().add(q_blk),
                1,
                width,
                1.0,
                1.0,
                false,
                false,
                false,
                Parallelism::None,
            );
        }
        i0 += rows;
    }
}
