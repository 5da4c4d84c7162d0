//! AdamW with global-norm gradient clipping, whose whole state (moments and step count) is
//! named tensors, so a checkpoint restores it exactly.
//!
//! candle-nn's `AdamW` keeps its moments private, which rules out an exact `--resume`; this
//! is the same algorithm (Loshchilov & Hutter: decoupled weight decay, bias-corrected
//! moments) with the state exposed.

use candle_core::backprop::GradStore;
use candle_core::{DType, Result, Tensor, Var};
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

/// One parameter's moments: host vectors for an f32 CPU variable, updated in place with the
/// parameter in one pass ([`HostUpdate`]); tensors elsewhere.
enum Moments {
    Host { first: Vec<f32>, second: Vec<f32> },
    Tensors { first: Tensor, second: Tensor },
}

impl Moments {
    fn zeros_for(var: &Var) -> Result<Self> {
        let t = var.as_tensor();
        Ok(if host_f32(t) {
            Self::Host {
                first: vec![0f32; t.elem_count()],
                second: vec![0f32; t.elem_count()],
            }
        } else {
            Self::Tensors {
                first: t.zeros_like()?,
                second: t.zeros_like()?,
            }
        })
    }

    /// From checkpoint tensors (copied: the moments are updated in place, a checkpoint's
    /// tensors must not change with them).
    fn from_tensors(var: &Var, first: &Tensor, second: &Tensor) -> Result<Self> {
        Ok(if host_f32(var.as_tensor()) {
            let host = |t: &Tensor| t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>();
            Self::Host {
                first: host(first)?,
                second: host(second)?,
            }
        } else {
            Self::Tensors {
                first: first.copy()?,
                second: second.copy()?,
            }
        })
    }

    /// Copies as tensors of `var`'s shape.
    fn to_tensors(&self, var: &Var) -> Result<(Tensor, Tensor)> {
        let t = var.as_tensor();
        Ok(match self {
            Self::Host { first, second } => (
                Tensor::from_slice(first, t.shape(), t.device())?,
                Tensor::from_slice(second, t.shape(), t.device())?,
            ),
            Self::Tensors { first, second } => (first.copy()?, second.copy()?),
        })
    }
}

fn host_f32(t: &Tensor) -> bool {
    t.device().is_cpu() && t.dtype() == DType::F32
}

/// AdamW's step for one f32 CPU parameter in one pass over its values, in place: the
/// composed tensor ops allocated and swept ~20 parameter-sized tensors per variable, a fifth
/// of a `cpu`-preset training step.
struct HostUpdate<'a> {
    moments: std::cell::RefCell<(&'a mut [f32], &'a mut [f32])>,
    clip_scale: f32,
    lr: f32,
    config: AdamWConfig,
    first_correction: f32,
    second_correction: f32,
}

