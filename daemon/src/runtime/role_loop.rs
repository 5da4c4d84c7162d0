//! The one loop every role runs: the schedule, overruns, jitter, health, the watchdog and
//! the stop signal belong here; a role only says what happens in each phase of a cycle.
//!
//! Each cycle, in this order (ros2_control's read → update → write, copper-rs's process):
//! 1. wait for the cycle: the absolute periodic schedule ([`Pace::Periodic`]; a late wake-up
//!    counts an overrun and the periods missed, which are skipped) or the role's own input
//!    ([`Pace::Driven`]: a device frame, a recording's next stamp), with a bound so health
//!    and the watchdog go on while nothing comes;
//! 2. [`Role::read`] the inputs;
//! 3. [`Role::update`] the decisions (pure logic, unit-tested without processes);
//! 4. [`Role::write`] the outputs, counting the main output through [`Outputs`];
//! 5. when due, [`Role::report`] into the health sample, with the loop's timing filled in.
//!
//! Only this loop pets the systemd watchdog: a role whose loop stops iterating is restarted.
//!
//! ```
//! use eatr_daemon::runtime::{Cycle, Outputs, Pace, Role};
//! use eatr_shm_schema::health::TaskHealth;
//! use eatr_shm_schema::RoleState;
//! /// Counts to three, once per cycle.
//! struct Counter { n: u32 }
//! impl Role for Counter {
//!     type Health = TaskHealth;
//!     fn name(&self) -> &'static str { "counter" }
//!     fn update(&mut self, _cycle: &Cycle) { self.n += 1; }
//!     fn write(&mut self, cycle: &Cycle, out: &mut Outputs) { out.sent(cycle.now_ns); }
//!     fn report(&self, health: &mut TaskHealth) -> RoleState {
//!         health.counters.subtask = u64::from(self.n);
//!         RoleState::Ok
//!     }
//!     fn done(&self) -> bool { self.n == 3 }
//! }
//! let mut role = Counter { n: 0 };
//! let mut out = Outputs::default();
//! let mut pace = Pace::Periodic { rate_hz: 1000.0 }.start();
//! while !role.done() {
//!     let cycle = pace.wait(&mut role, &eatr_daemon::runtime::StopFlag::never());
//!     eatr_daemon::runtime::run_cycle(&mut role, &cycle, &mut out).unwrap();
//! }
//! assert_eq!(out.count(), 3);
//! ```

use std::time::Duration;

use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::RoleState;

use super::context::{RoleContext, RoleError, StopFlag};
use super::health::fill_loop_timing;
use crate::timing::{LatencyStats, PeriodicTimer};
use eatr_shm_schema::RoleHealthPayload;

/// What starts a cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// An absolute periodic schedule at this rate.
    Periodic { rate_hz: f64 },
    /// The role's [`Role::wait`] blocks until its input is there, at most `max_wait`.
    Driven { max_wait: Duration },
}

/// One cycle as the role sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cycle {
    /// Index of the period this cycle serves (periodic), or of the cycle (driven).
    pub index: u64,
    /// When the cycle was due, ns (`CLOCK_MONOTONIC`); the wake time for driven cycles.
    pub scheduled_ns: u64,
    /// When the role's work began, ns.
    pub now_ns: u64,
    /// Periods skipped before this one because the previous cycle overran (periodic).
    pub missed: u64,
    /// A driven cycle whose wait ended without input.
    pub idle: bool,
}

/// The main outputs a cycle sent (their count and last time go into health).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Outputs {
    count: u64,
    last_ns: u64,
    pending: u64,
}

impl Outputs {
    /// One main output sent at `t_ns`.
    pub fn sent(&mut self, t_ns: u64) {
        self.count += 1;
        self.pending += 1;
        self.last_ns = t_ns;
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    fn take_pending(&mut self) -> (u64, u64) {
        let pending = std::mem::take(&mut self.pending);
        (pending, self.last_ns)
    }
}

/// A role: what it does in each phase of a cycle.
pub trait Role {
    /// The role's typed health sample (`eatr_shm_schema::health`).
    type Health: RoleHealthPayload;

    /// The role's name in logs (`executor`, `proprio`, ...).
    fn name(&self) -> &'static str;

    /// A [`Pace::Driven`] role blocks here until its input is there or `until_ns` has
    /// passed; `true` when input came. Periodic roles never get this call.
    fn wait(&mut self, until_ns: u64, stop: &StopFlag) -> bool {
        let _ = stop;
        crate::timing::sleep_until_ns(until_ns);
        false
    }

    /// Takes this cycle's inputs.
    fn read(&mut self, cycle: &Cycle) -> Result<(), RoleError> {
        let _ = cycle;
        Ok(())
    }

    /// Decides, from what was read: the role's logic.
    fn update(&mut self, cycle: &Cycle) {
        let _ = cycle;
    }

    /// Sends this cycle's outputs; counts the main one through `out`.
    fn write(&mut self, cycle: &Cycle, out: &mut Outputs) {
        let _ = (cycle, out);
    }

    /// Fills the role's fields of its health sample and says how the role is.
    fn report(&self, health: &mut Self::Health) -> RoleState;

