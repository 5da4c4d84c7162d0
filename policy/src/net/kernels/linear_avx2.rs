//! The packed linear kernel's AVX2+FMA register block: 6 input rows x one 16-column panel
//! (two registers), 12 accumulators held over all of k, plus the two weight registers and
//! a broadcast: 15 of the 16 vector registers (the classic 6 x 16 shape for 16 registers).

use super::linear::{Activation, Block};
use std::arch::x86_64::*;

/// f32 lanes of a register.
const LANES: usize = 8;
/// Input rows per register block.
const ROW_BLOCK: usize = 6;
/// How many k steps (64 bytes, one cache line, each) ahead the weights are prefetched:
/// 2 KiB, as on the AVX-512 path.
const PREFETCH_K: usize = 32;

/// Lanes `[0, valid)` set (their sign bit), for `maskstore`.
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

/// One panel of output columns for every input row.
///
/// # Safety
/// AVX2 and FMA must be available (they are whenever a `PackedWeights` for this path
/// exists); `b` describes a panel of 16 columns over `rows` rows of valid input and output.
// AVX2 here too, so the inlined activation loops are vectorised 8 wide.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn panel(b: Block, rows: usize, activation: Activation) {
    let mut row = 0;
    while row < rows {
        let block = (rows - row).min(ROW_BLOCK);
        // SAFETY: row < rows; the caller's guarantees cover every row of the block.
        unsafe {
            let args = b.at_row(row);
            match block {
                6 => rows_block::<6>(args),
                5 => rows_block::<5>(args),
                4 => rows_block::<4>(args),
                3 => rows_block::<3>(args),
                2 => rows_block::<2>(args),
                _ => rows_block::<1>(args),
            }
            args.activate(block, activation);
        }
        row += block;
    }
}

/// `R` input rows times one panel: 2R accumulators held in registers over all of k.
///
/// # Safety
/// As [`panel`], for `R` rows from `b`'s first.
#[target_feature(enable = "avx2,fma")]
unsafe fn rows_block<const R: usize>(b: Block) {
    let mut lo = [_mm256_setzero_ps(); R];
    let mut hi = [_mm256_setzero_ps(); R];
    // SAFETY: every pointer below stays inside the panel (k x 16 values), the bias (16),
    // the R input rows (k each) and the R output rows' valid columns (masked stores where
    // the panel is partial).
    unsafe {
        for kk in 0..b.k {
            // See the AVX-512 kernel: the weights stream from L3 on the first row block.
            let ahead = b.panel.wrapping_add((kk + PREFETCH_K) * 2 * LANES) as *const i8;
            _mm_prefetch::<_MM_HINT_T0>(ahead);
            let w_lo = _mm256_loadu_ps(b.panel.add(kk * 2 * LANES));
            let w_hi = _mm256_loadu_ps(b.panel.add(kk * 2 * LANES + LANES));
            for r in 0..R {
                let xv = _mm256_broadcast_ss(&*b.x.add(r * b.k + kk));
                lo[r] = _mm256_fmadd_ps(xv, w_lo, lo[r]);
                hi[r] = _mm256_fmadd_ps(xv, w_hi, hi[r]);
            }
        }
        let bias_lo = _mm256_loadu_ps(b.bias);
        let bias_hi = _mm256_loadu_ps(b.bias.add(LANES));
        if b.width == 2 * LANES {
            for r in 0..R {
                let out = b.y.add(r * b.n);
                _mm256_storeu_ps(out, _mm256_add_ps(lo[r], bias_lo));
                _mm256_storeu_ps(out.add(LANES), _mm256_add_ps(hi[r], bias_hi));
            }
        } else {
            let mask_lo = lane_mask(b.width);
            let mask_hi = lane_mask(b.width.saturating_sub(LANES));
            for r in 0..R {
                let out = b.y.add(r * b.n);
                _mm256_maskstore_ps(out, mask_lo, _mm256_add_ps(lo[r], bias_lo));
                _mm256_maskstore_ps(out.add(LANES), mask_hi, _mm256_add_ps(hi[r], bias_hi));
            }
        }
    }
}
