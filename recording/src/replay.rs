//! When a replayed sample is due: recorded `CLOCK_MONOTONIC` stamps mapped onto this run's
//! clock, the same way in every process, so a replayed camera and a replayed proprioception
//! keep their recorded skew (the policy checks it) even though they run in separate processes.
//!
//! Every replaying process gets the same anchor (`eatrd up --replay` passes one to all its
//! roles): recorded time `t` plays at `anchor + (t - first)`, where `first` is the earliest
//! stamp of the whole recording. A process that starts late, or restarts, skips what is already
//! past instead of playing it late.
//!
//! ```
//! use eatr_recording::replay::ReplaySchedule;
//! const S: u64 = 1_000_000_000;
//! // Recorded from 1 s to 2 s; this run plays it from 10 s on.
//! let schedule = ReplaySchedule::new(S, 2 * S, 10 * S, false);
//! let mut player = schedule.player(vec![S, 3 * S / 2, 2 * S]);
//! assert_eq!(player.next(0), Some((0, 10 * S)));
//! // At 10.7 s the sample due at 10.5 s is past: skipped; the next one is due at 11 s.
//! assert_eq!(player.next(10 * S + 7 * S / 10), Some((2, 11 * S)));
//! assert_eq!((player.skipped(), player.next(20 * S)), (1, None));
//! ```

/// A sample due more than this late is skipped, in ns (one 10 Hz period).
pub const LATE_SKIP_NS: u64 = 100_000_000;

/// The mapping of recorded time onto this run's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReplaySchedule {
    first_ns: u64,
    /// Length of one lap (last - first, plus one gap so a loop does not repeat a stamp).
    lap_ns: u64,
    anchor_ns: u64,
    looping: bool,
}

impl ReplaySchedule {
    /// Recorded stamps span `first_ns..=last_ns`; the first plays at `anchor_ns`.
    pub fn new(first_ns: u64, last_ns: u64, anchor_ns: u64, looping: bool) -> Self {
        let span = last_ns.saturating_sub(first_ns);
        Self {
            first_ns,
            lap_ns: span + (span / 100).max(1_000_000),
            anchor_ns,
            looping,
        }
    }

    /// When recorded stamp `t_ns` plays in lap `lap`.
    pub fn due_ns(&self, t_ns: u64, lap: u64) -> u64 {
        self.anchor_ns + lap * self.lap_ns + t_ns.saturating_sub(self.first_ns)
    }

    /// A player over one stream's recorded stamps (in recording order).
    pub fn player(&self, stamps_ns: Vec<u64>) -> Player {
        Player {
            schedule: *self,
            stamps_ns,
            next: 0,
            lap: 0,
            skipped: 0,
        }
    }
}

/// Steps through one stream.
#[derive(Debug, Clone)]
pub struct Player {
    schedule: ReplaySchedule,
    stamps_ns: Vec<u64>,
    next: usize,
    lap: u64,
    skipped: u64,
}

impl Player {
    /// The next sample to play at or after `now_ns` — its index and when it is due — skipping
    /// samples already more than [`LATE_SKIP_NS`] past. `None` when the recording is over
    /// (never, when looping, unless it is empty).
    pub fn next(&mut self, now_ns: u64) -> Option<(usize, u64)> {
        loop {
            if self.next >= self.stamps_ns.len() {
                if !self.schedule.looping || self.stamps_ns.is_empty() {
                    return None;
                }
                self.next = 0;
                self.lap += 1;
            }
            let due = self.schedule.due_ns(self.stamps_ns[self.next], self.lap);
            let index = self.next;
            self.next += 1;
            if due + LATE_SKIP_NS < now_ns {
                self.skipped += 1;
                continue;
            }
            return Some((index, due));
        }
    }

    /// Samples skipped because they were already past.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Completed laps (looping).
    pub fn laps(&self) -> u64 {
        self.lap
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_streams_keep_their_recorded_offset_and_a_loop_restarts_after_a_gap() {
        let schedule = ReplaySchedule::new(100, 400, 10_000, true);
        let mut frames = schedule.player(vec![100, 400]);
        let mut states = schedule.player(vec![130, 230, 330]);
        assert_eq!(frames.next(0), Some((0, 10_000)));
        assert_eq!(states.next(0), Some((0, 10_030)));
        assert_eq!(frames.next(0), Some((1, 10_300)));
        let (index, due) = frames.next(0).unwrap();
        assert_eq!(index, 0);
        assert!(
            due > 10_300,
            "the second lap must start after the first: {due}"
        );
        assert_eq!(frames.laps(), 1);
    }

    #[test]
    fn a_late_start_skips_what_is_past_and_an_empty_stream_ends() {
        let schedule = ReplaySchedule::new(0, 1_000_000_000, 0, false);
        let stamps: Vec<u64> = (0..10).map(|k| k * 100_000_000).collect();
        let mut player = schedule.player(stamps);
        // Due at 0..400 ms: more than 100 ms past at 550 ms; 500 ms is still played.
        assert_eq!(player.next(550_000_000), Some((5, 500_000_000)));
        assert_eq!(player.skipped(), 5);
        assert_eq!(schedule.player(Vec::new()).next(0), None);
    }
}
