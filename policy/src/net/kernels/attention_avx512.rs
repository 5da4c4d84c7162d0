//! The fused attention's AVX-512 query block: scores of up to 4 queries x 16 keys in
//! registers, the softmax in place with masked 16-lane max and sum, `P V` with up to
//! 4 x 4 accumulators (head width <= 64).

use super::attention::{Rows, MAX_HEAD_WIDTH};
use std::arch::x86_64::*;

/// f32 lanes of a register.
const LANES: usize = 16;

/// The mask of the first `valid` lanes (all 16 when `valid >= 16`).
#[inline(always)]
fn lane_mask(valid: usize) -> __mmask16 {
    if valid >= LANES {
        0xffff
    } else {
        ((1u32 << valid) - 1) as __mmask16
    }
}

/// The first `block` queries of `r`.
///
/// # Safety
/// AVX-512F must be available; `r` points to valid rows (see [`Rows`]) with a head width of
/// at most [`MAX_HEAD_WIDTH`].
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn query_block(r: &Rows, block: usize) {
    // SAFETY: the caller's guarantees, for `block` <= QUERY_BLOCK queries.
    unsafe {
        match block {
            4 => queries::<4>(r),
            3 => queries::<3>(r),
            2 => queries::<2>(r),
            _ => queries::<1>(r),
        }
    }
}

#[target_feature(enable = "avx512f")]
unsafe fn queries<const J: usize>(r: &Rows) {
    let chunks = r.head_width.div_ceil(LANES);
    // SAFETY: as `query_block`; the scores rows are `padded` (a multiple of 16) long.
    unsafe {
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
}

/// `J` rows of scores, 16 keys at a time with all of w in registers.
#[target_feature(enable = "avx512f")]
unsafe fn scores<const J: usize>(r: &Rows) {
    // SAFETY: `q_rows[..J]` hold `head_width` values, `k_t` holds `head_width` rows of
    // `keys` (tails loaded masked), the scores rows `padded` values each.
    unsafe {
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
}

/// Softmax numerators of one scores row in place; returns `1 / sum`. The max and the sum
/// run over 16 lanes explicitly; the padding past `keys` is masked out.
#[target_feature(enable = "avx512f")]
unsafe fn softmax_in_place(row: *mut f32, keys: usize, padded: usize) -> f32 {
    // SAFETY: `row` holds `padded` values, the first `keys` of them scores.
    unsafe {
        let tail = lane_mask(keys - (padded - LANES));
        let mut max = _mm512_set1_ps(f32::NEG_INFINITY);
        for c in (0..padded).step_by(LANES) {
            let mask = if c + LANES > keys { tail } else { 0xffff };
            max = _mm512_mask_max_ps(max, mask, max, _mm512_loadu_ps(row.add(c)));
        }
        let max = _mm512_reduce_max_ps(max);
        for value in std::slice::from_raw_parts_mut(row, keys) {
            *value = super::elementwise::exp_approx(*value - max);
        }
        let mut sum = _mm512_setzero_ps();
        for c in (0..padded).step_by(LANES) {
            let mask = if c + LANES > keys { tail } else { 0xffff };
            sum = _mm512_add_ps(sum, _mm512_maskz_loadu_ps(mask, row.add(c)));
        }
        1.0 / _mm512_reduce_add_ps(sum)
    }
}

/// `out_j = (P_j V) / sum_j` with `C` = w / 16 accumulators per query.
#[target_feature(enable = "avx512f")]
unsafe fn weighted_values<const J: usize, const C: usize>(r: &Rows, inv_sums: &[f32; J]) {
    let mut acc = [[_mm512_setzero_ps(); C]; J];
    let mut masks = [0xffff as __mmask16; C];
    for (c, mask) in masks.iter_mut().enumerate() {
        *mask = lane_mask(r.head_width - c * LANES);
    }
    // SAFETY: V rows hold `head_width` values (masked loads), `v_stride` apart, `keys` of
    // them; output rows `head_width` values (masked stores).
    unsafe {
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
