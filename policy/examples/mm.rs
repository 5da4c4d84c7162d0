use candle_core::{Device, Tensor};
use std::time::Instant;
fn main() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    for (m, k, n) in [(31, 256, 1024), (31, 1024, 256), (31, 256, 256), (300, 256, 256), (610, 256, 256), (300, 256, 1024)] {
        let a = Tensor::randn(0f32, 1.0, (m, k), &dev)?;
        let b = Tensor::randn(0f32, 1.0, (k, n), &dev)?;
        for _ in 0..5 { a.matmul(&b)?; }
        let reps = 200;
        let t = Instant::now();
        for _ in 0..reps { a.matmul(&b)?; }
        let dt = t.elapsed().as_secs_f64() / reps as f64;
        println!("{m}x{k}x{n}: {:.3} ms, {:.1} GFLOPS", dt * 1e3, 2.0 * (m * k * n) as f64 / dt / 1e9);
    }
    let x = Tensor::randn(0f32, 1.0, (31, 1024), &dev)?;
    let t = Instant::now();
    for _ in 0..200 { x.gelu()?; }
    println!("gelu 31x1024: {:.3} ms", t.elapsed().as_secs_f64() / 200.0 * 1e3);
    Ok(())
}
