//! `proprio`: the CAN bridge between the executor and the actuators (DESIGN §6), on the
//! runtime at `proprio.bus_rate_hz`. The decisions are [`BridgeCycle`]'s (pure, in
//! `eatr-drivers`); this role owns the transports, the receive threads and the clock. Each
//! cycle:
//! 1. **read** the new `<prefix>/executor/command`s: each passes the [`BridgeCycle`]'s command
//!    guard (the executor's limits once more, against what each actuator holds); a clamp
//!    there is the executor breaking its invariant, counted and logged as an error;
//! 2. **write** every joint its MIT-mode target on its bus — or, before the first command,
//!    whenever the executor has been silent for `command_timeout_ms`, and from the cycle after
//!    an e-stop alarm (`<prefix>/control/estop`) until the executor commands ESTOP, a damping
//!    hold (zero stiffness, `executor.safe_damping`), never a jump;
//! 3. **collect** the replies the receive threads decoded, until every joint of the cycle has
//!    answered or `reply_window_ms` has passed;
//! 4. **publish** `<prefix>/proprio/state` with per-joint age and valid bits (a joint without
//!    a reply younger than `joint_timeout_ms` is invalid, its last value kept, never
//!    zero-filled), and which joints were held in damping since when (`held_mask`,
//!    `hold_since_ns`), so the executor knows when the robot was not following it.
//!
//! A bus that goes bus-off or whose interface goes down stops transmitting, is probed every
//! `bus_retry_ms`, and gets its motors re-entered when replies come back; the other buses go
//! on. Transports: SocketCAN or the shared-memory simulation bus, the codec path is the same.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, RecvTimeoutError};
use eatr_drivers::can::{open_bus, BridgeCycle, BusTransition, CanBus, CanFrame, CanLayout, CanTx};
use eatr_shm_schema::event::Listener;
use eatr_shm_schema::ipc::{monotonic_ns, Publisher, Subscriber};
use eatr_shm_schema::services::{estop_alarm_service_name, JointCommandTopic, ProprioStateTopic};
use eatr_shm_schema::{JointCommand, ProprioState, RoleState};

use crate::runtime::{
    self, report_latency, Cycle, Outputs, Pace, Role, RoleContext, RoleError, StopFlag,
};
use eatr_shm_schema::health::ProprioHealth;

mod health;
mod receive;
mod replay;
mod transmit;

use receive::{Receivers, RxEvent, RxKind};

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    if ctx.config.proprio.replay.is_some() {
        return replay::run(ctx);
    }
    let config = &ctx.config;
    let layout = Arc::new(
        CanLayout::from_config(config).map_err(|e| RoleError::Setup(format!("proprio: {e}")))?,
    );
    let buses: Vec<Arc<dyn CanBus>> = (0..layout.buses.len())
        .map(|b| Arc::from(open_bus(config, ctx.ipc.options(), b)))
        .collect();
    // Opening every transmitter first makes a missing interface a startup error with advice,
    // not a silent outage.
    let mut transmitters: Vec<Option<Box<dyn CanTx>>> = Vec::with_capacity(buses.len());
    for bus in &buses {
        let tx = bus
            .open_tx()
            .map_err(|e| RoleError::Setup(format!("proprio: bus {:?}: {e}", bus.name())))?;
        transmitters.push(Some(tx));
    }
    // Real-time settings before the receive threads start: they inherit them.
    ctx.apply_rt();

    let retry = Duration::from_secs_f64(config.proprio.bus_retry_ms / 1000.0);
    let receivers = Receivers::start(&buses, &layout, retry, &ctx.stop)?;
    for bus in &buses {
        tracing::info!(bus = bus.name(), transport = %bus.describe(), "proprio: bus open");
    }
    tracing::info!(
        dof = layout.dof,
        buses = layout.buses.len(),
        rate_hz = config.proprio.bus_rate_hz,
        "proprio: CAN bridge running"
    );
    let mut role = Bridge {
        cycle: BridgeCycle::with_layout(config, Arc::clone(&layout), monotonic_ns()),
        buses,
        transmitters,
        events: receivers.events,
        rx_overflow: receivers.overflow,
        commands: ctx.ipc.subscriber::<JointCommandTopic>()?,
        estop_alarm: ctx
            .ipc
            .listener_on(&estop_alarm_service_name(&ctx.ipc.options().service_prefix))?,
        state_out: ctx.ipc.publisher::<ProprioStateTopic>()?,
        reply_window: Duration::from_secs_f64(config.proprio.reply_window_ms / 1000.0),
        frames: Vec::with_capacity(4 * layout.dof),
        cycle_replies: Vec::with_capacity(4 * layout.dof),
        stats: health::Stats::default(),
        stop: ctx.stop.clone(),
        receivers: receivers.threads,
    };
    let pace = Pace::Periodic {
        rate_hz: config.proprio.bus_rate_hz,
    };
    runtime::run(&ctx, pace, &mut role)
}

struct Bridge {
    cycle: BridgeCycle,
    buses: Vec<Arc<dyn CanBus>>,
    transmitters: Vec<Option<Box<dyn CanTx>>>,
    events: Receiver<RxEvent>,
    rx_overflow: Arc<AtomicU64>,
    commands: Subscriber<JointCommand>,
    /// `<prefix>/control/estop`: an e-stop requester's alarm, polled every cycle.
    estop_alarm: Listener,
    state_out: Publisher<ProprioState>,
    reply_window: Duration,
    /// One bus's frames, reused every cycle.
    frames: Vec<CanFrame>,
    /// Arrival of this cycle's replies (for the reply latency).
    cycle_replies: Vec<u64>,
    stats: health::Stats,
    /// Raised when the loop ends for any reason, so the receive threads end too.
    stop: StopFlag,
    receivers: Vec<std::thread::JoinHandle<()>>,
}

