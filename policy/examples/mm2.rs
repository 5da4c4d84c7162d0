use candle_core::{Device, Tensor};
use std::time::Instant;
fn main() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let x = Tensor::randn(0f32, 1.0, (31, 256), &dev)?;
    let ws: Vec<Tensor> = (0..40).map(|_| Tensor::randn(0f32, 1.0, (256, 1024), &dev)).collect::<Result<_,_>>()?;
    let wts: Vec<Tensor> = (0..40).map(|_| Tensor::randn(0f32, 1.0, (1024, 256), &dev)).collect::<Result<_,_>>()?;
    for round in 0..3 {
        let t = Instant::now();
        for w in &ws { x.matmul(w)?; }
        let a = t.elapsed().as_secs_f64() / 40.0 * 1e3;
        let t = Instant::now();
        for w in &wts { x.matmul(&w.t()?)?; }
        let b = t.elapsed().as_secs_f64() / 40.0 * 1e3;
        println!("round {round}: cold (in,out) {a:.3} ms, cold (out,in).t() {b:.3} ms");
    }
    Ok(())
}
