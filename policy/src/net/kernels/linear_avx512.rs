//! The packed linear kernel's AVX-512 register block: 12 input rows x one 32-column panel
//! (two registers), 24 accumulators held over all of k, plus the two weight registers and
//! a broadcast: 27 of the 32 vector registers.

use super::linear::{Activation, Block};
use std::arch::x86_64::*;

/// f32 lanes of a register.
const LANES: usize = 16;
/// Input rows per register block.
const ROW_BLOCK: usize = 12;
/// How many k steps (128 bytes each) ahead the weights are prefetched.
const PREFETCH_K: usize = 16;

/// The mask of the first `valid` lanes (all 16 when `valid >= 16`).
#[inline(always)]
fn lane_mask(valid: usize) -> __mmask16 {
    if valid >= LANES {
        0xffff
    } else {
        ((1u32 << valid) - 1) as __mmask16
    }
}

/// One panel of output columns for every input row.
///
/// # Safety
/// AVX-512F must be available (it is whenever a `PackedWeights` for this path exists); `b`
/// describes a panel of 32 columns over `rows` rows of valid input and output.
// AVX-512 here too, so the inlined activation loops are vectorised 16 wide.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn panel(b: Block, rows: usize, activation: Activation) {
    let mut row = 0;
    while row < rows {
        let block = (rows - row).min(ROW_BLOCK);
        // SAFETY: row < rows; the caller's guarantees cover every row of the block.
        unsafe {
            let args = b.at_row(row);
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
            args.activate(block, activation);
        }
        row += block;
    }
}

/// `R` input rows times one panel: 2R accumulators held in registers over all of k.
///
/// # Safety
/// As [`panel`], for `R` rows from `b`'s first.
#[target_feature(enable = "avx512f")]
unsafe fn rows_block<const R: usize>(b: Block) {
    let mut lo = [_mm512_setzero_ps(); R];
    let mut hi = [_mm512_setzero_ps(); R];
    // SAFETY: every pointer below stays inside the panel (k x 32 values), the bias (32),
    // the R input rows (k each) and the R output rows' valid columns (masked stores).
    unsafe {
        for kk in 0..b.k {
            // The panel streams from L3 or memory on the first row block: asking for it
            // PREFETCH_K steps ahead keeps more lines in flight than the L2 streamer does.
            // (A prefetch past the end is harmless: prefetches do not fault.)
            let ahead = b.panel.wrapping_add((kk + PREFETCH_K) * 2 * LANES) as *const i8;
            _mm_prefetch::<_MM_HINT_T0>(ahead);
            _mm_prefetch::<_MM_HINT_T0>(ahead.wrapping_add(64));
            let w_lo = _mm512_loadu_ps(b.panel.add(kk * 2 * LANES));
            let w_hi = _mm512_loadu_ps(b.panel.add(kk * 2 * LANES + LANES));
            for r in 0..R {
                let xv = _mm512_set1_ps(*b.x.add(r * b.k + kk));
                lo[r] = _mm512_fmadd_ps(xv, w_lo, lo[r]);
                hi[r] = _mm512_fmadd_ps(xv, w_hi, hi[r]);
            }
        }
        let mask_lo = lane_mask(b.width);
        let mask_hi = lane_mask(b.width.saturating_sub(LANES));
        let bias_lo = _mm512_loadu_ps(b.bias);
        let bias_hi = _mm512_loadu_ps(b.bias.add(LANES));
        for r in 0..R {
            let out = b.y.add(r * b.n);
            _mm512_mask_storeu_ps(out, mask_lo, _mm512_add_ps(lo[r], bias_lo));
            _mm512_mask_storeu_ps(out.add(LANES), mask_hi, _mm512_add_ps(hi[r], bias_hi));
        }
    }
}
