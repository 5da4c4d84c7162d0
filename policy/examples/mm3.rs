use candle_core::{Device, Tensor};
use std::time::Instant;
fn main() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let x = Tensor::randn(0f32, 1.0, (31, 256), &dev)?;
    let wts: Vec<Tensor> = (0..40).map(|_| Tensor::randn(0f32, 1.0, (1024, 256), &dev)).collect::<Result<_,_>>()?;
    for round in 0..3 {
        let t = Instant::now();
        for w in &wts { x.matmul(&w.t()?)?; }
        let a = t.elapsed().as_secs_f64() / 40.0 * 1e3;
        let t = Instant::now();
        let xt = x.t()?.contiguous()?;
        for w in &wts { w.matmul(&xt)?.t()?.contiguous()?; }
        let b = t.elapsed().as_secs_f64() / 40.0 * 1e3;
        let t = Instant::now();
        for w in &wts { w.matmul(&x.t()?)?.t()?.contiguous()?; }
        let c = t.elapsed().as_secs_f64() / 40.0 * 1e3;
        println!("round {round}: x W^T {a:.3} ms, W x^T (x^T contiguous) {b:.3} ms, W x^T (view) {c:.3} ms");
    }
    Ok(())
}
