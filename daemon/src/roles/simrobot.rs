//! `simrobot`: the simulated robot as CAN devices on the configured buses (SocketCAN or the
//! shared-memory simulation bus, the same frames either way).
//!
//! The main thread integrates the joint dynamics at `simrobot.physics_rate_hz`, sends the
//! IMU's quaternion frame at `proprio.imu_rate_hz` on its bus, and serves fault requests on
//! `<prefix>/sim/robot/faults` (`eatrctl sim-fault`). One thread per bus answers every MIT-mode
//! frame addressed to one of its motors at once (like real actuators, which reply within
//! microseconds) from [`SimActuators`]: enter/exit/zero honoured, faults injected — reply drops,
//! corrupt replies, dead motors, bus-off with a restart.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use eatr_drivers::can::{
    apply_fault_spec, open_bus, BusItem, CanBus, CanLayout, CanTx, RxFilter, SimActuators,
};
use eatr_shm_schema::control_port::{ControlAnswer, ControlServer};
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::services::sim_fault_service_name;
use eatr_shm_schema::{ControlKind, Mode, RoleState};

use crate::runtime::{report_loop_timing, RoleContext, RoleError, StopFlag};
use crate::timing::{LatencyStats, PeriodicTimer};

/// How long a device thread blocks before it checks the stop flag and due bus errors.
const DEVICE_POLL: Duration = Duration::from_millis(10);

fn lock(devices: &Mutex<SimActuators>) -> MutexGuard<'_, SimActuators> {
    // A panicking device thread must not take the whole simulated robot down with it.
    devices
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let config = &ctx.config;
    let sim = &config.simrobot;
    let layout =
        CanLayout::from_config(config).map_err(|e| RoleError::Setup(format!("simrobot: {e}")))?;
    let buses: Vec<Arc<dyn CanBus>> = (0..layout.buses.len())
        .map(|b| Arc::from(open_bus(config, ctx.ipc.options(), b)))
        .collect();
    let mut imu_tx = buses[layout.imu_bus]
        .open_tx()
        .map_err(|e| RoleError::Setup(format!("simrobot: IMU bus: {e}")))?;
    let devices = Arc::new(Mutex::new(SimActuators::new(config, layout.clone())));
    ctx.apply_rt();

    let mut threads = Vec::new();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    for (index, bus) in buses.iter().enumerate() {
        let worker = DeviceWorker {
            bus_index: index,
            bus: Arc::clone(bus),
            devices: Arc::clone(&devices),
            stop: ctx.stop.clone(),
        };
        let ready = ready_tx.clone();
        threads.push(
            std::thread::Builder::new()
                .name(format!("simrobot-{}", bus.name()))
                .spawn(move || worker.run(ready))
                .map_err(|e| RoleError::Setup(format!("simrobot: cannot start a thread: {e}")))?,
        );
    }
    drop(ready_tx);
    // Every bus open before the first health sample: a missing interface fails the start.
    for ready in ready_rx.iter().take(buses.len()) {
        if let Err(e) = ready {
            ctx.stop.raise();
            for thread in threads {
                let _ = thread.join();
            }
            return Err(RoleError::Setup(format!("simrobot: {e}")));
        }
    }

    let mut faults = ControlServer::on_service(
        &ctx.ipc,
        &sim_fault_service_name(&ctx.ipc.options().service_prefix),
    )?;
    let mut health = ctx.health()?;
    let mut timer = PeriodicTimer::new(sim.physics_rate_hz);
    let mut jitter = LatencyStats::default();
    let dt_s = 1.0 / sim.physics_rate_hz;
    let imu_period_ns = (1e9 / config.proprio.imu_rate_hz) as u64;
    let mut next_imu_ns = monotonic_ns();
    let mut imu_frames = 0u64;
    let mut imu_send_errors = 0u64;
    let mut fault_requests = 0u64;
    tracing::info!(
        dof = layout.dof,
        rate_hz = sim.physics_rate_hz,
        buses = buses.len(),
        transport = %buses[0].describe(),
        "simrobot: simulated actuators and IMU on CAN"
    );

    while !ctx.stop.is_raised() {
        let wake = timer.wait();
        jitter.record_ns(wake.lateness_ns);
        health.loop_iteration();
        let now = monotonic_ns();
        let imu = {
            let mut d = lock(&devices);
            d.step(dt_s);
            if now >= next_imu_ns {
                next_imu_ns += imu_period_ns;
                if next_imu_ns < now {
                    next_imu_ns = now + imu_period_ns;
                }
                d.imu_frame(now)
            } else {
                None
            }
        };
        if let Some(frame) = imu {
            match imu_tx.send(&frame).and_then(|()| imu_tx.flush()) {
                Ok(()) => imu_frames += 1,
                Err(e) => {
                    imu_send_errors += 1;
                    tracing::debug!("simrobot: IMU frame not sent: {e}");
                }
            }
            health.output(now);
        }
        let _ = faults
            .serve(|request| {
                fault_requests += 1;
                let text = request.text().unwrap_or("");
                let accepted_kind = matches!(request.kind(), Ok(ControlKind::SimFault));
                let mut d = lock(&devices);
                let outcome = if accepted_kind {
                    apply_fault_spec(text, &ctx.config, &mut d.faults, monotonic_ns())
                        .map_err(|e| e.to_string())
                } else {
                    Err("the simulated robot only serves sim-fault requests".into())
                };
                let message = match &outcome {
                    Ok(()) => {
                        let now = monotonic_ns();
                        let summary = d.faults.describe(&ctx.config, now);
                        tracing::warn!(request = text, "simrobot: faults now {summary}");
                        summary
                    }
                    Err(e) => e.clone(),
                };
                ControlAnswer {
                    accepted: outcome.is_ok(),
                    epoch: 0,
                    mode: Mode::Running,
                    message,
                }
            })
            .map_err(|e| tracing::warn!("simrobot: {e}"));
        timer.finished();
        let schedule = timer.schedule();
        let counters = lock(&devices).counters;
        health.maybe_publish(now, RoleState::Ok, |h| {
            report_loop_timing(h, schedule, &jitter);
            h.push_counter("commands", counters.commands);
            h.push_counter("special_frames", counters.specials);
            h.push_counter("replies", counters.replies);
            h.push_counter("replies_dropped", counters.dropped);
            h.push_counter("replies_corrupted", counters.corrupted);
            h.push_counter("frames_undecodable", counters.undecodable);
            h.push_counter("imu_frames", imu_frames);
            h.push_counter("imu_send_errors", imu_send_errors);
            h.push_counter("fault_requests", fault_requests);
        });
    }
    for thread in threads {
        let _ = thread.join();
    }
    health.publish_stopping();
    Ok(())
}

/// Answers the frames of one bus.
struct DeviceWorker {
    bus_index: usize,
    bus: Arc<dyn CanBus>,
    devices: Arc<Mutex<SimActuators>>,
    stop: StopFlag,
}

impl DeviceWorker {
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
