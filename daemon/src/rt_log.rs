//! Log records of a real-time loop leave it through a bounded lock-free queue
//! (`crossbeam::queue::ArrayQueue`) drained by an ordinary thread, so the loop never blocks on
//! stderr or journald. A full queue drops the record and counts it.
//!
//! ```
//! use eatr_daemon::rt_log::{RtEvent, RtLog};
//! use eatr_shm_schema::Mode;
//! let log = RtLog::new(2);
//! log.push(RtEvent::ModeChange { tick: 1, from: Mode::Starting, to: Mode::Running });
//! log.push(RtEvent::Overrun { tick: 2, missed: 1, overruns: 1 });
//! log.push(RtEvent::Overrun { tick: 3, missed: 1, overruns: 2 });
//! assert_eq!(log.dropped(), 1);
//! assert_eq!(log.drain(|_| {}), 2);
//! ```

use crossbeam::queue::ArrayQueue;
use eatr_shm_schema::{ControlKind, Mode};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::runtime::StopFlag;
use eatr_executor::core::ChunkRejected;

/// What a real-time loop reports. `Copy` and small: pushing never allocates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RtEvent {
    ModeChange {
        tick: u64,
        from: Mode,
        to: Mode,
    },
    Overrun {
        tick: u64,
        missed: u64,
        overruns: u64,
    },
    ChunkDropped {
        tick: u64,
        reason: ChunkRejected,
    },
    ChunkClamped {
        tick: u64,
        clamps: u64,
    },
    CommandSendFailed {
        tick: u64,
    },
    Control {
        kind: Option<ControlKind>,
        accepted: bool,
        epoch: u32,
        mode: Mode,
        pid: u32,
    },
}

/// The queue between a real-time loop and its log thread.
#[derive(Debug)]
pub struct RtLog {
    queue: ArrayQueue<RtEvent>,
    dropped: AtomicU64,
}

impl RtLog {
    pub fn new(capacity: usize) -> Self {
        Self {
            queue: ArrayQueue::new(capacity.max(1)),
            dropped: AtomicU64::new(0),
        }
    }

    /// Queues `event`; when the queue is full the event is dropped and counted.
    pub fn push(&self, event: RtEvent) {
        if self.queue.push(event).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Records dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Hands every queued event to `write`; returns how many.
    pub fn drain(&self, mut write: impl FnMut(RtEvent)) -> usize {
        let mut n = 0;
        while let Some(event) = self.queue.pop() {
            write(event);
            n += 1;
        }
        n
    }

    /// Starts the thread that writes the events of `role` to the log until `stop` is raised
    /// (and the queue is empty).
    pub fn spawn_writer(
        self: &Arc<Self>,
        role: &'static str,
        stop: StopFlag,
    ) -> std::thread::JoinHandle<()> {
        let log = Arc::clone(self);
        std::thread::Builder::new()
            .name(format!("{role}-log"))
            .spawn(move || loop {
                log.drain(|event| write(role, event));
                if stop.is_raised() {
                    log.drain(|event| write(role, event));
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            })
            .expect("spawn the log thread")
    }
}

fn write(role: &str, event: RtEvent) {
    match event {
        RtEvent::ModeChange { tick, from, to } => {
            tracing::info!(tick, %from, %to, "{role}: mode change")
        }
        RtEvent::Overrun {
            tick,
            missed,
            overruns,
        } => {
            tracing::warn!(tick, missed, overruns, "{role}: overrun, skipped ticks")
        }
        RtEvent::ChunkDropped { tick, reason } => {
            tracing::debug!(tick, %reason, "{role}: chunk dropped")
        }
        RtEvent::ChunkClamped { tick, clamps } => {
            tracing::debug!(tick, clamps, "{role}: chunk clamped")
        }
        RtEvent::CommandSendFailed { tick } => {
            tracing::error!(tick, "{role}: a command could not be sent")
        }
        RtEvent::Control {
            kind,
            accepted,
            epoch,
            mode,
            pid,
        } => tracing::info!(
            kind = kind.map_or("unknown", ControlKind::as_str),
            accepted,
            epoch,
            %mode,
            requester_pid = pid,
            "{role}: control request"
        ),
    }
}
