//! GR00T's flow-matching objective (POLICY-SPEC, "Training objective"), in the sampler's
//! convention: t = 0 is noise, t = 1 is data.
//!
//! ```text
//! x_t  = (1 - t) noise + t a
//! tau  = floor(1000 t)
//! v    = the network's velocity at (x_t, tau)
//! loss = mean over B, H, D_a of (v - (a - noise))^2
//! ```
//!
//! The network must be loaded from a [`super::Scope::trainable`] scope for the loss to have
//! gradients (a file's or a seeded scope gives the same numbers on the fast kernels, with no
//! graph behind them).
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use eatr_policy::net::objective::flow_matching_loss;
//! use eatr_policy::net::{EatrStereo, NetConfig, Observation, Preset, Scope, Variant};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let device = Device::Cpu;
//! let config = NetConfig::preset(Variant::Eatr, Preset::Tiny);
//! let seeded = Scope::seeded(7, &device);
//! EatrStereo::load(&config, &seeded)?;
//! let scope = Scope::trainable(seeded.created().into_iter().collect(), &device);
//! let net = EatrStereo::load(&config, &scope)?;
//! let m = Tensor::randn(0f32, 1.0, (2, 12, 64), &device)?;
//! let l = Tensor::randn(0f32, 1.0, (2, 5, 64), &device)?;
//! let s = Tensor::zeros((2, 6, 37), candle_core::DType::F32, &device)?;
//! let obs = Observation { m: &m, a: &m, l: &l, s: &s };
//! let actions = Tensor::randn(0f32, 1.0, (2, 30, 33), &device)?;
//! let noise = Tensor::randn(0f32, 1.0, (2, 30, 33), &device)?;
//! let t = Tensor::new(&[0.25f32, 0.9], &device)?;
//! let out = flow_matching_loss(&net, &obs, &actions, &t, &noise)?;
//! let grads = out.loss.backward()?;
//! let router = &scope.vars()["router.mlp.fc1.weight"];
//! assert!(grads.get(router.as_tensor()).is_some());
//! # Ok(()) }
//! ```

use candle_core::{DType, Result, Tensor};

use super::model::{EatrStereo, Observation};
use super::rng::SplitMix64;

/// What the objective computes on one batch.
#[derive(Debug, Clone)]
pub struct FlowMatchingLoss {
    /// The mean squared error, shape `(1)`.
    pub loss: Tensor,
    /// The noised actions the network saw, `(B, H, D_a)`.
    pub x_t: Tensor,
    /// The network's velocity at `x_t`, `(B, H, D_a)`.
    pub v: Tensor,
}

/// The time bucket of each `t`: `floor(1000 t)` (computed in f64 from the f32 value, as the
/// numpy reference does, so a `t` on a bucket edge lands in the same bucket in both).
pub fn time_buckets(t: &[f32]) -> Vec<f32> {
    t.iter()
        .map(|&t| (1000.0 * f64::from(t)).floor() as f32)
        .collect()
}

/// The objective on a batch: `actions (B, H, D_a)` normalised targets, `t (B)` f32 in
/// `[0, 1)`, `noise (B, H, D_a)`.
pub fn flow_matching_loss(
    net: &EatrStereo,
    obs: &Observation<'_>,
    actions: &Tensor,
    t: &Tensor,
    noise: &Tensor,
) -> Result<FlowMatchingLoss> {
    let batch = actions.dim(0)?;
    let times = t.to_dtype(DType::F32)?.to_vec1::<f32>()?;
    if times.len() != batch {
        candle_core::bail!("t has {} entries for a batch of {batch}", times.len());
    }
    let tau = Tensor::from_vec(time_buckets(&times), batch, actions.device())?;
    let t = t.to_dtype(DType::F32)?.reshape((batch, 1, 1))?;
    let x_t = (noise.broadcast_mul(&(1.0 - &t)?)? + actions.broadcast_mul(&t)?)?;
    let ctx = net.step_context(obs)?;
    let v = net.velocity(&ctx, &x_t, &tau)?;
    let target = (actions - noise)?;
    let loss = (&v - &target)?.sqr()?.mean_all()?.reshape(1)?;
    Ok(FlowMatchingLoss { loss, x_t, v })
}

