//! The simulated actuators' side of each bus: one thread per bus answers every MIT-mode frame
//! addressed to one of its motors at once, as real actuators do within microseconds, and
//! announces simulated bus-offs.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use eatr_drivers::can::{BusItem, CanBus, CanTx, RxFilter, SimActuators};
use eatr_drivers::sim::JointPhysics;
use eatr_shm_schema::ipc::monotonic_ns;

use crate::runtime::{RoleError, StopFlag};

/// How long a device thread blocks before it checks the stop flag and due bus errors.
const DEVICE_POLL: Duration = Duration::from_millis(10);

pub(super) fn lock<P: JointPhysics>(
    devices: &Mutex<SimActuators<P>>,
) -> MutexGuard<'_, SimActuators<P>> {
    // A panicking device thread must not take the whole simulated robot down with it.
    devices
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Starts one device thread per bus and waits until every bus is open: a missing interface
/// fails the start (and the threads already started end).
pub(super) fn start<P: JointPhysics + 'static>(
    buses: &[Arc<dyn CanBus>],
    devices: &Arc<Mutex<SimActuators<P>>>,
    stop: &StopFlag,
) -> Result<Vec<std::thread::JoinHandle<()>>, RoleError> {
    let mut threads = Vec::new();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    for (index, bus) in buses.iter().enumerate() {
        let worker = DeviceWorker {
            bus_index: index,
            bus: Arc::clone(bus),
            devices: Arc::clone(devices),
            stop: stop.clone(),
        };
        let ready = ready_tx.clone();
        let spawned = std::thread::Builder::new()
            .name(format!("simrobot-{}", bus.name()))
            .spawn(move || worker.run(ready));
        match spawned {
            Ok(thread) => threads.push(thread),
            Err(e) => {
                stop.raise();
                return Err(RoleError::Setup(format!(
                    "simrobot: cannot start a thread: {e}"
                )));
            }
        }
    }
    drop(ready_tx);
    for ready in ready_rx.iter().take(buses.len()) {
        if let Err(e) = ready {
            stop.raise();
            for thread in threads {
                let _ = thread.join();
            }
            return Err(RoleError::Setup(format!("simrobot: {e}")));
        }
    }
    Ok(threads)
}

/// Answers the frames of one bus.
struct DeviceWorker<P: JointPhysics> {
    bus_index: usize,
    bus: Arc<dyn CanBus>,
    devices: Arc<Mutex<SimActuators<P>>>,
    stop: StopFlag,
}

impl<P: JointPhysics> DeviceWorker<P> {
    fn run(self, ready: std::sync::mpsc::Sender<Result<(), String>>) {
        let ids: Vec<u16> = lock(&self.devices).layout().buses[self.bus_index]
            .joints
            .iter()
            .map(|slot| u16::from(slot.motor_id))
            .collect();
        let (mut rx, mut tx) = match (self.bus.open_rx(RxFilter::Ids(ids)), self.bus.open_tx()) {
            (Ok(rx), Ok(tx)) => (rx, tx),
            (Err(e), _) | (_, Err(e)) => {
                let _ = ready.send(Err(format!("bus {:?}: {e}", self.bus.name())));
                return;
            }
        };
        let _ = ready.send(Ok(()));
        while !self.stop.is_raised() {
            self.announce_bus_errors(tx.as_mut());
            match rx.recv(DEVICE_POLL) {
                Ok(Some(received)) => {
                    let BusItem::Frame(frame) = received.item else {
                        continue;
                    };
                    let reply =
                        lock(&self.devices).on_frame(self.bus_index, &frame, monotonic_ns());
                    if let Some(reply) = reply {
                        if let Err(e) = tx.send(&reply).and_then(|()| tx.flush()) {
                            tracing::debug!(bus = self.bus.name(), "simrobot: reply not sent: {e}");
                        }
                    }
                }
                Ok(None) => {}
                Err(e) => {
                    tracing::warn!(bus = self.bus.name(), "simrobot: receive failed: {e}");
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        }
    }

    /// Reports a simulated bus-off (and the restart after it) as the controller would.
    fn announce_bus_errors(&self, tx: &mut dyn CanTx) {
        let due = lock(&self.devices).bus_error_due(self.bus_index, monotonic_ns());
        if let Some(error) = due {
            tracing::warn!(
                bus = self.bus.name(),
                bus_off = error.is_bus_off(),
                "simrobot: simulated bus {}",
                if error.is_bus_off() { "off" } else { "restart" }
            );
            if let Err(e) = tx.send_error(&error).and_then(|()| tx.flush()) {
                tracing::warn!(bus = self.bus.name(), "simrobot: error frame not sent: {e}");
            }
        }
    }
}
