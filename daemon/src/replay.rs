//! What the replaying roles share: the recording, the common schedule, and a wait that keeps
//! health and the stop flag alive while the next sample is not due.

use eatr_recording::replay::ReplaySchedule;
use eatr_recording::Reader;
use eatr_shm_schema::ipc::monotonic_ns;
use std::path::Path;

use crate::runtime::{RoleError, StopFlag};
use crate::timing::sleep_until_ns;

/// Environment variable with the `CLOCK_MONOTONIC` ns at which a recording's first stamp
/// plays; `eatrd up --replay` sets it for every role so they stay in step.
pub const ANCHOR_ENV: &str = "EATR_REPLAY_ANCHOR_NS";

/// Lead of a role started on its own: time to connect before the first sample, in ns.
const STANDALONE_LEAD_NS: u64 = 500_000_000;

/// The anchor of this process: [`ANCHOR_ENV`], or half a second from now.
pub fn anchor_ns() -> Result<u64, RoleError> {
    match std::env::var(ANCHOR_ENV) {
        Ok(text) => text.trim().parse().map_err(|_| {
            RoleError::Setup(format!(
                "{ANCHOR_ENV}={text:?} is not a CLOCK_MONOTONIC time in ns"
            ))
        }),
        Err(_) => Ok(monotonic_ns() + STANDALONE_LEAD_NS),
    }
}

/// Opens `path` and builds the schedule shared by every stream of it.
pub fn open(path: &Path, looping: bool) -> Result<(Reader, ReplaySchedule), RoleError> {
    let reader = Reader::open(path).map_err(|e| RoleError::Setup(e.to_string()))?;
    if let Some(cut) = reader.truncation() {
        tracing::warn!(
            "{} was {cut}; replaying what it holds (`eatrctl record --recover` makes it whole)",
            path.display()
        );
    }
    let (first, last) = reader
        .span_ns()
        .map_err(|e| RoleError::Setup(e.to_string()))?
        .ok_or_else(|| {
            RoleError::Setup(format!("{}: the recording has no messages", path.display()))
        })?;
    Ok((
        reader,
        ReplaySchedule::new(first, last, anchor_ns()?, looping),
    ))
}

/// Sleeps until `due_ns` in slices of at most 50 ms, calling `idle(now)` after each (health,
/// watchdog); returns `false` when the stop flag rose first.
pub fn wait_until(due_ns: u64, stop: &StopFlag, mut idle: impl FnMut(u64)) -> bool {
    loop {
        if stop.is_raised() {
            return false;
        }
        let now = monotonic_ns();
        if now >= due_ns {
            return true;
        }
        sleep_until_ns(due_ns.min(now + 50_000_000));
        idle(monotonic_ns());
    }
}
