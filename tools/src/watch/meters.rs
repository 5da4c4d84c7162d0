//! The two measurements a watch makes itself: rates from sequence numbers (a latest-wins
//! reader misses samples but not the count) and the joint's history, bounded by time and
//! by size so a fast topic cannot grow it without end.

use std::collections::VecDeque;

/// A rate from `(t_ns, count)` points over a sliding window: `count` is a sequence number or
/// a counter, so a reader that misses samples (latest-wins topics) still measures the rate.
#[derive(Debug, Clone)]
pub struct RateMeter {
    window_ns: u64,
    points: VecDeque<(u64, u64)>,
}

impl RateMeter {
    pub fn new(window_ns: u64) -> Self {
        Self {
            window_ns,
            points: VecDeque::new(),
        }
    }

    /// Adds a point. A point not newer than the last is ignored (the same sample seen again);
    /// a count below the last one (the writer restarted) starts the meter over.
    pub fn push(&mut self, t_ns: u64, count: u64) {
        if let Some(&(t, c)) = self.points.back() {
            if t_ns <= t {
                return;
            }
            if count < c {
                self.points.clear();
            }
        }
        self.points.push_back((t_ns, count));
        // Keep one point at or before the window's start, so the window is always spanned.
        while self.points.len() > 2 && self.points[1].0 + self.window_ns <= t_ns {
            self.points.pop_front();
        }
    }

    /// Counts per second over the window; 0 when nothing came for a whole window before
    /// `now_ns`; `None` before two points.
    pub fn rate_hz(&self, now_ns: u64) -> Option<f64> {
        let (&(t0, c0), &(t1, c1)) = (self.points.front()?, self.points.back()?);
        if now_ns.saturating_sub(t1) > self.window_ns {
            return Some(0.0);
        }
        (t1 > t0).then(|| (c1 - c0) as f64 / ((t1 - t0) as f64 / 1e9))
    }

    /// The newest point.
    pub fn last(&self) -> Option<(u64, u64)> {
        self.points.back().copied()
    }
}

/// One point of the joint's history: the measured position at `t_ns` and the target that was
/// in effect then (the newest command sent at or before it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointSample {
    pub t_ns: u64,
    pub commanded: Option<f64>,
    pub measured: Option<f64>,
}

/// The joint's history: at most `span_ns` back from the newest sample and `capacity` samples.
#[derive(Debug, Clone)]
pub struct History {
    span_ns: u64,
    capacity: usize,
    samples: VecDeque<JointSample>,
}

impl History {
    pub fn new(span_ns: u64, capacity: usize) -> Self {
        Self {
            span_ns,
            capacity: capacity.max(1),
            samples: VecDeque::new(),
        }
    }

    /// Appends a sample; one older than the newest is dropped (clocks only move forward).
    pub fn push(&mut self, sample: JointSample) {
        if self.samples.back().is_some_and(|s| sample.t_ns < s.t_ns) {
            return;
        }
        self.samples.push_back(sample);
        while self.samples.len() > self.capacity
            || self
                .samples
                .front()
                .is_some_and(|s| s.t_ns + self.span_ns < sample.t_ns)
        {
            self.samples.pop_front();
        }
    }

    pub fn samples(&self) -> impl Iterator<Item = &JointSample> {
        self.samples.iter()
    }

    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.samples.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const S: u64 = 1_000_000_000;

    #[test]
    fn the_history_is_bounded_by_span_and_capacity() {
        let mut h = History::new(10 * S, 1000);
        for i in 0..=300u64 {
            h.push(JointSample {
                t_ns: i * 100 * MS,
                commanded: Some(0.0),
                measured: Some(i as f64),
            });
        }
        // 30 s pushed at 10 Hz: the last 10 s (101 samples, both ends included) remain.
        assert_eq!(h.len(), 101);
        assert_eq!(h.samples().next().unwrap().t_ns, 20 * S);
        let mut h = History::new(100 * S, 5);
        for i in 0..20u64 {
            h.push(JointSample {
                t_ns: i,
                commanded: None,
                measured: Some(0.0),
            });
        }
        assert_eq!(h.len(), 5);
        assert_eq!(h.samples().next().unwrap().t_ns, 15);
        // Older than the newest: dropped.
        h.push(JointSample {
            t_ns: 3,
            commanded: None,
            measured: None,
        });
        assert_eq!(h.len(), 5);
        assert_eq!(h.samples().last().unwrap().t_ns, 19);
    }

    #[test]
    fn rates_come_from_sequence_numbers_over_the_window() {
        let mut r = RateMeter::new(2 * S);
        assert_eq!(r.rate_hz(0), None);
        // 200 Hz published, read every 50 ms (seq advances by 10 per read).
        for i in 0..100u64 {
            r.push(i * 50 * MS, 1 + i * 10);
        }
        let now = 99 * 50 * MS;
        assert!((r.rate_hz(now).unwrap() - 200.0).abs() < 1e-9);
        // The same sample again changes nothing.
        r.push(now, 991);
        assert!((r.rate_hz(now).unwrap() - 200.0).abs() < 1e-9);
        // The window is about 2 s: 40 intervals and one point before it.
        assert!(r.points.len() <= 42, "{}", r.points.len());
        // Silence for more than a window: 0.
        assert_eq!(r.rate_hz(now + 3 * S), Some(0.0));
        // A restarted writer (seq back to 1) starts over rather than going negative.
        r.push(now + 4 * S, 1);
        assert_eq!(r.rate_hz(now + 4 * S), None);
        r.push(now + 5 * S, 11);
        assert!((r.rate_hz(now + 5 * S).unwrap() - 10.0).abs() < 1e-9);
    }
}
