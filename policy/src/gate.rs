//! The observation gate: whether the inputs the policy role holds make an observation the
//! policy may act on, and which executor tick it stands for.
//!
//! An observation needs the executor's state (its tick and epoch: a chunk is indexed by
//! ticks), a proprioceptive state younger than `state_timeout_ms`, a stereo frame younger than
//! `camera_timeout_ms`, and the two within `max_skew_ms` of each other. The tick is the
//! executor's last published tick plus the whole periods elapsed since it was published
//! (DESIGN §3: the policy stamps the executor tick at assembly time, never an estimate from
//! latency).
//!
//! ```
//! use eatr_policy::gate::{ExecutorStamp, GateLimits, ObservationGate, Refusal};
//! let gate = ObservationGate::new(GateLimits { camera_timeout_ms: 200.0, state_timeout_ms: 50.0, max_skew_ms: 100.0 });
//! let executor = ExecutorStamp { tick: 40, t_ns: 1_000_000_000, tick_period_ns: 100_000_000, epoch: 3 };
//! let ok = gate.check(1_250_000_000, Some(executor), Some(1_240_000_000), Some(1_200_000_000));
//! assert_eq!(ok.map(|o| (o.obs_tick, o.epoch)), Ok((42, 3)));
//! let stale = gate.check(1_250_000_000, Some(executor), Some(1_100_000_000), Some(1_200_000_000));
//! assert_eq!(stale, Err(Refusal::StaleState));
//! ```

/// Freshness limits of the inputs (`[policy]` of the config).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateLimits {
    pub camera_timeout_ms: f64,
    pub state_timeout_ms: f64,
    pub max_skew_ms: f64,
}

impl GateLimits {
    pub fn from_config(config: &eatr_rt_config::Config) -> Self {
        Self {
            camera_timeout_ms: config.policy.camera_timeout_ms,
            state_timeout_ms: config.policy.state_timeout_ms,
            max_skew_ms: config.policy.max_skew_ms,
        }
    }
}

/// What the executor last published of its clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExecutorStamp {
    pub tick: u64,
    /// When that state was published, ns.
    pub t_ns: u64,
    pub tick_period_ns: u64,
    pub epoch: u32,
}

/// Why an observation was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    NoExecutor,
    NoState,
    NoFrame,
    StaleState,
    StaleFrame,
    Skew,
}

impl Refusal {
    pub const ALL: [Refusal; 6] = [
        Refusal::NoExecutor,
        Refusal::NoState,
        Refusal::NoFrame,
        Refusal::StaleState,
        Refusal::StaleFrame,
        Refusal::Skew,
    ];

    /// The health counter of this refusal.
    pub fn counter(self) -> &'static str {
        match self {
            Refusal::NoExecutor => "refused_no_executor_state",
            Refusal::NoState => "refused_no_state",
            Refusal::NoFrame => "refused_no_frame",
            Refusal::StaleState => "refused_stale_state",
            Refusal::StaleFrame => "refused_stale_frame",
            Refusal::Skew => "refused_frame_state_skew",
        }
    }
}

/// An accepted observation's place on the executor's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObservationStamp {
    /// The executor tick now: row k of the chunk targets `obs_tick + k`.
    pub obs_tick: u64,
    pub epoch: u32,
}

/// The gate, with its limits in ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObservationGate {
    camera_timeout_ns: u64,
    state_timeout_ns: u64,
    max_skew_ns: u64,
}

impl ObservationGate {
    pub fn new(limits: GateLimits) -> Self {
        let ns = |ms: f64| (ms * 1e6) as u64;
        Self {
            camera_timeout_ns: ns(limits.camera_timeout_ms),
            state_timeout_ns: ns(limits.state_timeout_ms),
            max_skew_ns: ns(limits.max_skew_ms),
        }
    }

    /// Whether a state stamped `state_t_ns` is fresh at `now_ns` (the network's history takes
    /// only fresh states).
    pub fn state_fresh(&self, now_ns: u64, state_t_ns: u64) -> bool {
        now_ns.saturating_sub(state_t_ns) <= self.state_timeout_ns
    }