/// GR00T N1.7's training time: `t = 0.999 (1 - u)`, `u ~ Beta(1.5, 1)` (drawn as
/// `U^(1/1.5)`, U uniform), so t is in `(0, 0.999]`: mostly near the noise end, where the
/// velocity is hardest to predict.
pub fn sample_time(rng: &mut SplitMix64) -> f32 {
    let uniform = f64::from(rng.unit_f32());
    let u = uniform.powf(1.0 / 1.5);
    (0.999 * (1.0 - u)) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::net::{EatrStereo, NetConfig, Preset, Scope, Variant};
    use candle_core::Device;

    fn random(shape: &[usize], rng: &mut SplitMix64) -> Tensor {
        let count = shape.iter().product();
        let values: Vec<f32> = (0..count).map(|_| rng.normal_f32()).collect();
        Tensor::from_vec(values, shape, &Device::Cpu).unwrap()
    }

    #[test]
    fn the_differentiable_path_computes_what_the_fast_kernels_compute() {
        // Training runs on composed ops; inference on the packed and fused kernels. Both
        // must be one network: the same loss and velocity on the same weights.
        let device = Device::Cpu;
        for variant in [Variant::Eatr, Variant::Stereopolicy, Variant::CvatFlat] {
            let config = NetConfig::preset(variant, Preset::Tiny);
            let seeded = Scope::seeded(5, &device);
            EatrStereo::load(&config, &seeded).unwrap();
            let tensors: std::collections::HashMap<_, _> = seeded.created().into_iter().collect();
            let fast =
                EatrStereo::load(&config, &Scope::from_tensors(tensors.clone(), &device)).unwrap();
            let scope = Scope::trainable(tensors, &device);
            let trainable = EatrStereo::load(&config, &scope).unwrap();
            let mut rng = SplitMix64::new(9);
            let (m, a) = (
                random(&[2, 12, 64], &mut rng),
                random(&[2, 12, 64], &mut rng),
            );
            let (l, s) = (random(&[2, 5, 64], &mut rng), random(&[2, 6, 37], &mut rng));
            let actions = random(&[2, 30, 33], &mut rng);
            let noise = random(&[2, 30, 33], &mut rng);
            let t = Tensor::new(&[0.3f32, 0.77], &device).unwrap();
            let obs = Observation {
                m: &m,
                a: &a,
                l: &l,
                s: &s,
            };
            let want = flow_matching_loss(&fast, &obs, &actions, &t, &noise).unwrap();
            let got = flow_matching_loss(&trainable, &obs, &actions, &t, &noise).unwrap();
            assert!(!want.v.track_op() && got.v.track_op(), "{variant}");
            let v_diff = crate::net::kernels::max_abs_diff(&want.v, &got.v);
            let loss_diff = crate::net::kernels::max_abs_diff(&want.loss, &got.loss);
            assert!(
                v_diff < 1e-4 && loss_diff < 1e-4,
                "{variant}: v {v_diff} loss {loss_diff}"
            );
            // Every tensor the variant reads is a variable the loss reaches.
            let grads = got.loss.backward().unwrap();
            let vars = scope.vars();
            assert_eq!(
                vars.len(),
                scope
                    .used_names()
                    .iter()
                    .collect::<std::collections::BTreeSet<_>>()
                    .len()
            );
            for (name, var) in vars {
                assert!(
                    grads.get(var.as_tensor()).is_some(),
                    "{variant}: no gradient for {name}"
                );
            }
        }
    }

    #[test]
    fn buckets_floor_a_thousand_t() {
        assert_eq!(
            time_buckets(&[0.0, 0.0015, 0.25, 0.999]),
            [0.0, 1.0, 250.0, 999.0]
        );
    }

    #[test]
    fn training_times_follow_beta_one_and_a_half_one() {
        let mut rng = SplitMix64::new(3);
        let draws: Vec<f64> = (0..200_000)
            .map(|_| f64::from(sample_time(&mut rng)))
            .collect();
        assert!(draws.iter().all(|t| (0.0..=0.999).contains(t)));
        // u = 1 - t / 0.999 ~ Beta(1.5, 1): mean 1.5 / 2.5 = 0.6, so E[t] = 0.999 * 0.4.
        let mean = draws.iter().sum::<f64>() / draws.len() as f64;
        assert!((mean - 0.3996).abs() < 0.003, "mean t {mean}");
        // P(u <= x) = x^1.5: P(t >= 0.999 * 0.5) = P(u <= 0.5) = 0.354.
        let upper = draws.iter().filter(|&&t| t >= 0.4995).count() as f64 / draws.len() as f64;
        assert!(
            (upper - 0.5f64.powf(1.5)).abs() < 0.005,
            "P(t >= 0.5) {upper}"
        );
    }
}
