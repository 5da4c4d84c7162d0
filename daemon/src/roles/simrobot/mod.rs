//! `simrobot`: the simulated robot as CAN devices on the configured buses (SocketCAN or the
//! shared-memory simulation bus, the same frames either way).
//!
//! Two engines (`simrobot.engine`): the MuJoCo task world of `eatr-sim` (the humanoid's
//! dynamics under the MIT law, the bottle, the baskets), whose state it also publishes on
//! `<prefix>/sim/state` at `simrobot.world_rate_hz` (capture renders from it) and whose task
//! truth on `<prefix>/sim/task` at `simrobot.task_rate_hz`; or the first-order joints.
//!
//! The main thread steps the physics at `simrobot.physics_rate_hz`, sends the
//! IMU's quaternion frame at `proprio.imu_rate_hz` on its bus, and serves fault requests on
//! `<prefix>/sim/robot/faults` (`eatrctl sim-fault`). One thread per bus answers every MIT-mode
//! frame addressed to one of its motors at once (like real actuators, which reply within
//! microseconds) from [`SimActuators`]: enter/exit/zero honoured, faults injected — reply drops,
//! corrupt replies, dead motors, bus-off with a restart.

use std::sync::{Arc, Mutex};

use eatr_drivers::can::{apply_fault_spec, open_bus, CanBus, CanLayout, CanTx, SimActuators};
use eatr_drivers::sim::{JointPhysics, SimRobot};
use eatr_rt_config::SimEngine;
use eatr_shm_schema::control_port::{ControlAnswer, ControlServer};
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::services::sim_fault_service_name;
use eatr_shm_schema::{ControlKind, Mode, RoleState};

use crate::runtime::{self, Cycle, Outputs, Pace, Role, RoleContext, RoleError, StopFlag};
use eatr_shm_schema::health::SimrobotHealth;

mod devices;
mod world;
use devices::lock;
use world::{Engine, WorldOut};

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let config = &ctx.config;
    match config.simrobot.engine {
        SimEngine::FirstOrder => run_engine(&ctx, SimRobot::new(config), None),
        SimEngine::Mujoco => {
            let world = eatr_sim::live::open_world(config)
                .map_err(|e| RoleError::Setup(format!("simrobot: {e}")))?;
            let out = WorldOut::new(&ctx, world.time_s())?;
            tracing::info!(
                seed = world.spec().seed,
                condition = %world.spec().condition,
                positions = %world.spec().positions,
                "simrobot: MuJoCo task world"
            );
            run_engine(&ctx, world, Some(out))
        }
    }
}

fn run_engine<P: Engine>(
    ctx: &RoleContext,
    physics: P,
    world_out: Option<WorldOut>,
) -> Result<(), RoleError> {
    let config = &ctx.config;
    let sim = &config.simrobot;
    let layout =
        CanLayout::from_config(config).map_err(|e| RoleError::Setup(format!("simrobot: {e}")))?;
    let buses: Vec<Arc<dyn CanBus>> = (0..layout.buses.len())
        .map(|b| Arc::from(open_bus(config, ctx.ipc.options(), b)))
        .collect();
    let imu_tx = buses[layout.imu_bus]
        .open_tx()
        .map_err(|e| RoleError::Setup(format!("simrobot: IMU bus: {e}")))?;
    let devices = Arc::new(Mutex::new(SimActuators::with_physics(
        config,
        layout.clone(),
        physics,
    )));
    ctx.apply_rt();

    let threads = devices::start(&buses, &devices, &ctx.stop)?;

    let faults = ControlServer::on_service(
        &ctx.ipc,
        &sim_fault_service_name(&ctx.ipc.options().service_prefix),
    )?;
    tracing::info!(
        dof = layout.dof,
        rate_hz = sim.physics_rate_hz,
        engine = sim.engine.as_str(),
        buses = buses.len(),
        transport = %buses[0].describe(),
        "simrobot: simulated actuators and IMU on CAN"
    );
    let mut role = SimRobotRole {
        config: ctx.config.clone(),
        devices,
        imu_tx,
        faults,
        dt_s: 1.0 / sim.physics_rate_hz,
        imu_period_ns: (1e9 / config.proprio.imu_rate_hz) as u64,
        next_imu_ns: monotonic_ns(),
        imu_frames: 0,
        imu_send_errors: 0,
        fault_requests: 0,
        imu_this_cycle: false,
        threads,
        stop_flag: ctx.stop.clone(),
        world_out,
    };
    let pace = Pace::Periodic {
        rate_hz: sim.physics_rate_hz,
    };
    runtime::run(ctx, pace, &mut role)
}

