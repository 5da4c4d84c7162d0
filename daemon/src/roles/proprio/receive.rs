//! One receive thread per bus: decodes replies and IMU frames and hands them to the cycle
//! thread over a bounded lock-free channel (a full channel drops and counts). A receiver that
//! loses its interface says so and reopens after `bus_retry_ms`.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam::channel::{self, Receiver, Sender};
use eatr_drivers::can::{BusItem, CanBus, CanLayout, Decoded, RxFilter};
use eatr_shm_schema::ipc::monotonic_ns;

use crate::runtime::{RoleError, StopFlag};

/// Events a cycle can buffer; at 200 Hz a cycle sees about 40.
const RX_CHANNEL_CAPACITY: usize = 8192;

/// How long a receive thread blocks before it checks the stop flag.
const RX_POLL: Duration = Duration::from_millis(50);

/// What a receive thread hands to the cycle thread.
#[derive(Debug, Clone, Copy)]
pub(super) struct RxEvent {
    pub bus: usize,
    pub kind: RxKind,
    pub t_ns: u64,
}

#[derive(Debug, Clone, Copy)]
pub(super) enum RxKind {
    Item {
        decoded: Decoded,
        data_bytes: usize,
    },
    /// The receive side lost the interface (it reopens by itself).
    Down,
}

/// The receive threads, the channel they feed and its overflow count.
pub(super) struct Receivers {
    pub events: Receiver<RxEvent>,
    pub overflow: Arc<AtomicU64>,
    pub threads: Vec<std::thread::JoinHandle<()>>,
}

impl Receivers {
    /// One thread per bus, each taking only the ids the bridge expects on its bus. On a
    /// failure the stop flag is raised, so the threads already started end.
    pub fn start(
        buses: &[Arc<dyn CanBus>],
        layout: &Arc<CanLayout>,
        retry: Duration,
        stop: &StopFlag,
    ) -> Result<Self, RoleError> {
        let (events_tx, events) = channel::bounded::<RxEvent>(RX_CHANNEL_CAPACITY);
        let overflow = Arc::new(AtomicU64::new(0));
        let mut threads = Vec::new();
        for (index, bus) in buses.iter().enumerate() {
            let worker = ReceiveWorker {
                bus_index: index,
                bus: Arc::clone(bus),
                layout: Arc::clone(layout),
                filter: RxFilter::Ids(layout.bridge_rx_ids(index)),
                events: events_tx.clone(),
                overflow: Arc::clone(&overflow),
                stop: stop.clone(),
                retry,
            };
            let handle = std::thread::Builder::new()
                .name(format!("proprio-rx-{}", bus.name()))
                .spawn(move || worker.run())
                .map_err(|e| {
                    stop.raise();
                    RoleError::Setup(format!("proprio: cannot start a receive thread: {e}"))
                })?;
            threads.push(handle);
        }
        Ok(Self {
            events,
            overflow,
            threads,
        })
    }
}

struct ReceiveWorker {
    bus_index: usize,
    bus: Arc<dyn CanBus>,
    layout: Arc<CanLayout>,
    filter: RxFilter,
    events: Sender<RxEvent>,
    overflow: Arc<AtomicU64>,
    stop: StopFlag,
    retry: Duration,
}

impl ReceiveWorker {
    fn push(&self, event: RxEvent) {
        if self.events.try_send(event).is_err() {
            self.overflow.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn down(&self) {
        self.push(RxEvent {
            bus: self.bus_index,
            kind: RxKind::Down,
            t_ns: monotonic_ns(),
        });
        self.pause();
    }

    pub fn run(self) {
        while !self.stop.is_raised() {
            let mut rx = match self.bus.open_rx(self.filter.clone()) {
                Ok(rx) => rx,
                Err(e) => {
                    tracing::warn!(
                        bus = self.bus.name(),
                        "proprio: cannot open the receiver: {e}"
                    );
                    self.down();
                    continue;
                }
            };
            while !self.stop.is_raised() {
                match rx.recv(RX_POLL) {
                    Ok(Some(received)) => {
                        let decoded = self.layout.decode(self.bus_index, &received.item);
                        let data_bytes = match &received.item {
                            BusItem::Frame(f) => f.data().len(),
                            _ => 8,
                        };
                        self.push(RxEvent {
                            bus: self.bus_index,
                            kind: RxKind::Item {
                                decoded,
                                data_bytes,
                            },
                            t_ns: received.t_ns,
                        });
                    }
                    Ok(None) => {}
                    Err(e) => {
                        tracing::warn!(bus = self.bus.name(), "proprio: receive failed: {e}");
                        self.down();
                        break;
                    }
                }
            }
        }
    }

    /// Waits one retry period (returns early on stop).
    fn pause(&self) {
        let until = Instant::now() + self.retry;
        while !self.stop.is_raised() && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(20).min(self.retry));
        }
    }
}
