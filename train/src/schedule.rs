//! The learning rate over a run: linear warm-up over the first 5% of the steps, then a
//! cosine decay to zero (GR00T's fine-tuning schedule).

use serde::{Deserialize, Serialize};

/// Warm-up then cosine, as a pure function of the step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WarmupCosine {
    /// The learning rate at the end of the warm-up.
    pub peak_lr: f64,
    /// Steps of the whole run.
    pub total_steps: u64,
    /// Fraction of `total_steps` spent warming up.
    pub warmup_fraction: f64,
}

impl WarmupCosine {
    /// GR00T's defaults: 5% warm-up.
    pub fn new(peak_lr: f64, total_steps: u64) -> Self {
        Self {
            peak_lr,
            total_steps,
            warmup_fraction: 0.05,
        }
    }

    /// Warm-up steps (at least one, so step 0 never trains at the peak rate).
    pub fn warmup_steps(&self) -> u64 {
        ((self.total_steps as f64 * self.warmup_fraction).ceil() as u64).max(1)
    }

    /// The rate of step `step` (0-based): `peak (step + 1) / warmup` while warming up, then
    /// `peak (1 + cos(pi p)) / 2` with `p` the fraction of the decay done.
    pub fn lr(&self, step: u64) -> f64 {
        let warmup = self.warmup_steps();
        if step < warmup {
            return self.peak_lr * (step + 1) as f64 / warmup as f64;
        }
        let decay = self.total_steps.saturating_sub(warmup).max(1);
        let done = ((step - warmup) as f64 / decay as f64).min(1.0);
        self.peak_lr * 0.5 * (1.0 + (std::f64::consts::PI * done).cos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warms_up_linearly_then_decays_to_zero() {
        let s = WarmupCosine::new(1e-4, 1000);
        assert_eq!(s.warmup_steps(), 50);
        assert!((s.lr(0) - 1e-4 / 50.0).abs() < 1e-15);
        assert!((s.lr(49) - 1e-4).abs() < 1e-15);
        assert!((s.lr(50) - 1e-4).abs() < 1e-15, "decay starts at the peak");
        let middle = 50 + 950 / 2;
        assert!((s.lr(middle) - 0.5e-4).abs() < 1e-7);
        assert!(s.lr(999) < 1e-9 && s.lr(999) >= 0.0);
        assert_eq!(s.lr(5000), 0.0, "past the end the rate stays at zero");
        for step in 50..999 {
            assert!(s.lr(step + 1) <= s.lr(step), "monotone decay at {step}");
        }
    }

    #[test]
    fn a_tiny_run_still_warms_up_one_step() {
        let s = WarmupCosine::new(1e-3, 3);
        assert_eq!(s.warmup_steps(), 1);
        assert!((s.lr(0) - 1e-3).abs() < 1e-15);
        assert!(s.lr(2) < s.lr(1));
    }
}
