//! What can go wrong with captured frames, counted: driver sequence gaps (dropped frames),
//! repeated frames (duplicates), frames already old when dequeued (stale), and — with two
//! devices — frames that found no partner within the sync tolerance (pairing failures).
//! [`pair_step`] matches the views of two devices by their driver timestamps.

/// Counters of one device's frame stream.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FrameHealth {
    pub frames: u64,
    /// Frames the driver skipped (gaps in its sequence numbers).
    pub dropped: u64,
    /// Frames with the sequence number or timestamp of the one before.
    pub duplicates: u64,
    /// Frames older than the staleness bound when they were dequeued.
    pub stale: u64,
    last_sequence: Option<u32>,
    last_timestamp_ns: Option<u64>,
}

/// What [`FrameHealth::observe`] concluded about one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameVerdict {
    Fresh,
    Duplicate,
    Stale,
}

impl FrameHealth {
    /// Counts a frame with driver `sequence` and `timestamp_ns`, dequeued at `now_ns`; a frame
    /// older than `stale_after_ns` is stale. A stream restart (sequence back to a lower value,
    /// after a replug) is not a gap.
    pub fn observe(
        &mut self,
        sequence: u32,
        timestamp_ns: u64,
        now_ns: u64,
        stale_after_ns: u64,
    ) -> FrameVerdict {
        self.frames += 1;
        let duplicate =
            self.last_sequence == Some(sequence) || self.last_timestamp_ns == Some(timestamp_ns);
        if let Some(last) = self.last_sequence {
            if sequence > last {
                self.dropped += u64::from(sequence - last - 1);
            }
        }
        self.last_sequence = Some(sequence);
        self.last_timestamp_ns = Some(timestamp_ns);
        if duplicate {
            self.duplicates += 1;
            FrameVerdict::Duplicate
        } else if now_ns.saturating_sub(timestamp_ns) > stale_after_ns {
            self.stale += 1;
            FrameVerdict::Stale
        } else {
            FrameVerdict::Fresh
        }
    }

    /// Forgets the sequence (the device was reopened: its numbering starts again).
    pub fn restart(&mut self) {
        self.last_sequence = None;
        self.last_timestamp_ns = None;
    }
}

/// What to do with the newest frames of a left and a right device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PairStep {
    /// Their timestamps are within tolerance: a stereo pair.
    Pair,
    /// The left frame is too old to pair with this right one (or anything newer): take the
    /// next left frame.
    AdvanceLeft,
    /// Likewise for the right frame.
    AdvanceRight,
}

/// Decides on the newest frames of two devices by their driver timestamps: a pair within
/// `tolerance_ns`, else advance the older side (a pairing failure).
pub fn pair_step(left_ns: u64, right_ns: u64, tolerance_ns: u64) -> PairStep {
    if left_ns.abs_diff(right_ns) <= tolerance_ns {
        PairStep::Pair
    } else if left_ns < right_ns {
        PairStep::AdvanceLeft
    } else {
        PairStep::AdvanceRight
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn gaps_repeats_and_old_frames_are_counted_apart() {
        let mut h = FrameHealth::default();
        assert_eq!(
            h.observe(1, 100 * MS, 101 * MS, 50 * MS),
            FrameVerdict::Fresh
        );
        assert_eq!(
            h.observe(4, 200 * MS, 201 * MS, 50 * MS),
            FrameVerdict::Fresh
        );
        assert_eq!(h.dropped, 2);
        assert_eq!(
            h.observe(4, 200 * MS, 202 * MS, 50 * MS),
            FrameVerdict::Duplicate
        );
        assert_eq!(
            h.observe(5, 210 * MS, 300 * MS, 50 * MS),
            FrameVerdict::Stale
        );
        // A reopened device starts at 0 again: no gap, no duplicate.
        h.restart();
        assert_eq!(
            h.observe(0, 400 * MS, 401 * MS, 50 * MS),
            FrameVerdict::Fresh
        );
        assert_eq!((h.frames, h.dropped, h.duplicates, h.stale), (5, 2, 1, 1));
    }

    #[test]
    fn frames_within_tolerance_pair_and_the_older_side_advances() {
        assert_eq!(pair_step(100 * MS, 103 * MS, 5 * MS), PairStep::Pair);
        assert_eq!(pair_step(103 * MS, 100 * MS, 5 * MS), PairStep::Pair);
        assert_eq!(pair_step(133 * MS, 153 * MS, 5 * MS), PairStep::AdvanceLeft);
        assert_eq!(
            pair_step(166 * MS, 153 * MS, 5 * MS),
            PairStep::AdvanceRight
        );
    }
}
