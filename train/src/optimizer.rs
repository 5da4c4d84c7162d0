//! AdamW with global-norm gradient clipping, whose whole state (moments and step count) is
//! named tensors, so a checkpoint restores it exactly.
//!
//! candle-nn's `AdamW` keeps its moments private, which rules out an exact `--resume`; this
//! is the same algorithm (Loshchilov & Hutter: decoupled weight decay, bias-corrected
//! moments) with the state exposed.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use std::collections::BTreeMap;

/// AdamW's hyper-parameters; the defaults are the (GR00T's fine-tuning values).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamWConfig {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    /// Gradients are scaled down together when their global L2 norm exceeds this.
    pub max_grad_norm: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        Self {
            beta1: 0.95,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-5,
            max_grad_norm: 1.0,
        }
    }
}

/// One parameter's moments.
struct Moments {
    first: Tensor,
    second: Tensor,
}

/// AdamW over named variables.
pub struct AdamW {
    config: AdamWConfig,
    vars: BTreeMap<String, Var>,
    moments: BTreeMap<String, Moments>,
    /// Updates applied so far (the bias correction's t).
    steps_done: u64,
}

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// The global L2 norm of the gradients before clipping.
    pub grad_norm: f64,
    /// Whether the gradients were scaled down to `max_grad_norm`.
    pub clipped: bool,
}

/// Prefix of the first moments' names in [`AdamW::state`].
pub const FIRST_MOMENT_PREFIX: &str = "adamw.m.";
/// Prefix of the second moments' names in [`AdamW::state`].
pub const SECOND_MOMENT_PREFIX: &str = "adamw.v.";

impl AdamW {
    /// Zero moments for every variable.
    pub fn new(vars: BTreeMap<String, Var>, config: AdamWConfig) -> Result<Self> {
        let moments = vars
            .iter()
            .map(|(name, var)| {
                Ok((
                    name.clone(),
                    Moments {
                        first: var.as_tensor().zeros_like()?,
                        second: var.as_tensor().zeros_like()?,
                    },
                ))
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            config,
            vars,
            moments,
            steps_done: 0,
        })
    }

    pub fn config(&self) -> &AdamWConfig {
        &self.config
    }

    pub fn steps_done(&self) -> u64 {
        self.steps_done
    }

    /// The global L2 norm of the gradients of every variable (a variable without a gradient
    /// counts as zero).
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f64> {
        let mut sum = 0f64;
        for var in self.vars.values() {
            if let Some(g) = grads.get(var.as_tensor()) {
                sum += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
            }
        }
        Ok(sum.sqrt())
    }

    /// One update at learning rate `lr`: clip, then AdamW. A variable without a gradient
    /// is skipped, neither moved nor its moments decayed (as PyTorch skips a parameter whose
    /// gradient is `None`).
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> Result<StepReport> {
        let grad_norm = self.grad_norm(grads)?;
        if !grad_norm.is_finite() {
            candle_core::bail!("the gradient norm is {grad_norm}: refusing to update");
        }
        let clipped = grad_norm > self.config.max_grad_norm;
        let clip_scale = if clipped {
            self.config.max_grad_norm / (grad_norm + 1e-6)
        } else {
            1.0
        };
        self.steps_done += 1;
        let t = self.steps_done as i32;
        let AdamWConfig {
            beta1,
            beta2,
            eps,
            weight_decay,
            ..
        } = self.config;
        let first_correction = 1.0 - beta1.powi(t);
        let second_correction = 1.0 - beta2.powi(t);
        for (name, var) in &self.vars {
            let Some(grad) = grads.get(var.as_tensor()) else {
                continue;
            };
            // Detached: a gradient that still tracks its ops would chain every step's graph
            // into the moments.
            let grad = (grad.detach() * clip_scale)?;
            let moments = self
                .moments
                .get_mut(name)
                .expect("moments exist for every variable");
            let first = ((&moments.first * beta1)? + (&grad * (1.0 - beta1))?)?;
            let second = ((&moments.second * beta2)? + (grad.sqr()? * (1.0 - beta2))?)?;
            let step =
                ((&first / first_correction)? / ((&second / second_correction)?.sqrt()? + eps)?)?;
            let theta = var.as_tensor().detach();
            let decayed = (&theta * (1.0 - lr * weight_decay))?;
            var.set(&(decayed - (step * lr)?)?)?;
            moments.first = first;
            moments.second = second;
        }
        Ok(StepReport { grad_norm, clipped })
    }

