//! Multi-head attention `softmax(Q K^T / sqrt(w)) V` on the CPU in one pass per head,
//! reading queries and writing outputs in the merged `(B, T, heads * w)` layout.
//!
//! Why: through candle, one attention call was `split_heads` copies of Q, K and V, a
//! transposed copy of K, two batched products that `gemm` runs as one small product per
//! head (each re-packing its operands), a softmax pass and a `merge_heads` copy — about a
//! sixth of a `cpu`-preset step. Here, per head, blocks of [`QUERY_BLOCK`] queries score
//! 16 keys at a time in registers against `K^T`, take the softmax in place and accumulate
//! `P V` in registers, on AVX-512. Heads are split over candle's barrier pool (see
//! [`super::packed_linear`] for why not rayon).
//!
//! Without AVX-512, on another device, or for a head width above 64, [`attention`] uses
//! the candle path ([`super::layers::attend`]).

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};

use super::fast_ops::contiguous_f32;
use super::layers::{attend, attend_transposed, merge_heads, split_heads};

/// Queries scored together (one load of a key vector feeds this many products).
const QUERY_BLOCK: usize = 4;
/// Widest head the fused kernel takes: `w / 16` accumulators per query.
const MAX_HEAD_WIDTH: usize = 64;
/// Below this many multiply-adds an attention call stays on one thread.
const SPLIT_MIN_MACS: usize = 1 << 18;

/// Where the keys and values come from.
#[derive(Debug, Clone, Copy)]
pub enum KeyValues<'a> {
    /// Merged `(B, T_k, heads * w)` each, straight from their projections.
    Merged { k: &'a Tensor, v: &'a Tensor },
    /// Split heads, the keys already transposed: `k_t (B, heads, w, T_k)`,
    /// `v (B, heads, T_k, w)` — the expert's per-step context cache.
    Split { k_t: &'a Tensor, v: &'a Tensor },
}

