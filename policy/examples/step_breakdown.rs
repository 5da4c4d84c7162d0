//! Where a `cpu`-preset step spends its time: backbone, context (CVAT, router, context
//! keys/values), one velocity evaluation and the 4-step sampler, five rounds after a warm-up.
//!
//!     RAYON_NUM_THREADS=1 cargo run --release -p eatr-policy --example step_breakdown

use candle_core::{DType, Device, Tensor};
use eatr_policy::net::*;
use std::time::Instant;
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dev = Device::Cpu;
    let config = NetConfig::preset(Variant::Eatr, Preset::Cpu);
    let net = EatrStereo::load(&config, &Scope::seeded(1, &dev))?;
    let bb = SeededBackbone::new(0, 16, 32, 256, &dev)?;
    let rgb = vec![100u8; 320 * 240 * 3];
    let img = Image::new(320, 240, &rgb).unwrap();
    let l = bb.encode_text("search for the bottle and put it in the red basket")?;
    let s = Tensor::zeros((1, 6, 37), DType::F32, &dev)?;
    let noise = Tensor::randn(0f32, 1.0, (1, 30, 33), &dev)?;
    // Inside candle's pool, as the policy role runs a step.
    dev.clone()
        .with_context(|| -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
            for round in 0..11 {
                let t0 = Instant::now();
                let m = bb.encode_image(&img)?;
                let a = bb.encode_image(&img)?;
                let t1 = Instant::now();
                let ctx = net.step_context(&Observation {
                    m: &m,
                    a: &a,
                    l: &l,
                    s: &s,
                })?;
                let t2 = Instant::now();
                let tau = Tensor::full(0f32, 1, &dev)?;
                let _v = net.velocity(&ctx, &noise, &tau)?;
                let t3 = Instant::now();
                let _c = net.sample(&ctx, &noise)?;
                let t4 = Instant::now();
                if round > 0 {
                    println!(
                "backbone {:.1} ms, context {:.1} ms, one velocity {:.1} ms, sampler(4) {:.1} ms",
                (t1 - t0).as_secs_f64() * 1e3,
                (t2 - t1).as_secs_f64() * 1e3,
                (t3 - t2).as_secs_f64() * 1e3,
                (t4 - t3).as_secs_f64() * 1e3
            );
                }
            }
            Ok(())
        })
        .map_err(|e| e.to_string())?;
    Ok(())
}
