//! The bridge's health: counter names built once, the cycle's timing statistics, the guard's
//! error log, and what goes into the health sample.

use eatr_drivers::can::{BridgeCycle, CanLayout};
use eatr_rt_config::Config;
use eatr_shm_schema::RoleState;

use crate::runtime::RoleHealth;
use crate::timing::LatencyStats;

/// How long the role reports itself degraded after a guard clamp, ns.
const GUARD_DEGRADED_NS: u64 = 10_000_000_000;

/// Counter names of one bus, built once.
struct BusNames {
    frames_tx: String,
    frames_rx: String,
    error_frames: String,
    decode_errors: String,
    reply_timeouts: String,
    load_permille: String,
    bus_state: String,
    recoveries: String,
    tx_queue_full: String,
}

impl BusNames {
    fn new(bus: &str) -> Self {
        let name = |what: &str| format!("{bus}.{what}");
        Self {
            frames_tx: name("frames_tx"),
            frames_rx: name("frames_rx"),
            error_frames: name("error_frames"),
            decode_errors: name("decode_errors"),
            reply_timeouts: name("reply_timeouts"),
            load_permille: name("load_permille"),
            bus_state: name("bus_state"),
            recoveries: name("recoveries"),
            tx_queue_full: name("tx_queue_full"),
        }
    }
}

/// Every counter name of the role that depends on the config.
pub(super) struct Names {
    buses: Vec<BusNames>,
    guard: Vec<String>,
}

impl Names {
    pub fn new(config: &Config, layout: &CanLayout) -> Self {
        Self {
            buses: layout
                .buses
                .iter()
                .map(|b| BusNames::new(&b.name))
                .collect(),
            guard: config
                .robot
                .joints
                .iter()
                .map(|j| format!("guard_clamp.{}", j.name))
                .collect(),
        }
    }
}

/// The cycle's timing and what the last state said.
#[derive(Default)]
pub(super) struct Stats {
    /// Read + transmit + wait for replies + publish.
    pub cycle_cost: LatencyStats,
    /// Encoding and sending every joint's frame.
    pub transmit_cost: LatencyStats,
    /// Reply frame received → state published.
    pub reply_latency: LatencyStats,
    pub published: u64,
    pub valid_mask: u64,
    pub all_valid: bool,
    /// Guard clamps seen and logged, and when the last one came (0 = never).
    guard_clamps_seen: u64,
    guard_clamps_logged: u64,
    last_guard_log_ns: u64,
    last_guard_clamp_ns: u64,
}

impl Stats {
    /// Logs, as an error and at most once a second, that the guard had to clamp: the
    /// executor sent a command outside its own limits.
    pub fn log_guard_clamps(&mut self, total: u64, now: u64) {
        if total > self.guard_clamps_seen {
            self.guard_clamps_seen = total;
            self.last_guard_clamp_ns = now;
        }
        if total > self.guard_clamps_logged && now - self.last_guard_log_ns >= 1_000_000_000 {
            tracing::error!(
                clamps = total,
                new = total - self.guard_clamps_logged,
                "proprio: command guard clamped executor targets (a step beyond the velocity \
                 limit or a target outside the position limits): the executor broke its \
                 invariant; see guard_clamp.<joint> in `eatrctl status --json`"
            );
            self.guard_clamps_logged = total;
            self.last_guard_log_ns = now;
        }
    }

    /// A guard clamp keeps the role degraded for a while: someone must look.
    fn recent_guard_clamp(&self, now: u64) -> bool {
        self.last_guard_clamp_ns != 0
            && now.saturating_sub(self.last_guard_clamp_ns) < GUARD_DEGRADED_NS
    }
}

/// Fills the bridge's counters into `h`; the role's state.
pub(super) fn report(
    h: &mut RoleHealth,
    cycle: &BridgeCycle,
    stats: &Stats,
    names: &Names,
    rx_overflow: u64,
) -> RoleState {
    let c = cycle.counters();
    let guard = cycle.guard();
    h.push_counter("states_published", stats.published);
    h.push_counter("commands_received", c.commands_received);
    h.push_counter("commands_wrong_dof", c.commands_wrong_dof);
    h.push_counter("hold_cycles", c.hold_cycles);
    h.push_counter("out_of_range_fields", c.out_of_range_fields);
    h.push_counter("non_finite_holds", c.non_finite_holds);
    h.push_counter("guard_clamps", guard.total_clamps());
    h.push_counter("guard_refused", guard.refused());
    for (j, name) in names.guard.iter().enumerate() {
        let n = guard.clamps(j);
        if n > 0 {
            h.push_counter(name, n);
        }
    }
    h.push_counter("rx_queue_overflow", rx_overflow);
    h.push_counter("valid_joints", u64::from(stats.valid_mask.count_ones()));
    h.push_counter(
        "cycle_cost_us_p50",
        stats.cycle_cost.quantile_us(0.5) as u64,
    );
    h.push_counter(
        "cycle_cost_us_p99",
        stats.cycle_cost.quantile_us(0.99) as u64,
    );
    h.push_counter(
        "transmit_us_p50",
        stats.transmit_cost.quantile_us(0.5) as u64,
    );
    h.push_counter(
        "transmit_us_p99",
        stats.transmit_cost.quantile_us(0.99) as u64,
    );
    h.push_counter(
        "reply_latency_us_p50",
        stats.reply_latency.quantile_us(0.5) as u64,
    );
    h.push_counter(
        "reply_latency_us_p99",
        stats.reply_latency.quantile_us(0.99) as u64,
    );
    for (monitor, names) in cycle.monitors().iter().zip(&names.buses) {
        let c = &monitor.counters;
        h.push_counter(&names.frames_tx, c.frames_tx);
        h.push_counter(&names.frames_rx, c.frames_rx);
        h.push_counter(&names.error_frames, c.error_frames);
        h.push_counter(&names.decode_errors, c.decode_errors);
        h.push_counter(&names.reply_timeouts, c.reply_timeouts);
        h.push_counter(&names.load_permille, u64::from(c.load_permille));
        h.push_counter(&names.bus_state, u64::from(c.bus_state));
        h.push_counter(&names.recoveries, monitor.recoveries);
        h.push_counter(&names.tx_queue_full, monitor.tx_queue_full);
    }
    if stats.all_valid && !stats.recent_guard_clamp(eatr_shm_schema::ipc::monotonic_ns()) {
        RoleState::Ok
    } else {
        RoleState::Degraded
    }
}