impl candle_core::InplaceOp2 for HostUpdate<'_> {
    fn name(&self) -> &'static str {
        "eatr-adamw-step"
    }

    fn cpu_fwd(
        &self,
        dst: &mut candle_core::CpuStorage,
        dst_layout: &candle_core::Layout,
        grad: &candle_core::CpuStorage,
        grad_layout: &candle_core::Layout,
    ) -> Result<()> {
        let (candle_core::CpuStorage::F32(theta), candle_core::CpuStorage::F32(grad)) = (dst, grad)
        else {
            candle_core::bail!("adamw: the host update takes f32 parameters");
        };
        let (Some((t0, t1)), Some((g0, g1))) = (
            dst_layout.contiguous_offsets(),
            grad_layout.contiguous_offsets(),
        ) else {
            candle_core::bail!("adamw: the host update takes contiguous parameters and gradients");
        };
        let (theta, grad) = (&mut theta[t0..t1], &grad[g0..g1]);
        let mut moments = self.moments.borrow_mut();
        let (first, second) = &mut *moments;
        if grad.len() != theta.len() || first.len() != theta.len() || second.len() != theta.len() {
            candle_core::bail!(
                "adamw: {} values, a gradient of {} and moments of {}/{}",
                theta.len(),
                grad.len(),
                first.len(),
                second.len()
            );
        }
        let c = &self.config;
        let (beta1, beta2, eps) = (c.beta1 as f32, c.beta2 as f32, c.eps as f32);
        let decay = 1.0 - (f64::from(self.lr) * c.weight_decay) as f32;
        for (((theta, &g), m), v) in theta
            .iter_mut()
            .zip(grad)
            .zip(first.iter_mut())
            .zip(second.iter_mut())
        {
            let g = g * self.clip_scale;
            *m = beta1 * *m + (1.0 - beta1) * g;
            *v = beta2 * *v + (1.0 - beta2) * g * g;
            let step = (*m / self.first_correction) / ((*v / self.second_correction).sqrt() + eps);
            *theta = *theta * decay - self.lr * step;
        }
        Ok(())
    }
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
            .map(|(name, var)| Ok((name.clone(), Moments::zeros_for(var)?)))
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
                sum += g
                    .sqr()?
                    .sum_all()?
                    .to_dtype(DType::F64)?
                    .to_scalar::<f64>()?;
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
            let moments = self
                .moments
                .get_mut(name)
                .expect("moments exist for every variable");
            match moments {
                Moments::Host { first, second } => {
                    let update = HostUpdate {
                        moments: std::cell::RefCell::new((first, second)),
                        clip_scale: clip_scale as f32,
                        lr: lr as f32,
                        config: self.config,
                        first_correction: first_correction as f32,
                        second_correction: second_correction as f32,
                    };
                    var.as_tensor()
                        .inplace_op2(&grad.detach().contiguous()?, &update)?;
                }
                Moments::Tensors { first, second } => {
                    // Detached: a gradient that still tracks its ops would chain every
                    // step's graph into the moments.
                    let grad = (grad.detach() * clip_scale)?;
                    let new_first = ((&*first * beta1)? + (&grad * (1.0 - beta1))?)?;
                    let new_second = ((&*second * beta2)? + (grad.sqr()? * (1.0 - beta2))?)?;
                    let step = ((&new_first / first_correction)?
                        / ((&new_second / second_correction)?.sqrt()? + eps)?)?;
                    let theta = var.as_tensor().detach();
                    let decayed = (&theta * (1.0 - lr * weight_decay))?;
                    var.set(&(decayed - (step * lr)?)?)?;
                    *first = new_first;
                    *second = new_second;
                }
            }
        }
        Ok(StepReport { grad_norm, clipped })
    }

    /// The moments as named tensors (`adamw.m.<name>`, `adamw.v.<name>`), for a checkpoint:
    /// copies, which later steps leave unchanged.
    pub fn state(&self) -> Result<BTreeMap<String, Tensor>> {
        let mut state = BTreeMap::new();
        for (name, m) in &self.moments {
            let (first, second) = m.to_tensors(&self.vars[name])?;
            state.insert(format!("{FIRST_MOMENT_PREFIX}{name}"), first);
            state.insert(format!("{SECOND_MOMENT_PREFIX}{name}"), second);
        }
        Ok(state)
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
                Ok(t)
            };
            let moments =
                Moments::from_tensors(var, get(FIRST_MOMENT_PREFIX)?, get(SECOND_MOMENT_PREFIX)?)
                    .map_err(|e| format!("optimizer state of `{name}`: {e}"))?;
            restored.insert(name.clone(), moments);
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
        for (name, tensor) in opt.state().unwrap() {
            assert!(!tensor.track_op(), "{name} tracks ops");
        }
    }

    /// The in-place host update (f32 on the CPU) and the tensor-op update (every other
    /// parameter; here f64) are one algorithm: the same values after clipped steps, and a
    /// checkpoint taken between them does not move with later steps.
    #[test]
    fn the_host_update_equals_the_tensor_update() {
        let config = AdamWConfig {
            weight_decay: 0.1,
            max_grad_norm: 0.5,
            ..AdamWConfig::default()
        };
        let values = [0.5f32, -2.0, 0.25, 3.0];
        let run = |dtype: DType| {
            let w = Var::from_tensor(
                &Tensor::new(&values, &Device::Cpu)
                    .unwrap()
                    .to_dtype(dtype)
                    .unwrap(),
            )
            .unwrap();
            let mut opt =
                AdamW::new(BTreeMap::from([("w".to_string(), w.clone())]), config).unwrap();
            let mut saved = None;
            for step in 0..6 {
                let loss = (w.as_tensor().sqr().unwrap() * 0.7)
                    .unwrap()
                    .sum_all()
                    .unwrap();
                assert!(opt.step(&loss.backward().unwrap(), 0.05).unwrap().clipped);
                if step == 2 {
                    saved = Some(
                        opt.state().unwrap()["adamw.m.w"]
                            .to_dtype(DType::F32)
                            .unwrap(),
                    );
                }
            }
            let saved = saved.unwrap().to_vec1::<f32>().unwrap();
            let m = opt.state().unwrap()["adamw.m.w"]
                .to_dtype(DType::F32)
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            assert_ne!(saved, m, "the checkpoint copy moved with the moments");
            w.as_tensor()
                .to_dtype(DType::F32)
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        let (host, tensors) = (run(DType::F32), run(DType::F64));
        for (h, t) in host.iter().zip(&tensors) {
            assert!((h - t).abs() < 1e-5, "{host:?} vs {tensors:?}");
        }
        assert_ne!(host, values.to_vec());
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
        let m = opt.state().unwrap()["adamw.m.w"].to_vec1::<f32>().unwrap();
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
                    let (state, steps) = (opt.state().unwrap(), opt.steps_done());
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
        let mut state = opt.state().unwrap();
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
