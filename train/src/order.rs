//! Which samples each step trains on, and the draws of its noise and times — all a pure
//! function of (seed, step), so a resumed run sees exactly what an uninterrupted one would.
//!
//! The samples are taken epoch by epoch, each epoch a fresh seeded permutation of all of
//! them. A step's batch is split by task (the text tokens of one batch must have one length);
//! the parts are weighted by their share of the batch, so the loss is the batch mean.

use eatr_policy::net::objective::sample_time;
use eatr_policy::net::rng::SplitMix64;

/// The data order of one run.
#[derive(Debug, Clone)]
pub struct DataOrder {
    seed: u64,
    samples: usize,
    batch: usize,
    /// The permutation of the epoch last asked for.
    cached: Option<(u64, Vec<usize>)>,
}

/// One step's draws for `batch` samples.
#[derive(Debug, Clone, PartialEq)]
pub struct StepDraws {
    /// Flow-matching times, one per sample, in `(0, 0.999]`.
    pub t: Vec<f32>,
    /// Standard normal noise, `batch * per_sample` values.
    pub noise: Vec<f32>,
}

impl DataOrder {
    pub fn new(seed: u64, samples: usize, batch: usize) -> Self {
        Self {
            seed,
            samples,
            batch,
            cached: None,
        }
    }

    fn epoch(&mut self, epoch: u64) -> &[usize] {
        if self.cached.as_ref().map(|(e, _)| *e) != Some(epoch) {
            let mut rng = SplitMix64::new(
                self.seed ^ 0xD47A_0D3E_0000_0000 ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            let mut order: Vec<usize> = (0..self.samples).collect();
            // Fisher–Yates.
            for i in (1..order.len()).rev() {
                let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                order.swap(i, j);
            }
            self.cached = Some((epoch, order));
        }
        &self.cached.as_ref().expect("filled above").1
    }

    /// The sample indices of step `step` (0-based).
    pub fn batch(&mut self, step: u64) -> Vec<usize> {
        let n = self.samples as u64;
        let first = step * self.batch as u64;
        (0..self.batch as u64)
            .map(|k| {
                let position = first + k;
                self.epoch(position / n)[(position % n) as usize]
            })
            .collect()
    }

    /// Epochs (passes over the data) done after `steps` steps.
    pub fn epochs_after(&self, steps: u64) -> f64 {
        (steps * self.batch as u64) as f64 / self.samples.max(1) as f64
    }

    /// Times and noise of step `step`, `per_sample` noise values each.
    pub fn draws(&self, step: u64, per_sample: usize) -> StepDraws {
        let mut rng = SplitMix64::new(
            self.seed ^ 0x0153_0000_0000_0000 ^ step.wrapping_mul(0xBF58_476D_1CE4_E5B9),
        );
        let t = (0..self.batch).map(|_| sample_time(&mut rng)).collect();
        let noise = (0..self.batch * per_sample)
            .map(|_| rng.normal_f32())
            .collect();
        StepDraws { t, noise }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_epoch_visits_every_sample_once() {
        let mut order = DataOrder::new(3, 10, 4);
        let seen: Vec<usize> = (0..5).flat_map(|s| order.batch(s)).collect();
        assert_eq!(seen.len(), 20);
        let (first, second) = seen.split_at(10);
        assert_ne!(first, second, "each epoch is shuffled anew");
        for epoch in [first, second] {
            let mut sorted = epoch.to_vec();
            sorted.sort_unstable();
            assert_eq!(sorted, (0..10).collect::<Vec<_>>());
        }
    }

    #[test]
    fn a_step_is_the_same_whether_reached_or_jumped_to() {
        let mut straight = DataOrder::new(7, 13, 5);
        let walked: Vec<Vec<usize>> = (0..9).map(|s| straight.batch(s)).collect();
        let mut resumed = DataOrder::new(7, 13, 5);
        assert_eq!(resumed.batch(6), walked[6]);
        assert_eq!(straight.draws(6, 4), resumed.draws(6, 4));
        assert_ne!(straight.draws(6, 4), straight.draws(7, 4));
    }
}
