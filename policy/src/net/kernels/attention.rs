//! Multi-head attention `softmax(Q K^T / sqrt(w)) V` on the CPU in one pass per head,
//! reading queries and writing outputs in the merged `(B, T, heads * w)` layout.
//!
//! Why: through candle, one attention call was `split_heads` copies of Q, K and V, a
//! transposed copy of K, two batched products that `gemm` runs as one small product per
//! head (each re-packing its operands), a softmax pass and a `merge_heads` copy — about a
//! sixth of a `cpu`-preset step. Here, per head, blocks of [`QUERY_BLOCK`] queries score
//! 16 keys at a time in registers against `K^T`, take the softmax in place and accumulate
//! `P V` in registers. Heads are split over candle's barrier pool (see [`super::linear`]
//! for why not rayon). This file holds the shape checks, the per-head setup and the thread
//! split; `attention_avx512.rs`, `attention_avx2.rs` and `attention_neon.rs` the register
//! code of one query block.
//!
//! With [`KernelPath::Candle`], on another device, or for a head width the path's kernel
//! does not take ([`fused_head_width`]), [`attention`] uses the candle path
//! ([`crate::net::layers::attend`]). Inputs that track gradients (training) take the same
//! kernel forward and `attention_backward.rs` backward.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};

use super::attention_backward::{self, BackwardDims};
use super::elementwise::{contiguous_f32, cpu_values, exp_approx, lane_reduce};
use super::KernelPath;
use crate::net::layers::{attend, attend_transposed, merge_heads, split_heads};

/// Queries scored together (one load of a key vector feeds this many products).
pub(super) const QUERY_BLOCK: usize = 4;
/// Widest head the fused kernels take: the scaled queries of a block live on the stack.
pub(super) const MAX_HEAD_WIDTH: usize = 64;
/// Below this many multiply-adds an attention call stays on one thread.
const SPLIT_MIN_MACS: usize = 1 << 18;

/// Whether `path`'s fused kernel takes heads of `head_width`: AVX-512 and AVX2 mask any
/// partial vector, NEON (no masked loads) takes whole 4-lane vectors only.
pub fn fused_head_width(path: KernelPath, head_width: usize) -> bool {
    let fits = (1..=MAX_HEAD_WIDTH).contains(&head_width);
    match path {
        KernelPath::Avx512 | KernelPath::Avx2 => fits,
        KernelPath::Neon => fits && head_width.is_multiple_of(4),
        KernelPath::Candle => false,
    }
}

/// Where the keys and values come from.
#[derive(Debug, Clone, Copy)]
pub enum KeyValues<'a> {
    /// Merged `(B, T_k, heads * w)` each, straight from their projections.
    Merged { k: &'a Tensor, v: &'a Tensor },
    /// Split heads, the keys already transposed: `k_t (B, heads, w, T_k)`,
    /// `v (B, heads, T_k, w)` — the expert's per-step context cache.
    Split { k_t: &'a Tensor, v: &'a Tensor },
}

/// Attention of merged queries `q (B, T_q, heads * w)` on this process's kernels
/// ([`super::selected`]); returns `(B, T_q, heads * w)`.
pub fn attention(q: &Tensor, kv: KeyValues<'_>, heads: usize) -> Result<Tensor> {
    let path = super::selected().map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    attention_with(path, q, kv, heads)
}

/// [`attention`] on the given kernels (tests and benchmarks compare paths in one process).
/// A path this CPU cannot run takes the candle path.
pub fn attention_with(
    path: KernelPath,
    q: &Tensor,
    kv: KeyValues<'_>,
    heads: usize,
) -> Result<Tensor> {
    let (_, _, width) = q.dims3()?;
    let head_width = width / heads.max(1);
    let (k, v, split) = match kv {
        KeyValues::Merged { k, v } => (k, v, false),
        KeyValues::Split { k_t, v } => (k_t, v, true),
    };
    let fused = path.runs_here()
        && fused_head_width(path, head_width)
        && heads * head_width == width
        && [q, k, v]
            .iter()
            .all(|t| t.device().is_cpu() && t.dtype() == candle_core::DType::F32);
    if fused {
        let op = FusedAttention {
            heads,
            split,
            path,
            threads: candle_core::utils::get_num_threads(),
        };
        let (q, k, v) = (q.contiguous()?, k.contiguous()?, v.contiguous()?);
        // Training takes the backward pass of `attention_backward.rs`; inference records
        // no graph.
        return if q.track_op() || k.track_op() || v.track_op() {
            q.apply_op3(&k, &v, op)
        } else {
            q.apply_op3_no_bwd(&k, &v, &op)
        };
    }
    let q = split_heads(q, heads)?;
    let attended = if split {
        attend_transposed(&q, k, v)?
    } else {
        attend(&q, &split_heads(k, heads)?, &split_heads(v, heads)?)?
    };
    merge_heads(&attended)
}

