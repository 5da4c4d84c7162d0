//! The packed linear kernel's NEON register block: 6 input rows x one 16-column panel (four
//! registers), 24 accumulators held over all of k, plus the four weight registers: 28 of
//! the 32 vector registers. `fmla` by scalar takes the input value straight from a general
//! register, so no broadcast register is needed.
//!
//! No software prefetch: aarch64's prefetch intrinsic is not stable Rust, and the cores
//! this runs on (Cortex-A78AE / Neoverse class) detect a front-to-back stream themselves.
//! Correctness is checked under qemu-aarch64 in CI; speed is not measured there.

use super::linear::{Activation, Block};
use std::arch::aarch64::*;

/// f32 lanes of a register.
const LANES: usize = 4;
/// Registers per panel row (16 columns).
const REGS: usize = 4;
/// Input rows per register block.
const ROW_BLOCK: usize = 6;

/// One panel of output columns for every input row.
///
/// # Safety
/// NEON must be available (it is on every aarch64 CPU Rust targets); `b` describes a panel
/// of 16 columns over `rows` rows of valid input and output.
#[target_feature(enable = "neon")]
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

/// `R` input rows times one panel: 4R accumulators held in registers over all of k.
///
/// # Safety
/// As [`panel`], for `R` rows from `b`'s first.
#[target_feature(enable = "neon")]
unsafe fn rows_block<const R: usize>(b: Block) {
    let mut acc = [[vdupq_n_f32(0.0); REGS]; R];
    // SAFETY: every pointer below stays inside the panel (k x 16 values), the bias (16) and
    // the R input rows (k each); stores go to the valid columns of the R output rows (a
    // partial panel goes through a stack buffer).
    unsafe {
        for kk in 0..b.k {
            let w = b.panel.add(kk * REGS * LANES);
            let weights = [
                vld1q_f32(w),
                vld1q_f32(w.add(LANES)),
                vld1q_f32(w.add(2 * LANES)),
                vld1q_f32(w.add(3 * LANES)),
            ];
            for r in 0..R {
                let xv = *b.x.add(r * b.k + kk);
                for c in 0..REGS {
                    acc[r][c] = vfmaq_n_f32(acc[r][c], weights[c], xv);
                }
            }
        }
        let mut bias = [vdupq_n_f32(0.0); REGS];
        for (c, lane) in bias.iter_mut().enumerate() {
            *lane = vld1q_f32(b.bias.add(c * LANES));
        }
        for r in 0..R {
            let out = b.y.add(r * b.n);
            if b.width == REGS * LANES {
                for c in 0..REGS {
                    vst1q_f32(out.add(c * LANES), vaddq_f32(acc[r][c], bias[c]));
                }
            } else {
                let mut row = [0f32; REGS * LANES];
                for c in 0..REGS {
                    vst1q_f32(
                        row.as_mut_ptr().add(c * LANES),
                        vaddq_f32(acc[r][c], bias[c]),
                    );
                }
                std::ptr::copy_nonoverlapping(row.as_ptr(), out, b.width);
            }
        }
    }
}
