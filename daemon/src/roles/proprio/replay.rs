//! Publishes the proprioception of `proprio.replay` instead of running the bridge: each state
//! when its recorded stamp is due (see [`crate::replay`]), so the policy sees a recorded run
//! again. Nothing is sent on any bus; commands are ignored. At the end (without
//! `camera.replay.loop`) the role stays up, reports `replay finished`, and the executor goes
//! SAFE on stale proprioception, as designed.

use eatr_recording::replay::Player;
use eatr_shm_schema::ipc::Publisher;
use eatr_shm_schema::services::ProprioStateTopic;
use eatr_shm_schema::{ProprioState, RoleState, ZeroValid};
use std::time::Duration;

use crate::replay::wait_until;
use crate::runtime::{self, Cycle, Outputs, Pace, Role, RoleContext, RoleError, StopFlag};
use eatr_shm_schema::health::ProprioHealth;

/// How long the finished replay sleeps between health samples, ns.
const FINISHED_WAIT_NS: u64 = 200_000_000;

pub(super) fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let config = &ctx.config;
    let path = config
        .proprio
        .replay
        .clone()
        .expect("checked by the caller");
    let (reader, schedule) = crate::replay::open(&path, config.camera.replay.looping)?;
    let states = reader
        .proprio_states()
        .map_err(|e| RoleError::Setup(e.to_string()))?
        .into_iter()
        .map(|s| *s)
        .collect::<Vec<ProprioState>>();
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
    tracing::info!(file = %path.display(), states = states.len(), "proprio: replaying a recording (no CAN)");
    let mut role = ProprioReplay {
        player: schedule.player(states.iter().map(|s| s.header.t_ns).collect()),
        states,
        publisher: ctx.ipc.publisher::<ProprioStateTopic>()?,
        name: path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
        due: None,
        finished: false,
        send_failures: 0,
    };
    let pace = Pace::Driven {
        max_wait: Duration::from_millis(50),
    };
    runtime::run(&ctx, pace, &mut role)
}

struct ProprioReplay {
    states: Vec<ProprioState>,
    player: Player,
    publisher: Publisher<ProprioState>,
    name: String,
    /// The state due next and when.
    due: Option<(usize, u64)>,
    finished: bool,
    send_failures: u64,
}

impl Role for ProprioReplay {
    type Health = ProprioHealth;

    fn name(&self) -> &'static str {
        "proprio"
    }

    fn wait(&mut self, until_ns: u64, stop: &StopFlag) -> bool {
        let now = eatr_shm_schema::ipc::monotonic_ns();
        if self.due.is_none() && !self.finished {
            self.due = self.player.next(now);
            if self.due.is_none() {
                self.finished = true;
                tracing::info!(skipped = self.player.skipped(), "proprio: replay finished");
            }
        }
        let due = self.due.map_or(now + FINISHED_WAIT_NS, |(_, due)| due);
        wait_until(due.min(until_ns), stop, |_| {})
            && self.due.is_some()
            && eatr_shm_schema::ipc::monotonic_ns() >= due
    }

    fn write(&mut self, cycle: &Cycle, out: &mut Outputs) {
        if cycle.idle {
            return;
        }
        let Some((index, due)) = self.due.take() else {
            return;
        };
        let recorded = &self.states[index];
        match self.publisher.send_with(due, |s| {
            let header = s.header;
            s.copy_from(recorded);
            s.header = header;
            // The recorded bridge's holds are stamped on another run's clock, and no bridge
            // here holds anything.
            s.held_mask = 0;
            s.hold_since_ns = 0;
        }) {
            Ok(_) => out.sent(due),
            Err(e) => {
                self.send_failures += 1;
                tracing::warn!("proprio: {e}");
            }
        }
    }

    fn report(&self, h: &mut ProprioHealth) -> RoleState {
        h.counters.replaying = 1;
        let end = if self.finished { ": finished" } else { "" };
        h.common.set_detail(&format!("replay {}{end}", self.name));
        h.counters.states_sent = self.publisher.next_seq() - 1;
        h.counters.states_skipped_late = self.player.skipped();
        h.counters.send_failures = self.send_failures;
        h.counters.laps = self.player.laps();
        if self.finished {
            RoleState::Degraded
        } else {
            RoleState::Ok
        }
    }
}
