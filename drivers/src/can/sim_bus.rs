//! The shared-memory simulation of a CAN bus (`<prefix>/sim/can/<bus>`, see
//! [`eatr_shm_schema::SimCanBatch`]).
//!
//! Every opened side is its own iceoryx2 node (ports are single-thread), named
//! `<prefix>.sim-can.<bus>.<n>`. A transmitter collects frames until [`CanTx::flush`] and
//! publishes them as one batch, then wakes the readers. Like a vcan interface, every receiver
//! sees every frame its filter accepts, whoever sent it (its own transmitter is a separate
//! port, as a separate socket would be). Timing is not simulated: a frame arrives as soon as
//! the reader runs.
//!
//! ```
//! use eatr_drivers::can::{CanBus, CanFrame, RxFilter, SimCanBus, BusItem};
//! use eatr_shm_schema::ipc::IpcOptions;
//! use std::time::Duration;
//!
//! let options = IpcOptions::isolated_for_test("doc-simbus");
//! let bus = SimCanBus::new(&options, "can0");
//! let mut rx = bus.open_rx(RxFilter::Ids(vec![0x7A])).unwrap();
//! let mut tx = bus.open_tx().unwrap();
//! tx.send(&CanFrame::new(0x01, &[1]).unwrap()).unwrap(); // filtered out
//! tx.send(&CanFrame::new(0x7A, &[2]).unwrap()).unwrap();
//! tx.flush().unwrap();
//! let got = rx.recv(Duration::from_secs(1)).unwrap().expect("a frame");
//! assert_eq!(got.item, BusItem::Frame(CanFrame::new(0x7A, &[2]).unwrap()));
//! drop((rx, tx));
//! eatr_shm_schema::ipc::cleanup_domain(&options).unwrap();
//! ```

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use eatr_shm_schema::event::{Listener, Notifier};
use eatr_shm_schema::ipc::{monotonic_ns, Ipc, IpcOptions, Publisher, Subscriber};
use eatr_shm_schema::services::{sim_can_service_name, sim_can_wake_service_name, SIM_CAN_QOS};
use eatr_shm_schema::{SimCanBatch, SimCanFrame, MAX_SIM_CAN_BATCH};

use super::frame::{BusError, BusItem, CanFrame, Received};
use super::transport::{CanBus, CanRx, CanTx, OpenError, RxError, RxFilter, TxError};

static NEXT_PORT: AtomicU64 = AtomicU64::new(1);

/// A process-and-port-unique sender id.
fn next_sender_id() -> u64 {
    (u64::from(std::process::id()) << 32) | NEXT_PORT.fetch_add(1, Ordering::Relaxed)
}

/// One simulated bus of the config.
#[derive(Debug, Clone)]
pub struct SimCanBus {
    options: IpcOptions,
    name: String,
}

impl SimCanBus {
    pub fn new(options: &IpcOptions, bus: &str) -> Self {
        Self {
            options: options.clone(),
            name: bus.to_string(),
        }
    }

    fn node(&self, sender: u64) -> Result<Ipc, OpenError> {
        let name = format!(
            "{}.sim-can.{}.{}",
            self.options.service_prefix,
            self.name,
            sender & 0xFFFF_FFFF
        );
        Ipc::with_node_name(&self.options, &name).map_err(|e| self.other(e))
    }

    fn other(&self, e: impl std::fmt::Display) -> OpenError {
        OpenError::Other {
            bus: self.name.clone(),
            reason: e.to_string(),
        }
    }

    fn service(&self) -> String {
        sim_can_service_name(&self.options.service_prefix, &self.name)
    }

    fn wake_service(&self) -> String {
        sim_can_wake_service_name(&self.options.service_prefix, &self.name)
    }
}

impl CanBus for SimCanBus {
    fn name(&self) -> &str {
        &self.name
    }

    fn describe(&self) -> String {
        format!("sim {}", self.service())
    }

