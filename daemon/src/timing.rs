//! Absolute-time periodic scheduling with ros2_control overrun semantics, and latency
//! statistics.
//!
//! A [`PeriodicTimer`] wakes at `start + k * period` with `clock_nanosleep(TIMER_ABSTIME)` on
//! `CLOCK_MONOTONIC`, so errors never accumulate. When a wake-up comes after the next deadline
//! has already passed, the timer counts one overrun and the whole periods that were missed,
//! and skips them: the loop resumes on the schedule instead of running a burst of late cycles.

use eatr_shm_schema::ipc::monotonic_ns;
use hdrhistogram::Histogram;

/// Sleeps until `deadline_ns` (`CLOCK_MONOTONIC`), resuming after signals.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// One wake-up of a [`PeriodicTimer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wakeup {
    /// Index of the period this wake-up serves.
    pub cycle: u64,
    /// When the wake-up was scheduled, ns.
    pub scheduled_ns: u64,
    /// How late it came, ns.
    pub lateness_ns: u64,
    /// Periods skipped before this one because the previous cycle overran.
    pub missed: u64,
}

/// The schedule arithmetic of a periodic loop, free of clocks so it can be tested.
#[derive(Debug, Clone)]
pub struct PeriodicSchedule {
    period_ns: u64,
    next_ns: u64,
    cycle: u64,
    pending_missed: u64,
    overruns: u64,
    missed_total: u64,
}

impl PeriodicSchedule {
    pub fn new(start_ns: u64, period_ns: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            next_ns: start_ns,
            cycle: 0,
            pending_missed: 0,
            overruns: 0,
            missed_total: 0,
        }
    }

    /// The time to sleep until.
    pub fn next_ns(&self) -> u64 {
        self.next_ns
    }

    /// Called after waking at `now_ns`: the wake-up served, and the schedule advanced past
    /// `now_ns` (skipping and counting missed periods).
    pub fn woke(&mut self, now_ns: u64) -> Wakeup {
        let wake = Wakeup {
            cycle: self.cycle,
            scheduled_ns: self.next_ns,
            lateness_ns: now_ns.saturating_sub(self.next_ns),
            missed: self.pending_missed,
        };
        self.pending_missed = 0;
        self.next_ns += self.period_ns;
        self.cycle += 1;
        wake
    }

    /// Called when the cycle's work is done at `now_ns`: if the next deadline has already
    /// passed, counts one overrun and skips the periods that were missed.
    pub fn finished(&mut self, now_ns: u64) {
        if now_ns > self.next_ns {
            let missed = (now_ns - self.next_ns) / self.period_ns + 1;
            self.overruns += 1;
            self.missed_total += missed;
            self.pending_missed = missed;
            self.next_ns += missed * self.period_ns;
            self.cycle += missed;
        }
    }

    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    pub fn missed_total(&self) -> u64 {
        self.missed_total
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }
}

/// A [`PeriodicSchedule`] on the real clock.
#[derive(Debug, Clone)]
pub struct PeriodicTimer {
    schedule: PeriodicSchedule,
}

impl PeriodicTimer {
    /// First wake-up one period from now.
    pub fn new(rate_hz: f64) -> Self {
        let period_ns = (1e9 / rate_hz).round() as u64;
        Self {
            schedule: PeriodicSchedule::new(monotonic_ns() + period_ns, period_ns),
        }
    }

    /// Sleeps until the next period and returns the wake-up.
    pub fn wait(&mut self) -> Wakeup {
        sleep_until_ns(self.schedule.next_ns());
        self.schedule.woke(monotonic_ns())
    }

    /// Marks the end of the cycle's work (overrun accounting).
    pub fn finished(&mut self) {
        self.schedule.finished(monotonic_ns());
    }

    pub fn schedule(&self) -> &PeriodicSchedule {
        &self.schedule
    }
}

/// A latency distribution in microseconds (1 µs .. 60 s, 3 significant digits).
#[derive(Debug, Clone)]
pub struct LatencyStats {
    histogram: Histogram<u64>,
}

impl Default for LatencyStats {
    fn default() -> Self {
        Self {
            histogram: Histogram::new_with_bounds(1, 60_000_000, 3).expect("valid bounds"),
        }
    }
}

impl LatencyStats {
    pub fn record_ns(&mut self, ns: u64) {
        self.histogram.saturating_record((ns / 1000).max(1));
    }

    /// The `q`-quantile (0..=1), in µs; 0 when empty.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.histogram.is_empty() {
            0.0
        } else {
            self.histogram.value_at_quantile(q) as f64
        }
    }

    pub fn max_us(&self) -> f64 {
        self.histogram.max() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn on_time_cycles_keep_the_absolute_schedule() {
        let mut s = PeriodicSchedule::new(1_000, 100);
        for k in 0..5u64 {
            let w = s.woke(1_000 + k * 100 + 7);
            assert_eq!(w.scheduled_ns, 1_000 + k * 100);
            assert_eq!(w.lateness_ns, 7);
            s.finished(1_000 + k * 100 + 20);
        }
        assert_eq!(s.overruns(), 0);
        assert_eq!(s.next_ns(), 1_500);
    }

    #[test]
    fn an_overrun_skips_and_counts_the_missed_periods() {
        let mut s = PeriodicSchedule::new(0, 100);
        s.woke(0);
        // The work of cycle 0 ends at 350: deadlines 100, 200, 300 have passed.
        s.finished(350);
        assert_eq!(s.overruns(), 1);
        assert_eq!(s.missed_total(), 3);
        assert_eq!(s.next_ns(), 400);
        let w = s.woke(400);
        assert_eq!(w.cycle, 4);
        assert_eq!(w.missed, 3);
        s.finished(410);
        assert_eq!(s.woke(500).missed, 0);
    }

    #[test]
    fn latency_quantiles() {
        let mut stats = LatencyStats::default();
        for us in 1..=100u64 {
            stats.record_ns(us * 1000);
        }
        assert_eq!(stats.quantile_us(0.5), 50.0);
        assert_eq!(stats.quantile_us(0.99), 99.0);
        assert_eq!(stats.max_us(), 100.0);
    }
}
