//! The offset between the robot's and the policy host's `CLOCK_MONOTONIC`, from round trips.
//!
//! Every stamp an eatr sample carries is the writer's `CLOCK_MONOTONIC`, and the policy role
//! compares them with its own clock (`policy.state_timeout_ms`, the frame's age, `obs_tick`
//! from the executor's tick and stamp). Two machines' monotonic clocks share no epoch, so the
//! remote role measures the offset NTP-style — a ping stamped `t0` by the local host, received
//! at `t1` and answered at `t2` by the peer, the answer received at `t3` — and restamps what
//! it republishes into the local clock.
//!
//! The estimate is the offset of the round trip with the smallest round-trip time in a
//! sliding window: queueing delays only ever lengthen a trip, so the shortest one bounds the
//! error best (`|error| <= rtt / 2` when the link is symmetric).
//!
//! ```
//! use eatr_remote::clock::{ClockEstimator, RoundTrip};
//! let mut clock = ClockEstimator::new(8);
//! // The peer's clock reads 5 ms more than ours; 2 ms each way, 1 ms to answer.
//! clock.add(RoundTrip { t0_ns: 100_000_000, t1_ns: 107_000_000, t2_ns: 108_000_000, t3_ns: 105_000_000 }).unwrap();
//! let estimate = clock.estimate().unwrap();
//! assert_eq!(estimate.offset_ns, 5_000_000);
//! assert_eq!(estimate.rtt_ns, 4_000_000);
//! ```

use std::collections::VecDeque;

/// The longest round trip the estimator accepts, in ns (10 s): a longer one says the peer's
/// answer was held somewhere, and its offset would be meaningless.
pub const MAX_RTT_NS: i64 = 10_000_000_000;

/// One round trip: `t0_ns` and `t3_ns` in the local clock, `t1_ns` and `t2_ns` in the peer's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoundTrip {
    /// The ping left this host.
    pub t0_ns: u64,
    /// The peer received it.
    pub t1_ns: u64,
    /// The peer sent its answer.
    pub t2_ns: u64,
    /// The answer reached this host.
    pub t3_ns: u64,
}

impl RoundTrip {
    /// Time on the wire both ways, without the peer's time to answer, in ns.
    pub fn rtt_ns(&self) -> i128 {
        (i128::from(self.t3_ns) - i128::from(self.t0_ns))
            - (i128::from(self.t2_ns) - i128::from(self.t1_ns))
    }

    /// Peer clock minus local clock, in ns, if the link is symmetric.
    pub fn offset_ns(&self) -> i128 {
        ((i128::from(self.t1_ns) - i128::from(self.t0_ns))
            + (i128::from(self.t2_ns) - i128::from(self.t3_ns)))
            / 2
    }
}

/// Why a round trip was not used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RoundTripError {
    #[error("the answer came back before the ping left (t3 {t3_ns} < t0 {t0_ns}): not our ping")]
    BackInTime { t0_ns: u64, t3_ns: u64 },
    #[error("the peer answered before it received the ping (t2 {t2_ns} < t1 {t1_ns})")]
    PeerBackInTime { t1_ns: u64, t2_ns: u64 },
    #[error("round trip of {rtt_ns} ns is outside 0..={MAX_RTT_NS} ns")]
    Rtt { rtt_ns: i128 },
    #[error("clock offset of {offset_ns} ns does not fit in i64")]
    Offset { offset_ns: i128 },
}

/// The current estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Estimate {
    /// Peer clock minus local clock, in ns.
    pub offset_ns: i64,
    /// Round-trip time of the trip the offset comes from, in ns; the offset's error is at
    /// most half of it on a symmetric link.
    pub rtt_ns: i64,
    /// Round-trip time of the newest trip, in ns (what the link does now).
    pub last_rtt_ns: i64,
}

/// The offset estimator: the shortest round trip of the last `window` ones.
#[derive(Debug, Clone)]
pub struct ClockEstimator {
    window: usize,
    trips: VecDeque<(i64, i64)>,
    last_rtt_ns: i64,
    rejected: u64,
}

impl ClockEstimator {
    /// An estimator over the last `window` round trips (at least 1).
    pub fn new(window: usize) -> Self {
        let window = window.max(1);
        Self {
            window,
            trips: VecDeque::with_capacity(window),
            last_rtt_ns: 0,
            rejected: 0,
        }
    }

    /// Takes one round trip; a trip that cannot be a real one is refused, counted and
    /// changes nothing.
    pub fn add(&mut self, trip: RoundTrip) -> Result<(), RoundTripError> {
        let checked = Self::check(trip);
        let (offset_ns, rtt_ns) = match checked {
            Ok(v) => v,
            Err(e) => {
                self.rejected += 1;
                return Err(e);
            }
        };
        if self.trips.len() == self.window {
            self.trips.pop_front();
        }
        self.trips.push_back((offset_ns, rtt_ns));
        self.last_rtt_ns = rtt_ns;
        Ok(())
    }

    fn check(trip: RoundTrip) -> Result<(i64, i64), RoundTripError> {
        if trip.t3_ns < trip.t0_ns {
            return Err(RoundTripError::BackInTime {
                t0_ns: trip.t0_ns,
                t3_ns: trip.t3_ns,
            });
        }
        if trip.t2_ns < trip.t1_ns {
            return Err(RoundTripError::PeerBackInTime {
                t1_ns: trip.t1_ns,
                t2_ns: trip.t2_ns,
            });
        }
        let rtt_ns = trip.rtt_ns();
        if !(0..=i128::from(MAX_RTT_NS)).contains(&rtt_ns) {
            return Err(RoundTripError::Rtt { rtt_ns });
        }
        let offset_ns = trip.offset_ns();
        let offset_ns =
            i64::try_from(offset_ns).map_err(|_| RoundTripError::Offset { offset_ns })?;
        Ok((offset_ns, rtt_ns as i64))
    }

