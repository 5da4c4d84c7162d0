//! The peer as one end of the link sees it: when to ping, whether the peer answers, its clock.
//!
//! Each host pings the other at `ping_hz` and answers the other's pings. A pong makes the
//! peer *up* and feeds the [`ClockEstimator`]; no pong for `peer_timeout` makes it *down*
//! (counted as a link loss), and the next pong after that counts a reconnect. Nothing is
//! republished from a peer whose clock is unknown: its stamps cannot be compared with ours.
//!
//! ```
//! use eatr_remote::peer::{LinkEvent, Peer, PeerSettings};
//! let mut peer = Peer::new(PeerSettings { ping_period_ns: 100_000_000, timeout_ns: 500_000_000, clock_window: 16 });
//! let (seq, t0) = peer.ping_due(0).unwrap();
//! // The peer's clock reads 1 s more; 1 ms each way.
//! let event = peer.on_pong(seq, t0, 1_001_000_000, 1_001_000_000, 2_000_000).unwrap();
//! assert_eq!(event, Some(LinkEvent::Up));
//! assert_eq!(peer.clock().unwrap().offset_ns(), 1_000_000_000);
//! assert_eq!(peer.check(600_000_000), Some(LinkEvent::Lost));
//! ```

use crate::clock::{ClockEstimator, ClockMap, Estimate, RoundTrip, RoundTripError};

/// How often to ping and how long silence may last.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PeerSettings {
    pub ping_period_ns: u64,
    /// No pong for this long: the peer is lost.
    pub timeout_ns: u64,
    /// Round trips the clock estimate is taken over.
    pub clock_window: usize,
}

/// A change of the link's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkEvent {
    /// The peer answered for the first time.
    Up,
    /// The peer went silent.
    Lost,
    /// The peer answered again after being lost.
    Reconnected,
}

/// Why a pong was not taken.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PongError {
    #[error("pong {seq} answers no ping in flight (newest sent {newest})")]
    Unknown { seq: u64, newest: u64 },
    #[error("pong {seq} echoes t0 {echoed_ns}, the ping left at {sent_ns}")]
    Echo {
        seq: u64,
        echoed_ns: u64,
        sent_ns: u64,
    },
    #[error(transparent)]
    RoundTrip(#[from] RoundTripError),
}

/// Pings kept in flight: an answer to an older one is not matched (it is a loss anyway).
const PINGS_IN_FLIGHT: usize = 32;

/// One end's view of the other.
#[derive(Debug, Clone)]
pub struct Peer {
    settings: PeerSettings,
    clock: ClockEstimator,
    next_ping_ns: u64,
    ping_seq: u64,
    /// `(seq, t0_ns)` of the pings in flight, newest last.
    in_flight: Vec<(u64, u64)>,
    last_pong_ns: Option<u64>,
    up: bool,
    ever_up: bool,
    pings_sent: u64,
    pongs: u64,
    losses: u64,
    reconnects: u64,
}

impl Peer {
    pub fn new(settings: PeerSettings) -> Self {
        Self {
            settings,
            clock: ClockEstimator::new(settings.clock_window),
            next_ping_ns: 0,
            ping_seq: 0,
            in_flight: Vec::with_capacity(PINGS_IN_FLIGHT),
            last_pong_ns: None,
            up: false,
            ever_up: false,
            pings_sent: 0,
            pongs: 0,
            losses: 0,
            reconnects: 0,
        }
    }

    /// `Some((seq, t0_ns))` when a ping is due at `now_ns`: send it stamped `t0_ns`.
    pub fn ping_due(&mut self, now_ns: u64) -> Option<(u64, u64)> {
        if now_ns < self.next_ping_ns {
            return None;
        }
        // The next one a period after this one was due, not after now: a late loop does not
        // drift the schedule; after a long stall it pings once, not once per missed period.
        let period = self.settings.ping_period_ns.max(1);
        self.next_ping_ns = self.next_ping_ns.saturating_add(period);
        if self.next_ping_ns <= now_ns {
            self.next_ping_ns = now_ns.saturating_add(period);
        }
        self.ping_seq += 1;
        if self.in_flight.len() == PINGS_IN_FLIGHT {
            self.in_flight.remove(0);
        }
        self.in_flight.push((self.ping_seq, now_ns));
        self.pings_sent += 1;
        Some((self.ping_seq, now_ns))
    }

    /// Takes the answer `(seq, t0_ns, t1_ns, t2_ns)` received at `now_ns`.
    pub fn on_pong(
        &mut self,
        seq: u64,
        t0_ns: u64,
        t1_ns: u64,
        t2_ns: u64,
        now_ns: u64,
    ) -> Result<Option<LinkEvent>, PongError> {
        let Some(at) = self.in_flight.iter().position(|&(s, _)| s == seq) else {
            return Err(PongError::Unknown {
                seq,
                newest: self.ping_seq,
            });
        };
        let (_, sent_ns) = self.in_flight[at];
        if sent_ns != t0_ns {
            return Err(PongError::Echo {
                seq,
                echoed_ns: t0_ns,
                sent_ns,
            });
        }
        self.clock.add(RoundTrip {
            t0_ns,
            t1_ns,
            t2_ns,
            t3_ns: now_ns,
        })?;
        // Older pings are lost or overtaken: their answers would only be stale.
        self.in_flight.drain(..=at);
        self.pongs += 1;
        self.last_pong_ns = Some(now_ns);
        if self.up {
            return Ok(None);
        }
        self.up = true;
        if self.ever_up {
            self.reconnects += 1;
            Ok(Some(LinkEvent::Reconnected))
        } else {
            self.ever_up = true;
            Ok(Some(LinkEvent::Up))
        }
    }

