//! The MuJoCo engine's publications: the world state on `sim/state` (the renderer in capture
//! draws it, the expert plans on it) and the task truth on `sim/task` (the task monitor and the
//! expert judge by it), each at its configured rate, from a copy taken under the devices' lock
//! so the CAN replies wait only for the copy.

use std::sync::{Arc, Mutex};

use eatr_drivers::can::SimActuators;
use eatr_drivers::sim::{JointPhysics, SimRobot};
use eatr_shm_schema::ipc::Publisher;
use eatr_sim::live::WorldPhysics;
use eatr_sim::topics::{SimTaskSample, SimTaskTopic, SimWorldSample, SimWorldTopic};
use eatr_sim::{task_truth, SimState, TaskParams, TaskTruth};

use super::devices::lock;
use crate::runtime::{RoleContext, RoleError};

/// A physics the role can run: the first-order joints publish nothing else, the MuJoCo world
/// its state.
pub(super) trait Engine: JointPhysics + 'static {
    fn world(&self) -> Option<&dyn WorldPhysics> {
        None
    }
}

impl Engine for SimRobot {}

impl Engine for Box<dyn WorldPhysics> {
    fn world(&self) -> Option<&dyn WorldPhysics> {
        Some(&**self)
    }
}

pub(super) struct WorldOut {
    states: Publisher<SimWorldSample>,
    tasks: Publisher<SimTaskSample>,
    params: TaskParams,
    world_period_ns: u64,
    task_period_ns: u64,
    next_world_ns: u64,
    next_task_ns: u64,
    scratch: Box<SimState>,
    last_truth: Option<TaskTruth>,
    start_sim_s: f64,
    unstable_steps: u64,
    send_failures: u64,
}

fn period_ns(rate_hz: f64) -> u64 {
    (1e9 / rate_hz).round() as u64
}

impl WorldOut {
    pub(super) fn new(ctx: &RoleContext, start_sim_s: f64) -> Result<Self, RoleError> {
        let sim = &ctx.config.simrobot;
        Ok(Self {
            states: ctx.ipc.publisher::<SimWorldTopic>()?,
            tasks: ctx.ipc.publisher::<SimTaskTopic>()?,
            params: TaskParams::from_config(&ctx.config),
            world_period_ns: period_ns(sim.world_rate_hz),
            task_period_ns: period_ns(sim.task_rate_hz),
            next_world_ns: 0,
            next_task_ns: 0,
            scratch: Box::new(SimState::empty()),
            last_truth: None,
            start_sim_s,
            unstable_steps: 0,
            send_failures: 0,
        })
    }

    /// Publishes the state and the truth when each is due at `now_ns`.
    pub(super) fn publish_due<P: Engine>(
        &mut self,
        now_ns: u64,
        devices: &Arc<Mutex<SimActuators<P>>>,
    ) {
        let world_due = now_ns >= self.next_world_ns;
        let task_due = now_ns >= self.next_task_ns;
        if !world_due && !task_due {
            return;
        }
        {
            let d = lock(devices);
            let Some(world) = d.robot().world() else {
                return;
            };
            world.state_into(&mut self.scratch);
            self.unstable_steps = world.unstable_steps();
        }
        if world_due {
            self.next_world_ns = next_due(self.next_world_ns, self.world_period_ns, now_ns);
            let state = &*self.scratch;
            if let Err(e) = self.states.send_with(now_ns, |s| s.state = *state) {
                self.send_failures += 1;
                tracing::debug!("simrobot: sim/state not sent: {e}");
            }
        }
        if task_due {
            self.next_task_ns = next_due(self.next_task_ns, self.task_period_ns, now_ns);
            let truth = task_truth(&self.scratch, &self.params);
            if let Err(e) = self.tasks.send_with(now_ns, |t| t.set(&truth)) {
                self.send_failures += 1;
                tracing::debug!("simrobot: sim/task not sent: {e}");
            }
            self.last_truth = Some(truth);
        }
    }

    /// The health detail: episode, simulated time, what the task truth says.
    pub(super) fn detail(&self) -> String {
        let s = &*self.scratch;
        let mut text = format!(
            "mujoco seed={} {} {} t={:.1}s",
            s.seed,
            s.condition(),
            s.positions(),
            s.t_s() - self.start_sim_s
        );
        if let Some(t) = &self.last_truth {
            let placed = t.placed_in.map_or("none", |b| b.as_str());
            text.push_str(&format!(
                " grasp={} in={placed} home={}",
                u8::from(t.grasped),
                u8::from(t.returned)
            ));
        }
        if self.unstable_steps > 0 {
            text.push_str(&format!(" unstable_steps={}", self.unstable_steps));
        }
        if self.send_failures > 0 {
            text.push_str(&format!(" send_failures={}", self.send_failures));
        }
        text
    }
}

/// The next deadline of a schedule of `period_ns` after `now_ns`, without a burst after a stall.
fn next_due(due_ns: u64, period_ns: u64, now_ns: u64) -> u64 {
    let next = due_ns.saturating_add(period_ns);
    if next <= now_ns {
        now_ns + period_ns
    } else {
        next
    }
}
