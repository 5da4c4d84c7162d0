//! The policy's health counters: chunks, refusals by reason, and the network's own.

use eatr_policy::gate::Refusal;
use eatr_shm_schema::health::PolicyCounters;

use super::engine::Engine;

/// Fills `c`; `refusals` is indexed by [`Refusal`] (as the role counts them).
pub(super) fn fill_counters(
    c: &mut PolicyCounters,
    chunks: u64,
    refusals: &[u64; Refusal::ALL.len()],
    engine: &Engine,
) {
    let count = |r: Refusal| refusals[r as usize];
    c.chunks = chunks;
    c.refused_no_executor_state = count(Refusal::NoExecutor);
    c.refused_no_state = count(Refusal::NoState);
    c.refused_no_frame = count(Refusal::NoFrame);
    c.refused_stale_state = count(Refusal::StaleState);
    c.refused_stale_frame = count(Refusal::StaleFrame);
    c.refused_frame_state_skew = count(Refusal::Skew);
    if let Engine::Model(model) = engine {
        c.model = 1;
        c.instruction_changes = model.instruction_changes;
        c.inference_errors = model.inference_errors;
    }
}