    /// Checks the inputs held at `now_ns`: the executor's last state, the proprioceptive
    /// state's and the stereo frame's stamps.
    pub fn check(
        &self,
        now_ns: u64,
        executor: Option<ExecutorStamp>,
        state_t_ns: Option<u64>,
        frame_t_ns: Option<u64>,
    ) -> Result<ObservationStamp, Refusal> {
        let executor = executor.ok_or(Refusal::NoExecutor)?;
        let state_t = state_t_ns.ok_or(Refusal::NoState)?;
        let frame_t = frame_t_ns.ok_or(Refusal::NoFrame)?;
        if !self.state_fresh(now_ns, state_t) {
            return Err(Refusal::StaleState);
        }
        if now_ns.saturating_sub(frame_t) > self.camera_timeout_ns {
            return Err(Refusal::StaleFrame);
        }
        if state_t.abs_diff(frame_t) > self.max_skew_ns {
            return Err(Refusal::Skew);
        }
        let elapsed_ticks = now_ns.saturating_sub(executor.t_ns) / executor.tick_period_ns.max(1);
        Ok(ObservationStamp {
            obs_tick: executor.tick + elapsed_ticks,
            epoch: executor.epoch,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn gate() -> ObservationGate {
        ObservationGate::new(GateLimits {
            camera_timeout_ms: 200.0,
            state_timeout_ms: 50.0,
            max_skew_ms: 100.0,
        })
    }

    fn executor(tick: u64, t_ns: u64) -> Option<ExecutorStamp> {
        Some(ExecutorStamp {
            tick,
            t_ns,
            tick_period_ns: 100 * MS,
            epoch: 7,
        })
    }

    #[test]
    fn each_missing_input_is_named() {
        let g = gate();
        let now = 1000 * MS;
        assert_eq!(
            g.check(now, None, Some(now), Some(now)),
            Err(Refusal::NoExecutor)
        );
        assert_eq!(
            g.check(now, executor(1, now), None, Some(now)),
            Err(Refusal::NoState)
        );
        assert_eq!(
            g.check(now, executor(1, now), Some(now), None),
            Err(Refusal::NoFrame)
        );
    }

    #[test]
    fn stale_inputs_and_skew_are_refused_at_their_limits() {
        let g = gate();
        let now = 1000 * MS;
        let e = executor(1, now);
        assert!(g.check(now, e, Some(now - 50 * MS), Some(now)).is_ok());
        assert_eq!(
            g.check(now, e, Some(now - 51 * MS), Some(now)),
            Err(Refusal::StaleState)
        );
        assert!(g.check(now, e, Some(now), Some(now - 100 * MS)).is_ok());
        assert_eq!(
            g.check(now, e, Some(now), Some(now - 201 * MS)),
            Err(Refusal::StaleFrame)
        );
        // Both fresh, but more than 100 ms apart: a frame from the future of the state.
        let g = ObservationGate::new(GateLimits {
            camera_timeout_ms: 500.0,
            state_timeout_ms: 500.0,
            max_skew_ms: 100.0,
        });
        assert_eq!(
            g.check(now, e, Some(now - 150 * MS), Some(now - 20 * MS)),
            Err(Refusal::Skew)
        );
    }

    #[test]
    fn the_tick_counts_whole_periods_since_the_executor_published() {
        let g = gate();
        let t = 5000 * MS;
        let at = |now: u64| g.check(now, executor(40, t), Some(now), Some(now)).unwrap();
        assert_eq!(at(t).obs_tick, 40);
        assert_eq!(at(t + 99 * MS).obs_tick, 40, "never rounded up");
        assert_eq!(at(t + 100 * MS).obs_tick, 41);
        assert_eq!(at(t + 350 * MS).obs_tick, 43);
        assert_eq!(at(t).epoch, 7);
        // A state published after `now` (clock read order) is tick + 0, not an underflow.
        assert_eq!(at(t - 5 * MS).obs_tick, 40);
    }
}
