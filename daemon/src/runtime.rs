//! What every role does at start and end: load the config, set up logging, signals,
//! real-time settings and its iceoryx2 node; and the health sample every role publishes.

use eatr_rt_config::{Config, ConfigError};
use eatr_shm_schema::ipc::{
    monotonic_ns, ConnectError, Ipc, IpcOptions, NodeCreateError, Publisher,
};
use eatr_shm_schema::services::{health_service_name, HEALTH_QOS};
use eatr_shm_schema::{HealthReport, Role, RoleState};

use crate::timing::{LatencyStats, Schedule};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Why a role could not run.
#[derive(Debug, thiserror::Error)]
pub enum RoleError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Node(#[from] NodeCreateError),
    #[error(transparent)]
    Connect(#[from] ConnectError),
    #[error("{0}")]
    Setup(String),
}

/// Loads the config (built-in default without a path) and applies `--sim`.
pub fn load_config(path: Option<&Path>, sim: bool) -> Result<Config, ConfigError> {
    let mut config = Config::load(path)?;
    if sim {
        config.use_simulation();
    }
    Ok(config)
}

/// Logging to stderr (journald picks it up under systemd); `EATR_LOG` filters
/// (default `info`). iceoryx2's own logger is limited to warnings.
pub fn init_logging(role: &str) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("EATR_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Warn);
    tracing::debug!(role, "logging ready");
}

/// Set by SIGINT or SIGTERM: every loop checks it once per cycle and returns cleanly, so
/// iceoryx2 resources are released by their destructors.
#[derive(Debug, Clone)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// A flag raised by SIGINT and SIGTERM.
    pub fn from_signals() -> Result<Self, RoleError> {
        let flag = Arc::new(AtomicBool::new(false));
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(signal, Arc::clone(&flag))
                .map_err(|e| RoleError::Setup(format!("cannot install signal handler: {e}")))?;
        }
        Ok(Self(flag))
    }

    /// Asks every loop holding this flag to stop (a failed start of a sibling thread).
    pub fn raise(&self) {
        self.0.store(true, Ordering::Relaxed);
    }

    pub fn is_raised(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// The IPC options of a config.
pub fn ipc_options(config: &Config) -> IpcOptions {
    IpcOptions::new(&config.ipc.service_prefix, &config.ipc.iceoryx2_prefix)
}

/// Everything a role needs.
pub struct RoleContext {
    pub role: Role,
    pub config: Config,
    pub ipc: Ipc,
    pub stop: StopFlag,
}

impl RoleContext {
    /// Creates the role's node. Real-time settings are applied by the role on the thread that
    /// runs its loop ([`RoleContext::apply_rt`]).
    pub fn new(role: Role, config: Config, stop: StopFlag) -> Result<Self, RoleError> {
        let ipc = Ipc::new(&ipc_options(&config), role)?;
        Ok(Self {
            role,
            config,
            ipc,
            stop,
        })
    }

    /// Applies the config's real-time settings of this role to the calling thread.
    pub fn apply_rt(&self) {
        let settings = self
            .config
            .rt
            .roles()
            .into_iter()
            .find(|(name, _)| *name == self.role.as_str())
            .map(|(_, s)| s.clone())
            .unwrap_or_default();
        let report = eatr_rt_config::rt::setup_current_thread(self.role.as_str(), &settings);
        tracing::info!(
            memory_locked = report.memory_locked,
            fifo_priority = ?report.fifo_priority,
            cpus = ?report.cpus,
            "real-time setup"
        );
    }

    /// The health publisher of this role.
    pub fn health(&self) -> Result<HealthReporter, RoleError> {
        HealthReporter::new(self)
    }
}

/// Publishes the role's [`HealthReport`] every `ipc.health_period_ms`, with the output rate
/// measured over the last period.
pub struct HealthReporter {
    publisher: Publisher<HealthReport>,
    role: Role,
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

impl HealthReporter {
    fn new(ctx: &RoleContext) -> Result<Self, RoleError> {
        Self::for_role(&ctx.ipc, &ctx.config, ctx.role)
    }

    /// The reporter of `role` on `ipc` (the supervisor reports without a [`RoleContext`]).
    pub fn for_role(ipc: &Ipc, config: &Config, role: Role) -> Result<Self, RoleError> {
        let service = health_service_name(&config.ipc.service_prefix, role);
        let publisher = ipc.publisher_on::<HealthReport>(&service, HEALTH_QOS)?;
        let now = monotonic_ns();
        Ok(Self {
            publisher,
            role,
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
    pub fn maybe_publish(
        &mut self,
        now_ns: u64,
        state: RoleState,
        fill: impl FnOnce(&mut HealthReport),
    ) -> bool {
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
        let (role, pid, started, loops, outputs, last, rate) = (
            self.role,
            self.pid,
            self.started_ns,
            self.loop_count,
            self.output_count,
            self.last_output_ns,
            self.rate_hz,
        );
        let sent = self.publisher.send_with(now_ns, |h| {
            h.role = role.into();
            h.pid = pid;
            h.state = state.into();
            h.started_t_ns = started;
            h.loop_count = loops;
            h.output_count = outputs;
            h.last_output_t_ns = last;
            h.output_rate_hz = rate;
            fill(h);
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
        self.maybe_publish(monotonic_ns(), RoleState::Stopping, |_| {});
    }
}

/// Fills the loop-timing fields of a health report: overruns and missed periods of the
/// loop's schedule, and the percentiles of its wake-up lateness.
pub fn report_loop_timing(h: &mut HealthReport, schedule: &Schedule, lateness: &LatencyStats) {
    h.overruns = schedule.overruns();
    h.missed_ticks = schedule.missed_total();
    h.jitter_us_p50 = lateness.quantile_us(0.5) as f32;
    h.jitter_us_p99 = lateness.quantile_us(0.99) as f32;
    h.jitter_us_p999 = lateness.quantile_us(0.999) as f32;
    h.jitter_us_max = lateness.max_us() as f32;
}

/// Fills the main-output latency fields of a health report, in ms.
pub fn report_latency(h: &mut HealthReport, latency: &LatencyStats) {
    h.latency_ms_p50 = (latency.quantile_us(0.5) / 1000.0) as f32;
    h.latency_ms_p99 = (latency.quantile_us(0.99) / 1000.0) as f32;
}
