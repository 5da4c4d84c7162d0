//! The health sample every role publishes on `<prefix>/health/<role>`, and the reporter that
//! publishes it every `ipc.health_period_ms` with the output rate measured over ~2 s.

use eatr_rt_config::Config;
use eatr_shm_schema::ipc::{monotonic_ns, Ipc, Publisher};
use eatr_shm_schema::services::{health_service_name, HEALTH_QOS};
use eatr_shm_schema::{HealthCommon, RoleHealthPayload, RoleState};

use super::context::{RoleContext, RoleError};
use crate::timing::{LatencyStats, PeriodicSchedule};

/// Publishes the role's typed health sample `H` every `ipc.health_period_ms`, with the
/// output rate measured over the last ~2 s.
pub struct HealthReporter<H: RoleHealthPayload> {
    publisher: Publisher<H>,
    pid: u32,
    started_ns: u64,
    period_ns: u64,
    next_due_ns: u64,
    loop_count: u64,
    output_count: u64,
    last_output_ns: u64,
    /// `(t_ns, output_count)` at the last reports, oldest first: the rate is measured over
    /// this window (about 2 s), so a 10 Hz output is not quantised by a 200 ms period.
    rate_window: std::collections::VecDeque<(u64, u64)>,
    rate_hz: f64,
    systemd: crate::watchdog::SystemdNotify,
}

/// Reports kept for the output-rate window.
const RATE_WINDOW_REPORTS: usize = 11;

impl<H: RoleHealthPayload> HealthReporter<H> {
    pub(super) fn new(ctx: &RoleContext) -> Result<Self, RoleError> {
        Self::on(&ctx.ipc, &ctx.config)
    }

    /// The reporter of `H`'s role on `ipc` (the supervisor reports without a [`RoleContext`]).
    pub fn on(ipc: &Ipc, config: &Config) -> Result<Self, RoleError> {
        let service = health_service_name(&config.ipc.service_prefix, H::ROLE);
        let publisher = ipc.publisher_on::<H>(&service, HEALTH_QOS)?;
        let now = monotonic_ns();
        Ok(Self {
            publisher,
            pid: std::process::id(),
            started_ns: now,
            period_ns: config.ipc.health_period_ms * 1_000_000,
            next_due_ns: now,
            loop_count: 0,
            output_count: 0,
            last_output_ns: 0,
            // The start is the first point of the window, so the first report has a rate.
            rate_window: {
                let mut window = std::collections::VecDeque::with_capacity(RATE_WINDOW_REPORTS + 1);
                window.push_back((now, 0));
                window
            },
            rate_hz: 0.0,
            systemd: crate::watchdog::SystemdNotify::from_env(),
        })
    }

    /// Counts one iteration of the main loop, and pets the systemd watchdog when one is due:
    /// only a loop that iterates keeps the role alive under `WatchdogSec`.
    pub fn loop_iteration(&mut self) {
        self.loop_count += 1;
        self.systemd.progress(monotonic_ns());
    }

    /// Counts one main output sent at `t_ns`.
    pub fn output(&mut self, t_ns: u64) {
        self.output_count += 1;
        self.last_output_ns = t_ns;
    }

    /// Publishes a report if one is due; `fill` adds the role's own fields and counters.
    /// Returns whether one was sent.
    pub fn maybe_publish(&mut self, now_ns: u64, fill: impl FnOnce(&mut H) -> RoleState) -> bool {
        if now_ns < self.next_due_ns {
            return false;
        }
        self.next_due_ns = now_ns + self.period_ns;
        self.rate_window.push_back((now_ns, self.output_count));
        if self.rate_window.len() > RATE_WINDOW_REPORTS {
            self.rate_window.pop_front();
        }
        if let (Some(&(t0, n0)), Some(&(t1, n1))) =
            (self.rate_window.front(), self.rate_window.back())
        {
            if t1 > t0 {
                self.rate_hz = (n1 - n0) as f64 / ((t1 - t0) as f64 / 1e9);
            }
        }
        let (pid, started, loops, outputs, last, rate) = (
            self.pid,
            self.started_ns,
            self.loop_count,
            self.output_count,
            self.last_output_ns,
            self.rate_hz,
        );
        let sent = self.publisher.send_with(now_ns, |h| {
            let c = h.common_mut();
            c.role = H::ROLE.into();
            c.pid = pid;
            c.started_t_ns = started;
            c.loop_count = loops;
            c.output_count = outputs;
            c.last_output_t_ns = last;
            c.output_rate_hz = rate;
            let state = fill(h);
            h.common_mut().state = state.into();
        });
        match sent {
            // The first health sample is the role's readiness, for the supervisor and systemd.
            Ok(_) => self.systemd.ready(),
            Err(e) => tracing::warn!("health: {e}"),
        }
        true
    }

    /// Publishes a final `Stopping` report now.
    pub fn publish_stopping(&mut self) {
        self.systemd.stopping();
        self.next_due_ns = 0;
        self.maybe_publish(monotonic_ns(), |_| RoleState::Stopping);
    }
}

/// Fills the loop-timing fields of a health report: overruns and missed periods of the
/// loop's schedule, and the percentiles of its wake-up lateness.
pub fn report_loop_timing(
    h: &mut HealthCommon,
    schedule: &PeriodicSchedule,
    lateness: &LatencyStats,
) {
    fill_loop_timing(h, schedule.overruns(), schedule.missed_total(), lateness);
}

/// Fills the loop-timing fields: `overruns` late wake-ups, `missed` periods skipped, and the
/// percentiles of the wake-up lateness.
pub fn fill_loop_timing(h: &mut HealthCommon, overruns: u64, missed: u64, lateness: &LatencyStats) {
    h.overruns = overruns;
    h.missed_ticks = missed;
    h.jitter_us_p50 = lateness.quantile_us(0.5) as f32;
    h.jitter_us_p99 = lateness.quantile_us(0.99) as f32;
    h.jitter_us_p999 = lateness.quantile_us(0.999) as f32;
    h.jitter_us_max = lateness.max_us() as f32;
}

/// Fills the main-output latency fields of a health report, in ms.
pub fn report_latency(h: &mut HealthCommon, latency: &LatencyStats) {
    h.latency_ms_p50 = (latency.quantile_us(0.5) / 1000.0) as f32;
    h.latency_ms_p99 = (latency.quantile_us(0.99) / 1000.0) as f32;
}