struct FusedAttention {
    heads: usize,
    /// `KeyValues::Split` layouts (else merged).
    split: bool,
    /// Runs here and takes the head width (checked by `attention_with`).
    path: KernelPath,
    /// At most this many threads (candle's count; 1 in a test).
    threads: usize,
}

/// Shapes of one call, checked.
#[derive(Clone, Copy)]
struct Dims {
    batch: usize,
    heads: usize,
    queries: usize,
    keys: usize,
    head_width: usize,
    split: bool,
}

impl Dims {
    fn width(&self) -> usize {
        self.heads * self.head_width
    }
}

impl CustomOp3 for FusedAttention {
    fn name(&self) -> &'static str {
        "eatr-fused-attention"
    }

    fn cpu_fwd(
        &self,
        q_storage: &CpuStorage,
        q_layout: &Layout,
        k_storage: &CpuStorage,
        k_layout: &Layout,
        v_storage: &CpuStorage,
        v_layout: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let q = contiguous_f32(q_storage, q_layout, "fused attention (Q)")?;
        let k = contiguous_f32(k_storage, k_layout, "fused attention (K)")?;
        let v = contiguous_f32(v_storage, v_layout, "fused attention (V)")?;
        let &[batch, queries, width] = q_layout.shape().dims() else {
            candle_core::bail!("fused attention: Q must be (B, T, heads * w)");
        };
        let heads = self.heads;
        let head_width = width / heads;
        let keys = if self.split {
            match (k_layout.shape().dims(), v_layout.shape().dims()) {
                (&[kb, kh, kw, kt], &[vb, vh, vt, vw])
                    if kb == batch
                        && vb == batch
                        && kh == heads
                        && vh == heads
                        && kw == head_width
                        && vw == head_width
                        && vt == kt =>
                {
                    kt
                }
                (kd, vd) => candle_core::bail!(
                    "fused attention: K^T {kd:?} / V {vd:?} do not fit Q {:?} with {heads} heads",
                    q_layout.shape().dims()
                ),
            }
        } else {
            match (k_layout.shape().dims(), v_layout.shape().dims()) {
                (&[kb, kt, kw], &[vb, vt, vw])
                    if kb == batch && vb == batch && kw == width && vw == width && vt == kt =>
                {
                    kt
                }
                (kd, vd) => candle_core::bail!(
                    "fused attention: K {kd:?} / V {vd:?} do not fit Q {:?}",
                    q_layout.shape().dims()
                ),
            }
        };
        if keys == 0 {
            candle_core::bail!("fused attention: no keys");
        }
        let dims = Dims {
            batch,
            heads,
            queries,
            keys,
            head_width,
            split: self.split,
        };
        let mut out = vec![0f32; batch * queries * width];
        run(self.path, self.threads, dims, q, k, v, &mut out);
        Ok((CpuStorage::F32(out), q_layout.shape().clone()))
    }

    fn bwd(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        out: &Tensor,
        d_out: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (batch, queries, width) = q.dims3()?;
        let heads = self.heads;
        let head_width = width / heads;
        let keys = if self.split { k.dim(3)? } else { k.dim(1)? };
        let dims = BackwardDims {
            batch,
            heads,
            queries,
            keys,
            head_width,
            split: self.split,
        };
        let d_out = d_out.contiguous()?;
        let token_values = batch * queries * width;
        let key_values = batch * keys * width;
        for (tensor, expected, what) in [
            (q, token_values, "Q"),
            (out, token_values, "output"),
            (&d_out, token_values, "output gradient"),
            (k, key_values, "K"),
            (v, key_values, "V"),
        ] {
            if tensor.elem_count() != expected || !tensor.is_contiguous() {
                candle_core::bail!(
                    "fused attention backward: {what} {:?} does not fit Q {:?} with {heads} heads",
                    tensor.dims(),
                    q.dims()
                );
            }
        }
        let (q_storage, q_layout) = q.storage_and_layout();
        let (k_storage, k_layout) = k.storage_and_layout();
        let (v_storage, v_layout) = v.storage_and_layout();
        let (o_storage, o_layout) = out.storage_and_layout();
        let (g_storage, g_layout) = d_out.storage_and_layout();
        let grads = attention_backward::backward(
            dims,
            self.threads,
            cpu_values(&q_storage, q_layout, "fused attention backward (Q)")?,
            cpu_values(&k_storage, k_layout, "fused attention backward (K)")?,
            cpu_values(&v_storage, v_layout, "fused attention backward (V)")?,
            cpu_values(&o_storage, o_layout, "fused attention backward (output)")?,
            cpu_values(&g_storage, g_layout, "fused attention backward (gradient)")?,
        );
        let device = q.device();
        Ok((
            Some(Tensor::from_vec(grads.dq, q.shape(), device)?),
            Some(Tensor::from_vec(grads.dk, k.shape(), device)?),
            Some(Tensor::from_vec(grads.dv, v.shape(), device)?),
        ))
    }
}

