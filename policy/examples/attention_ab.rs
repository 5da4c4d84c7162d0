//! The fused attention kernels of every path this CPU runs against candle's split-heads
//! path on the `cpu` preset's three attention shapes (expert cross-attention 31 x 611,
//! CVAT 300 x 300, expert self-attention 31 x 31; 8 heads of 32), alternating in one
//! process so all see the same machine.
//!
//!     RAYON_NUM_THREADS=1 cargo run --release -p eatr-policy --example attention_ab

use candle_core::{Device, Tensor};
use eatr_policy::net::kernels::attention::{attention_with, KeyValues};
use eatr_policy::net::kernels::KernelPath;
use std::time::Instant;

fn main() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let paths = KernelPath::runnable_here();
    for &(tq, tk) in &[(31usize, 611usize), (300, 300), (31, 31)] {
        let q = Tensor::randn(0f32, 1.0, (1, tq, 256), &dev)?;
        let k = Tensor::randn(0f32, 1.0, (1, tk, 256), &dev)?;
        let v = Tensor::randn(0f32, 1.0, (1, tk, 256), &dev)?;
        for round in 0..3 {
            let n = 200;
            let mut line = format!("{tq}x{tk} round {round}:");
            for &path in &paths {
                let t = Instant::now();
                for _ in 0..n {
                    let _ = attention_with(path, &q, KeyValues::Merged { k: &k, v: &v }, 8)?;
                }
                let us = t.elapsed().as_secs_f64() * 1e6 / n as f64;
                line += &format!(" {path} {us:.0} us");
            }
            println!("{line}");
        }
    }
    Ok(())
}
