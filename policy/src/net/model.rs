//! The whole trainable network: the variant's auxiliary pathway, the context `E`, and the
//! action expert, with the per-step cache of the context's keys and values.

use candle_core::{Module, Result, Tensor};

use super::config::{NetConfig, StateEncoderKind, Variant};
use super::cvat::Cvat;
use super::expert::{ActionExpert, ExpertContext, ExpertShape};
use super::layers::LayerNorm;
use super::router::Router;
use super::state_encoder::{FlatEncoder, SegmentedEncoder, StateEncoder};
use super::stereo_fusion::StereoFusion;
use super::tensors::{Scope, WeightError};

/// The inputs of one step, all normalised, batch first.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// Primary-view tokens `(B, N, d)` (the wide image's tokens for `wide`).
    pub m: &'a Tensor,
    /// Auxiliary-view tokens `(B, N, d)`.
    pub a: &'a Tensor,
    /// Text tokens `(B, N_L, d)`.
    pub l: &'a Tensor,
    /// State history `(B, K, D_s)`, oldest first.
    pub s: &'a Tensor,
}

/// Everything one step computes before the sampler, kept for inspection (`model eval`).
#[derive(Debug, Clone)]
pub struct StepContext {
    /// The auxiliary stream before routing (CVAT, or the fusion's primary-aligned output).
    pub c: Option<Tensor>,
    /// The router's gates `(B, N)`.
    pub r: Option<Tensor>,
    /// The proprioceptive condition `(B, d_h)`.
    pub h: Option<Tensor>,
    /// `r * C`.
    pub c_routed: Option<Tensor>,
    /// The context `E (B, T, d)`.
    pub e: Tensor,
    expert: ExpertContext,
}

/// The EATR-Stereo network in one of its nine variants.
#[derive(Debug, Clone)]
pub struct EatrStereo {
    config: NetConfig,
    cvat: Option<Cvat>,
    fusion: Option<StereoFusion>,
    state_encoder: Option<StateEncoder>,
    router: Option<Router>,
    ctx_ln: LayerNorm,
    expert: ActionExpert,
}

/// A network cannot be built from this configuration and these tensors.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error("invalid network configuration: {}", .0.join("; "))]
    Config(Vec<String>),
    #[error(transparent)]
    Weight(#[from] WeightError),
}

impl EatrStereo {
    /// Reads every tensor the variant needs from `root` (names of POLICY-SPEC).
    pub fn load(config: &NetConfig, root: &Scope) -> std::result::Result<Self, BuildError> {
        let problems = config.problems();
        if !problems.is_empty() {
            return Err(BuildError::Config(problems));
        }
        let d = config.token_width;
        let variant = config.variant;
        let cvat = if variant.has_cvat() {
            Some(Cvat::load(&root.pp("cvat"), d, config.cvat_heads)?)
        } else {
            None
        };
        let fusion = if variant.has_stereo_fusion() {
            Some(StereoFusion::load(
                &root.pp("stereo"),
                d,
                config.cvat_heads,
                config.stereo_layers,
                config.token_grid,
            )?)
        } else {
            None
        };
        let state_encoder = match variant.state_encoder() {
            Some(StateEncoderKind::Segmented) => {
                Some(StateEncoder::Segmented(SegmentedEncoder::load(
                    &root.pp("seg"),
                    &config.groups,
                    config.history,
                    config.segment_width,
                    config.condition_width,
                )?))
            }
            Some(StateEncoderKind::Flat) => Some(StateEncoder::Flat(FlatEncoder::load(
                &root.pp("flat"),
                config.history,
                config.state_dim,
                config.segment_width,
                config.condition_width,
            )?)),
            None => None,
        };
        let router = if variant.has_router() {
            Some(Router::load(
                &root.pp("router"),
                d,
                config.condition_width,
                config.router_width,
            )?)
        } else {
            None
        };
        let ctx_ln = LayerNorm::load(&root.pp("ctx").pp("ln"), d)?;
        let expert = ActionExpert::load(
            &root.pp("expert"),
            ExpertShape {
                context_width: d,
                width: config.expert_width,
                heads: config.expert_heads,
                layers: config.expert_layers,
                horizon: config.horizon,
                action_dim: config.action_dim,
                history: config.history,
                state_dim: config.state_dim,
                euler_steps: config.euler_steps,
            },
        )?;
        Ok(Self {
            config: config.clone(),
            cvat,
            fusion,
            state_encoder,
            router,
            ctx_ln,
            expert,
        })
    }

    pub fn config(&self) -> &NetConfig {
        &self.config
    }

