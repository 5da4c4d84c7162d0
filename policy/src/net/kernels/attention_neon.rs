//! The fused attention's NEON query block, for 32 vector registers: scores of up to
//! 4 queries x 8 keys (8 accumulators, two key registers), the softmax in place (vectorised
//! by the compiler), `P V` in passes of 16 output columns (4 queries x 4 accumulators, four
//! value registers). NEON has no masked loads: the last, partial group of keys goes through
//! a zero-padded stack copy, and head widths are whole vectors
//! ([`super::attention::fused_head_width`]).
//!
//! Correctness is checked under qemu-aarch64 in CI; speed is not measured there.

use super::attention::{softmax_row, Rows, MAX_HEAD_WIDTH};
use std::arch::aarch64::*;

/// f32 lanes of a register.
const LANES: usize = 4;
/// Keys scored per group: two registers.
const KEY_GROUP: usize = 2 * LANES;
/// Output registers per `P V` pass.
const PASS_REGS: usize = 4;

/// The first `block` queries of `r`.
///
/// # Safety
/// NEON must be available; `r` points to valid rows (see [`Rows`]) with a head width that
/// is a multiple of 4 and at most [`MAX_HEAD_WIDTH`].
#[target_feature(enable = "neon")]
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

#[target_feature(enable = "neon")]
unsafe fn queries<const J: usize>(r: &Rows) {
    debug_assert!(r.head_width.is_multiple_of(LANES) && r.head_width <= MAX_HEAD_WIDTH);
    // SAFETY: as `query_block`; the scores rows are `padded` (a multiple of 16) long.
    unsafe {
        scores::<J>(r);
        let mut inv_sums = [0f32; J];
        for (j, inv_sum) in inv_sums.iter_mut().enumerate() {
            let row = std::slice::from_raw_parts_mut(r.scores.add(j * r.padded), r.keys);
            *inv_sum = softmax_row(row);
        }
        let regs = r.head_width / LANES;
        let mut reg = 0;
        while reg < regs {
            match (regs - reg).min(PASS_REGS) {
                4 => weighted_values::<J, 4>(r, &inv_sums, reg * LANES),
                3 => weighted_values::<J, 3>(r, &inv_sums, reg * LANES),
                2 => weighted_values::<J, 2>(r, &inv_sums, reg * LANES),
                _ => weighted_values::<J, 1>(r, &inv_sums, reg * LANES),
            }
            reg += PASS_REGS;
        }
    }
}

/// `J` rows of scores, 8 keys at a time.
#[target_feature(enable = "neon")]
unsafe fn scores<const J: usize>(r: &Rows) {
    // SAFETY: `q_rows[..J]` hold `head_width` values, `k_t` holds `head_width` rows of
    // `keys` (a partial last group is copied, not over-read), the scores rows `padded`
    // values each (full stores of the last group stay inside: padded is a multiple of 16).
    unsafe {
        let mut scaled = [[0f32; MAX_HEAD_WIDTH]; J];
        for (j, row) in scaled.iter_mut().enumerate() {
            for (d, value) in row.iter_mut().enumerate().take(r.head_width) {
                *value = *r.q_rows[j].add(d) * r.scale;
            }
        }
        let mut t0 = 0;
        while t0 < r.keys {
            let valid = (r.keys - t0).min(KEY_GROUP);
            let mut lo = [vdupq_n_f32(0.0); J];
            let mut hi = [vdupq_n_f32(0.0); J];
            for d in 0..r.head_width {
                let row = r.k_t.add(d * r.keys + t0);
                let (keys_lo, keys_hi) = if valid == KEY_GROUP {
                    (vld1q_f32(row), vld1q_f32(row.add(LANES)))
                } else {
                    let mut padded = [0f32; KEY_GROUP];
                    std::ptr::copy_nonoverlapping(row, padded.as_mut_ptr(), valid);
                    (
                        vld1q_f32(padded.as_ptr()),
                        vld1q_f32(padded.as_ptr().add(LANES)),
                    )
                };
                for j in 0..J {
                    let qd = scaled[j][d];
                    lo[j] = vfmaq_n_f32(lo[j], keys_lo, qd);
                    hi[j] = vfmaq_n_f32(hi[j], keys_hi, qd);
                }
            }
            for j in 0..J {
                let out = r.scores.add(j * r.padded + t0);
                vst1q_f32(out, lo[j]);
                vst1q_f32(out.add(LANES), hi[j]);
            }
            t0 += KEY_GROUP;
        }
    }
}

/// Output columns `[col, col + 4C)` of `out_j = (P_j V) / sum_j`.
#[target_feature(enable = "neon")]
unsafe fn weighted_values<const J: usize, const C: usize>(
    r: &Rows,
    inv_sums: &[f32; J],
    col: usize,
) {
    let mut acc = [[vdupq_n_f32(0.0); C]; J];
    // SAFETY: columns [col, col + 4C) are inside the head width (a multiple of 4), V rows
    // are `v_stride` apart, `keys` of them; output rows hold `head_width` values.
    unsafe {
        for t in 0..r.keys {
            let v_row = r.v.add(t * r.v_stride + col);
            let mut values = [vdupq_n_f32(0.0); C];
            for (c, value) in values.iter_mut().enumerate() {
                *value = vld1q_f32(v_row.add(c * LANES));
            }
            for j in 0..J {
                let p = *r.scores.add(j * r.padded + t);
                for c in 0..C {
                    acc[j][c] = vfmaq_n_f32(acc[j][c], values[c], p);
                }
            }
        }
        for j in 0..J {
            for c in 0..C {
                let value = vmulq_n_f32(acc[j][c], inv_sums[j]);
                vst1q_f32(r.out_rows[j].add(col + c * LANES), value);
            }
        }
    }
}
