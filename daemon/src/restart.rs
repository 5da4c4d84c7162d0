//! When the supervisor restarts a role that died: exponential backoff, and a budget of
//! restarts per sliding window after which it gives up (pure logic, tested without processes).
//!
//! ```
//! use eatr_daemon::restart::{Decision, RestartTracker};
//! use std::time::Duration;
//! let mut tracker = RestartTracker::new(Duration::from_millis(200), Duration::from_secs(5), 2, Duration::from_secs(60));
//! assert_eq!(tracker.on_exit(0), Decision::RestartAfter(Duration::from_millis(200)));
//! assert_eq!(tracker.on_exit(1_000_000_000), Decision::RestartAfter(Duration::from_millis(400)));
//! assert!(matches!(tracker.on_exit(2_000_000_000), Decision::GiveUp { .. }));
//! ```

use std::collections::VecDeque;
use std::time::Duration;

use eatr_rt_config::SupervisorConfig;

/// What to do about a role that died.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Start it again after this delay.
    RestartAfter(Duration),
    /// It died more than the budget allows: stop the system.
    GiveUp {
        restarts_in_window: u32,
        window: Duration,
    },
}

/// Restart history of one role.
#[derive(Debug, Clone)]
pub struct RestartTracker {
    backoff: Duration,
    backoff_max: Duration,
    max_restarts: u32,
    window: Duration,
    /// When each restart within the window was decided, ns.
    history: VecDeque<u64>,
    /// Restarts since the supervisor started.
    pub total_restarts: u64,
}

impl RestartTracker {
    pub fn new(
        backoff: Duration,
        backoff_max: Duration,
        max_restarts: u32,
        window: Duration,
    ) -> Self {
        Self {
            backoff,
            backoff_max,
            max_restarts,
            window,
            history: VecDeque::new(),
            total_restarts: 0,
        }
    }

    pub fn from_config(config: &SupervisorConfig) -> Self {
        Self::new(
            Duration::from_secs_f64(config.restart_backoff_ms / 1000.0),
            Duration::from_secs_f64(config.restart_backoff_max_ms / 1000.0),
            config.max_restarts,
            Duration::from_secs_f64(config.restart_window_s),
        )
    }

    /// The role died at `now_ns`: restart it after a delay that doubles with each restart
    /// still inside the window, or give up when the window already holds `max_restarts`.
    pub fn on_exit(&mut self, now_ns: u64) -> Decision {
        let window_ns = self.window.as_nanos() as u64;
        while self
            .history
            .front()
            .is_some_and(|&t| now_ns.saturating_sub(t) >= window_ns)
        {
            self.history.pop_front();
        }
        let recent = self.history.len() as u32;
        if recent >= self.max_restarts {
            return Decision::GiveUp {
                restarts_in_window: recent,
                window: self.window,
            };
        }
        self.history.push_back(now_ns);
        self.total_restarts += 1;
        let delay = self
            .backoff
            .saturating_mul(1u32 << recent.min(20))
            .min(self.backoff_max);
        Decision::RestartAfter(delay)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn tracker(max: u32) -> RestartTracker {
        RestartTracker::new(
            Duration::from_millis(200),
            Duration::from_millis(1000),
            max,
            Duration::from_secs(60),
        )
    }

    #[test]
    fn backoff_doubles_up_to_its_cap() {
        let mut t = tracker(10);
        let delays: Vec<Duration> = (0..5)
            .map(|i| match t.on_exit(i * S) {
                Decision::RestartAfter(d) => d,
                other => panic!("{other:?}"),
            })
            .collect();
        let ms: Vec<u128> = delays.iter().map(Duration::as_millis).collect();
        assert_eq!(ms, [200, 400, 800, 1000, 1000]);
        assert_eq!(t.total_restarts, 5);
    }

    #[test]
    fn the_budget_counts_restarts_in_a_sliding_window() {
        let mut t = tracker(3);
        for i in 0..3 {
            assert!(matches!(t.on_exit(i * S), Decision::RestartAfter(_)));
        }
        assert_eq!(
            t.on_exit(10 * S),
            Decision::GiveUp {
                restarts_in_window: 3,
                window: Duration::from_secs(60)
            }
        );
        // At 61 s the restarts of 0 s and 1 s have left the window, the one of 2 s has not:
        // the role may restart, with the backoff of one restart in the window.
        assert_eq!(
            t.on_exit(61 * S),
            Decision::RestartAfter(Duration::from_millis(400))
        );
        assert_eq!(
            t.on_exit(200 * S),
            Decision::RestartAfter(Duration::from_millis(200))
        );
    }

    #[test]
    fn zero_restarts_allowed_gives_up_at_once() {
        let mut t = tracker(0);
        assert!(matches!(t.on_exit(0), Decision::GiveUp { .. }));
    }
}