/// Attention of merged queries `q (B, T_q, heads * w)`; returns `(B, T_q, heads * w)`.
pub fn attention(q: &Tensor, kv: KeyValues<'_>, heads: usize) -> Result<Tensor> {
    let (_, _, width) = q.dims3()?;
    let head_width = width / heads.max(1);
    let (k, v, split) = match kv {
        KeyValues::Merged { k, v } => (k, v, false),
        KeyValues::Split { k_t, v } => (k_t, v, true),
    };
    let fused = super::simd::avx512_available()
        && head_width <= MAX_HEAD_WIDTH
        && heads * head_width == width
        && [q, k, v]
            .iter()
            .all(|t| t.device().is_cpu() && t.dtype() == candle_core::DType::F32);
    if fused {
        let op = FusedAttention { heads, split };
        return q
            .contiguous()?
            .apply_op3_no_bwd(&k.contiguous()?, &v.contiguous()?, &op);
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
        let dims = Dims {
            batch,
            heads,
            queries,
            keys,
            head_width,
            split: self.split,
        };
        let mut out = vec![0f32; batch * queries * width];
        run(dims, q, k, v, &mut out);
        Ok((CpuStorage::F32(out), q_layout.shape().clone()))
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

fn run(dims: Dims, q: &[f32], k: &[f32], v: &[f32], out: &mut [f32]) {
    let pairs = dims.batch * dims.heads;
    let macs = 2 * pairs * dims.queries * dims.keys * dims.head_width;
    let out = OutPtr(out.as_mut_ptr());
    let pool = candle_core::utils::barrier_pool();
    let parts = if macs >= SPLIT_MIN_MACS {
        (pool.n_workers() + 1)
            .min(candle_core::utils::get_num_threads())
            .clamp(1, pairs)
    } else {
        1
    };
    let work = |part: usize| {
        let (start, end) = (pairs * part / parts, pairs * (part + 1) / parts);
        let mut scratch = Scratch::new(dims);
        for pair in start..end {
            // SAFETY: AVX-512F is available (checked by `attention`), the slices were
            // checked against `dims`, and `pair` writes only its own head's columns.
            unsafe { kernel::head(dims, pair, q, k, v, out.get(), &mut scratch) };
        }
    };
    if parts == 1 {
        work(0);
    } else {
        pool.execute(|part| {
            if part < parts {
                work(part);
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
        let padded = dims.keys.next_multiple_of(16);
        Self {
            scores: vec![0f32; QUERY_BLOCK * padded],
            k_t: if dims.split {
                Vec::new()
            } else {
                vec![0f32; dims.head_width * dims.keys]
            },
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod kernel {
    use super::super::simd::{lane_mask, LANES};
    use super::{Dims, Scratch, MAX_HEAD_WIDTH, QUERY_BLOCK};
    use std::arch::x86_64::*;

    /// Attention of one (batch, head) pair.
    ///
    /// # Safety
    /// AVX-512F must be available; the slices must have the shapes `dims` describes and
    /// `out` must hold `B x T_q x heads * w` values, of which this call writes head
    /// `pair % heads`'s columns of batch `pair / heads` only.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn head(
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
        let scale = 1.0 / (w as f32).sqrt();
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
        let padded = tk.next_multiple_of(LANES);
        let chunks = w.div_ceil(LANES);
        debug_assert!(w <= MAX_HEAD_WIDTH);

        let mut i0 = 0;
        while i0 < tq {
            let block = (tq - i0).min(QUERY_BLOCK);
            let mut q_rows = [std::ptr::null::<f32>(); QUERY_BLOCK];
            let mut out_rows = [std::ptr::null_mut::<f32>(); QUERY_BLOCK];
            for j in 0..block {
                q_rows[j] = q.as_ptr().add((b * tq + i0 + j) * width + h * w);
                out_rows[j] = out.add((b * tq + i0 + j) * width + h * w);
            }
            let scores = scratch.scores.as_mut_ptr();
            let args = Rows {
                q_rows,
                out_rows,
                scores,
                padded,
                k_t: k_t.as_ptr(),
                keys: tk,
                head_width: w,
                scale,
                v: v.as_ptr().add(v_base),
                v_stride,
            };
            match block {
                4 => query_block::<4>(&args, chunks),
                3 => query_block::<3>(&args, chunks),
                2 => query_block::<2>(&args, chunks),
                _ => query_block::<1>(&args, chunks),
            }
            i0 += block;
        }
    }

    /// One block of queries of one head: pointers into Q, the output, the scores scratch,
    /// `K^T` and `V`.
    struct Rows {
        q_rows: [*const f32; QUERY_BLOCK],
        out_rows: [*mut f32; QUERY_BLOCK],
        scores: *mut f32,
        /// Scores row stride: T_k rounded up to 16.
        padded: usize,
        k_t: *const f32,
        keys: usize,
        head_width: usize,
        scale: f32,
        /// Row 0 of this head's V, and the distance between rows.
        v: *const f32,
        v_stride: usize,
    }

    #[target_feature(enable = "avx512f")]
    unsafe fn query_block<const J: usize>(r: &Rows, chunks: usize) {
        scores::<J>(r);
        let mut inv_sums = [0f32; J];
        for (j, inv_sum) in inv_sums.iter_mut().enumerate() {
            *inv_sum = softmax_in_place(r.scores.add(j * r.padded), r.keys, r.padded);
        }
        match chunks {
            1 => weighted_values::<J, 1>(r, &inv_sums),
            2 => weighted_values::<J, 2>(r, &inv_sums),
            3 => weighted_values::<J, 3>(r, &inv_sums),
            _ => weighted_values::<J, 4>(r, &inv_sums),
        }
    }

    /// `J` rows of scores, 16 keys at a time with all of w in registers.
    #[target_feature(enable = "avx512f")]
    unsafe fn scores<const J: usize>(r: &Rows) {
        // The scaled queries once, so the inner loop broadcasts straight from memory.
        let mut scaled = [[0f32; MAX_HEAD_WIDTH]; J];
        for (j, row) in scaled.iter_mut().enumerate() {
            for (d, value) in row.iter_mut().enumerate().take(r.head_width) {
                *value = *r.q_rows[j].add(d) * r.scale;
            }
        }
        let mut t0 = 0;
        while t0 < r.keys {
            let mask = lane_mask(r.keys - t0);
            let mut acc = [_mm512_setzero_ps(); J];
            for d in 0..r.head_width {
                let keys = _mm512_maskz_loadu_ps(mask, r.k_t.add(d * r.keys + t0));
                for j in 0..J {
                    let qd = _mm512_set1_ps(scaled[j][d]);
                    acc[j] = _mm512_fmadd_ps(qd, keys, acc[j]);
                }
            }
            for (j, acc) in acc.iter().enumerate() {
                _mm512_storeu_ps(r.scores.add(j * r.padded + t0), *acc);
            }
            t0 += LANES;
        }
    }

    /// Softmax numerators of one scores row in place; returns `1 / sum`. The max and the
    /// sum run over 16 lanes explicitly (a running scalar would keep the loop from
    /// vectorising); the padding past `keys` is masked out.
    #[target_feature(enable = "avx512f")]
    unsafe fn softmax_in_place(row: *mut f32, keys: usize, padded: usize) -> f32 {
        let tail = lane_mask(keys - (padded - LANES));
        let mut max = _mm512_set1_ps(f32::NEG_INFINITY);
        for c in (0..padded).step_by(LANES) {
            let mask = if c + LANES > keys { tail } else { 0xffff };
            max = _mm512_mask_max_ps(max, mask, max, _mm512_loadu_ps(row.add(c)));
        }
        let max = _mm512_reduce_max_ps(max);
        for value in std::slice::from_raw_parts_mut(row, keys) {
            *value = super::super::fast_ops::exp_approx(*value - max);
        }
        let mut sum = _mm512_setzero_ps();
        for c in (0..padded).step_by(LANES) {
            let mask = if c + LANES > keys { tail } else { 0xffff };
            sum = _mm512_add_ps(sum, _mm512_maskz_loadu_ps(mask, row.add(c)));
        }
        1.0 / _mm512_reduce_add_ps(sum)
    }

    /// `out_j = (P_j V) / sum_j` with `C` = w / 16 accumulators per query.
    #[target_feature(enable = "avx512f")]
    unsafe fn weighted_values<const J: usize, const C: usize>(r: &Rows, inv_sums: &[f32; J]) {
        let mut acc = [[_mm512_setzero_ps(); C]; J];
        let mut masks = [0xffff as __mmask16; C];
        for (c, mask) in masks.iter_mut().enumerate() {
            *mask = lane_mask(r.head_width - c * LANES);
        }
        for t in 0..r.keys {
            let v_row = r.v.add(t * r.v_stride);
            let mut values = [_mm512_setzero_ps(); C];
            for c in 0..C {
                values[c] = _mm512_maskz_loadu_ps(masks[c], v_row.add(c * LANES));
            }
            for j in 0..J {
                let p = _mm512_set1_ps(*r.scores.add(j * r.padded + t));
                for c in 0..C {
                    acc[j][c] = _mm512_fmadd_ps(p, values[c], acc[j][c]);
                }
            }
        }
        for j in 0..J {
            let inv = _mm512_set1_ps(inv_sums[j]);
            for c in 0..C {
                _mm512_mask_storeu_ps(
                    r.out_rows[j].add(c * LANES),
                    masks[c],
                    _mm512_mul_ps(acc[j][c], inv),
                );
            }
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod kernel {
    use super::{Dims, Scratch};

    /// Never called: [`super::attention`] takes the candle path without AVX-512.
    pub(super) unsafe fn head(
        _: Dims,
        _: usize,
        _: &[f32],
        _: &[f32],
        _: &[f32],
        _: *mut f32,
        _: &mut Scratch,
    ) {
        unreachable!("fused attention needs AVX-512");
    }
}

#[cfg(test)]
mod tests {
    use super::super::simd::max_abs_diff;
    use super::*;
    use candle_core::{Device, Tensor};

    fn random(shape: &[usize], seed: u64) -> Tensor {
        let mut rng = super::super::rng::SplitMix64::new(seed);
        let n = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| rng.uniform_f32(-2.0, 2.0)).collect();
        Tensor::from_vec(values, shape, &Device::Cpu).unwrap()
    }

    /// Against candle's split-heads path, for merged and split key layouts, odd sizes
    /// (partial query blocks, key counts off the 16-lane grid, head widths 8..64).
    #[test]
    fn fused_attention_equals_the_candle_path() {
        let cases = [
            (1, 31, 611, 8, 32),
            (2, 7, 13, 2, 16),
            (1, 5, 1, 4, 8),
            (2, 300, 300, 8, 32),
            (1, 3, 17, 1, 64),
            (1, 4, 20, 3, 24),
        ];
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
            let merged = attention(&q, KeyValues::Merged { k: &k, v: &v }, heads).unwrap();
            let k_t = split_heads(&k, heads)
                .unwrap()
                .t()
                .unwrap()
                .contiguous()
                .unwrap();
            let v_split = split_heads(&v, heads).unwrap();
            let split = attention(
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
                "case {batch}x{tq}x{tk}x{heads}x{w}: {dm} {ds}"
            );
        }
    }

    #[test]
    fn mismatched_keys_are_an_error_naming_the_shapes() {
        if !super::super::simd::avx512_available() {
            return;
        }
        let q = random(&[1, 4, 32], 1);
        let k = random(&[1, 5, 16], 2);
        let v = random(&[1, 5, 32], 3);
        let err = attention(&q, KeyValues::Merged { k: &k, v: &v }, 2).unwrap_err();
        assert!(err.to_string().contains("[1, 5, 16]"), "{err}");
    }
}
