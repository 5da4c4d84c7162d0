//! A network link's delay, jitter and loss, decided per frame: the logic of `eatr-netem`, the
//! user-space relay the remote-inference tests put between two network namespaces where the
//! kernel has no `sch_netem` (tests/remote/run.sh).
//!
//! One [`LinkModel`] per direction. Each frame is lost with probability `loss`, or delivered
//! `delay_ms ± jitter_ms` (uniform) after it arrived — but never before the frame ahead of it:
//! a link delays, it does not reorder (netem reorders with jitter unless told to keep a rate;
//! TCP between the hosts would see a reordering that a real cable never makes). A frame that
//! finds `max_queue_frames` frames waiting is dropped, as a full interface queue drops it, so
//! the relay's memory is bounded whatever the senders do. The random draws come from one
//! seeded generator: the same seed and the same arrivals give the same fate to every frame.
//!
//! ```
//! use eatr_tests::netem::{Fate, LinkModel, LinkParams};
//!
//! let params = LinkParams { delay_ms: 50.0, jitter_ms: 0.0, loss: 0.0, max_queue_frames: 8, seed: 1 };
//! let mut link = LinkModel::new(params).unwrap();
//! assert_eq!(link.admit(1_000_000), Fate::Deliver { at_ns: 51_000_000 });
//! ```

use std::fmt;

/// What the link does with one frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fate {
    /// Sent on at `at_ns` (the caller's clock).
    Deliver { at_ns: u64 },
    /// Lost on the wire (the `loss` draw).
    Lost,
    /// Dropped: `max_queue_frames` frames were already waiting.
    QueueFull,
}

/// One direction's parameters, each range-checked by [`LinkModel::new`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkParams {
    /// One-way delay, 0..=2000 ms.
    pub delay_ms: f64,
    /// Half-width of the uniform jitter around the delay, 0..=delay_ms.
    pub jitter_ms: f64,
    /// Probability that a frame is lost, 0..=0.5.
    pub loss: f64,
    /// Frames that may wait at once, 1..=65 536.
    pub max_queue_frames: usize,
    /// Seed of the loss and jitter draws.
    pub seed: u64,
}

/// A parameter out of its range.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamError {
    pub name: &'static str,
    pub value: String,
    pub range: &'static str,
}

impl fmt::Display for ParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} = {} is outside {}",
            self.name, self.value, self.range
        )
    }
}

impl std::error::Error for ParamError {}

/// Counts of one direction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkCounts {
    pub delivered: u64,
    pub lost: u64,
    pub queue_full: u64,
}

/// The fate of each frame of one direction (see the module docs).
#[derive(Debug)]
pub struct LinkModel {
    params: LinkParams,
    rng: SplitMix64,
    /// Delivery time of the last frame admitted: the next is never due before it.
    last_due_ns: u64,
    /// Frames admitted and not yet taken by [`LinkModel::delivered`].
    waiting: usize,
    counts: LinkCounts,
}

impl LinkModel {
    pub fn new(params: LinkParams) -> Result<Self, ParamError> {
        let check = |ok: bool, name, value: String, range| {
            if ok {
                Ok(())
            } else {
                Err(ParamError { name, value, range })
            }
        };
        check(
            (0.0..=2000.0).contains(&params.delay_ms),
            "delay_ms",
            params.delay_ms.to_string(),
            "0..=2000",
        )?;
        check(
            (0.0..=params.delay_ms).contains(&params.jitter_ms),
            "jitter_ms",
            params.jitter_ms.to_string(),
            "0..=delay_ms",
        )?;
        check(
            (0.0..=0.5).contains(&params.loss),
            "loss",
            params.loss.to_string(),
            "0..=0.5",
        )?;
        check(
            (1..=65_536).contains(&params.max_queue_frames),
            "max_queue_frames",
            params.max_queue_frames.to_string(),
            "1..=65536",
        )?;
        Ok(Self {
            rng: SplitMix64(params.seed),
            params,
            last_due_ns: 0,
            waiting: 0,
            counts: LinkCounts::default(),
        })
    }

    pub fn counts(&self) -> LinkCounts {
        self.counts
    }

    /// The fate of a frame that arrived at `now_ns`. Every frame takes both draws, lost or
    /// not, so that one frame's fate does not shift the draws of those after it.
    pub fn admit(&mut self, now_ns: u64) -> Fate {
        let lose = self.rng.next_unit() < self.params.loss;
        let jitter_ms = (self.rng.next_unit() * 2.0 - 1.0) * self.params.jitter_ms;
        if lose {
            self.counts.lost += 1;
            return Fate::Lost;
        }
        if self.waiting >= self.params.max_queue_frames {
            self.counts.queue_full += 1;
            return Fate::QueueFull;
        }
        let delay_ns = ((self.params.delay_ms + jitter_ms) * 1e6).max(0.0) as u64;
        let due_ns = now_ns.saturating_add(delay_ns).max(self.last_due_ns);
        self.last_due_ns = due_ns;
        self.waiting += 1;
        Fate::Deliver { at_ns: due_ns }
    }

