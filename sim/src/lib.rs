//! eatr-sim: the task world of the bottle-to-basket task in MuJoCo 3.17.
//!
//! - [`mjcf`]: the 33-DoF humanoid (written from primitives, joint for joint the config's:
//!   names, order, limits, effort; 1-DoF parallel grippers; IMU site; the stereo rig on the
//!   head) and the scene (table, bottle, red and blue basket, occluder, lamp) as MJCF text.
//! - [`actuator`]: the MIT-mode law `tau = kp (q* - q) + kd (dq* - dq) + tau_ff`, clamped.
//! - [`episode`]: one seed = one scene (ID/OOD bottle position, basket sides, lighting, table
//!   texture) and a condition (clean, occluded, head-motion).
//! - [`state`]: [`SimState`], the plain `#[repr(C)]` world state (qpos, object poses, physics
//!   time) a renderer in another process needs.
//! - [`truth`]: [`task_truth`], pure over a `SimState`: bottle pose, grasped, placed_in,
//!   returned.
//! - [`eval`]: the method's evaluation: which trials, what each records, the metrics with
//!   Wilson intervals (`eatrctl sim eval`).
//! - [`occlusion`]: the occluder placement from the two camera frusta.
//! - [`policy`]: [`policy::LockstepPolicy`], what drives a lockstep episode (the expert, a
//!   network), and what it is handed at a tick.
//! - [`tally`]: what an episode's task truth added up to (first grasp, nearest gripper,
//!   highest lift), the same for a lockstep and a live trial.
//! - [`topics`]: `sim/state` and `sim/task`, the world's services in the running system.
//! - [`live`]: the world, the renderer and the expert for the roles, behind traits, so that a
//!   build without MuJoCo compiles the roles and refuses the MuJoCo engine with a clear error.
//! - With the `mujoco` feature: [`World`] (physics), [`Renderer`] (EGL offscreen, own model
//!   copy), [`Expert`] (scripted, privileged), [`Lockstep`] (world + expert + executor core in
//!   simulated time), and [`cli`]'s `render` and `episode`.
//!
//! Without the `mujoco` feature the crate has everything but those, and [`cli`] answers
//! [`SimError::NoMujoco`]: the workspace builds and tests on machines without libmujoco.
//! See `sim/README.md`.

pub mod actuator;
pub mod camera;
pub mod cli;
pub mod episode;
pub mod error;
pub mod eval;
pub mod instruction;
pub mod instructions;
pub mod judge;
pub mod live;
pub mod mjcf;
pub mod occlusion;
pub mod outcome;
pub mod policy;
mod rng;
pub mod state;
pub mod study;
pub mod tally;
pub mod topics;
pub mod truth;

#[cfg(feature = "mujoco")]
pub mod executor;
#[cfg(feature = "mujoco")]
pub mod expert;
#[cfg(feature = "mujoco")]
pub mod lockstep;
#[cfg(feature = "mujoco")]
pub mod model;
#[cfg(feature = "mujoco")]
pub mod render;
#[cfg(feature = "mujoco")]
pub mod world;

pub use actuator::{mit_torque_nm, MitCommand};
pub use camera::BottleView;
pub use episode::{BasketColour, Condition, EpisodeSpec, PositionSet, Side};
pub use error::SimError;
pub use instructions::{Instructions, SUBTASKS};
pub use outcome::{EpisodeResult, SubtaskResult};
pub use state::{JointState, Pose, SimState};
pub use truth::{task_truth, TaskParams, TaskTruth};

#[cfg(feature = "mujoco")]
pub use expert::{Expert, Phase};
#[cfg(feature = "mujoco")]
pub use lockstep::{Lockstep, LockstepSettings, TickRecord};
pub use policy::{LockstepPolicy, PolicyInput, Views};
#[cfg(feature = "mujoco")]
pub use render::Renderer;
#[cfg(feature = "mujoco")]
pub use world::World;

/// Whether this build links MuJoCo (the `mujoco` feature).
pub const fn mujoco_available() -> bool {
    cfg!(feature = "mujoco")
}
