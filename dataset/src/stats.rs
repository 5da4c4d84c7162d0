//! `meta/stats.json` and `meta/episodes_stats.jsonl`: per feature mean, std (population), min,
//! max and count, as LeRobot v2.1 computes them. Vectors per dimension; views per channel, in
//! [0, 1], shaped [3, 1, 1], from every [`IMAGE_PIXEL_STRIDE`]th pixel of each frame; `count` is
//! the number of frames (for `annotation.subtask`, of frames that have a subtask; a feature is
//! left out where no frame has a value for it).

use serde_json::{json, Value};

use crate::json::Node;
use crate::spec::key;
use crate::{DatasetSpec, Frame};

/// Every this-many-th pixel (row-major) of a view goes into its statistics.
pub const IMAGE_PIXEL_STRIDE: usize = 8;

/// Running mean and variance (Welford, merged as Chan et al.), min and max per dimension.
#[derive(Debug, Clone)]
pub(crate) struct RunningStats {
    samples: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
    min: Vec<f64>,
    max: Vec<f64>,
    /// What `count` reports: frames, not samples (a view gives many samples per frame).
    frames: u64,
}

impl RunningStats {
    pub fn new(dims: usize) -> Self {
        RunningStats {
            samples: 0,
            mean: vec![0.0; dims],
            m2: vec![0.0; dims],
            min: vec![f64::INFINITY; dims],
            max: vec![f64::NEG_INFINITY; dims],
            frames: 0,
        }
    }

    /// Adds one sample (one value per dimension).
    pub fn push(&mut self, sample: &[f64]) {
        debug_assert_eq!(sample.len(), self.mean.len());
        self.samples += 1;
        let n = self.samples as f64;
        for (d, &x) in sample.iter().enumerate() {
            let delta = x - self.mean[d];
            self.mean[d] += delta / n;
            self.m2[d] += delta * (x - self.mean[d]);
            self.min[d] = self.min[d].min(x);
            self.max[d] = self.max[d].max(x);
        }
    }

    pub fn count_frame(&mut self) {
        self.frames += 1;
    }

    /// Folds `other` (the same feature over other frames) in.
    pub fn merge(&mut self, other: &RunningStats) {
        if other.samples == 0 {
            self.frames += other.frames;
            return;
        }
        let (na, nb) = (self.samples as f64, other.samples as f64);
        let n = na + nb;
        for d in 0..self.mean.len() {
            let delta = other.mean[d] - self.mean[d];
            self.mean[d] += delta * nb / n;
            self.m2[d] += other.m2[d] + delta * delta * na * nb / n;
            self.min[d] = self.min[d].min(other.min[d]);
            self.max[d] = self.max[d].max(other.max[d]);
        }
        self.samples += other.samples;
        self.frames += other.frames;
    }

    fn std(&self) -> Vec<f64> {
        let n = self.samples.max(1) as f64;
        self.m2.iter().map(|m2| (m2 / n).max(0.0).sqrt()).collect()
    }

    /// LeRobot's form: lists (per channel `[[v]]` for views), `count` a one-element list.
    fn to_json(&self, image: bool) -> Node {
        let shape = |values: Vec<f64>| -> Node {
            Node::from(if image {
                Value::Array(values.into_iter().map(|v| json!([[v]])).collect())
            } else {
                json!(values)
            })
        };
        Node::object([
            ("mean", shape(self.mean.clone())),
            ("std", shape(self.std())),
            ("min", shape(self.min.clone())),
            ("max", shape(self.max.clone())),
            ("count", Node::from(json!([self.frames]))),
        ])
    }
}

/// The statistics of every feature over some frames (one episode, or the whole dataset).
#[derive(Debug, Clone)]
pub(crate) struct FeatureStats {
    state: RunningStats,
    action: RunningStats,
    left: RunningStats,
    right: RunningStats,
    timestamp: RunningStats,
    /// frame_index, episode_index, index, task_index, annotation.subtask.
    ints: [RunningStats; 5],
}

/// The int64 columns of one frame, in [`key::INTS`] order (the subtask `None` when it has none).
pub(crate) struct FrameInts {
    pub frame_index: i64,
    pub episode_index: i64,
    pub index: i64,
    pub task_index: i64,
    pub subtask: Option<i64>,
}