/// The output shared by the threads of one call (disjoint heads each).
#[derive(Clone, Copy)]
struct OutPtr(*mut f32);
// SAFETY: every (batch, head) pair writes only its own `w` columns of the output, and the
// threads end before `run` returns.
unsafe impl Send for OutPtr {}
unsafe impl Sync for OutPtr {}

impl OutPtr {
    /// Through a method, so closures capture the `Sync` wrapper, not its raw pointer.
    fn get(self) -> *mut f32 {
        self.0
    }
}

fn run(
    path: KernelPath,
    threads: usize,
    dims: Dims,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &mut [f32],
) {
    let pairs = dims.batch * dims.heads;
    let macs = 2 * pairs * dims.queries * dims.keys * dims.head_width;
    let out = OutPtr(out.as_mut_ptr());
    split_pairs(pairs, macs, threads, |range| {
        let mut scratch = Scratch::new(dims);
        for pair in range {
            // SAFETY: `path` runs here and takes this head width (checked by
            // `attention_with`), the slices were checked against `dims`, and `pair`
            // writes only its own head's columns.
            unsafe { head(path, dims, pair, q, k, v, out.get(), &mut scratch) };
        }
    });
}

/// Runs `work` over `0..pairs` (batch, head) pairs: on this thread below [`SPLIT_MIN_MACS`]
/// multiply-adds, else in contiguous ranges over candle's barrier pool, at most `threads`.
pub(super) fn split_pairs(
    pairs: usize,
    macs: usize,
    threads: usize,
    work: impl Fn(std::ops::Range<usize>) + Sync,
) {
    let pool = candle_core::utils::barrier_pool();
    let parts = if macs >= SPLIT_MIN_MACS {
        (pool.n_workers() + 1).min(threads).clamp(1, pairs.max(1))
    } else {
        1
    };
    if parts == 1 {
        work(0..pairs);
    } else {
        pool.execute(|part| {
            if part < parts {
                work(pairs * part / parts..pairs * (part + 1) / parts);
            }
        });
    }
}

/// Per-thread buffers: scores of one query block, and one head's `K^T` for merged keys.
struct Scratch {
    scores: Vec<f32>,
    k_t: Vec<f32>,
}

impl Scratch {
    fn new(dims: Dims) -> Self {
        Self {
            scores: vec![0f32; QUERY_BLOCK * padded_keys(dims.keys)],
            k_t: if dims.split {
                Vec::new()
            } else {
                vec![0f32; dims.head_width * dims.keys]
            },
        }
    }
}

/// A scores row's length: the key count rounded up to 16, so every ISA's full-vector
/// stores of a last, partial group of keys stay in the row.
fn padded_keys(keys: usize) -> usize {
    keys.next_multiple_of(16)
}