    /// A frame admitted for delivery has left the queue (sent, or refused by the interface).
    pub fn delivered(&mut self) {
        self.waiting = self.waiting.saturating_sub(1);
        self.counts.delivered += 1;
    }
}

/// SplitMix64 (Steele, Lea, Flood 2014): small, seedable, and good enough for loss draws.
#[derive(Debug, Clone)]
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn next_unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(delay_ms: f64, jitter_ms: f64, loss: f64) -> LinkParams {
        LinkParams {
            delay_ms,
            jitter_ms,
            loss,
            max_queue_frames: 65_536,
            seed: 7,
        }
    }

    #[test]
    fn every_parameter_out_of_range_is_named() {
        let bad = [
            (params(-1.0, 0.0, 0.0), "delay_ms"),
            (params(2001.0, 0.0, 0.0), "delay_ms"),
            (params(f64::NAN, 0.0, 0.0), "delay_ms"),
            (params(10.0, 11.0, 0.0), "jitter_ms"),
            (params(10.0, -1.0, 0.0), "jitter_ms"),
            (params(10.0, 1.0, 0.6), "loss"),
            (params(10.0, 1.0, f64::NAN), "loss"),
            (
                LinkParams {
                    max_queue_frames: 0,
                    ..params(10.0, 1.0, 0.0)
                },
                "max_queue_frames",
            ),
        ];
        for (p, name) in bad {
            assert_eq!(LinkModel::new(p).unwrap_err().name, name, "{p:?}");
        }
    }

    #[test]
    fn delay_stays_within_the_jitter_and_never_reorders() {
        let mut link = LinkModel::new(params(50.0, 10.0, 0.0)).unwrap();
        let mut last_due = 0;
        let mut spread = (u64::MAX, 0u64);
        for i in 0..10_000u64 {
            // A frame every 5 ms: wider apart than the jitter's range would need to reorder.
            let now = i * 5_000_000;
            let Fate::Deliver { at_ns } = link.admit(now) else {
                panic!("no loss configured")
            };
            link.delivered();
            assert!(at_ns >= last_due, "frame {i} overtook the one before it");
            last_due = at_ns;
            let delay = at_ns - now;
            spread = (spread.0.min(delay), spread.1.max(delay));
            assert!(delay <= 60_000_000, "frame {i}: {delay} ns");
        }
        // The draws cover the jitter's range (uniform, 10 000 of them).
        assert!(spread.0 < 41_000_000 && spread.1 > 59_000_000, "{spread:?}");
    }

    #[test]
    fn frames_arriving_together_keep_their_order() {
        let mut link = LinkModel::new(params(20.0, 20.0, 0.0)).unwrap();
        let dues: Vec<u64> = (0..1000)
            .map(|_| match link.admit(1_000) {
                Fate::Deliver { at_ns } => at_ns,
                other => panic!("{other:?}"),
            })
            .collect();
        assert!(dues.windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn loss_is_the_configured_fraction_and_the_seed_repeats_it() {
        let run = |seed| {
            let mut link = LinkModel::new(LinkParams {
                seed,
                ..params(20.0, 5.0, 0.01)
            })
            .unwrap();
            let fates: Vec<Fate> = (0..100_000u64)
                .map(|i| {
                    let fate = link.admit(i * 1000);
                    if matches!(fate, Fate::Deliver { .. }) {
                        link.delivered();
                    }
                    fate
                })
                .collect();
            (fates, link.counts())
        };
        let (fates, counts) = run(3);
        // 1% of 100 000: binomial sd ~31, so ±150 is about five of them.
        assert!((850..=1150).contains(&counts.lost), "{counts:?}");
        assert_eq!(counts.lost + counts.delivered, 100_000);
        assert_eq!(run(3).0, fates, "the same seed must give the same fates");
        assert_ne!(run(4).0, fates, "another seed, other fates");
    }

    #[test]
    fn a_full_queue_drops_and_a_delivery_makes_room() {
        let mut link = LinkModel::new(LinkParams {
            max_queue_frames: 3,
            ..params(100.0, 0.0, 0.0)
        })
        .unwrap();
        for _ in 0..3 {
            assert!(matches!(link.admit(0), Fate::Deliver { .. }));
        }
        assert_eq!(link.admit(0), Fate::QueueFull);
        link.delivered();
        assert!(matches!(link.admit(0), Fate::Deliver { .. }));
        assert_eq!(
            link.counts(),
            LinkCounts {
                delivered: 1,
                lost: 0,
                queue_full: 1
            }
        );
    }
}
