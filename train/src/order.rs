//! Which samples each step trains on, and the draws of its noise and times — all a pure
//! function of (seed, step), so a resumed run sees exactly what an uninterrupted one would.
//!
//! The samples are taken epoch by epoch, each epoch a fresh seeded permutation of all of
//! them — or, with repeats ([`DataOrder::with_repeats`], `--balance tasks`), of a list in
//! which sample `i` stands `repeats[i]` times. A step's batch is split by task (the text tokens of one batch must have one length);
//! the parts are weighted by their share of the batch, so the loss is the batch mean.

use eatr_policy::net::objective::sample_time;
use eatr_policy::net::rng::SplitMix64;

/// How often each sample comes in an epoch (`eatrctl train --balance`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Balance {
    /// Every frame once: a task's share of the steps is its share of the frames.
    #[default]
    Frames,
    /// The frames of a task with fewer frames repeat, so that every task (instruction)
    /// comes about as often as the one with the most: a short subtask such as `approach`,
    /// where the network must choose its hand from the views, is not outweighed by the
    /// long ones. A task repeats at most [`MAX_TASK_REPEATS`] times.
    Tasks,
}

/// The most times `--balance tasks` repeats one task's frames in an epoch.
pub const MAX_TASK_REPEATS: u32 = 8;

impl std::str::FromStr for Balance {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "frames" => Ok(Balance::Frames),
            "tasks" => Ok(Balance::Tasks),
            other => Err(format!("{other:?}: the balances are frames and tasks")),
        }
    }
}

impl std::fmt::Display for Balance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Balance::Frames => "frames",
            Balance::Tasks => "tasks",
        })
    }
}

/// How many times each sample stands in an epoch under `balance`, its task from `task_of`.
pub fn repeats(balance: Balance, task_of: &[usize]) -> Vec<u32> {
    match balance {
        Balance::Frames => vec![1; task_of.len()],
        Balance::Tasks => {
            let mut frames: std::collections::BTreeMap<usize, usize> = Default::default();
            for &task in task_of {
                *frames.entry(task).or_default() += 1;
            }
            let most = frames.values().copied().max().unwrap_or(1) as f64;
            task_of
                .iter()
                .map(|task| {
                    let ratio = most / frames[task] as f64;
                    (ratio.round() as u32).clamp(1, MAX_TASK_REPEATS)
                })
                .collect()
        }
    }
}

/// The data order of one run.
#[derive(Debug, Clone)]
pub struct DataOrder {
    seed: u64,
    /// The sample of each place in an epoch: every sample once, or as often as it repeats.
    slots: Vec<usize>,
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
    /// Every one of `samples` once an epoch.
    pub fn new(seed: u64, samples: usize, batch: usize) -> Self {
        Self {
            seed,
            slots: (0..samples).collect(),
            batch,
            cached: None,
        }
    }

    /// Sample `i` `repeats[i]` times an epoch (0: never).
    pub fn with_repeats(seed: u64, repeats: &[u32], batch: usize) -> Self {
        let slots = repeats
            .iter()
            .enumerate()
            .flat_map(|(i, &r)| std::iter::repeat_n(i, r as usize))
            .collect();
        Self {
            seed,
            slots,
            batch,
            cached: None,
        }
    }

    /// Places in one epoch.
    pub fn epoch_len(&self) -> usize {
        self.slots.len()
    }

    fn epoch(&mut self, epoch: u64) -> &[usize] {
        if self.cached.as_ref().map(|(e, _)| *e) != Some(epoch) {
            let mut rng = SplitMix64::new(
                self.seed ^ 0xD47A_0D3E_0000_0000 ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            let mut order = self.slots.clone();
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
        let n = self.slots.len() as u64;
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
        (steps * self.batch as u64) as f64 / self.slots.len().max(1) as f64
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
    fn repeats_set_how_often_each_sample_comes() {
        let mut order = DataOrder::with_repeats(3, &[1, 3, 0, 2], 3);
        assert_eq!(order.epoch_len(), 6);
        let mut seen: Vec<usize> = (0..2).flat_map(|s| order.batch(s)).collect();
        seen.sort_unstable();
        assert_eq!(seen, vec![0, 1, 1, 1, 3, 3]);
        assert_eq!(order.epochs_after(4), 2.0);
    }

    #[test]
    fn balancing_tasks_repeats_the_short_ones() {
        // Task 0: 2 frames, task 1: 8, task 2: 1 (would be 8x, capped), task 3: 5.
        let tasks = [0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 2, 3, 3, 3, 3, 3];
        let r = repeats(Balance::Tasks, &tasks);
        assert_eq!(&r[..2], &[4, 4]);
        assert!(r[2..10].iter().all(|&k| k == 1));
        assert_eq!(r[10], MAX_TASK_REPEATS);
        assert!(r[11..].iter().all(|&k| k == 2), "8/5 rounds to 2");
        assert!(repeats(Balance::Frames, &tasks).iter().all(|&k| k == 1));
        assert_eq!("tasks".parse::<Balance>(), Ok(Balance::Tasks));
        assert!("episodes"
            .parse::<Balance>()
            .unwrap_err()
            .contains("frames and tasks"));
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