/// One block of queries of one head, as the ISA kernels see it.
pub(super) struct Rows {
    /// Query rows of the block (the first `block` are valid).
    pub q_rows: [*const f32; QUERY_BLOCK],
    pub out_rows: [*mut f32; QUERY_BLOCK],
    /// `QUERY_BLOCK` rows of `padded` scores.
    pub scores: *mut f32,
    /// Scores row stride: T_k rounded up to 16.
    pub padded: usize,
    /// This head's `K^T`, `(w, T_k)` row-major.
    pub k_t: *const f32,
    pub keys: usize,
    pub head_width: usize,
    /// `1 / sqrt(w)`.
    pub scale: f32,
    /// Row 0 of this head's V, and the distance between rows.
    pub v: *const f32,
    pub v_stride: usize,
}

/// Softmax numerators of one scores row in place (`e^(s - max)`); returns `1 / sum`.
/// Inlined into each ISA's kernel, where the compiler vectorises it at that width.
#[inline(always)]
pub(super) fn softmax_row(row: &mut [f32]) -> f32 {
    let max = lane_reduce(row, f32::NEG_INFINITY, f32::max);
    for value in row.iter_mut() {
        *value = exp_approx(*value - max);
    }
    1.0 / lane_reduce(row, 0.0, |a, b| a + b)
}

/// Attention of one (batch, head) pair.
///
/// # Safety
/// `path` runs on this CPU and takes `dims.head_width` ([`fused_head_width`]); the slices
/// have the shapes `dims` describes and `out` holds `B x T_q x heads * w` values, of which
/// this call writes head `pair % heads`'s columns of batch `pair / heads` only.
#[allow(clippy::too_many_arguments)]
unsafe fn head(
    path: KernelPath,
    dims: Dims,
    pair: usize,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: *mut f32,
    scratch: &mut Scratch,
) {
    let (b, h) = (pair / dims.heads, pair % dims.heads);
    let (tq, tk, w, width) = (dims.queries, dims.keys, dims.head_width, dims.width());
    // K^T of this head, (w, T_k): the cache's own, or gathered from merged keys.
    let k_t: &[f32] = if dims.split {
        &k[pair * w * tk..(pair + 1) * w * tk]
    } else {
        for t in 0..tk {
            let row = &k[(b * tk + t) * width + h * w..][..w];
            for (d, &value) in row.iter().enumerate() {
                scratch.k_t[d * tk + t] = value;
            }
        }
        &scratch.k_t
    };
    // V row t of this head and the distance between rows.
    let (v_base, v_stride) = if dims.split {
        (pair * tk * w, w)
    } else {
        (b * tk * width + h * w, width)
    };
    let mut i0 = 0;
    while i0 < tq {
        let block = (tq - i0).min(QUERY_BLOCK);
        let mut q_rows = [std::ptr::null::<f32>(); QUERY_BLOCK];
        let mut out_rows = [std::ptr::null_mut::<f32>(); QUERY_BLOCK];
        for j in 0..block {
            let offset = (b * tq + i0 + j) * width + h * w;
            q_rows[j] = q[offset..].as_ptr();
            out_rows[j] = out.wrapping_add(offset);
        }
        let rows = Rows {
            q_rows,
            out_rows,
            scores: scratch.scores.as_mut_ptr(),
            padded: padded_keys(tk),
            k_t: k_t.as_ptr(),
            keys: tk,
            head_width: w,
            scale: 1.0 / (w as f32).sqrt(),
            v: v[v_base..].as_ptr(),
            v_stride,
        };
        // SAFETY: the caller's guarantees; `rows` points into this head's Q, K^T, V and
        // output columns, and into a scores scratch of QUERY_BLOCK padded rows.
        match path {
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => unsafe { super::attention_avx512::query_block(&rows, block) },
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => unsafe { super::attention_avx2::query_block(&rows, block) },
            #[cfg(target_arch = "aarch64")]
            KernelPath::Neon => unsafe { super::attention_neon::query_block(&rows, block) },
            other => unreachable!("no fused {other} attention on this CPU"),
        }
        i0 += block;
    }
}

#[cfg(test)]
mod tests {
    use super::super::{max_abs_diff, simd_paths_here};
    use super::*;
    use candle_core::{Device, Tensor};

