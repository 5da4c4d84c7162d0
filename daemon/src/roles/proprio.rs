//! `proprio`: the CAN bridge between the executor and the actuators (DESIGN §6).
//!
//! One cycle thread at `proprio.bus_rate_hz` owns transmission. Each cycle (read → update →
//! write):
//! 1. **read** the newest `<prefix>/executor/command`;
//! 2. **write** every joint its MIT-mode target on its bus — or, before the first command and
//!    whenever the executor has been silent for `command_timeout_ms`, a damping hold (zero
//!    stiffness, `executor.safe_damping`), never a jump. Every executor command passes the
//!    [`CommandGuard`] first (the executor's limits once more, against what each actuator
//!    holds); a clamp there is the executor breaking its invariant, counted and logged as an
//!    error;
//! 3. **collect** the replies the receive threads decoded, until every joint of the cycle has
//!    answered or `reply_window_ms` has passed;
//! 4. **publish** `<prefix>/proprio/state` with per-joint age and valid bits: a joint without a
//!    reply younger than `joint_timeout_ms` is invalid (its last value kept, never zero-filled),
//!    and which joints were held in damping since when (`held_mask`, `hold_since_ns`), so the
//!    executor knows when the robot was not following it.
//!
//! One receive thread per bus decodes replies and IMU frames and hands them over a bounded
//! lock-free channel. A bus that goes bus-off or whose interface goes down stops transmitting,
//! is probed every `bus_retry_ms`, and gets its motors re-entered when replies come back; the
//! other buses go on. Transports: SocketCAN or the shared-memory simulation bus, the codec path
//! is the same.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam::channel::{self, Receiver, RecvTimeoutError, Sender};
use eatr_drivers::can::bridge::BusTransition;
use eatr_drivers::can::{
    open_bus, BusMonitor, CanBus, CanLayout, CanTx, CommandGuard, Decoded, GuardLimits, RxFilter,
    SpecialFrame, StateAssembler,
};
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::services::{JointCommandTopic, ProprioStateTopic};
use eatr_shm_schema::{JointCommand, RoleState, ZeroValid};

use crate::runtime::{report_latency, report_loop_timing, RoleContext, RoleError, StopFlag};
use crate::timing::{LatencyStats, PeriodicTimer};

/// What a receive thread hands to the cycle thread.
#[derive(Debug, Clone, Copy)]
struct RxEvent {
    bus: usize,
    kind: RxKind,
    t_ns: u64,
}

#[derive(Debug, Clone, Copy)]
enum RxKind {
    Item {
        decoded: Decoded,
        data_bytes: usize,
    },
    /// The receive side lost the interface (it reopens by itself).
    Down,
}

/// Events a cycle can buffer; at 200 Hz a cycle sees about 40.
const RX_CHANNEL_CAPACITY: usize = 8192;

/// How long the role reports itself degraded after a guard clamp, ns.
const GUARD_DEGRADED_NS: u64 = 10_000_000_000;

