use candle_core::{Device, Tensor, D};
use std::time::Instant;
fn time(name: &str, mut f: impl FnMut() -> candle_core::Result<Tensor>) -> candle_core::Result<()> {
    for _ in 0..20 { f()?; }
    let t = Instant::now();
    for _ in 0..500 { f()?; }
    println!("{name}: {:.1} us", t.elapsed().as_secs_f64() / 500.0 * 1e6);
    Ok(())
}
fn main() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let x = Tensor::randn(0f32, 1.0, (1, 31, 1024), &dev)?;
    let b = Tensor::randn(0f32, 1.0, 1024, &dev)?;
    let y = Tensor::randn(0f32, 1.0, (1, 31, 256), &dev)?;
    let s = Tensor::randn(0f32, 1.0, (1, 1, 256), &dev)?;
    let w = Tensor::randn(0f32, 1.0, (256, 1024), &dev)?;
    let y2 = y.reshape((31, 256))?;
    time("broadcast_add bias 31x1024", || x.broadcast_add(&b))?;
    time("broadcast_mul (1,31,256)*(1,1,256)", || y.broadcast_mul(&s))?;
    time("add same shape 31x256", || &y + &y)?;
    time("affine 31x256", || y.affine(1.0, 1.0))?;
    time("matmul 31x256x1024", || y2.matmul(&w))?;
    time("split heads", || y.reshape((1, 31, 4, 64))?.transpose(1, 2)?.contiguous())?;
    time("narrow last contiguous", || y.narrow(D::Minus1, 0, 128)?.contiguous())?;
    time("silu 1x256", || s.silu())?;
    time("layer_norm 31x256", || candle_nn::ops::layer_norm(&y, &s.squeeze(0)?.squeeze(0)?, &s.squeeze(0)?.squeeze(0)?, 1e-5))?;
    Ok(())
}
