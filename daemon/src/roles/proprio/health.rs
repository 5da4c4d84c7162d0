//! The bridge's health: the cycle's timing statistics, the guard's error log, and what goes
//! into the health sample.

use crate::timing::LatencyStats;
use eatr_drivers::can::BridgeCycle;
use eatr_shm_schema::health::{BusHealth, ProprioHealth};
use eatr_shm_schema::{RoleState, MAX_DOF};

/// How long the role reports itself degraded after a guard clamp, ns.
const GUARD_DEGRADED_NS: u64 = 10_000_000_000;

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
    h: &mut ProprioHealth,
    cycle: &BridgeCycle,
    stats: &Stats,
    rx_overflow: u64,
) -> RoleState {
    let c = cycle.counters();
    let guard = cycle.guard();
    h.counters.states_published = stats.published;
    h.counters.commands_received = c.commands_received;
    h.counters.commands_wrong_dof = c.commands_wrong_dof;
    h.counters.hold_cycles = c.hold_cycles;
    h.counters.estop_alarms = c.estop_alarms;
    h.counters.estop_hold_cycles = c.estop_hold_cycles;
    h.counters.out_of_range_fields = c.out_of_range_fields;
    h.counters.non_finite_holds = c.non_finite_holds;
    h.counters.guard_clamps = guard.total_clamps();
    h.counters.guard_refused = guard.refused();
    for j in 0..cycle.layout().dof.min(MAX_DOF) {
        h.counters.guard_clamps_by_joint[j] = guard.clamps(j);
    }
    h.counters.rx_queue_overflow = rx_overflow;
    h.counters.valid_joints = u64::from(stats.valid_mask.count_ones());
    h.counters.cycle_cost_us_p50 = stats.cycle_cost.quantile_us(0.5) as u64;
    h.counters.cycle_cost_us_p99 = stats.cycle_cost.quantile_us(0.99) as u64;
    h.counters.transmit_us_p50 = stats.transmit_cost.quantile_us(0.5) as u64;
    h.counters.transmit_us_p99 = stats.transmit_cost.quantile_us(0.99) as u64;
    h.counters.reply_latency_us_p50 = stats.reply_latency.quantile_us(0.5) as u64;
    h.counters.reply_latency_us_p99 = stats.reply_latency.quantile_us(0.99) as u64;
    for (bus, monitor) in h.counters.buses.iter_mut().zip(cycle.monitors()) {
        let c = &monitor.counters;
        *bus = BusHealth {
            frames_tx: c.frames_tx,
            frames_rx: c.frames_rx,
            error_frames: c.error_frames,
            decode_errors: c.decode_errors,
            reply_timeouts: c.reply_timeouts,
            load_permille: u64::from(c.load_permille),
            bus_state: u64::from(c.bus_state),
            recoveries: monitor.recoveries,
            tx_queue_full: monitor.tx_queue_full,
        };
    }
    if stats.all_valid && !stats.recent_guard_clamp(eatr_shm_schema::ipc::monotonic_ns()) {
        RoleState::Ok
    } else {
        RoleState::Degraded
    }
}