impl Bridge {
    /// Takes the receive threads' events until `expected` replies of this cycle (sent at
    /// `send_ns`) are in or the reply window ends.
    fn collect(&mut self, cycle_start: Instant, send_ns: u64, expected: usize) {
        let deadline = cycle_start + self.reply_window;
        let mut replies = 0usize;
        self.cycle_replies.clear();
        loop {
            let event = if replies >= expected {
                match self.events.try_recv() {
                    Ok(event) => event,
                    Err(_) => break,
                }
            } else {
                match self.events.recv_deadline(deadline) {
                    Ok(event) => event,
                    Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => break,
                }
            };
            // Only replies to this cycle's commands count towards it: a late reply of the
            // previous cycle must not end the wait early (that would lock the bridge one
            // cycle behind).
            if self.handle(event) && event.t_ns >= send_ns {
                replies += 1;
                self.cycle_replies.push(event.t_ns);
            }
        }
    }

    /// Takes one receive event; `true` when it was a joint reply.
    fn handle(&mut self, event: RxEvent) -> bool {
        match event.kind {
            RxKind::Item {
                decoded,
                data_bytes,
            } => {
                let (transition, reply) = self
                    .cycle
                    .received(event.bus, &decoded, data_bytes, event.t_ns);
                self.log_transition(event.bus, transition, "");
                if let eatr_drivers::can::Decoded::Invalid(why) = decoded {
                    tracing::debug!(
                        bus = self.buses[event.bus].name(),
                        ?why,
                        "proprio: frame refused"
                    );
                }
                reply
            }
            RxKind::Down => {
                let transition = self.cycle.receive_failed(event.bus, event.t_ns);
                self.log_transition(event.bus, transition, "receiver lost the interface");
                false
            }
        }
    }

    fn log_transition(&self, bus: usize, transition: BusTransition, why: &str) {
        let name = self.buses[bus].name();
        match transition {
            BusTransition::None => {}
            BusTransition::Failed(state) => tracing::error!(
                bus = name,
                ?state,
                "proprio: bus failed ({why}); its joints go invalid, the other buses go on; retrying every bus_retry_ms"
            ),
            BusTransition::Recovered => {
                tracing::warn!(bus = name, "proprio: bus recovered; re-entering its motors")
            }
        }
    }
}

impl Role for Bridge {
    type Health = ProprioHealth;

    fn name(&self) -> &'static str {
        "proprio"
    }

    fn read(&mut self, _cycle: &Cycle) -> Result<(), RoleError> {
        // The e-stop alarm first: this very cycle damps, whatever the executor's last command.
        match self.estop_alarm.take() {
            Ok(true) => {
                let first = !self.cycle.estop_latched();
                self.cycle.estop_alarm(monotonic_ns());
                if first {
                    tracing::warn!("proprio: e-stop requested: every joint damped until the executor takes over");
                }
            }
            Ok(false) => {}
            Err(e) => tracing::warn!("proprio: {e}"),
        }
        let cycle = &mut self.cycle;
        let _ = self
            .commands
            .for_each(|cmd| cycle.take_command(cmd, monotonic_ns()))
            .map_err(|e| tracing::warn!("proprio: {e}"));
        self.stats
            .log_guard_clamps(self.cycle.guard().total_clamps(), monotonic_ns());
        Ok(())
    }

    fn write(&mut self, _cycle: &Cycle, out: &mut Outputs) {
        let cycle_start = Instant::now();
        let send_ns = monotonic_ns();
        let expected = self.transmit(send_ns, false);
        self.stats
            .transmit_cost
            .record_ns(monotonic_ns().saturating_sub(send_ns));
        self.collect(cycle_start, send_ns, expected);

        let now = monotonic_ns();
        let (cycle, stats) = (&mut self.cycle, &mut self.stats);
        let sent = self.state_out.send_with(now, |state| {
            stats.valid_mask = cycle.fill_state(now, send_ns, state);
            stats.all_valid = state.all_valid();
        });
        match sent {
            Ok(_) => {
                self.stats.published += 1;
                out.sent(now);
                for t in self.cycle_replies.drain(..) {
                    self.stats.reply_latency.record_ns(now.saturating_sub(t));
                }
            }
            Err(e) => tracing::warn!("proprio: {e}"),
        }
        self.stats
            .cycle_cost
            .record_ns(cycle_start.elapsed().as_nanos() as u64);
    }

    fn report(&self, h: &mut ProprioHealth) -> RoleState {
        report_latency(&mut h.common, &self.stats.reply_latency);
        let overflow = self.rx_overflow.load(Ordering::Relaxed);
        health::report(h, &self.cycle, &self.stats, overflow)
    }

    fn stop(&mut self) {
        // Leave every joint damped, not limp: exiting motor mode would drop a standing robot.
        self.transmit(monotonic_ns(), true);
        self.stop.raise();
        for handle in self.receivers.drain(..) {
            let _ = handle.join();
        }
    }
}
