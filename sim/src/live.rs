//! The MuJoCo world's parts in the running system, behind object-safe traits so that the roles
//! (`eatrd simrobot`, `capture`, `policy`) use them without a cargo feature of their own: a
//! build without MuJoCo gets [`SimError::NoMujoco`] from each `open_*` and says how to get it.
//!
//! - [`open_world`]: the physics of the episode the config names (`simrobot.seed`,
//!   `condition`, `positions`), settled at home; `simrobot` answers the CAN bridge from it and
//!   publishes its state.
//! - [`open_renderer`]: the two head cameras, rendered from a published state with the
//!   capture process's own model copy.
//! - [`open_expert`]: the scripted expert as a policy (`policy.kind = "expert"`).
//!
//! ```no_run
//! let config = eatr_rt_config::Config::load(None).unwrap();
//! match eatr_sim::live::open_world(&config) {
//!     Ok(world) => println!("episode at t = {} s", world.time_s()),
//!     Err(e) => eprintln!("{e}"), // e.g. built without MuJoCo: how to get it
//! }
//! ```

use eatr_drivers::sim::JointPhysics;
use eatr_rt_config::{Config, SimCondition, SimPositions};
use eatr_shm_schema::ActionChunk;

use crate::camera::BottleView;
use crate::episode::{Condition, EpisodeSpec, PositionSet};
use crate::state::{JointState, SimState};
use crate::truth::TaskTruth;
use crate::SimError;

/// Rows of the expert's chunks.
pub const EXPERT_CHUNK_ROWS: usize = 30;

/// How long the world settles at home before the roles meet it, s.
pub const SETTLE_S: f64 = 1.0;

impl From<SimCondition> for Condition {
    fn from(c: SimCondition) -> Self {
        match c {
            SimCondition::Clean => Condition::Clean,
            SimCondition::Occluded => Condition::Occluded,
            SimCondition::HeadMotion => Condition::HeadMotion,
        }
    }
}

impl From<SimPositions> for PositionSet {
    fn from(p: SimPositions) -> Self {
        match p {
            SimPositions::Id => PositionSet::Id,
            SimPositions::Ood => PositionSet::Ood,
        }
    }
}

/// The episode `config` names.
pub fn configured_episode(config: &Config) -> EpisodeSpec {
    let sim = &config.simrobot;
    EpisodeSpec::sample(sim.seed, sim.condition.into(), sim.positions.into())
}

/// The running world: joints for the simulated actuators, the state for everything else.
pub trait WorldPhysics: JointPhysics {
    /// Writes the world state into `s` (no allocation).
    fn state_into(&self, s: &mut SimState);
    /// Physics time since the episode began, s.
    fn time_s(&self) -> f64;
    /// Physics steps MuJoCo flagged as unstable (should stay 0).
    fn unstable_steps(&self) -> u64;
    /// The episode.
    fn spec(&self) -> &EpisodeSpec;
}

/// The head cameras.
pub trait StereoRenderer {
    /// Renders the primary (left) and auxiliary (right) views of `state` into two RGB8
    /// buffers of `width_px * height_px * 3` bytes, and what they show of the bottle.
    fn render(
        &mut self,
        state: &SimState,
        left: &mut [u8],
        right: &mut [u8],
    ) -> Result<BottleView, SimError>;
}

/// The scripted expert as a policy.
pub trait ChunkExpert: Send {
    /// The chunk for the observation at `obs_tick` (see `Expert::chunk`); the caller stamps
    /// epoch, instruction id and times.
    fn chunk(
        &mut self,
        obs_tick: u64,
        truth: &TaskTruth,
        joints: &JointState,
        instruction: &str,
    ) -> Box<ActionChunk>;
    /// The expert's phase now (`search`, `approach`, `move-in`, ...).
    fn phase_name(&self) -> &'static str;
}

#[cfg(feature = "mujoco")]
mod imp {
    use super::*;
    use crate::actuator::MitCommand;
    use crate::expert::Expert;
    use crate::render::Renderer;
    use crate::world::World;
    use eatr_drivers::sim::ActuatorCommand;

    /// The world, with holding brakes on the joints no motor has held a position on yet: a
    /// real humanoid on its stand keeps its pose until a motor takes its joint over with
    /// stiffness. A damping-only command (what the CAN bridge sends while the executor has
    /// not spoken yet) does not release a brake: were it to, the arms would sag before the
    /// executor's first command, the executor would hold the sagged pose, and a policy
    /// trained on episodes that start at home would start from a pose it never saw (the
    /// trained network failed every running-system episode that way). Once a joint is taken
    /// over, a silent or damping motor (exit, a dead joint, SAFE) is passive and the limb
    /// sags.
    pub(super) struct LiveWorld {
        pub(super) world: World,
        brake_q_rad: Vec<f64>,
        brake_kp: Vec<f64>,
        brake_kd: Vec<f64>,
        driven: Vec<bool>,
    }