    /// Checks the observation's shapes against the network, naming the input.
    pub fn check(&self, obs: &Observation<'_>) -> std::result::Result<(), String> {
        let c = &self.config;
        let want = |name: &str, t: &Tensor, rank: usize, fixed: &[(usize, usize)]| {
            if t.rank() != rank {
                return Err(format!(
                    "input `{name}` has shape {:?}, expected rank {rank}",
                    t.dims()
                ));
            }
            for &(axis, size) in fixed {
                if t.dims()[axis] != size {
                    return Err(format!(
                        "input `{name}` has shape {:?}: axis {axis} must be {size}",
                        t.dims()
                    ));
                }
            }
            Ok(())
        };
        want("M", obs.m, 3, &[(2, c.token_width)])?;
        want("A", obs.a, 3, &[(2, c.token_width)])?;
        want("L", obs.l, 3, &[(2, c.token_width)])?;
        want("S", obs.s, 3, &[(1, c.history), (2, c.state_dim)])?;
        let batch = obs.m.dims()[0];
        for (name, t) in [("A", obs.a), ("L", obs.l), ("S", obs.s)] {
            if t.dims()[0] != batch {
                return Err(format!(
                    "input `{name}` has batch {} but `M` has batch {batch}",
                    t.dims()[0]
                ));
            }
        }
        if c.variant.has_cvat() || c.variant.has_stereo_fusion() {
            // Both need the auxiliary tokens; the fusion also needs equal token counts.
            if c.variant.has_stereo_fusion() && obs.a.dims()[1] != obs.m.dims()[1] {
                return Err(format!(
                    "variant {} needs as many auxiliary as primary tokens, got `A` {:?} and `M` {:?}",
                    c.variant,
                    obs.a.dims(),
                    obs.m.dims()
                ));
            }
        }
        Ok(())
    }

    /// The context and the expert's cache for one control step.
    pub fn step_context(&self, obs: &Observation<'_>) -> Result<StepContext> {
        let (m, a, l, s) = (obs.m, obs.a, obs.l, obs.s);
        let (mut c_out, mut r_out, mut h_out, mut routed_out) = (None, None, None, None);
        let tokens: Vec<Tensor> = match self.config.variant {
            Variant::Mono | Variant::Wide => vec![l.clone(), m.clone()],
            Variant::Gr00t => vec![l.clone(), m.clone(), a.clone()],
            Variant::Stereopolicy => {
                let (mf, af) = self.fusion_ref()?.forward(m, a)?;
                vec![l.clone(), mf, af]
            }
            Variant::MainXattn => {
                let c = self.cvat_ref()?.forward(m, a)?;
                let updated = (m + &c)?;
                c_out = Some(c);
                vec![l.clone(), updated]
            }
            Variant::Cvat => {
                let c = self.cvat_ref()?.forward(m, a)?;
                c_out = Some(c.clone());
                vec![l.clone(), m.clone(), c]
            }
            Variant::CvatFlat | Variant::Eatr | Variant::StereoRoute => {
                let c = if self.config.variant == Variant::StereoRoute {
                    self.fusion_ref()?.forward(m, a)?.0
                } else {
                    self.cvat_ref()?.forward(m, a)?
                };
                let h = self
                    .state_encoder
                    .as_ref()
                    .ok_or_else(|| candle_core::Error::Msg("no state encoder".into()))?
                    .forward(s)?;
                let router = self
                    .router
                    .as_ref()
                    .ok_or_else(|| candle_core::Error::Msg("no router".into()))?;
                let r = router.forward(m, &c, &h)?;
                let c_routed = c.broadcast_mul(&r.unsqueeze(2)?)?;
                c_out = Some(c);
                r_out = Some(r);
                h_out = Some(h);
                routed_out = Some(c_routed.clone());
                vec![l.clone(), m.clone(), c_routed]
            }
        };
        let e = self.ctx_ln.forward(&Tensor::cat(&tokens, 1)?)?;
        let expert = self.expert.prepare(&e, s)?;
        Ok(StepContext {
            c: c_out,
            r: r_out,
            h: h_out,
            c_routed: routed_out,
            e,
            expert,
        })
    }

    /// The velocity at actions `x (B, H, D_a)` and time buckets `tau (B)`.
    pub fn velocity(&self, ctx: &StepContext, x: &Tensor, tau: &Tensor) -> Result<Tensor> {
        self.expert.velocity(&ctx.expert, x, tau)
    }

    /// A chunk `(B, H, D_a)` of normalised actions from `noise (B, H, D_a)`.
    pub fn sample(&self, ctx: &StepContext, noise: &Tensor) -> Result<Tensor> {
        self.expert
            .sample(&ctx.expert, noise, self.config.euler_steps)
    }

    fn cvat_ref(&self) -> Result<&Cvat> {
        self.cvat
            .as_ref()
            .ok_or_else(|| candle_core::Error::Msg("no CVAT module".into()))
    }

    fn fusion_ref(&self) -> Result<&StereoFusion> {
        self.fusion
            .as_ref()
            .ok_or_else(|| candle_core::Error::Msg("no stereo fusion module".into()))
    }
}