    /// A periodic cycle came late: `cycle.missed` periods were skipped, `overruns` so far
    /// (called at most once per 5 s). The default logs a warning through `tracing`, which may
    /// block on stderr: a real-time role queues the record for its log thread instead.
    fn overrun(&mut self, cycle: &Cycle, overruns: u64) {
        let role = self.name();
        tracing::warn!(
            role,
            cycle = cycle.index,
            missed = cycle.missed,
            overruns,
            "{role}: late wake-up: {} period(s) skipped",
            cycle.missed
        );
    }

    /// The role wants to stop by itself (a finished replay that does not loop, a test).
    fn done(&self) -> bool {
        false
    }

    /// After the last cycle, before the final health sample: leave the hardware safe.
    fn stop(&mut self) {}
}

/// The running pace of a loop.
pub enum Paced {
    Periodic(PeriodicTimer),
    Driven { max_wait_ns: u64, cycle: u64 },
}

impl Pace {
    /// Starts the pace now (the first periodic wake-up is one period from now).
    pub fn start(self) -> Paced {
        match self {
            Pace::Periodic { rate_hz } => Paced::Periodic(PeriodicTimer::new(rate_hz)),
            Pace::Driven { max_wait } => Paced::Driven {
                max_wait_ns: max_wait.as_nanos() as u64,
                cycle: 0,
            },
        }
    }
}

impl Paced {
    /// Waits for the next cycle.
    pub fn wait<R: Role + ?Sized>(&mut self, role: &mut R, stop: &StopFlag) -> Cycle {
        match self {
            Paced::Periodic(timer) => {
                let wake = timer.wait();
                Cycle {
                    index: wake.cycle,
                    scheduled_ns: wake.scheduled_ns,
                    now_ns: monotonic_ns(),
                    missed: wake.missed,
                    idle: false,
                }
            }
            Paced::Driven { max_wait_ns, cycle } => {
                let start = monotonic_ns();
                let came = role.wait(start + *max_wait_ns, stop);
                *cycle += 1;
                let now = monotonic_ns();
                Cycle {
                    index: *cycle - 1,
                    scheduled_ns: now,
                    now_ns: now,
                    missed: 0,
                    idle: !came,
                }
            }
        }
    }

    /// Marks the cycle's work done (overrun accounting of a periodic pace).
    pub fn finished(&mut self) {
        if let Paced::Periodic(timer) = self {
            timer.finished();
        }
    }

    /// Lateness of the last wake-up, ns (0 for driven cycles).
    fn lateness_ns(&self, cycle: &Cycle) -> u64 {
        match self {
            Paced::Periodic(_) => cycle.now_ns.saturating_sub(cycle.scheduled_ns),
            Paced::Driven { .. } => 0,
        }
    }

    fn overruns(&self) -> (u64, u64) {
        match self {
            Paced::Periodic(timer) => {
                (timer.schedule().overruns(), timer.schedule().missed_total())
            }
            Paced::Driven { .. } => (0, 0),
        }
    }
}

/// Runs read → update → write of one cycle.
pub fn run_cycle<R: Role + ?Sized>(
    role: &mut R,
    cycle: &Cycle,
    out: &mut Outputs,
) -> Result<(), RoleError> {
    role.read(cycle)?;
    role.update(cycle);
    role.write(cycle, out);
    Ok(())
}

/// Warnings about late wake-ups are throttled to one per this many ns.
const OVERRUN_WARNING_INTERVAL_NS: u64 = 5_000_000_000;

/// Runs `role` at `pace` until the stop signal (or the role is done), publishing its health.
/// The context's real-time settings must already be applied on this thread (roles apply them
/// after opening their devices, before starting helper threads that inherit them).
pub fn run<R: Role>(ctx: &RoleContext, pace: Pace, role: &mut R) -> Result<(), RoleError> {
    let mut health = ctx.health::<R::Health>()?;
    let mut paced = pace.start();
    let mut lateness = LatencyStats::default();
    let mut outputs = Outputs::default();
    let mut last_overrun_warning_ns = 0u64;
    let result = loop {
        if ctx.stop.is_raised() || role.done() {
            break Ok(());
        }
        let cycle = paced.wait(role, &ctx.stop);
        lateness.record_ns(paced.lateness_ns(&cycle));
        health.loop_iteration();
        if cycle.missed > 0
            && cycle.now_ns.saturating_sub(last_overrun_warning_ns) > OVERRUN_WARNING_INTERVAL_NS
        {
            last_overrun_warning_ns = cycle.now_ns;
            role.overrun(&cycle, paced.overruns().0);
        }
        if let Err(e) = run_cycle(role, &cycle, &mut outputs) {
            break Err(e);
        }
        let (sent, last_ns) = outputs.take_pending();
        for _ in 0..sent {
            health.output(last_ns);
        }
        paced.finished();
        let (overruns, missed) = paced.overruns();
        health.maybe_publish(monotonic_ns(), |h| {
            fill_loop_timing(h.common_mut(), overruns, missed, &lateness);
            role.report(h)
        });
    };
    role.stop();
    health.publish_stopping();
    result
}
