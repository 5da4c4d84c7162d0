//! The executor's health sample: the core's counters and clamps, and the shell's own.

use eatr_executor::core::ExecutorCore;
use eatr_executor::safety::ClampKind;
use eatr_shm_schema::{Mode, RoleState, MAX_DOF};

use eatr_shm_schema::health::ExecutorHealth;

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
    h: &mut ExecutorHealth,
    core: &ExecutorCore,
    dof: usize,
    x: &Extra,
) -> RoleState {
    let counters = core.counters();
    let clamps = core.clamps();
    h.common.mode = x.mode.into();
    h.common.tick = x.tick;
    h.common.epoch = x.epoch;
    h.common.deadline_misses = counters.deadline_misses;
    h.counters.buffer_depth_ticks = u64::from(x.depth_ticks);
    h.counters.chunks_accepted = counters.chunks_accepted;
    h.counters.chunks_stale_epoch = counters.chunks_stale_epoch;
    h.counters.chunks_invalid = counters.chunks_invalid;
    h.counters.chunks_too_late = counters.chunks_too_late;
    h.counters.chunks_too_soon = counters.chunks_too_soon;
    h.counters.rows_skipped = counters.rows_skipped;
    h.counters.safety_trips = counters.safety_trips;
    h.counters.mode_changes = counters.mode_changes;
    h.counters.gap_reanchors = counters.gap_reanchors;
    h.counters.bridge_holds = counters.bridge_holds;
    h.counters.safe_latches = counters.safe_latches;
    // Why SAFE holds until an operator acts, for `status` and `watch` (empty otherwise).
    match core.latch() {
        Some(latch) => h.common.set_detail(&latch.to_string()),
        None => h.common.set_detail(""),
    }
    h.counters.command_send_failures = x.send_failures;
    h.counters.control_requests = x.control_requests;
    h.counters.instruction_id = u64::from(x.instruction_id);
    h.counters.log_records_dropped = x.log_records_dropped;
    h.counters.clamps_pos = clamps.total(ClampKind::Position);
    h.counters.clamps_vel = clamps.total(ClampKind::Velocity);
    h.counters.clamps_acc = clamps.total(ClampKind::Acceleration);
    for j in 0..dof.min(MAX_DOF) {
        for (k, kind) in ClampKind::ALL.into_iter().enumerate() {
            h.counters.clamps_by_joint[j][k] = clamps.count(j, kind);
        }
    }
    match x.mode {
        Mode::Running | Mode::Starting => RoleState::Ok,
        _ => RoleState::Degraded,
    }
}
