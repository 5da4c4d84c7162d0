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
    let m = bb.encode_image(&img)?;
    let a = bb.encode_image(&img)?;
    let what = std::env::args().nth(1).unwrap_or("velocity".into());
    let n: usize = std::env::args()
        .nth(2)
        .map(|s| s.parse().unwrap())
        .unwrap_or(300);
    let obs = Observation {
        m: &m,
        a: &a,
        l: &l,
        s: &s,
    };
    let ctx = net.step_context(&obs)?;
    let tau = Tensor::full(0f32, 1, &dev)?;
    let t = Instant::now();
    for _ in 0..n {
        if what == "velocity" {
            let _v = net.velocity(&ctx, &noise, &tau)?;
        } else {
            let _c = net.step_context(&obs)?;
        }
    }
    println!(
        "{what}: {:.2} ms each",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    Ok(())
}
