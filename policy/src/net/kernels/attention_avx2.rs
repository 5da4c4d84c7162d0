//! The fused attention's AVX2+FMA query block, for 16 vector registers: scores of up to
//! 4 queries x 16 keys (8 accumulators, two key registers, a broadcast), the softmax in
//! place (vectorised 8 wide by the compiler), `P V` in passes of 16 output columns
//! (4 queries x 2 accumulators, two value registers, a broadcast).

use super::attention::{softmax_row, Rows, MAX_HEAD_WIDTH};
use std::arch::x86_64::*;

/// f32 lanes of a register.
const LANES: usize = 8;
/// Output columns per `P V` pass, in registers: 4 queries x this = the accumulators.
const PASS_REGS: usize = 2;

/// Lanes `[0, valid)` set (their sign bit), for masked loads and stores.
#[inline(always)]
unsafe fn lane_mask(valid: usize) -> __m256i {
    // SAFETY: AVX2 is enabled in every caller.
    unsafe {
        _mm256_cmpgt_epi32(
            _mm256_set1_epi32(valid.min(LANES) as i32),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        )
    }
}

/// 8 values from `ptr`, of which the first `valid` (masked: nothing past them is read).
#[inline(always)]
unsafe fn load(ptr: *const f32, valid: usize) -> __m256 {
    // SAFETY: AVX2 is enabled in every caller; `ptr` holds `valid` values.
    unsafe {
        if valid >= LANES {
            _mm256_loadu_ps(ptr)
        } else {
            _mm256_maskload_ps(ptr, lane_mask(valid))
        }
    }
}

/// The first `block` queries of `r`.
///
/// # Safety
/// AVX2 and FMA must be available; `r` points to valid rows (see [`Rows`]) with a head
/// width of at most [`MAX_HEAD_WIDTH`].
#[target_feature(enable = "avx2,fma")]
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

#[target_feature(enable = "avx2,fma")]
unsafe fn queries<const J: usize>(r: &Rows) {
    // SAFETY: as `query_block`; the scores rows are `padded` (a multiple of 16) long.
    unsafe {
        scores::<J>(r);
        let mut inv_sums = [0f32; J];
        for (j, inv_sum) in inv_sums.iter_mut().enumerate() {
            let row = std::slice::from_raw_parts_mut(r.scores.add(j * r.padded), r.keys);
            *inv_sum = softmax_row(row);
        }
        let mut col = 0;
        while col < r.head_width {
            weighted_values::<J>(r, &inv_sums, col);
            col += PASS_REGS * LANES;
        }
    }
}

/// `J` rows of scores, 16 keys at a time with all of w walked in registers.
#[target_feature(enable = "avx2,fma")]
unsafe fn scores<const J: usize>(r: &Rows) {
    // SAFETY: `q_rows[..J]` hold `head_width` values, `k_t` holds `head_width` rows of
    // `keys` (tails loaded masked), the scores rows `padded` values each (full stores of
    // the last group stay inside: padded is a multiple of 16).
    unsafe {
        let mut scaled = [[0f32; MAX_HEAD_WIDTH]; J];
        for (j, row) in scaled.iter_mut().enumerate() {
            for (d, value) in row.iter_mut().enumerate().take(r.head_width) {
                *value = *r.q_rows[j].add(d) * r.scale;
            }
        }
        let mut t0 = 0;
        while t0 < r.keys {
            let left = r.keys - t0;
            let (valid_lo, valid_hi) = (left.min(LANES), left.saturating_sub(LANES));
            let mut lo = [_mm256_setzero_ps(); J];
            let mut hi = [_mm256_setzero_ps(); J];
            for d in 0..r.head_width {
                let row = r.k_t.add(d * r.keys + t0);
                let keys_lo = load(row, valid_lo);
                let keys_hi = if valid_hi > 0 {
                    load(row.add(LANES), valid_hi)
                } else {
                    _mm256_setzero_ps()
                };
                for j in 0..J {
                    let qd = _mm256_broadcast_ss(&scaled[j][d]);
                    lo[j] = _mm256_fmadd_ps(qd, keys_lo, lo[j]);
                    hi[j] = _mm256_fmadd_ps(qd, keys_hi, hi[j]);
                }
            }
            for j in 0..J {
                let out = r.scores.add(j * r.padded + t0);
                _mm256_storeu_ps(out, lo[j]);
                _mm256_storeu_ps(out.add(LANES), hi[j]);
            }
            t0 += 2 * LANES;
        }
    }
}

/// Output columns `[col, col + 16)` (those below the head width) of
/// `out_j = (P_j V) / sum_j`.
#[target_feature(enable = "avx2,fma")]
unsafe fn weighted_values<const J: usize>(r: &Rows, inv_sums: &[f32; J], col: usize) {
    let mut valid = [0usize; PASS_REGS];
    for (c, valid) in valid.iter_mut().enumerate() {
        *valid = r.head_width.saturating_sub(col + c * LANES).min(LANES);
    }
    let mut acc = [[_mm256_setzero_ps(); PASS_REGS]; J];
    // SAFETY: V rows hold `head_width` values (loads past it are masked), `v_stride` apart,
    // `keys` of them; output rows `head_width` values (stores past it are masked).
    unsafe {
        for t in 0..r.keys {
            let v_row = r.v.add(t * r.v_stride + col);
            let mut values = [_mm256_setzero_ps(); PASS_REGS];
            for c in 0..PASS_REGS {
                if valid[c] > 0 {
                    values[c] = load(v_row.add(c * LANES), valid[c]);
                }
            }
            for j in 0..J {
                let p = _mm256_broadcast_ss(&*r.scores.add(j * r.padded + t));
                for c in 0..PASS_REGS {
                    acc[j][c] = _mm256_fmadd_ps(p, values[c], acc[j][c]);
                }
            }
        }
        for j in 0..J {
            let inv = _mm256_set1_ps(inv_sums[j]);
            for c in 0..PASS_REGS {
                let out = r.out_rows[j].add(col + c * LANES);
                let value = _mm256_mul_ps(acc[j][c], inv);
                if valid[c] == LANES {
                    _mm256_storeu_ps(out, value);
                } else if valid[c] > 0 {
                    _mm256_maskstore_ps(out, lane_mask(valid[c]), value);
                }
            }
        }
    }
}