    /// The link's state at `now_ns`: `Some(Lost)` when the peer just went silent.
    pub fn check(&mut self, now_ns: u64) -> Option<LinkEvent> {
        let silent = self
            .last_pong_ns
            .is_some_and(|t| now_ns.saturating_sub(t) > self.settings.timeout_ns);
        if self.up && silent {
            self.up = false;
            self.losses += 1;
            return Some(LinkEvent::Lost);
        }
        None
    }

    /// The peer's samples restarted from seq 1 (another process, maybe another boot): its
    /// clock may be another one, so the estimate starts again.
    pub fn peer_restarted(&mut self) {
        self.clock.reset();
    }

    /// The map of the peer's stamps into ours, once a round trip has been measured.
    pub fn clock(&self) -> Option<ClockMap> {
        self.clock.estimate().map(|e| ClockMap::from_estimate(&e))
    }

    pub fn estimate(&self) -> Option<Estimate> {
        self.clock.estimate()
    }

    pub fn is_up(&self) -> bool {
        self.up
    }
    pub fn pings_sent(&self) -> u64 {
        self.pings_sent
    }
    pub fn pongs(&self) -> u64 {
        self.pongs
    }
    pub fn losses(&self) -> u64 {
        self.losses
    }
    pub fn reconnects(&self) -> u64 {
        self.reconnects
    }
    pub fn clock_rejected(&self) -> u64 {
        self.clock.rejected()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn peer() -> Peer {
        Peer::new(PeerSettings {
            ping_period_ns: 100 * MS,
            timeout_ns: 500 * MS,
            clock_window: 8,
        })
    }

    #[test]
    fn pings_keep_their_schedule_and_a_stall_sends_one() {
        let mut p = peer();
        assert_eq!(p.ping_due(0), Some((1, 0)));
        assert_eq!(p.ping_due(50 * MS), None);
        assert_eq!(p.ping_due(103 * MS), Some((2, 103 * MS)));
        // Due at 200 ms although this one came 3 ms late.
        assert_eq!(p.ping_due(200 * MS).map(|(s, _)| s), Some(3));
        // A stall of a second: one ping, and the schedule goes on from now.
        assert_eq!(p.ping_due(1200 * MS).map(|(s, _)| s), Some(4));
        assert_eq!(p.ping_due(1200 * MS + 1), None);
        assert_eq!(p.pings_sent(), 4);
    }

    #[test]
    fn the_link_goes_up_is_lost_and_comes_back() {
        let mut p = peer();
        let offset = 7 * MS;
        let answer = |p: &mut Peer, now: u64| {
            let (seq, t0) = p.ping_due(now).unwrap();
            let t1 = t0 + MS + offset;
            p.on_pong(seq, t0, t1, t1, now + 2 * MS).unwrap()
        };
        assert_eq!(answer(&mut p, 0), Some(LinkEvent::Up));
        assert_eq!(answer(&mut p, 100 * MS), None);
        assert!(p.is_up());
        assert_eq!(p.clock().unwrap().offset_ns(), offset as i64);
        assert_eq!(
            p.check(500 * MS),
            None,
            "400 ms of silence is within the timeout"
        );
        assert_eq!(p.check(700 * MS), Some(LinkEvent::Lost));
        assert_eq!(p.check(800 * MS), None, "lost once");
        assert!(
            p.clock().is_some(),
            "the clock is kept: the same peer may come back"
        );
        assert_eq!(answer(&mut p, 900 * MS), Some(LinkEvent::Reconnected));
        assert_eq!((p.losses(), p.reconnects(), p.pongs()), (1, 1, 3));
        p.peer_restarted();
        assert!(p.clock().is_none());
    }

    #[test]
    fn answers_to_no_ping_or_with_a_wrong_echo_are_refused() {
        let mut p = peer();
        let (seq, t0) = p.ping_due(0).unwrap();
        assert!(matches!(
            p.on_pong(seq + 5, t0, 1, 1, 2),
            Err(PongError::Unknown { .. })
        ));
        assert!(matches!(
            p.on_pong(seq, t0 + 1, 1, 1, 2),
            Err(PongError::Echo { .. })
        ));
        assert!(matches!(
            p.on_pong(seq, t0, 5, 1, 2),
            Err(PongError::RoundTrip(_))
        ));
        assert!(!p.is_up());
        assert_eq!(p.on_pong(seq, t0, 1, 1, 2).unwrap(), Some(LinkEvent::Up));
        // The same answer twice: the ping is no longer in flight.
        assert!(matches!(
            p.on_pong(seq, t0, 1, 1, 2),
            Err(PongError::Unknown { .. })
        ));
    }
}
