//! The EATR-Stereo network driving a lockstep episode (`eatrctl sim episode --policy model`):
//! it sees what the policy role sees on the robot — the two head views, rendered at the
//! observation, and the state history at the policy rate built from the joints and the base's
//! orientation — and nothing of the task truth. Its chunk is the network's raw targets, as
//! the policy role publishes them; the executor core guards them as it would on the robot.

use std::path::Path;

use eatr_policy::net::{EatrPolicy, Image};
use eatr_policy::robot::{state_vector, StateHistory};
use eatr_rt_config::{Config, RobotConfig};
use eatr_shm_schema::{ActionChunk, ZeroValid, MAX_DOF, MAX_HORIZON};
use eatr_sim::policy::{LockstepPolicy, PolicyInput};
use eatr_sim::SimError;

/// The network and the inputs it keeps between steps of one episode.
pub struct ModelDriver {
    policy: EatrPolicy,
    robot: RobotConfig,
    history: StateHistory,
    raw_chunk: Vec<f32>,
    state: Vec<f32>,
    q32: Vec<f32>,
    horizon: usize,
    dof: usize,
}

impl ModelDriver {
    /// Loads the weights at `path` for the robot of `config` (the same checks as the policy
    /// role: the network's widths must be the robot's).
    pub fn load(config: &Config, path: &Path, encoders_dir: &Path) -> Result<Self, String> {
        // Its errors name the file.
        let policy = EatrPolicy::load(path, config.policy.model.noise_seed, encoders_dir)
            .map_err(|e| e.to_string())?;
        eatr_policy::robot::check_network_fits(policy.config(), config)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        let net = policy.config();
        let (horizon, dof) = (net.horizon, net.action_dim);
        if horizon > MAX_HORIZON || dof > MAX_DOF {
            return Err(format!(
                "{}: a chunk of {horizon} x {dof} does not fit the executor's {MAX_HORIZON} x \
                 {MAX_DOF}",
                path.display()
            ));
        }
        let history = StateHistory::new(net.history);
        Ok(Self {
            raw_chunk: vec![0.0; horizon * dof],
            state: vec![0.0; config.robot.state_dim()],
            q32: vec![0.0; config.robot.dof()],
            history,
            policy,
            robot: config.robot.clone(),
            horizon,
            dof,
        })
    }

    /// Starts an episode: no states remembered, the sampler's noise from `noise_seed` (so an
    /// episode run again draws the same chunks).
    pub fn reset(&mut self, noise_seed: u64) {
        self.history.clear();
        self.policy.reseed_noise(noise_seed);
    }

    fn fail(&self, message: impl Into<String>) -> SimError {
        SimError::Policy {
            name: self.policy.model_id().to_string(),
            message: message.into(),
        }
    }
}

impl LockstepPolicy for ModelDriver {
    fn name(&self) -> String {
        self.policy.model_id().to_string()
    }

    fn wants_views(&self) -> bool {
        true
    }

    fn sense(&mut self, input: &PolicyInput<'_>) -> Result<(), SimError> {
        let dof = self.robot.dof();
        if input.joints.q_rad.len() < dof {
            return Err(self.fail(format!(
                "{} joints measured, the robot has {dof}",
                input.joints.q_rad.len()
            )));
        }
        for (dst, q) in self.q32.iter_mut().zip(&input.joints.q_rad) {
            *dst = *q as f32;
        }
        let quat = input.base_quat_wxyz.map(|v| v as f32);
        state_vector(&self.robot, &self.q32, quat, &mut self.state);
        self.history.push(self.state.clone());
        Ok(())
    }

    fn chunk(&mut self, input: &PolicyInput<'_>) -> Result<Box<ActionChunk>, SimError> {
        let Some(views) = input.views else {
            return Err(self.fail("no head views at the observation"));
        };
        let (w, h) = (views.width_px as usize, views.height_px as usize);
        let primary = Image::new(w, h, views.left_rgb)
            .ok_or_else(|| self.fail("left view smaller than its size"))?;
        let auxiliary = Image::new(w, h, views.right_rgb)
            .ok_or_else(|| self.fail("right view smaller than its size"))?;
        self.policy
            .set_instruction(input.instruction)
            .map_err(|e| self.fail(e.to_string()))?;
        let history = self.history.states();
        if history.is_empty() {
            return Err(self.fail("observed before any state was sensed"));
        }
        self.policy
            .infer(&primary, &auxiliary, history, &mut self.raw_chunk)
            .map_err(|e| self.fail(e.to_string()))?;
        let mut chunk = ActionChunk::zeroed_box();
        chunk.obs_tick = input.tick;
        chunk.horizon = self.horizon as u32;
        chunk.dof = self.dof as u32;
        let id = self.policy.model_id().as_bytes();
        let n = id.len().min(chunk.model_id.len());
        chunk.model_id[..n].copy_from_slice(&id[..n]);
        for (k, row) in self.raw_chunk.chunks_exact(self.dof).enumerate() {
            chunk.targets_rad[k][..self.dof].copy_from_slice(row);
        }
        Ok(chunk)
    }
}
