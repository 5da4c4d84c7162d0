//! What a link counts: messages received, lost (sequence gaps), stale (older than one already
//! taken: reordered or duplicated, dropped) and the bytes per second.
//!
//! Each message has its writer's sequence number and stamp (`t_ns`, the sender's
//! `CLOCK_MONOTONIC`):
//!
//! ```
//! use eatr_remote::link::{SeqTracker, Verdict};
//! let mut seqs = SeqTracker::default();
//! assert_eq!(seqs.take(1, 100), Verdict::Fresh);
//! assert_eq!(seqs.take(4, 400), Verdict::Fresh); // 2 and 3 were lost
//! assert_eq!(seqs.take(3, 300), Verdict::Stale); // arrived late: the newer one was already used
//! assert_eq!((seqs.received(), seqs.lost(), seqs.stale()), (2, 2, 1));
//! // The writer restarted and its first messages were lost: the count went back, the clock on.
//! assert_eq!(seqs.take(2, 900), Verdict::Restarted);
//! ```

use std::collections::VecDeque;

/// What to do with a received message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Newer than everything before it: use it.
    Fresh,
    /// Not newer than one already used: drop it (the newest wins).
    Stale,
    /// The same as the last one (a sender's deliberate repeat, e.g. the instruction, resent
    /// every second so a restarted peer has it): drop it, not counted as stale.
    Repeat,
    /// Its sequence went back (to 1, or lower with a newer stamp): the sender restarted. Use
    /// it.
    Restarted,
}

/// Sequence numbers of one stream from one sender (each writer numbers its samples from 1).
#[derive(Debug, Clone, Default)]
pub struct SeqTracker {
    last: Option<u64>,
    /// The stamp of the last message taken.
    last_t_ns: u64,
    received: u64,
    lost: u64,
    stale: u64,
    restarts: u64,
}

impl SeqTracker {
    /// Takes the sequence number and stamp of a received message.
    pub fn take(&mut self, seq: u64, t_ns: u64) -> Verdict {
        let verdict = match self.last {
            None => Verdict::Fresh,
            Some(last) if seq > last => {
                self.lost += seq - last - 1;
                Verdict::Fresh
            }
            Some(last) if seq == last && t_ns <= self.last_t_ns => return Verdict::Repeat,
            // A writer starts again at 1: a restarted role, not a message from the past. Its
            // first messages may never arrive (sent before the receiver subscribed to its new
            // session): a count that went back with a stamp that went on is a new writer on
            // the same host too. A message from the past is older on both.
            Some(last) if (seq == 1 && last > 1) || t_ns > self.last_t_ns => {
                self.restarts += 1;
                Verdict::Restarted
            }
            Some(_) => {
                self.stale += 1;
                return Verdict::Stale;
            }
        };
        self.last = Some(seq);
        self.last_t_ns = t_ns;
        self.received += 1;
        verdict
    }

    pub fn received(&self) -> u64 {
        self.received
    }
    pub fn lost(&self) -> u64 {
        self.lost
    }
    pub fn stale(&self) -> u64 {
        self.stale
    }
    pub fn restarts(&self) -> u64 {
        self.restarts
    }
}

/// Bytes per second over the last second.
#[derive(Debug, Clone, Default)]
pub struct Bandwidth {
    window: VecDeque<(u64, usize)>,
    in_window: usize,
    total: u64,
}

impl Bandwidth {
    const WINDOW_NS: u64 = 1_000_000_000;

    /// Counts `bytes` moved at `now_ns`.
    pub fn add(&mut self, now_ns: u64, bytes: usize) {
        self.window.push_back((now_ns, bytes));
        self.in_window += bytes;
        self.total += bytes as u64;
        self.expire(now_ns);
    }

    fn expire(&mut self, now_ns: u64) {
        while let Some(&(t, b)) = self.window.front() {
            if now_ns.saturating_sub(t) < Self::WINDOW_NS {
                break;
            }
            self.window.pop_front();
            self.in_window -= b;
        }
    }

    /// Bytes moved in the second before `now_ns`.
    pub fn bytes_per_s(&mut self, now_ns: u64) -> usize {
        self.expire(now_ns);
        self.in_window
    }

    /// Bytes moved in the second before `now_ns`, without forgetting older sends (for a
    /// reader that cannot mutate: a health report).
    pub fn bytes_per_s_at(&self, now_ns: u64) -> usize {
        self.window
            .iter()
            .filter(|(t, _)| now_ns.saturating_sub(*t) < Self::WINDOW_NS)
            .map(|(_, b)| b)
            .sum()
    }

    /// Bytes moved since the start.
    pub fn total_bytes(&self) -> u64 {
        self.total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_losses_old_ones_are_stale_and_a_restart_is_seen() {
        let mut s = SeqTracker::default();
        // Stamps follow the sequence: the writer's clock.
        for seq in [5, 6, 9, 8, 7, 10] {
            s.take(seq, seq * 100);
        }
        assert_eq!((s.received(), s.lost(), s.stale()), (4, 2, 2));
        assert_eq!(s.take(10, 1000), Verdict::Repeat);
        assert_eq!(s.stale(), 2, "a repeat is not stale");
        assert_eq!(s.take(1, 1100), Verdict::Restarted);
        assert_eq!(s.take(2, 1200), Verdict::Fresh);
        assert_eq!((s.restarts(), s.lost()), (1, 2));
    }

    #[test]
    fn a_restarted_writer_whose_first_messages_were_lost_is_taken() {
        let mut s = SeqTracker::default();
        for seq in 1..=50 {
            assert_eq!(s.take(seq, seq * 100), Verdict::Fresh);
        }
        // The new writer's 1..=3 never arrived; its 4 is newer on its host's clock.
        assert_eq!(s.take(4, 9_000), Verdict::Restarted);
        assert_eq!(s.take(5, 9_100), Verdict::Fresh);
        // A message from the past is older on both counts.
        assert_eq!(s.take(3, 8_000), Verdict::Stale);
        // The new writer repeating its 5 (same stamp) is a repeat, not a restart.
        assert_eq!(s.take(5, 9_100), Verdict::Repeat);
        assert_eq!((s.restarts(), s.stale(), s.lost()), (1, 1, 0));
    }

    #[test]
    fn bandwidth_counts_the_last_second_only() {
        let mut b = Bandwidth::default();
        for k in 0..20u64 {
            b.add(k * 100_000_000, 1000);
        }
        // At 1.9 s the window holds the sends at 1.0..=1.9 s.
        assert_eq!(b.bytes_per_s_at(1_900_000_000), 10_000);
        assert_eq!(b.bytes_per_s(1_900_000_000), 10_000);
        assert_eq!(b.bytes_per_s(10_000_000_000), 0);
        assert_eq!(b.total_bytes(), 20_000);
    }
}