/// How long a receive thread blocks before it checks the stop flag.
const RX_POLL: Duration = Duration::from_millis(50);

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    if ctx.config.proprio.replay.is_some() {
        return run_replay(ctx);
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

    let (events_tx, events_rx) = channel::bounded::<RxEvent>(RX_CHANNEL_CAPACITY);
    let rx_overflow = Arc::new(AtomicU64::new(0));
    let retry = Duration::from_secs_f64(config.proprio.bus_retry_ms / 1000.0);
    let mut receivers = Vec::new();
    for (index, bus) in buses.iter().enumerate() {
        let filter = RxFilter::Ids(layout.bridge_rx_ids(index));
        let worker = ReceiveWorker {
            bus_index: index,
            bus: Arc::clone(bus),
            layout: Arc::clone(&layout),
            filter,
            events: events_tx.clone(),
            overflow: Arc::clone(&rx_overflow),
            stop: ctx.stop.clone(),
            retry,
        };
        let handle = std::thread::Builder::new()
            .name(format!("proprio-rx-{}", bus.name()))
            .spawn(move || worker.run())
            .map_err(|e| {
                RoleError::Setup(format!("proprio: cannot start a receive thread: {e}"))
            })?;
        receivers.push(handle);
    }
    drop(events_tx);
    for bus in &buses {
        tracing::info!(bus = bus.name(), transport = %bus.describe(), "proprio: bus open");
    }

    let result = Bridge::new(&ctx, layout, buses, transmitters, events_rx, rx_overflow).run(&ctx);
    for handle in receivers {
        let _ = handle.join();
    }
    result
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

    fn run(self) {
        while !self.stop.is_raised() {
            let mut rx = match self.bus.open_rx(self.filter.clone()) {
                Ok(rx) => rx,
                Err(e) => {
                    tracing::warn!(
                        bus = self.bus.name(),
                        "proprio: cannot open the receiver: {e}"
                    );
                    self.push(RxEvent {
                        bus: self.bus_index,
                        kind: RxKind::Down,
                        t_ns: monotonic_ns(),
                    });
                    self.pause();
                    continue;
                }
            };
            while !self.stop.is_raised() {
                match rx.recv(RX_POLL) {
                    Ok(Some(received)) => {
                        let decoded = self.layout.decode(self.bus_index, &received.item);
                        let data_bytes = match &received.item {
                            eatr_drivers::can::BusItem::Frame(f) => f.data().len(),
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
                        self.push(RxEvent {
                            bus: self.bus_index,
                            kind: RxKind::Down,
                            t_ns: monotonic_ns(),
                        });
                        self.pause();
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

/// Counter names of one bus, built once.
struct BusCounterNames {
    frames_tx: String,
    frames_rx: String,
    error_frames: String,
    decode_errors: String,
    reply_timeouts: String,
    load_permille: String,
    bus_state: String,
    recoveries: String,
    tx_queue_full: String,
}

impl BusCounterNames {
    fn new(bus: &str) -> Self {
        let name = |what: &str| format!("{bus}.{what}");
        Self {
            frames_tx: name("frames_tx"),
            frames_rx: name("frames_rx"),
            error_frames: name("error_frames"),
            decode_errors: name("decode_errors"),
            reply_timeouts: name("reply_timeouts"),
            load_permille: name("load_permille"),
            bus_state: name("bus_state"),
            recoveries: name("recoveries"),
            tx_queue_full: name("tx_queue_full"),
        }
    }
}

struct Bridge {
    layout: Arc<CanLayout>,
    buses: Vec<Arc<dyn CanBus>>,
    transmitters: Vec<Option<Box<dyn CanTx>>>,
    events: Receiver<RxEvent>,
    rx_overflow: Arc<AtomicU64>,
    monitors: Vec<BusMonitor>,
    names: Vec<BusCounterNames>,
    /// Per bus: the motors must be (re-)entered into motor mode before the next commands.
    needs_enter: Vec<bool>,
    assembler: StateAssembler,
    command: Box<JointCommand>,
    /// When the newest executor command arrived (0 = never).
    command_rx_ns: u64,
    command_timeout_ns: u64,
    reply_window: Duration,
    hold_kd: f64,
    guard: CommandGuard,
    /// Joints sent a damping hold in the last transmission, and since when (0 = none).
    held_mask: u64,
    hold_since_ns: u64,
    /// Guard clamps already logged (the log says when the count grows).
    guard_clamps_logged: u64,
    last_guard_log_ns: u64,
    /// When the guard last had to clamp (0 = never), and its count then.
    last_guard_clamp_ns: u64,
    guard_clamps_seen: u64,
    // Counters.
    commands_received: u64,
    commands_wrong_dof: u64,
    hold_cycles: u64,
    out_of_range_fields: u64,
    non_finite_holds: u64,
    reply_latency: LatencyStats,
}

impl Bridge {
    fn new(
        ctx: &RoleContext,
        layout: Arc<CanLayout>,
        buses: Vec<Arc<dyn CanBus>>,
        transmitters: Vec<Option<Box<dyn CanTx>>>,
        events: Receiver<RxEvent>,
        rx_overflow: Arc<AtomicU64>,
    ) -> Self {
        let config = &ctx.config;
        let now = monotonic_ns();
        let monitors = layout
            .buses
            .iter()
            .map(|b| BusMonitor::new(b.bitrate_bps, config.proprio.bus_retry_ms, now))
            .collect();
        let names = layout
            .buses
            .iter()
            .map(|b| BusCounterNames::new(&b.name))
            .collect();
        Self {
            needs_enter: vec![true; layout.buses.len()],
            assembler: StateAssembler::new(layout.dof, config.proprio.joint_timeout_ms),
            layout,
            buses,
            transmitters,
            events,
            rx_overflow,
            monitors,
            names,
            command: JointCommand::zeroed_box(),
            command_rx_ns: 0,
            command_timeout_ns: (config.proprio.command_timeout_ms * 1e6) as u64,
            reply_window: Duration::from_secs_f64(config.proprio.reply_window_ms / 1000.0),
            hold_kd: config.executor.safe_damping_nm_s_per_rad,
            guard: CommandGuard::new(GuardLimits::from_config(config)),
            held_mask: 0,
            hold_since_ns: 0,
            guard_clamps_logged: 0,
            last_guard_log_ns: 0,
            last_guard_clamp_ns: 0,
            guard_clamps_seen: 0,
            commands_received: 0,
            commands_wrong_dof: 0,
            hold_cycles: 0,
            out_of_range_fields: 0,
            non_finite_holds: 0,
            reply_latency: LatencyStats::default(),
        }
    }

    fn run(&mut self, ctx: &RoleContext) -> Result<(), RoleError> {
        let config = &ctx.config;
        let dof = self.layout.dof;
        let mut executor_commands = ctx.ipc.subscriber::<JointCommandTopic>()?;
        let mut state_out = ctx.ipc.publisher::<ProprioStateTopic>()?;
        let mut health = ctx.health()?;
        let mut timer = PeriodicTimer::new(config.proprio.bus_rate_hz);
        let mut jitter = LatencyStats::default();
        let mut cycle_cost = LatencyStats::default();
        let mut transmit_cost = LatencyStats::default();
        let mut published = 0u64;
        let mut cycle_replies: Vec<u64> = Vec::with_capacity(4 * dof);
        let guard_names: Vec<String> = config
            .robot
            .joints
            .iter()
            .map(|j| format!("guard_clamp.{}", j.name))
            .collect();
        tracing::info!(
            dof,
            buses = self.layout.buses.len(),
            rate_hz = config.proprio.bus_rate_hz,
            "proprio: CAN bridge running"
        );

        while !ctx.stop.is_raised() {
            let wake = timer.wait();
            jitter.record_ns(wake.lateness_ns);
            health.loop_iteration();
            let cycle_start = Instant::now();

            // Read. Every command passes the guard in the order it was sent, so two arriving
            // in one cycle are each measured from the one before.
            let _ = executor_commands
                .for_each(|cmd| {
                    self.commands_received += 1;
                    if cmd.n_joints as usize == dof {
                        *self.command = *cmd;
                        guard_command(&mut self.guard, &mut self.command, &self.assembler, dof);
                        self.command_rx_ns = monotonic_ns();
                    } else {
                        self.commands_wrong_dof += 1;
                    }
                })
                .map_err(|e| tracing::warn!("proprio: {e}"));
            self.log_guard_clamps();

            // Write.
            let send_ns = monotonic_ns();
            let fresh = self.command_rx_ns != 0
                && send_ns.saturating_sub(self.command_rx_ns) <= self.command_timeout_ns;
            if !fresh {
                self.hold_cycles += 1;
            }
            let expected = self.transmit(fresh, send_ns);
            transmit_cost.record_ns(monotonic_ns().saturating_sub(send_ns));

            // Collect.
            let deadline = cycle_start + self.reply_window;
            let mut replies = 0usize;
            cycle_replies.clear();
            loop {
                let event = if replies >= expected {
                    match self.events.try_recv() {
                        Ok(event) => event,
                        Err(_) => break,
                    }
                } else {
                    match self.events.recv_deadline(deadline) {
                        Ok(event) => event,
                        Err(RecvTimeoutError::Timeout) => break,
                        Err(RecvTimeoutError::Disconnected) => break,
                    }
                };
                // Only replies to this cycle's commands count towards it: a late reply of the
                // previous cycle must not end the wait early (that would lock the bridge one
                // cycle behind).
                if self.handle(event) && event.t_ns >= send_ns {
                    replies += 1;
                    cycle_replies.push(event.t_ns);
                }
            }

            // Publish.
            let now = monotonic_ns();
            let mut valid_mask = 0u64;
            let mut all_valid = false;
            let layout = &self.layout;
            let assembler = &self.assembler;
            let monitors = &mut self.monitors;
            let (held_mask, hold_since_ns) = (self.held_mask, self.hold_since_ns);
            let sent = state_out.send_with(now, |state| {
                valid_mask = assembler.fill(now, state);
                state.held_mask = held_mask;
                state.hold_since_ns = hold_since_ns;
                state.n_buses = layout.buses.len() as u32;
                for (b, bus) in layout.buses.iter().enumerate() {
                    for slot in &bus.joints {
                        if transmitted_this_cycle(monitors, b)
                            && assembler.reply_t_ns(slot.joint_index) < send_ns
                        {
                            monitors[b].counters.reply_timeouts += 1;
                        }
                    }
                    state.buses[b] = monitors[b].counters(now);
                }
                all_valid = state.all_valid();
            });
            match sent {
                Ok(_) => {
                    published += 1;
                    health.output(now);
                    for t in cycle_replies.drain(..) {
                        self.reply_latency.record_ns(now.saturating_sub(t));
                    }
                }
                Err(e) => tracing::warn!("proprio: {e}"),
            }
            cycle_cost.record_ns(cycle_start.elapsed().as_nanos() as u64);

            timer.finished();
            let schedule = timer.schedule();
            // A guard clamp keeps the role degraded for a while: someone must look.
            let recent_clamp = self.last_guard_clamp_ns != 0
                && now.saturating_sub(self.last_guard_clamp_ns) < GUARD_DEGRADED_NS;
            let role_state = if all_valid && !recent_clamp {
                RoleState::Ok
            } else {
                RoleState::Degraded
            };
            let overflow = self.rx_overflow.load(Ordering::Relaxed);
            health.maybe_publish(now, role_state, |h| {
                report_loop_timing(h, schedule, &jitter);
                report_latency(h, &self.reply_latency);
                h.push_counter("states_published", published);
                h.push_counter("commands_received", self.commands_received);
                h.push_counter("commands_wrong_dof", self.commands_wrong_dof);
                h.push_counter("hold_cycles", self.hold_cycles);
                h.push_counter("out_of_range_fields", self.out_of_range_fields);
                h.push_counter("non_finite_holds", self.non_finite_holds);
                h.push_counter("guard_clamps", self.guard.total_clamps());
                h.push_counter("guard_refused", self.guard.refused());
                for (j, name) in guard_names.iter().enumerate() {
                    let n = self.guard.clamps(j);
                    if n > 0 {
                        h.push_counter(name, n);
                    }
                }
                h.push_counter("rx_queue_overflow", overflow);
                h.push_counter("valid_joints", u64::from(valid_mask.count_ones()));
                // Cycle = read + transmit + wait for replies + publish; transmit = encoding and
                // sending every joint's frame; reply latency = reply frame received → state
                // published.
                h.push_counter("cycle_cost_us_p50", cycle_cost.quantile_us(0.5) as u64);
                h.push_counter("cycle_cost_us_p99", cycle_cost.quantile_us(0.99) as u64);
                h.push_counter("transmit_us_p50", transmit_cost.quantile_us(0.5) as u64);
                h.push_counter("transmit_us_p99", transmit_cost.quantile_us(0.99) as u64);
                h.push_counter(
                    "reply_latency_us_p50",
                    self.reply_latency.quantile_us(0.5) as u64,
                );
                h.push_counter(
                    "reply_latency_us_p99",
                    self.reply_latency.quantile_us(0.99) as u64,
                );
                for (monitor, names) in self.monitors.iter().zip(&self.names) {
                    let c = &monitor.counters;
                    h.push_counter(&names.frames_tx, c.frames_tx);
                    h.push_counter(&names.frames_rx, c.frames_rx);
                    h.push_counter(&names.error_frames, c.error_frames);
                    h.push_counter(&names.decode_errors, c.decode_errors);
                    h.push_counter(&names.reply_timeouts, c.reply_timeouts);
                    h.push_counter(&names.load_permille, u64::from(c.load_permille));
                    h.push_counter(&names.bus_state, u64::from(c.bus_state));
                    h.push_counter(&names.recoveries, monitor.recoveries);
                    h.push_counter(&names.tx_queue_full, monitor.tx_queue_full);
                }
            });
        }
        // Leave every joint damped, not limp: exiting motor mode would drop a standing robot.
        let now = monotonic_ns();
        self.transmit(false, now);
        health.publish_stopping();
        Ok(())
    }

    /// Sends this cycle's frames on every bus that may transmit; returns how many replies to
    /// expect.
    fn transmit(&mut self, fresh: bool, now_ns: u64) -> usize {
        let mut expected = 0;
        let mut held = 0u64;
        for b in 0..self.layout.buses.len() {
            let monitor = &mut self.monitors[b];
            if !monitor.should_transmit(now_ns) {
                continue;
            }
            let Some(tx) = self.transmitters[b].as_mut() else {
                // The transmitter failed earlier; reopen it on the retry.
                match self.buses[b].open_tx() {
                    Ok(tx) => self.transmitters[b] = Some(tx),
                    Err(e) => {
                        tracing::debug!(bus = self.buses[b].name(), "proprio: reopen failed: {e}");
                        continue;
                    }
                }
                continue;
            };
            let bus = &self.layout.buses[b];
            let mut failed = None;
            if self.needs_enter[b] {
                for slot in &bus.joints {
                    match tx.send(&CanLayout::special_frame(slot, SpecialFrame::Enter)) {
                        Ok(()) => monitor.sent(8),
                        Err(e) => failed = Some(e),
                    }
                }
                self.needs_enter[b] = false;
            }
            let command = fresh.then_some(&*self.command);
            for slot in &bus.joints {
                let (frame, out_of_range, non_finite) = CanLayout::command_frame(
                    slot,
                    command,
                    self.assembler.q_rad(slot.joint_index),
                    self.hold_kd,
                );
                self.out_of_range_fields += u64::from(out_of_range);
                self.non_finite_holds += u64::from(non_finite);
                if command.is_none() || non_finite {
                    self.guard.held(slot.joint_index);
                    held |= 1u64 << slot.joint_index;
                }
                match tx.send(&frame) {
                    Ok(()) => {
                        monitor.sent(8);
                        expected += 1;
                    }
                    Err(e) => failed = Some(e),
                }
            }
            if let Err(e) = tx.flush() {
                failed = Some(e);
            }
            if let Some(error) = failed {
                let transition = monitor.send_failed(&error, now_ns);
                let down = monitor.state == eatr_drivers::can::BusState::Down;
                self.log_transition(b, transition, &error.to_string());
                if down {
                    self.transmitters[b] = None;
                }
            }
        }
        if held == 0 {
            self.hold_since_ns = 0;
        } else if self.hold_since_ns == 0 {
            self.hold_since_ns = now_ns.max(1);
        }
        self.held_mask = held;
        expected
    }

    /// Logs, as an error and at most once a second, that the guard had to clamp: the executor
    /// sent a command outside its own limits.
    fn log_guard_clamps(&mut self) {
        let total = self.guard.total_clamps();
        let now = monotonic_ns();
        if total > self.guard_clamps_seen {
            self.guard_clamps_seen = total;
            self.last_guard_clamp_ns = now;
        }
        if total > self.guard_clamps_logged && now - self.last_guard_log_ns >= 1_000_000_000 {
            tracing::error!(
                clamps = total,
                new = total - self.guard_clamps_logged,
                "proprio: command guard clamped executor targets (a step beyond the velocity \
                 limit or a target outside the position limits): the executor broke its \
                 invariant; see guard_clamp.<joint> in `eatrctl status --json`"
            );
            self.guard_clamps_logged = total;
            self.last_guard_log_ns = now;
        }
    }

    /// Takes one receive event; `true` when it was a joint reply.
    fn handle(&mut self, event: RxEvent) -> bool {
        match event.kind {
            RxKind::Item {
                decoded,
                data_bytes,
            } => {
                let transition =
                    self.monitors[event.bus].received(&decoded, data_bytes, event.t_ns);
                if transition == BusTransition::Recovered {
                    self.needs_enter[event.bus] = true;
                }
                self.log_transition(event.bus, transition, "");
                if let Decoded::Invalid(why) = decoded {
                    tracing::debug!(
                        bus = self.buses[event.bus].name(),
                        ?why,
                        "proprio: frame refused"
                    );
                }
                self.assembler.apply(&decoded, event.t_ns);
                matches!(decoded, Decoded::Reply { .. })
            }
            RxKind::Down => {
                let transition = self.monitors[event.bus].receive_failed(event.t_ns);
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

/// Passes `command` through the guard, joint by joint; a joint the guard cannot check gets a
/// non-finite target, which the bridge damps.
fn guard_command(
    guard: &mut CommandGuard,
    command: &mut JointCommand,
    assembler: &StateAssembler,
    dof: usize,
) {
    for j in 0..dof {
        let limited = guard.limit(
            j,
            f64::from(command.q_target_rad[j]),
            f64::from(command.kp_nm_per_rad[j]),
            assembler.q_rad(j),
        );
        command.q_target_rad[j] = limited.map_or(f32::NAN, |q| q as f32);
    }
}

/// Whether bus `b` sent commands this cycle (a failed bus between probes did not).
fn transmitted_this_cycle(monitors: &[BusMonitor], b: usize) -> bool {
    matches!(
        monitors[b].state,
        eatr_drivers::can::BusState::Active | eatr_drivers::can::BusState::ErrorPassive
    )
}

/// Publishes the proprioception of `proprio.replay` instead of running the bridge: each state
/// when its recorded stamp is due (see [`crate::replay`]), so the policy sees a recorded run
/// again. Nothing is sent on any bus; commands are ignored. At the end (without
/// `camera.replay.loop`) the role stays up, reports `replay finished`, and the executor goes
/// SAFE on stale proprioception, as designed.
fn run_replay(ctx: RoleContext) -> Result<(), RoleError> {
    let config = &ctx.config;
    let path = config.proprio.replay.clone().expect("checked by run");
    let (reader, schedule) = crate::replay::open(&path, config.camera.replay.looping)?;
    let states = reader
        .proprio_states()
        .map_err(|e| RoleError::Setup(e.to_string()))?;
    let dof = config.robot.dof();
    if let Some(s) = states.iter().find(|s| s.n_joints as usize != dof) {
        return Err(RoleError::Setup(format!(
            "{}: state {} has {} joints, the config's robot has {dof}",
            path.display(),
            s.header.seq,
            s.n_joints
        )));
    }
    ctx.apply_rt();
    let mut player = schedule.player(states.iter().map(|s| s.header.t_ns).collect());
    let mut publisher = ctx.ipc.publisher::<ProprioStateTopic>()?;
    let mut health = ctx.health()?;
    let mut send_failures = 0u64;
    let name = path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    tracing::info!(file = %path.display(), states = states.len(), "proprio: replaying a recording (no CAN)");
    let mut finished = false;
    while !ctx.stop.is_raised() {
        let next = if finished {
            None
        } else {
            player.next(monotonic_ns())
        };
        if next.is_none() && !finished {
            finished = true;
            tracing::info!(skipped = player.skipped(), "proprio: replay finished");
        }
        let due = next.map_or(monotonic_ns() + 200_000_000, |(_, due)| due);
        let report = |health: &mut crate::runtime::HealthReporter,
                      now: u64,
                      sent: u64,
                      failures: u64,
                      player: &eatr_recording::replay::Player| {
            let state = if finished {
                RoleState::Degraded
            } else {
                RoleState::Ok
            };
            health.maybe_publish(now, state, |h| {
                let end = if finished { ": finished" } else { "" };
                h.set_detail(&format!("replay {name}{end}"));
                h.push_counter("states_sent", sent);
                h.push_counter("states_skipped_late", player.skipped());
                h.push_counter("send_failures", failures);
                h.push_counter("laps", player.laps());
            });
        };
        let sent_so_far = publisher.next_seq() - 1;
        if !crate::replay::wait_until(due, &ctx.stop, |now| {
            health.loop_iteration();
            report(&mut health, now, sent_so_far, send_failures, &player);
        }) {
            break;
        }
        let Some((index, due)) = next else {
            continue;
        };
        let recorded = &states[index];
        match publisher.send_with(due, |s| {
            let header = s.header;
            s.copy_from(recorded);
            s.header = header;
            // The recorded bridge's holds are stamped on another run's clock, and no bridge
            // here holds anything.
            s.held_mask = 0;
            s.hold_since_ns = 0;
        }) {
            Ok(_) => health.output(due),
            Err(e) => {
                send_failures += 1;
                tracing::warn!("proprio: {e}");
            }
        }
        health.loop_iteration();
        report(
            &mut health,
            monotonic_ns(),
            publisher.next_seq() - 1,
            send_failures,
            &player,
        );
    }
    health.publish_stopping();
    Ok(())
}
