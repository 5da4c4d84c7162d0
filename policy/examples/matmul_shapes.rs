//! The expert's linear layers three ways — candle's matmul (gemm), faer's matmul and the
//! packed kernels of every path this CPU runs — on the `cpu` preset's shapes: 31 rows
//! (state token + 30 actions) against (out, in) weights of 256x256, 512x256, 1024x256 and
//! 256x1024, with bias. Each shape cycles through enough distinct weight matrices (24 MiB)
//! that every product streams its weights from L3 or memory, as in a control step that
//! touches ~37 MB of weights; "hot" repeats one matrix (in L2). Candidates alternate
//! within each round, several rounds, so all see the same machine.
//!
//!     cargo run --release -p eatr-policy --features faer-bench --example matmul_shapes
//!     RAYON_NUM_THREADS=2 cargo run ... -- 2        # two threads for every candidate

use candle_core::{Device, Tensor};
use eatr_policy::net::kernels::linear::{Activation, PackedWeights};
use eatr_policy::net::kernels::KernelPath;
use std::time::Instant;

const ROWS: usize = 31;
const STREAM_BYTES: usize = 24 << 20;
const ROUNDS: usize = 5;

fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        })
        .collect()
}

struct Layer {
    weight: Vec<f32>,
    bias: Vec<f32>,
    weight_t: Tensor,
    bias_t: Tensor,
    packed: Vec<PackedWeights>,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let threads: usize = std::env::args()
        .nth(1)
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(1);
    std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
    let device = Device::Cpu;
    let paths: Vec<KernelPath> = KernelPath::runnable_here()
        .into_iter()
        .filter(|p| *p != KernelPath::Candle)
        .collect();
    let par = if threads > 1 {
        faer::Par::rayon(threads)
    } else {
        faer::Par::Seq
    };
    println!(
        "{} threads; packed paths here: {:?}",
        threads,
        paths.iter().map(|p| p.name()).collect::<Vec<_>>()
    );
    for &(out_dim, in_dim) in &[(256usize, 256usize), (512, 256), (1024, 256), (256, 1024)] {
        let bytes = out_dim * in_dim * 4;
        let copies = (STREAM_BYTES / bytes).max(2);
        let layers: Vec<Layer> = (0..copies)
            .map(|c| {
                let weight = values(out_dim * in_dim, c as u64 + 1);
                let bias = values(out_dim, c as u64 + 1000);
                let w = Tensor::from_vec(weight.clone(), (out_dim, in_dim), &device)?;
                Ok(Layer {
                    weight_t: w.t()?,
                    bias_t: Tensor::from_vec(bias.clone(), out_dim, &device)?,
                    packed: paths
                        .iter()
                        .map(|&p| PackedWeights::pack(&weight, &bias, in_dim, out_dim, p).unwrap())
                        .collect(),
                    weight,
                    bias,
                })
            })
            .collect::<candle_core::Result<_>>()?;
        let x = values(ROWS * in_dim, 7);
        let x_t = Tensor::from_vec(x.clone(), (ROWS, in_dim), &device)?;
        let mut y = vec![0f32; ROWS * out_dim];
        let flops = 2.0 * (ROWS * in_dim * out_dim) as f64;
        // The check: every candidate's y against faer's on the first matrix.
        let mut reference = vec![0f32; ROWS * out_dim];
        faer_product(&layers[0], &x, &mut reference, in_dim, out_dim, par);
        for (i, layer) in layers[0].packed.iter().enumerate() {
            layer.forward(&x, ROWS, &mut y, Activation::None, threads);
            let diff = y
                .iter()
                .zip(&reference)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(diff < 1e-3, "{} differs from faer by {diff}", paths[i]);
        }
        for round in 0..ROUNDS {
            let mut line = format!("{ROWS}x{in_dim} -> {out_dim} round {round}:");
            for hot in [false, true] {
                let count = if hot { 1 } else { layers.len() };
                let reps = (200 / count).max(2) * count;
                let time = |f: &mut dyn FnMut(&Layer)| {
                    for layer in &layers[..count] {
                        f(layer); // warm (and, for the streamed set, evict the previous round)
                    }
                    let start = Instant::now();
                    for i in 0..reps {
                        f(&layers[i % count]);
                    }
                    start.elapsed().as_secs_f64() / reps as f64
                };
                let candle = time(&mut |l: &Layer| {
                    let _ = x_t
                        .matmul(&l.weight_t)
                        .and_then(|p| p.broadcast_add(&l.bias_t))
                        .unwrap();
                });
                let faer = time(&mut |l: &Layer| faer_product(l, &x, &mut y, in_dim, out_dim, par));
                let mut packed = Vec::new();
                for i in 0..paths.len() {
                    packed.push(time(&mut |l: &Layer| {
                        l.packed[i].forward(&x, ROWS, &mut y, Activation::None, threads)
                    }));
                }
                let show = |s: f64| format!("{:.1} us ({:.0} GFLOP/s)", s * 1e6, flops / s / 1e9);
                line += &format!(
                    " [{}] candle {}, faer {}",
                    if hot { "hot" } else { "streamed" },
                    show(candle),
                    show(faer)
                );
                for (p, s) in paths.iter().zip(&packed) {
                    line += &format!(", packed-{} {}", p.name(), show(*s));
                }
            }
            println!("{line}");
        }
    }
    Ok(())
}

/// `y = x W^T + b` with faer: W (out, in) row-major is W^T (in, out) column-major.
fn faer_product(
    l: &Layer,
    x: &[f32],
    y: &mut [f32],
    in_dim: usize,
    out_dim: usize,
    par: faer::Par,
) {
    let lhs = faer::MatRef::from_row_major_slice(x, ROWS, in_dim);
    let rhs = faer::MatRef::from_column_major_slice(&l.weight, in_dim, out_dim);
    for row in y.chunks_exact_mut(out_dim) {
        row.copy_from_slice(&l.bias);
    }
    let dst = faer::MatMut::from_row_major_slice_mut(y, ROWS, out_dim);
    faer::linalg::matmul::matmul(dst, faer::Accum::Add, lhs, rhs, 1.0f32, par);
}