    /// The estimate, once a round trip has been taken.
    pub fn estimate(&self) -> Option<Estimate> {
        let &(offset_ns, rtt_ns) = self.trips.iter().min_by_key(|(_, rtt)| *rtt)?;
        Some(Estimate {
            offset_ns,
            rtt_ns,
            last_rtt_ns: self.last_rtt_ns,
        })
    }

    /// Round trips refused so far.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Forgets every round trip (the peer restarted: its clock is another one).
    pub fn reset(&mut self) {
        self.trips.clear();
        self.last_rtt_ns = 0;
    }
}

/// Maps the peer's stamps into the local clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClockMap {
    /// Peer clock minus local clock, in ns.
    peer_minus_local_ns: i64,
}

impl ClockMap {
    /// The identity (both ends on one clock: loopback, tests).
    pub const SAME_CLOCK: ClockMap = ClockMap {
        peer_minus_local_ns: 0,
    };

    /// A map for a peer whose clock reads `peer_minus_local_ns` more than the local one.
    pub fn from_offset_ns(peer_minus_local_ns: i64) -> Self {
        Self {
            peer_minus_local_ns,
        }
    }

    /// The map of an estimate.
    pub fn from_estimate(estimate: &Estimate) -> Self {
        Self::from_offset_ns(estimate.offset_ns)
    }

    pub fn offset_ns(&self) -> i64 {
        self.peer_minus_local_ns
    }

    /// A peer's stamp in the local clock. Zero stays zero (eatr's "never"); a stamp that
    /// would fall before the local clock's start becomes 1 ns, i.e. very old, never "never".
    pub fn to_local(&self, peer_t_ns: u64) -> u64 {
        if peer_t_ns == 0 {
            return 0;
        }
        let local = i128::from(peer_t_ns) - i128::from(self.peer_minus_local_ns);
        local.clamp(1, i128::from(u64::MAX)) as u64
    }

    /// A local stamp in the peer's clock (what the peer's [`ClockMap::to_local`] undoes).
    pub fn to_peer(&self, local_t_ns: u64) -> u64 {
        ClockMap::from_offset_ns(self.peer_minus_local_ns.saturating_neg()).to_local(local_t_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trip(offset_ns: i64, out_ns: u64, back_ns: u64, at_ns: u64) -> RoundTrip {
        let t1 = (at_ns + out_ns) as i64 + offset_ns;
        RoundTrip {
            t0_ns: at_ns,
            t1_ns: t1 as u64,
            t2_ns: t1 as u64 + 500_000,
            t3_ns: at_ns + out_ns + 500_000 + back_ns,
        }
    }

    #[test]
    fn the_shortest_trip_in_the_window_gives_the_offset() {
        let mut clock = ClockEstimator::new(4);
        let offset = -3_000_000_000i64;
        // Queued trips (long and asymmetric) misjudge the offset; the quick one does not.
        clock
            .add(trip(offset, 30_000_000, 1_000_000, 10_000_000_000))
            .unwrap();
        clock
            .add(trip(offset, 1_000_000, 1_000_000, 10_100_000_000))
            .unwrap();
        clock
            .add(trip(offset, 1_000_000, 25_000_000, 10_200_000_000))
            .unwrap();
        let e = clock.estimate().unwrap();
        assert_eq!(e.offset_ns, offset);
        assert_eq!(e.rtt_ns, 2_000_000);
        assert_eq!(e.last_rtt_ns, 26_000_000);
        // Once the quick trip leaves the window, the best remaining one is used.
        for k in 0..4 {
            clock
                .add(trip(
                    offset,
                    4_000_000,
                    2_000_000,
                    11_000_000_000 + k * 100_000_000,
                ))
                .unwrap();
        }
        let e = clock.estimate().unwrap();
        assert_eq!((e.offset_ns, e.rtt_ns), (offset + 1_000_000, 6_000_000));
    }

    #[test]
    fn impossible_trips_are_refused_and_counted() {
        let mut clock = ClockEstimator::new(4);
        let base = RoundTrip {
            t0_ns: 100,
            t1_ns: 200,
            t2_ns: 300,
            t3_ns: 400,
        };
        let bad = [
            RoundTrip { t3_ns: 50, ..base },
            RoundTrip { t2_ns: 150, ..base },
            RoundTrip {
                t1_ns: 0,
                t2_ns: 1,
                t3_ns: 100 + 11_000_000_000,
                ..base
            },
            RoundTrip {
                t0_ns: 1,
                t1_ns: u64::MAX - 1,
                t2_ns: u64::MAX,
                t3_ns: 2,
            },
        ];
        for b in bad {
            assert!(clock.add(b).is_err(), "{b:?}");
        }
        assert_eq!(clock.rejected(), 4);
        assert!(clock.estimate().is_none());
        clock.add(base).unwrap();
        assert_eq!(clock.estimate().unwrap().offset_ns, 0);
        clock.reset();
        assert!(clock.estimate().is_none());
    }

    #[test]
    fn restamping_keeps_never_and_round_trips() {
        let map = ClockMap::from_offset_ns(5_000);
        assert_eq!(map.to_local(0), 0);
        assert_eq!(map.to_local(1_005_000), 1_000_000);
        assert_eq!(
            map.to_local(10),
            1,
            "before the local clock's start: very old, not never"
        );
        assert_eq!(map.to_peer(map.to_local(7_000_000)), 7_000_000);
        assert_eq!(
            ClockMap::from_offset_ns(i64::MIN).to_local(u64::MAX),
            u64::MAX
        );
    }
}
