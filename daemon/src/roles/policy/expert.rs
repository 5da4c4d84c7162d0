//! `policy.kind = "expert"`: the MuJoCo world's scripted expert as the policy. It reads the
//! world's privileged state (`sim/state`) and task truth (`sim/task`), plans in task space with
//! MuJoCo's kinematics (its own model copy) and yields chunks exactly as the network does, so
//! the executor's stitching and every guard run on its output.

use eatr_shm_schema::ipc::Subscriber;
use eatr_sim::instruction::basket_target;
use eatr_sim::live::ChunkExpert;
use eatr_sim::topics::{SimTaskSample, SimTaskTopic, SimWorldSample, SimWorldTopic};
use eatr_sim::{JointState, SimState, TaskTruth};

use crate::runtime::{RoleContext, RoleError};

/// The expert and what it reads of the world.
pub(super) struct ExpertEngine {
    expert: Box<dyn ChunkExpert>,
    states: Subscriber<SimWorldSample>,
    tasks: Subscriber<SimTaskSample>,
    state: Box<SimState>,
    truth: Option<TaskTruth>,
    have_state: bool,
    /// The task's description: it names the basket before the sequencer's per-subtask
    /// instructions do (the expert picks its hand at its first chunk).
    task_description: String,
    dof: usize,
    /// Samples of `sim/state` or `sim/task` that failed their checks.
    pub(super) bad_world_samples: u64,
    /// Policy ticks without a world state or truth yet.
    pub(super) no_world: u64,
}

impl ExpertEngine {
    pub(super) fn new(ctx: &RoleContext) -> Result<Self, RoleError> {
        let config = &ctx.config;
        let expert = eatr_sim::live::open_expert(config)
            .map_err(|e| RoleError::Setup(format!("policy: expert: {e}")))?;
        let task_description = config
            .task()
            .ok()
            .flatten()
            .map(|(task, _)| task.description)
            .unwrap_or_default();
        Ok(Self {
            expert,
            states: ctx.ipc.subscriber::<SimWorldTopic>()?,
            tasks: ctx.ipc.subscriber::<SimTaskTopic>()?,
            state: Box::new(SimState::empty()),
            truth: None,
            have_state: false,
            task_description,
            dof: config.robot.dof(),
            bad_world_samples: 0,
            no_world: 0,
        })
    }

    pub(super) fn horizon(&self) -> usize {
        eatr_sim::live::EXPERT_CHUNK_ROWS
    }

    pub(super) fn phase_name(&self) -> &'static str {
        self.expert.phase_name()
    }

    /// Takes the newest world state and truth.
    fn read_world(&mut self) {
        let state = &mut *self.state;
        let mut fresh_state = None;
        if let Ok(Some(checked)) = self.states.with_latest(|s| {
            let ok = s.state.check();
            if ok.is_ok() {
                *state = s.state;
            }
            ok
        }) {
            fresh_state = Some(checked);
        }
        match fresh_state {
            Some(Ok(())) => self.have_state = true,
            Some(Err(e)) => self.bad(&e),
            None => {}
        }
        if let Ok(Some(truth)) = self.tasks.with_latest(|t| t.truth()) {
            match truth {
                Ok(truth) => self.truth = Some(truth),
                Err(e) => self.bad(&e),
            }
        }
    }

    fn bad(&mut self, e: &str) {
        self.bad_world_samples += 1;
        if self.bad_world_samples.is_power_of_two() {
            tracing::warn!(count = self.bad_world_samples, "policy: expert: {e}");
        }
    }

    /// The chunk for `obs_tick` into `targets` (horizon x dof); `false` without a world yet.
    pub(super) fn compute(
        &mut self,
        obs_tick: u64,
        instruction: &str,
        targets: &mut [f64],
    ) -> bool {
        self.read_world();
        let Some(truth) = self.truth.as_ref().filter(|_| self.have_state) else {
            self.no_world += 1;
            return false;
        };
        if self.state.njoints as usize != self.dof {
            self.bad(&format!(
                "the world has {} joints, the config {}",
                self.state.njoints, self.dof
            ));
            return false;
        }
        let joints = JointState::from_state(&self.state);
        // Until an instruction names a basket, the task's description does.
        let text = if basket_target(instruction).is_none() && !self.task_description.is_empty() {
            format!("{instruction}; {}", self.task_description)
        } else {
            instruction.to_string()
        };
        let chunk = self.expert.chunk(obs_tick, truth, &joints, &text);
        for (k, row) in targets.chunks_exact_mut(self.dof).enumerate() {
            for (dst, src) in row.iter_mut().zip(chunk.row(k)) {
                *dst = f64::from(*src);
            }
        }
        true
    }
}