impl FeatureStats {
    pub fn new(spec: &DatasetSpec) -> Self {
        FeatureStats {
            state: RunningStats::new(spec.state_names.len()),
            action: RunningStats::new(spec.action_names.len()),
            left: RunningStats::new(3),
            right: RunningStats::new(3),
            timestamp: RunningStats::new(1),
            ints: std::array::from_fn(|_| RunningStats::new(1)),
        }
    }

    /// Adds one frame; `left_rgb`/`right_rgb` are its decoded views (row-major RGB8).
    pub fn push(&mut self, frame: &Frame, left_rgb: &[u8], right_rgb: &[u8], ints: &FrameInts) {
        let to_f64 = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>();
        self.state.push(&to_f64(&frame.state));
        self.state.count_frame();
        self.action.push(&to_f64(&frame.action));
        self.action.count_frame();
        for (stats, rgb) in [(&mut self.left, left_rgb), (&mut self.right, right_rgb)] {
            for pixel in rgb.chunks_exact(3).step_by(IMAGE_PIXEL_STRIDE) {
                stats.push(&[
                    f64::from(pixel[0]) / 255.0,
                    f64::from(pixel[1]) / 255.0,
                    f64::from(pixel[2]) / 255.0,
                ]);
            }
            stats.count_frame();
        }
        self.timestamp.push(&[f64::from(frame.timestamp_s)]);
        self.timestamp.count_frame();
        let values = [
            Some(ints.frame_index),
            Some(ints.episode_index),
            Some(ints.index),
            Some(ints.task_index),
            ints.subtask,
        ];
        for (stats, value) in self.ints.iter_mut().zip(values) {
            if let Some(v) = value {
                stats.push(&[v as f64]);
                stats.count_frame();
            }
        }
    }

    pub fn merge(&mut self, other: &FeatureStats) {
        self.state.merge(&other.state);
        self.action.merge(&other.action);
        self.left.merge(&other.left);
        self.right.merge(&other.right);
        self.timestamp.merge(&other.timestamp);
        for (a, b) in self.ints.iter_mut().zip(&other.ints) {
            a.merge(b);
        }
    }

    /// `{feature: {"mean", "std", "min", "max", "count"}}` in column order.
    pub fn to_json(&self) -> Node {
        let features = [
            (key::STATE, &self.state, false),
            (key::ACTION, &self.action, false),
            (key::LEFT, &self.left, true),
            (key::RIGHT, &self.right, true),
            (key::TIMESTAMP, &self.timestamp, false),
        ]
        .into_iter()
        .chain(
            key::INTS
                .iter()
                .zip(&self.ints)
                .map(|(&k, s)| (k, s, false)),
        );
        // A feature without a single value (no frames, or no frame with a subtask) has no
        // statistics: it is left out rather than written with an infinite min.
        Node::object(
            features
                .filter(|(_, stats, _)| stats.samples > 0)
                .map(|(name, stats, image)| (name, stats.to_json(image))),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merged_halves_equal_the_whole_and_match_the_textbook_formulas() {
        let xs: Vec<f64> = (0..50)
            .map(|i| ((i * 37) % 11) as f64 * 0.5 - 2.0)
            .collect();
        let mut whole = RunningStats::new(1);
        let (mut a, mut b) = (RunningStats::new(1), RunningStats::new(1));
        for (i, &x) in xs.iter().enumerate() {
            whole.push(&[x]);
            whole.count_frame();
            let half = if i < 17 { &mut a } else { &mut b };
            half.push(&[x]);
            half.count_frame();
        }
        a.merge(&b);
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        for s in [&whole, &a] {
            assert!((s.mean[0] - mean).abs() < 1e-12);
            assert!((s.std()[0] - std).abs() < 1e-12);
            assert_eq!(s.min[0], -2.0);
            assert_eq!(s.max[0], 3.0);
            assert_eq!(s.frames, 50);
        }
        let j = serde_json::to_value(a.to_json(true)).unwrap();
        assert_eq!(j["count"], json!([50]));
        assert_eq!(j["min"], json!([[[-2.0]]]));
    }
}