/// The physics loop: steps the physics, sends the IMU frame when due, serves faults, publishes
/// the MuJoCo world.
struct SimRobotRole<P: JointPhysics> {
    config: eatr_rt_config::Config,
    devices: Arc<Mutex<SimActuators<P>>>,
    imu_tx: Box<dyn CanTx>,
    faults: ControlServer,
    dt_s: f64,
    imu_period_ns: u64,
    next_imu_ns: u64,
    imu_frames: u64,
    imu_send_errors: u64,
    fault_requests: u64,
    /// An IMU frame was due this cycle.
    imu_this_cycle: bool,
    threads: Vec<std::thread::JoinHandle<()>>,
    /// Raised when the loop ends for any reason, so the bus threads end too.
    stop_flag: StopFlag,
    /// The MuJoCo engine's publications.
    world_out: Option<WorldOut>,
}

impl<P: Engine> SimRobotRole<P> {
    fn serve_faults(&mut self) {
        let (config, devices, fault_requests) =
            (&self.config, &self.devices, &mut self.fault_requests);
        let _ = self
            .faults
            .serve(|request| {
                *fault_requests += 1;
                let text = request.text().unwrap_or("");
                let accepted_kind = matches!(request.kind(), Ok(ControlKind::SimFault));
                let mut d = lock(devices);
                let outcome = if accepted_kind {
                    apply_fault_spec(text, config, &mut d.faults, monotonic_ns())
                        .map_err(|e| e.to_string())
                } else {
                    Err("the simulated robot only serves sim-fault requests".into())
                };
                let message = match &outcome {
                    Ok(()) => {
                        let summary = d.faults.describe(config, monotonic_ns());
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
    }
}

impl<P: Engine> Role for SimRobotRole<P> {
    type Health = SimrobotHealth;

    fn name(&self) -> &'static str {
        "simrobot"
    }

    fn update(&mut self, cycle: &Cycle) {
        let now = cycle.now_ns;
        let imu = {
            let mut d = lock(&self.devices);
            d.step(self.dt_s);
            if now >= self.next_imu_ns {
                self.next_imu_ns += self.imu_period_ns;
                if self.next_imu_ns < now {
                    self.next_imu_ns = now + self.imu_period_ns;
                }
                d.imu_frame(now)
            } else {
                None
            }
        };
        self.imu_this_cycle = imu.is_some();
        if let Some(frame) = imu {
            match self.imu_tx.send(&frame).and_then(|()| self.imu_tx.flush()) {
                Ok(()) => self.imu_frames += 1,
                Err(e) => {
                    self.imu_send_errors += 1;
                    tracing::debug!("simrobot: IMU frame not sent: {e}");
                }
            }
        }
        self.serve_faults();
        if let Some(out) = self.world_out.as_mut() {
            out.publish_due(now, &self.devices);
        }
    }

    fn write(&mut self, cycle: &Cycle, out: &mut Outputs) {
        // The IMU frame is the role's own output; the replies go out from the bus threads.
        if self.imu_this_cycle {
            out.sent(cycle.now_ns);
        }
    }

    fn report(&self, h: &mut SimrobotHealth) -> RoleState {
        let counters = lock(&self.devices).counters;
        h.counters.commands = counters.commands;
        h.counters.special_frames = counters.specials;
        h.counters.replies = counters.replies;
        h.counters.replies_dropped = counters.dropped;
        h.counters.replies_corrupted = counters.corrupted;
        h.counters.frames_undecodable = counters.undecodable;
        h.counters.imu_frames = self.imu_frames;
        h.counters.imu_send_errors = self.imu_send_errors;
        h.counters.fault_requests = self.fault_requests;
        if let Some(out) = &self.world_out {
            h.common.set_detail(&out.detail());
        }
        RoleState::Ok
    }

    fn stop(&mut self) {
        self.stop_flag.raise();
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}
