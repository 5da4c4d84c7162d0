//! What computes the policy role's chunks: the scripted policy or the EATR-Stereo network with
//! the inputs it keeps between steps (the state history at the policy rate, the pixels).

use eatr_policy::net::{EatrPolicy, Image};
use eatr_policy::robot::{encoders_dir, state_vector, weights_for_config, StateHistory};
use eatr_policy::scripted::ScriptedPolicy;
use eatr_rt_config::PolicyKind;
use eatr_shm_schema::ipc::{monotonic_ns, Subscriber};
use eatr_shm_schema::{ProprioState, StereoFrame};

use eatr_policy::gate::ObservationStamp;

use super::expert::ExpertEngine;
use crate::runtime::{RoleContext, RoleError};
use crate::timing::sleep_until_ns;

/// What computes the chunks.
pub(super) enum Engine {
    Scripted(ScriptedPolicy),
    Model(Box<ModelEngine>),
    Expert(Box<ExpertEngine>),
}

/// The network and the inputs it keeps between steps.
pub(super) struct ModelEngine {
    pub(super) policy: EatrPolicy,
    robot: eatr_rt_config::RobotConfig,
    /// The last K states at the policy rate, oldest first.
    history: StateHistory,
    /// The proprio sample last taken into `history`.
    last_state_seq: Option<u64>,
    left: Vec<u8>,
    right: Vec<u8>,
    view_px: (usize, usize),
    raw_chunk: Vec<f32>,
    pub(super) instruction_changes: u64,
    pub(super) inference_errors: u64,
}

impl ModelEngine {
    fn load(config: &eatr_rt_config::Config) -> Result<Self, RoleError> {
        let (path, created) =
            weights_for_config(config).map_err(|e| RoleError::Setup(format!("policy: {e}")))?;
        if created {
            tracing::info!(path = %path.display(), "policy: initialised weights from policy.model.seed");
        }
        let encoders = encoders_dir(config.policy.model.encoders_dir.as_deref());
        let policy = EatrPolicy::load(&path, config.policy.model.noise_seed, &encoders)
            .map_err(|e| RoleError::Setup(format!("policy: {e}")))?;
        eatr_policy::robot::check_network_fits(policy.config(), config)
            .map_err(|e| RoleError::Setup(format!("policy: {}: {e}", path.display())))?;
        tracing::info!(
            model = policy.model_id(),
            backbone = %policy.backbone_name(),
            kernels = policy.kernels().name(),
            threads = eatr_policy::net::threads::thread_count_label(),
            path = %path.display(),
            "policy: model loaded"
        );
        let chunk_len = policy.config().horizon * policy.config().action_dim;
        let history = StateHistory::new(policy.config().history);
        Ok(Self {
            policy,
            robot: config.robot.clone(),
            history,
            last_state_seq: None,
            left: Vec::new(),
            right: Vec::new(),
            view_px: (0, 0),
            raw_chunk: vec![0.0; chunk_len],
            instruction_changes: 0,
            inference_errors: 0,
        })
    }

    /// Appends the state of this policy tick.
    pub(super) fn push_state(&mut self, state: Vec<f32>) {
        self.history.push(state);
    }

    /// One chunk of raw targets into `targets` (horizon x dof).
    pub(super) fn infer(&mut self, instruction: &str, targets: &mut [f64]) -> Result<(), String> {
        if self
            .policy
            .set_instruction(instruction)
            .map_err(|e| e.to_string())?
        {
            self.instruction_changes += 1;
        }
        let (w, h) = self.view_px;
        let primary = Image::new(w, h, &self.left).ok_or("left view smaller than its size")?;
        let auxiliary = Image::new(w, h, &self.right).ok_or("right view smaller than its size")?;
        self.policy
            .infer(
                &primary,
                &auxiliary,
                self.history.states(),
                &mut self.raw_chunk,
            )
            .map_err(|e| e.to_string())?;
        for (dst, src) in targets.iter_mut().zip(&self.raw_chunk) {
            *dst = f64::from(*src);
        }
        Ok(())
    }
}

/// What the scripted policy pretends to cost (`policy.scripted.latency_ms`, `compute_ms`).
#[derive(Debug, Clone, Copy)]
pub(super) struct ScriptedTiming {
    pub latency_ns: u64,
    pub compute_ns: u64,
}

impl Engine {
    /// The engine `policy.kind` names, loaded (the model's weights are created from
    /// `policy.model.seed` on first use).
    pub(super) fn from_config(ctx: &RoleContext) -> Result<Self, RoleError> {
        let config = &ctx.config;
        Ok(match config.policy.kind {
            PolicyKind::Expert => Engine::Expert(Box::new(ExpertEngine::new(ctx)?)),
            PolicyKind::Scripted => Engine::Scripted(
                ScriptedPolicy::from_config(config)
                    .map_err(|e| RoleError::Setup(format!("policy: {e}")))?,
            ),
            PolicyKind::Model => Engine::Model(Box::new(ModelEngine::load(config)?)),
        })
    }