    fn random(shape: &[usize], seed: u64) -> Tensor {
        let mut rng = crate::net::rng::SplitMix64::new(seed);
        let n = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| rng.uniform_f32(-2.0, 2.0)).collect();
        Tensor::from_vec(values, shape, &Device::Cpu).unwrap()
    }

    /// Against candle's split-heads path, for merged and split key layouts, odd sizes
    /// (partial query blocks, key counts off every ISA's lane grid, head widths 8..64 and
    /// off the 8-lane grid), one and several threads, on every SIMD path this CPU runs.
    #[test]
    fn fused_attention_equals_the_candle_path() {
        let cases = [
            (1, 31, 611, 8, 32),
            (2, 7, 13, 2, 16),
            (1, 5, 1, 4, 8),
            (2, 300, 300, 8, 32),
            (1, 3, 17, 1, 64),
            (1, 4, 20, 3, 24),
            (1, 6, 9, 2, 12),
            (1, 2, 33, 2, 20),
            (1, 9, 31, 4, 64),
            (1, 1, 3, 2, 44),
        ];
        let paths = simd_paths_here();
        #[cfg(target_arch = "aarch64")]
        assert!(paths.contains(&KernelPath::Neon));
        for (seed, &(batch, tq, tk, heads, w)) in cases.iter().enumerate() {
            let seed = seed as u64 * 10;
            let q = random(&[batch, tq, heads * w], seed);
            let k = random(&[batch, tk, heads * w], seed + 1);
            let v = random(&[batch, tk, heads * w], seed + 2);
            let reference = merge_heads(
                &attend(
                    &split_heads(&q, heads).unwrap(),
                    &split_heads(&k, heads).unwrap(),
                    &split_heads(&v, heads).unwrap(),
                )
                .unwrap(),
            )
            .unwrap();
            let k_t = split_heads(&k, heads)
                .unwrap()
                .t()
                .unwrap()
                .contiguous()
                .unwrap();
            let v_split = split_heads(&v, heads).unwrap();
            for &path in &paths {
                let merged =
                    attention_with(path, &q, KeyValues::Merged { k: &k, v: &v }, heads).unwrap();
                let split = attention_with(
                    path,
                    &q,
                    KeyValues::Split {
                        k_t: &k_t,
                        v: &v_split,
                    },
                    heads,
                )
                .unwrap();
                assert_eq!(merged.dims(), reference.dims());
                let (dm, ds) = (
                    max_abs_diff(&merged, &reference),
                    max_abs_diff(&split, &reference),
                );
                assert!(
                    dm < 1e-5 && ds < 1e-5,
                    "{path} case {batch}x{tq}x{tk}x{heads}x{w}: {dm} {ds}"
                );
            }
        }
    }

    /// The gradients of a weighted sum of the output: the fused backward pass against
    /// candle's autograd through the composed split-heads path, for merged and split key
    /// layouts, sizes off every block grid (more queries than one backward block, one key,
    /// one head), one and several threads, on every SIMD path this CPU runs.
    #[test]
    fn fused_attention_gradients_equal_candle_autograd() {
        use candle_core::Var;
        let cases = [
            (2, 7, 13, 2, 16),
            (1, 70, 33, 4, 8),
            (1, 31, 300, 4, 16),
            (2, 130, 5, 1, 32),
            (1, 3, 1, 2, 12),
        ];
        for (seed, &(batch, tq, tk, heads, w)) in cases.iter().enumerate() {
            let seed = 100 + seed as u64 * 10;
            let q = Var::from_tensor(&random(&[batch, tq, heads * w], seed)).unwrap();
            let k = Var::from_tensor(&random(&[batch, tk, heads * w], seed + 1)).unwrap();
            let v = Var::from_tensor(&random(&[batch, tk, heads * w], seed + 2)).unwrap();
            let weights = random(&[batch, tq, heads * w], seed + 3);
            let grads_of = |out: &Tensor| {
                let grads = (out * &weights)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap();
                [&q, &k, &v].map(|x| grads.get(x).expect("a gradient").clone())
            };
            let reference = grads_of(
                &attention_with(
                    KernelPath::Candle,
                    &q,
                    KeyValues::Merged { k: &k, v: &v },
                    heads,
                )
                .unwrap(),
            );
            // The split layout's K^T and V come out of candle ops, so their gradients reach
            // `k` and `v` through those ops' own backward passes.
            let k_t = split_heads(&k, heads)
                .unwrap()
                .t()
                .unwrap()
                .contiguous()
                .unwrap();
            let v_split = split_heads(&v, heads).unwrap();
            for path in simd_paths_here() {
                let merged =
                    attention_with(path, &q, KeyValues::Merged { k: &k, v: &v }, heads).unwrap();
                let split = attention_with(
                    path,
                    &q,
                    KeyValues::Split {
                        k_t: &k_t,
                        v: &v_split,
                    },
                    heads,
                )
                .unwrap();
                for (layout, out) in [("merged", merged), ("split", split)] {
                    let got = grads_of(&out);
                    for (name, (g, r)) in ["dQ", "dK", "dV"].iter().zip(got.iter().zip(&reference))
                    {
                        let scale = r
                            .abs()
                            .unwrap()
                            .max_all()
                            .unwrap()
                            .to_scalar::<f32>()
                            .unwrap();
                        let diff = max_abs_diff(g, r);
                        assert!(
                            diff <= 1e-5 * scale.max(1.0),
                            "{path} {layout} {name} case {batch}x{tq}x{tk}x{heads}x{w}: \
                             {diff} (largest {scale})"
                        );
                    }
                }
            }
        }
    }

    /// The backward pass splits pairs over the barrier pool; one thread gives the same bits.
    #[test]
    fn backward_split_over_threads_equals_one_thread() {
        use candle_core::Var;
        let q = Var::from_tensor(&random(&[2, 300, 128], 11)).unwrap();
        let k = Var::from_tensor(&random(&[2, 300, 128], 12)).unwrap();
        let v = Var::from_tensor(&random(&[2, 300, 128], 13)).unwrap();
        let weights = random(&[2, 300, 128], 14);
        for path in simd_paths_here() {
            let grads = |threads| {
                let op = FusedAttention {
                    heads: 4,
                    split: false,
                    path,
                    threads,
                };
                let out = q.apply_op3(&k, &v, op).unwrap();
                let grads = (out * &weights)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap();
                [&q, &k, &v].map(|x| grads.get(x).unwrap().clone())
            };
            let (one, many) = (grads(1), grads(3));
            for (a, b) in one.iter().zip(&many) {
                assert_eq!(max_abs_diff(a, b), 0.0, "{path}");
            }
        }
    }

    /// The large cases split heads over the barrier pool; the same call on one thread
    /// must give the same bits (each head is computed the same way on either).
    #[test]
    fn heads_split_over_threads_equal_one_thread() {
        let (q, k, v) = (
            random(&[2, 300, 256], 1),
            random(&[2, 300, 256], 2),
            random(&[2, 300, 256], 3),
        );
        for path in simd_paths_here() {
            let op = |threads| FusedAttention {
                heads: 8,
                split: false,
                path,
                threads,
            };
            let one = q.apply_op3_no_bwd(&k, &v, &op(1)).unwrap();
            let many = q.apply_op3_no_bwd(&k, &v, &op(3)).unwrap();
            assert_eq!(max_abs_diff(&many, &one), 0.0, "{path}");
        }
    }

    #[test]
    fn head_widths_a_kernel_does_not_take_use_the_candle_path() {
        assert!(!fused_head_width(KernelPath::Neon, 6));
        assert!(fused_head_width(KernelPath::Avx2, 6));
        assert!(!fused_head_width(KernelPath::Avx2, 65));
        assert!(!fused_head_width(KernelPath::Candle, 32));
        // Width 6 on NEON, 72 everywhere: the candle path, still the right numbers.
        for (heads, w) in [(2, 6), (1, 72)] {
            let q = random(&[1, 3, heads * w], 5);
            let k = random(&[1, 5, heads * w], 6);
            let v = random(&[1, 5, heads * w], 7);
            let reference = attention_with(
                KernelPath::Candle,
                &q,
                KeyValues::Merged { k: &k, v: &v },
                heads,
            )
            .unwrap();
            for path in simd_paths_here() {
                let got =
                    attention_with(path, &q, KeyValues::Merged { k: &k, v: &v }, heads).unwrap();
                assert!(max_abs_diff(&got, &reference) < 1e-5, "{path} w={w}");
            }
        }
    }

    #[test]
    fn mismatched_keys_are_an_error_naming_the_shapes() {
        for path in simd_paths_here() {
            let q = random(&[1, 4, 32], 1);
            let k = random(&[1, 5, 16], 2);
            let v = random(&[1, 5, 32], 3);
            let err = attention_with(path, &q, KeyValues::Merged { k: &k, v: &v }, 2).unwrap_err();
            assert!(err.to_string().contains("[1, 5, 16]"), "{path}: {err}");
        }
    }
}