    /// The moments as named tensors (`adamw.m.<name>`, `adamw.v.<name>`), for a checkpoint.
    pub fn state(&self) -> BTreeMap<String, Tensor> {
        let mut state = BTreeMap::new();
        for (name, m) in &self.moments {
            state.insert(format!("{FIRST_MOMENT_PREFIX}{name}"), m.first.clone());
            state.insert(format!("{SECOND_MOMENT_PREFIX}{name}"), m.second.clone());
        }
        state
    }

    /// Restores [`AdamW::state`] and the step count; every variable's moments must be there
    /// with its shape.
    pub fn restore(
        &mut self,
        state: &BTreeMap<String, Tensor>,
        steps_done: u64,
    ) -> std::result::Result<(), String> {
        let mut restored = BTreeMap::new();
        for (name, var) in &self.vars {
            let get = |prefix: &str| {
                let key = format!("{prefix}{name}");
                let t = state
                    .get(&key)
                    .ok_or_else(|| format!("optimizer state `{key}` is missing"))?;
                if t.dims() != var.as_tensor().dims() {
                    return Err(format!(
                        "optimizer state `{key}` has shape {:?}, the variable {:?}",
                        t.dims(),
                        var.as_tensor().dims()
                    ));
                }
                Ok(t.clone())
            };
            restored.insert(
                name.clone(),
                Moments {
                    first: get(FIRST_MOMENT_PREFIX)?,
                    second: get(SECOND_MOMENT_PREFIX)?,
                },
            );
        }
        self.moments = restored;
        self.steps_done = steps_done;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn var(values: &[f32]) -> Var {
        Var::from_tensor(&Tensor::new(values, &Device::Cpu).unwrap()).unwrap()
    }

    /// AdamW by hand, in f64, for one scalar parameter.
    fn reference(theta0: f64, grads: &[f64], lr: f64, c: &AdamWConfig) -> f64 {
        let (mut theta, mut m, mut v) = (theta0, 0.0, 0.0);
        for (i, &g) in grads.iter().enumerate() {
            let t = (i + 1) as i32;
            m = c.beta1 * m + (1.0 - c.beta1) * g;
            v = c.beta2 * v + (1.0 - c.beta2) * g * g;
            let step =
                (m / (1.0 - c.beta1.powi(t))) / ((v / (1.0 - c.beta2.powi(t))).sqrt() + c.eps);
            theta = theta * (1.0 - lr * c.weight_decay) - lr * step;
        }
        theta
    }

    #[test]
    fn updates_follow_adamw_with_decoupled_decay() {
        // loss = sum(w * k): the gradient is k, known in advance.
        let config = AdamWConfig {
            weight_decay: 0.1,
            max_grad_norm: 1e9,
            ..AdamWConfig::default()
        };
        let w = var(&[0.5, -2.0]);
        let k = Tensor::new(&[0.3f32, -0.7], &Device::Cpu).unwrap();
        let mut opt = AdamW::new(BTreeMap::from([("w".to_string(), w.clone())]), config).unwrap();
        for _ in 0..5 {
            let loss = (w.as_tensor() * &k).unwrap().sum_all().unwrap();
            let report = opt.step(&loss.backward().unwrap(), 0.01).unwrap();
            assert!(!report.clipped);
        }
        let got = w.as_tensor().to_vec1::<f32>().unwrap();
        let want = [
            reference(0.5, &[0.3; 5], 0.01, &config),
            reference(-2.0, &[-0.7; 5], 0.01, &config),
        ];
        for (g, w) in got.iter().zip(want) {
            assert!((f64::from(*g) - w).abs() < 1e-6, "{got:?} vs {want:?}");
        }
        assert_eq!(opt.steps_done(), 5);
    }

    /// A gradient that tracks ops (here d/dw of sum(w * x) is x, itself a variable) must not
    /// chain its graph into the moments: every step's graph would stay alive.
    #[test]
    fn moments_hold_values_not_graphs() {
        let w = var(&[0.5, -2.0]);
        let x = var(&[0.3, -0.7]);
        let mut opt = AdamW::new(
            BTreeMap::from([("w".to_string(), w.clone())]),
            AdamWConfig::default(),
        )
        .unwrap();
        let grads = (w.as_tensor() * x.as_tensor())
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        assert!(grads.get(w.as_tensor()).unwrap().track_op());
        opt.step(&grads, 0.01).unwrap();
        for (name, tensor) in opt.state() {
            assert!(!tensor.track_op(), "{name} tracks ops");
        }
    }

    #[test]
    fn clipping_scales_the_global_norm_down() {
        let config = AdamWConfig {
            max_grad_norm: 1.0,
            weight_decay: 0.0,
            ..AdamWConfig::default()
        };
        let w = var(&[0.0, 0.0]);
        let k = Tensor::new(&[3.0f32, 4.0], &Device::Cpu).unwrap();
        let mut opt = AdamW::new(BTreeMap::from([("w".to_string(), w.clone())]), config).unwrap();
        let loss = (w.as_tensor() * &k).unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let report = opt.step(&grads, 0.1).unwrap();
        assert!((report.grad_norm - 5.0).abs() < 1e-6 && report.clipped);
        // The first moment holds the clipped gradient: (1 - beta1) * k / 5.
        let m = opt.state()["adamw.m.w"].to_vec1::<f32>().unwrap();
        assert!(
            (m[0] - 0.05 * 0.6).abs() < 1e-6 && (m[1] - 0.05 * 0.8).abs() < 1e-6,
            "{m:?}"
        );
    }

    #[test]
    fn a_restored_optimizer_continues_exactly() {
        let config = AdamWConfig::default();
        let run = |split: Option<usize>| {
            let w = var(&[1.0, 2.0, -1.0]);
            let mut opt =
                AdamW::new(BTreeMap::from([("w".to_string(), w.clone())]), config).unwrap();
            for i in 0..6 {
                if Some(i) == split {
                    let (state, steps) = (opt.state(), opt.steps_done());
                    let theta = w.as_tensor().copy().unwrap();
                    let w2 = Var::from_tensor(&theta).unwrap();
                    opt = AdamW::new(BTreeMap::from([("w".to_string(), w2.clone())]), config)
                        .unwrap();
                    opt.restore(&state, steps).unwrap();
                    return (w2, opt, i);
                }
                let loss = w.as_tensor().sqr().unwrap().sum_all().unwrap();
                opt.step(&loss.backward().unwrap(), 0.05).unwrap();
            }
            (w, opt, 6)
        };
        let (straight, _, _) = run(None);
        let (resumed, mut opt, from) = run(Some(3));
        for _ in from..6 {
            let loss = resumed.as_tensor().sqr().unwrap().sum_all().unwrap();
            opt.step(&loss.backward().unwrap(), 0.05).unwrap();
        }
        assert_eq!(
            straight.as_tensor().to_vec1::<f32>().unwrap(),
            resumed.as_tensor().to_vec1::<f32>().unwrap(),
            "bit for bit"
        );
    }

    #[test]
    fn a_state_of_another_shape_is_refused_by_name() {
        let w = var(&[1.0, 2.0]);
        let mut opt = AdamW::new(
            BTreeMap::from([("w".to_string(), w)]),
            AdamWConfig::default(),
        )
        .unwrap();
        let mut state = opt.state();
        state.insert(
            "adamw.v.w".into(),
            Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap(),
        );
        let err = opt.restore(&state, 1).unwrap_err();
        assert!(err.contains("adamw.v.w") && err.contains("[3]"), "{err}");
        state.remove("adamw.m.w");
        assert!(opt
            .restore(&state, 1)
            .unwrap_err()
            .contains("`adamw.m.w` is missing"));
    }

    #[test]
    fn a_non_finite_gradient_is_refused() {
        let w = var(&[1.0]);
        let mut opt = AdamW::new(
            BTreeMap::from([("w".to_string(), w.clone())]),
            AdamWConfig::default(),
        )
        .unwrap();
        let loss = (w.as_tensor() * f64::NAN).unwrap().sum_all().unwrap();
        assert!(opt.step(&loss.backward().unwrap(), 0.1).is_err());
        assert_eq!(w.as_tensor().to_vec1::<f32>().unwrap(), [1.0], "not moved");
    }
}