    impl LiveWorld {
        pub(super) fn new(config: &Config) -> Result<Self, SimError> {
            let mut world = World::new(config, configured_episode(config))?;
            world.settle_at_home(config, SETTLE_S);
            let joints = &config.robot.joints;
            Ok(LiveWorld {
                // The pose it settled at: the home targets under the same gains (the sag
                // against gravity included).
                brake_q_rad: joints.iter().map(|j| j.home_rad).collect(),
                brake_kp: joints.iter().map(|j| j.kp_nm_per_rad).collect(),
                brake_kd: joints.iter().map(|j| j.kd_nm_s_per_rad).collect(),
                driven: vec![false; joints.len()],
                world,
            })
        }
    }

    impl JointPhysics for LiveWorld {
        fn step(&mut self, dt_s: f64, command: &mut dyn FnMut(usize) -> Option<ActuatorCommand>) {
            let (driven, q, kp, kd) = (
                &mut self.driven,
                &self.brake_q_rad,
                &self.brake_kp,
                &self.brake_kd,
            );
            self.world.step(dt_s, |j| match command(j) {
                Some(c) if driven[j] || c.kp_nm_per_rad > 0.0 => {
                    driven[j] = true;
                    Some(MitCommand::from(c))
                }
                _ if !driven[j] => Some(MitCommand {
                    q_rad: q[j],
                    dq_rad_s: 0.0,
                    kp_nm_per_rad: kp[j],
                    kd_nm_s_per_rad: kd[j],
                    tau_ff_nm: 0.0,
                }),
                other => other.map(MitCommand::from),
            });
        }
        fn joint(&self, index: usize) -> (f64, f64, f64) {
            self.world.joint(index)
        }
        fn base_quat_wxyz(&self) -> [f64; 4] {
            self.world.base_quat_wxyz()
        }
    }

    impl WorldPhysics for LiveWorld {
        fn state_into(&self, s: &mut SimState) {
            self.world.state_into(s);
        }
        fn time_s(&self) -> f64 {
            self.world.time_s()
        }
        fn unstable_steps(&self) -> u64 {
            self.world.unstable_steps()
        }
        fn spec(&self) -> &EpisodeSpec {
            self.world.spec()
        }
    }

    impl StereoRenderer for Renderer {
        fn render(
            &mut self,
            state: &SimState,
            left: &mut [u8],
            right: &mut [u8],
        ) -> Result<BottleView, SimError> {
            Renderer::render(self, state, left, right)
        }
    }

    impl ChunkExpert for Expert {
        fn chunk(
            &mut self,
            obs_tick: u64,
            truth: &TaskTruth,
            joints: &JointState,
            instruction: &str,
        ) -> Box<ActionChunk> {
            Expert::chunk(self, obs_tick, truth, joints, instruction)
        }
        fn phase_name(&self) -> &'static str {
            self.phase().as_str()
        }
    }
}

/// The world of the configured episode, settled at home for [`SETTLE_S`].
pub fn open_world(config: &Config) -> Result<Box<dyn WorldPhysics>, SimError> {
    #[cfg(feature = "mujoco")]
    {
        Ok(Box::new(imp::LiveWorld::new(config)?))
    }
    #[cfg(not(feature = "mujoco"))]
    {
        let _ = config;
        Err(SimError::NoMujoco)
    }
}

/// The head cameras of `config`'s world (opens the EGL context).
pub fn open_renderer(config: &Config) -> Result<Box<dyn StereoRenderer>, SimError> {
    #[cfg(feature = "mujoco")]
    {
        Ok(Box::new(crate::render::Renderer::new(config)?))
    }
    #[cfg(not(feature = "mujoco"))]
    {
        let _ = config;
        Err(SimError::NoMujoco)
    }
}

/// The scripted expert for `config`'s robot.
pub fn open_expert(config: &Config) -> Result<Box<dyn ChunkExpert>, SimError> {
    #[cfg(feature = "mujoco")]
    {
        Ok(Box::new(crate::expert::Expert::new(config)?))
    }
    #[cfg(not(feature = "mujoco"))]
    {
        let _ = config;
        Err(SimError::NoMujoco)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_configured_episode_follows_the_config() {
        let mut config = Config::load(None).unwrap();
        config.simrobot.seed = 11;
        config.simrobot.condition = SimCondition::Occluded;
        config.simrobot.positions = SimPositions::Ood;
        let spec = configured_episode(&config);
        assert_eq!(
            spec,
            EpisodeSpec::sample(11, Condition::Occluded, PositionSet::Ood)
        );
    }

    #[cfg(not(feature = "mujoco"))]
    #[test]
    fn without_mujoco_every_part_says_how_to_get_it() {
        let config = Config::load(None).unwrap();
        let e = open_world(&config).err().unwrap();
        assert!(e.to_string().contains("tools/fetch-mujoco.sh"), "{e}");
        assert!(open_renderer(&config).is_err());
        assert!(open_expert(&config).is_err());
    }
}
