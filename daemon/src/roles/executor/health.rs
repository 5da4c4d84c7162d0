//! The executor's health sample: the core's counters and clamps, and the shell's own.

use eatr_executor::core::ExecutorCore;
use eatr_executor::safety::ClampKind;
use eatr_shm_schema::{Mode, RoleState};

use crate::runtime::RoleHealth;

/// Counter names, built once: `clamps_<kind>` and `clamp_<kind>.<joint>`.
pub(super) struct ClampNames {
    total: Vec<String>,
    per_joint: Vec<Vec<String>>,
}

impl ClampNames {
    pub(super) fn new(config: &eatr_rt_config::Config) -> Self {
        Self {
            total: ClampKind::ALL
                .iter()
                .map(|k| format!("clamps_{}", k.short()))
                .collect(),
            per_joint: ClampKind::ALL
                .iter()
                .map(|k| {
                    config
                        .robot
                        .joints
                        .iter()
                        .map(|j| format!("clamp_{}.{}", k.short(), j.name))
                        .collect()
                })
                .collect(),
        }
    }
}

/// What the shell knows beyond the core.
pub(super) struct Extra {
    pub tick: u64,
    pub mode: Mode,
    pub epoch: u32,
    pub depth_ticks: u32,
    pub send_failures: u64,
    pub control_requests: u64,
    pub instruction_id: u32,
    pub log_records_dropped: u64,
}

/// Fills the executor's fields and counters; its state (ok while starting or running).
pub(super) fn report(
    h: &mut RoleHealth,
    core: &ExecutorCore,
    names: &ClampNames,
    x: &Extra,
) -> RoleState {
    let counters = core.counters();
    let clamps = core.clamps();
    h.mode = x.mode.into();
    h.tick = x.tick;
    h.epoch = x.epoch;
    h.deadline_misses = counters.deadline_misses;
    h.push_counter("buffer_depth_ticks", u64::from(x.depth_ticks));
    h.push_counter("chunks_accepted", counters.chunks_accepted);
    h.push_counter("chunks_stale_epoch", counters.chunks_stale_epoch);
    h.push_counter("chunks_invalid", counters.chunks_invalid);
    h.push_counter("chunks_too_late", counters.chunks_too_late);
    h.push_counter("chunks_too_soon", counters.chunks_too_soon);
    h.push_counter("rows_skipped", counters.rows_skipped);
    h.push_counter("safety_trips", counters.safety_trips);
    h.push_counter("mode_changes", counters.mode_changes);
    h.push_counter("gap_reanchors", counters.gap_reanchors);
    h.push_counter("bridge_holds", counters.bridge_holds);
    h.push_counter("command_send_failures", x.send_failures);
    h.push_counter("control_requests", x.control_requests);
    h.push_counter("instruction_id", u64::from(x.instruction_id));
    h.push_counter("log_records_dropped", x.log_records_dropped);
    for (k, kind) in ClampKind::ALL.into_iter().enumerate() {
        h.push_counter(&names.total[k], clamps.total(kind));
    }
    // Per joint and kind, where a clamp happened.
    for (k, kind) in ClampKind::ALL.into_iter().enumerate() {
        for (j, name) in names.per_joint[k].iter().enumerate() {
            let n = clamps.count(j, kind);
            if n > 0 {
                h.push_counter(name, n);
            }
        }
    }
    match x.mode {
        Mode::Running | Mode::Starting => RoleState::Ok,
        _ => RoleState::Degraded,
    }
}
