//! What computes the policy role's chunks: the replay policy or the EATR-Stereo network with
//! the inputs it keeps between steps (the state history at the policy rate, the pixels).

use eatr_policy::net::{EatrPolicy, Image};
use eatr_policy::replay::Replay;
use eatr_policy::robot::{encoders_dir, weights_for_config};
use eatr_shm_schema::ipc::monotonic_ns;
use std::collections::VecDeque;

use eatr_policy::gate::ObservationStamp;

use crate::runtime::RoleError;
use crate::timing::sleep_until_ns;

/// What computes the chunks.
pub(super) enum Engine {
    Replay(Replay),
    Model(Box<ModelEngine>),
}

/// The network and the inputs it keeps between steps.
pub(super) struct ModelEngine {
    pub(super) policy: EatrPolicy,
    /// The last K states at the policy rate, oldest first.
    history: VecDeque<Vec<f32>>,
    pub(super) left: Vec<u8>,
    pub(super) right: Vec<u8>,
    pub(super) view_px: (usize, usize),
    raw_chunk: Vec<f32>,
    pub(super) instruction_changes: u64,
    pub(super) inference_errors: u64,
}

impl ModelEngine {
    pub(super) fn load(config: &eatr_rt_config::Config) -> Result<Self, RoleError> {
        let (path, created) =
            weights_for_config(config).map_err(|e| RoleError::Setup(format!("policy: {e}")))?;
        if created {
            tracing::info!(path = %path.display(), "policy: initialised weights from policy.model.seed");
        }
        let encoders = encoders_dir(config.policy.model.encoders_dir.as_deref());
        let policy = EatrPolicy::load(&path, config.policy.model.noise_seed, &encoders)
            .map_err(|e| RoleError::Setup(format!("policy: {e}")))?;
        let net = policy.config();
        if net.action_dim != config.robot.dof() || net.state_dim != config.robot.state_dim() {
            return Err(RoleError::Setup(format!(
                "policy: {} was made for {} actions and a {}-D state, this robot has {} joints and a {}-D state",
                path.display(),
                net.action_dim,
                net.state_dim,
                config.robot.dof(),
                config.robot.state_dim()
            )));
        }
        if net.horizon > config.executor.horizon {
            return Err(RoleError::Setup(format!(
                "policy: {} predicts {} steps, the executor buffers at most executor.horizon = {}",
                path.display(),
                net.horizon,
                config.executor.horizon
            )));
        }
        tracing::info!(
            model = policy.model_id(),
            backbone = %policy.backbone_name(),
            kernels = policy.kernels().name(),
            threads = eatr_policy::net::threads::thread_count_label(),
            path = %path.display(),
            "policy: model loaded"
        );
        let chunk_len = net.horizon * net.action_dim;
        Ok(Self {
            policy,
            history: VecDeque::new(),
            left: Vec::new(),
            right: Vec::new(),
            view_px: (0, 0),
            raw_chunk: vec![0.0; chunk_len],
            instruction_changes: 0,
            inference_errors: 0,
        })
    }

    /// Appends the state of this policy tick; before K ticks have passed, the oldest state
    /// stands in for the missing ones.
    pub(super) fn push_state(&mut self, state: Vec<f32>) {
        let k = self.policy.config().history;
        if self.history.is_empty() {
            self.history
                .extend(std::iter::repeat_n(state.clone(), k - 1));
        }
        self.history.push_back(state);
        while self.history.len() > k {
            self.history.pop_front();
        }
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
                self.history.make_contiguous(),
                &mut self.raw_chunk,
            )
            .map_err(|e| e.to_string())?;
        for (dst, src) in targets.iter_mut().zip(&self.raw_chunk) {
            *dst = f64::from(*src);
        }
        Ok(())
    }
}

/// What the replay policy pretends to cost (`policy.replay.latency_ms`, `compute_ms`).
#[derive(Debug, Clone, Copy)]
pub(super) struct ReplayTiming {
    pub latency_ns: u64,
    pub compute_ns: u64,
}

impl Engine {
    /// One chunk of targets for `stamp` (observed at `t_obs`) into `targets` (horizon x dof);
    /// `false` when inference failed (logged and counted).
    pub(super) fn compute(
        &mut self,
        t_obs: u64,
        stamp: ObservationStamp,
        measured: &[f64],
        instruction: &str,
        targets: &mut [f64],
        timing: ReplayTiming,
    ) -> bool {
        match self {
            Engine::Replay(replay) => {
                replay.chunk(stamp.obs_tick, stamp.epoch, measured, targets);
                if timing.compute_ns > 0 {
                    burn_cpu(t_obs + timing.compute_ns);
                }
                if timing.latency_ns > 0 {
                    sleep_until_ns(t_obs + timing.latency_ns);
                }
                true
            }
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