    /// Steps per chunk.
    pub(super) fn horizon(&self) -> usize {
        match self {
            Engine::Scripted(scripted) => scripted.horizon(),
            Engine::Model(model) => model.policy.config().horizon,
            Engine::Expert(expert) => expert.horizon(),
        }
    }

    /// The id stamped on every chunk, and the health detail (id and backbone).
    pub(super) fn describe(&self) -> (String, String) {
        match self {
            Engine::Scripted(scripted) => (
                scripted.name().to_string(),
                format!("scripted {}", scripted.name()),
            ),
            Engine::Expert(_) => (
                "expert".to_string(),
                "expert (MuJoCo, privileged)".to_string(),
            ),
            Engine::Model(model) => (
                model.policy.model_id().to_string(),
                format!(
                    "{} {}",
                    model.policy.model_id(),
                    model.policy.backbone_name()
                ),
            ),
        }
    }

    /// The health detail when it changes as the engine runs (the expert's phase).
    pub(super) fn live_detail(&self) -> Option<String> {
        match self {
            Engine::Expert(expert) => {
                let mut text = format!("expert phase={}", expert.phase_name());
                if expert.no_world > 0 {
                    text.push_str(&format!(" no_world={}", expert.no_world));
                }
                if expert.bad_world_samples > 0 {
                    text.push_str(&format!(" bad_world_samples={}", expert.bad_world_samples));
                }
                Some(text)
            }
            _ => None,
        }
    }

    /// The newest frame's `(seq, capture t_ns)`; the model also copies its pixels out of
    /// shared memory, once per policy tick (the scripted policy needs only the stamp).
    pub(super) fn read_frame(
        &mut self,
        frames: &mut Subscriber<StereoFrame>,
    ) -> Option<(u64, u64)> {
        let newest = match self {
            Engine::Scripted(_) | Engine::Expert(_) => {
                frames.with_latest(|f| (f.header.seq, f.header.t_ns))
            }
            Engine::Model(model) => frames.with_latest(|f| {
                let bytes = f.view_bytes();
                model.left.clear();
                model.left.extend_from_slice(&f.left[..bytes]);
                model.right.clear();
                model.right.extend_from_slice(&f.right[..bytes]);
                model.view_px = (f.width_px as usize, f.height_px as usize);
                (f.header.seq, f.header.t_ns)
            }),
        };
        newest.ok().flatten()
    }

    /// Takes a fresh state into the network's history, which holds one state per policy tick
    /// (the rate it was trained at); the same sample twice is taken once.
    pub(super) fn take_state(&mut self, proprio: &ProprioState) {
        let Engine::Model(model) = self else {
            return;
        };
        if model.last_state_seq == Some(proprio.header.seq) {
            return;
        }
        model.last_state_seq = Some(proprio.header.seq);
        let mut state = vec![0f32; model.robot.state_dim()];
        state_vector(
            &model.robot,
            &proprio.q_rad[..model.robot.dof()],
            proprio.base_quat_wxyz,
            &mut state,
        );
        model.push_state(state);
    }

    /// One chunk of targets for `stamp` (observed at `t_obs`) into `targets` (horizon x dof);
    /// `false` when inference failed (logged and counted).
    pub(super) fn compute(
        &mut self,
        t_obs: u64,
        stamp: ObservationStamp,
        measured: &[f64],
        instruction: &str,
        targets: &mut [f64],
        timing: ScriptedTiming,
    ) -> bool {
        match self {
            Engine::Scripted(scripted) => {
                scripted.chunk(stamp.obs_tick, stamp.epoch, measured, targets);
                if timing.compute_ns > 0 {
                    burn_cpu(t_obs + timing.compute_ns);
                }
                if timing.latency_ns > 0 {
                    sleep_until_ns(t_obs + timing.latency_ns);
                }
                true
            }
            Engine::Expert(expert) => expert.compute(stamp.obs_tick, instruction, targets),
            Engine::Model(model) => match model.infer(instruction, targets) {
                Ok(()) => true,
                Err(e) => {
                    model.inference_errors += 1;
                    if model.inference_errors.is_power_of_two() {
                        tracing::error!(
                            count = model.inference_errors,
                            "policy: inference failed: {e}"
                        );
                    }
                    false
                }
            },
        }
    }
}

/// Keeps the CPU busy until `until_ns`, the way a model's inference would.
fn burn_cpu(until_ns: u64) {
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    while monotonic_ns() < until_ns {
        for _ in 0..1000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
        }
        std::hint::black_box(x);
    }
}