    fn open_tx(&self) -> Result<Box<dyn CanTx>, OpenError> {
        let sender = next_sender_id();
        let ipc = self.node(sender)?;
        let publisher = ipc
            .publisher_on::<SimCanBatch>(&self.service(), SIM_CAN_QOS)
            .map_err(|e| self.other(e))?;
        let notifier = ipc
            .notifier_on(&self.wake_service())
            .map_err(|e| self.other(e))?;
        Ok(Box::new(SimCanTx {
            publisher,
            notifier,
            sender,
            pending: Vec::with_capacity(MAX_SIM_CAN_BATCH),
            _ipc: ipc,
        }))
    }

    fn open_rx(&self, filter: RxFilter) -> Result<Box<dyn CanRx>, OpenError> {
        let sender = next_sender_id();
        let ipc = self.node(sender)?;
        let listener = ipc
            .listener_on(&self.wake_service())
            .map_err(|e| self.other(e))?;
        let subscriber = ipc
            .subscriber_on::<SimCanBatch>(&self.service(), SIM_CAN_QOS)
            .map_err(|e| self.other(e))?;
        Ok(Box::new(SimCanRx {
            subscriber,
            listener,
            filter,
            queue: VecDeque::with_capacity(4 * MAX_SIM_CAN_BATCH),
            _ipc: ipc,
        }))
    }
}

struct SimCanTx {
    publisher: Publisher<SimCanBatch>,
    notifier: Notifier,
    sender: u64,
    pending: Vec<SimCanFrame>,
    _ipc: Ipc,
}

impl SimCanTx {
    fn push(&mut self, (can_id, len, data): (u32, u8, [u8; 8])) -> Result<(), TxError> {
        if self.pending.len() == MAX_SIM_CAN_BATCH {
            self.flush()?;
        }
        self.pending.push(SimCanFrame {
            can_id,
            len,
            reserved: [0; 3],
            data,
        });
        Ok(())
    }
}

impl CanTx for SimCanTx {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        self.push(frame.to_raw())
    }

    fn send_error(&mut self, error: &BusError) -> Result<(), TxError> {
        self.push(error.to_raw())
    }

    fn flush(&mut self) -> Result<(), TxError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let sender = self.sender;
        let frames = &self.pending;
        self.publisher
            .send_with(monotonic_ns(), |batch| {
                batch.sender = sender;
                batch.n_frames = frames.len() as u32;
                batch.frames[..frames.len()].copy_from_slice(frames);
            })
            .map_err(|e| TxError::Other(e.to_string()))?;
        self.pending.clear();
        self.notifier
            .notify()
            .map_err(|e| TxError::Other(e.to_string()))?;
        Ok(())
    }
}

impl Drop for SimCanTx {
    fn drop(&mut self) {
        let _ = self.flush();
    }
}

struct SimCanRx {
    subscriber: Subscriber<SimCanBatch>,
    listener: Listener,
    filter: RxFilter,
    queue: VecDeque<Received>,
    _ipc: Ipc,
}

impl SimCanRx {
    fn drain(&mut self) -> Result<(), RxError> {
        let filter = &self.filter;
        let queue = &mut self.queue;
        self.subscriber
            .for_each(|batch| {
                let t_ns = monotonic_ns();
                for frame in batch.frames() {
                    let item = BusItem::from_raw(frame.can_id, frame.len, frame.data);
                    let wanted = match &item {
                        BusItem::Frame(f) => filter.accepts(f.id()),
                        BusItem::Error(_) | BusItem::Malformed { .. } => true,
                        BusItem::Foreign { .. } => matches!(filter, RxFilter::All),
                    };
                    if wanted {
                        queue.push_back(Received { item, t_ns });
                    }
                }
            })
            .map_err(|e| RxError::Other(e.to_string()))?;
        Ok(())
    }
}

impl CanRx for SimCanRx {
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, RxError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(received) = self.queue.pop_front() {
                return Ok(Some(received));
            }
            self.drain()?;
            if !self.queue.is_empty() {
                continue;
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            self.listener
                .wait(deadline - now)
                .map_err(|e| RxError::Other(e.to_string()))?;
        }
    }
}
