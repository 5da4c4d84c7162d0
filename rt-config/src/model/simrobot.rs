//! `[simrobot]`: the simulated robot that stands in for the hardware under `--sim`.

use serde::{Deserialize, Serialize};

use crate::validate::Problems;

/// What computes the simulated robot's motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SimEngine {
    /// The task world in MuJoCo (`eatr-sim`): the humanoid's rigid-body dynamics under the MIT
    /// law, the bottle, the table and the baskets; capture renders its head cameras. Needs a
    /// build with MuJoCo (`--features eatr-sim/mujoco`).
    Mujoco,
    /// Each joint tracks its command with a first-order lag; no contacts, nothing to grasp.
    /// The light engine for tests that need no physics; capture ray-casts `[camera.sim]`.
    FirstOrder,
}

impl SimEngine {
    pub fn as_str(self) -> &'static str {
        match self {
            SimEngine::Mujoco => "mujoco",
            SimEngine::FirstOrder => "first-order",
        }
    }
}

/// The evaluation condition of a MuJoCo episode (the method's three).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SimCondition {
    Clean,
    /// An occluder hides the bottle from the primary (left) camera only.
    Occluded,
    /// The head and waist follow a gait-like disturbance.
    HeadMotion,
}

/// Where a MuJoCo episode puts the bottle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SimPositions {
    /// Positions the demonstrations cover.
    Id,
    /// Positions they do not.
    Ood,
}

/// The simulated robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimRobotConfig {
    /// `"mujoco"` (the task world, the default) or `"first-order"` (joints only).
    #[serde(default = "default_engine")]
    pub engine: SimEngine,
    /// MuJoCo: the episode's condition.
    #[serde(default = "default_condition")]
    pub condition: SimCondition,
    /// MuJoCo: the bottle's position set.
    #[serde(default = "default_positions")]
    pub positions: SimPositions,
    /// MuJoCo: how often the world state (`sim/state`) is published for the renderer, in Hz.
    #[serde(default = "default_world_rate")]
    pub world_rate_hz: f64,
    /// MuJoCo: how often the task truth (`sim/task`) is published, in Hz.
    #[serde(default = "default_task_rate")]
    pub task_rate_hz: f64,
    /// MuJoCo: the rate capture renders the head cameras at (replaces `camera.rate_hz`, which
    /// a real camera sets; two 320x240 views cost ~48 ms on Mesa's software renderer), in Hz.
    #[serde(default = "default_render_rate")]
    pub render_rate_hz: f64,
    /// Rate of the physics loop, in Hz: the first-order engine integrates at it; MuJoCo runs
    /// whole 1 ms steps (`1000 / rate` per cycle, so at least 500 Hz gives 2 ms of held command
    /// at most).
    #[serde(default = "default_physics_rate")]
    pub physics_rate_hz: f64,
    /// Time constant of each joint's first-order tracking at nominal gains, in s.
    #[serde(default = "default_time_constant")]
    pub time_constant_s: f64,
    /// The simulated robot starts at `home_rad` plus a random offset up to this, in rad.
    #[serde(default = "default_initial_offset")]
    pub initial_offset_rad: f64,
    /// Amplitude of the base's roll/pitch sway seen by the IMU, in degrees.
    #[serde(default = "default_sway_amp")]
    pub sway_amplitude_deg: f64,
    /// Period of the sway, in s.
    #[serde(default = "default_sway_period")]
    pub sway_period_s: f64,
    /// Seed of the initial offsets (first-order) or of the episode (MuJoCo: bottle position,
    /// basket sides, lighting, table texture).
    #[serde(default = "default_seed")]
    pub seed: u64,
}

impl Default for SimRobotConfig {
    fn default() -> Self {
        Self {
            engine: default_engine(),
            condition: default_condition(),
            positions: default_positions(),
            world_rate_hz: default_world_rate(),
            task_rate_hz: default_task_rate(),
            render_rate_hz: default_render_rate(),
            physics_rate_hz: default_physics_rate(),
            time_constant_s: default_time_constant(),
            initial_offset_rad: default_initial_offset(),
            sway_amplitude_deg: default_sway_amp(),
            sway_period_s: default_sway_period(),
            seed: default_seed(),
        }
    }
}

fn default_engine() -> SimEngine {
    SimEngine::Mujoco
}
fn default_condition() -> SimCondition {
    SimCondition::Clean
}
fn default_positions() -> SimPositions {
    SimPositions::Id
}
fn default_world_rate() -> f64 {
    100.0
}
fn default_task_rate() -> f64 {
    10.0
}
fn default_render_rate() -> f64 {
    10.0
}
/// MuJoCo's engine needs at least this loop rate (its steps are 1 ms).
pub const MUJOCO_MIN_PHYSICS_RATE_HZ: f64 = 500.0;
fn default_physics_rate() -> f64 {
    500.0
}
fn default_time_constant() -> f64 {
    0.06
}
fn default_initial_offset() -> f64 {
    0.05
}
fn default_sway_amp() -> f64 {
    1.0
}
fn default_sway_period() -> f64 {
    4.0
}
fn default_seed() -> u64 {
    7
}

impl SimRobotConfig {
    /// Problems of `[simrobot]`.
    pub(crate) fn validate(&self, p: &mut Problems) {
        let sim = self;
        p.rate_hz("simrobot.physics_rate_hz", sim.physics_rate_hz);
        p.rate_hz("simrobot.world_rate_hz", sim.world_rate_hz);
        p.rate_hz("simrobot.task_rate_hz", sim.task_rate_hz);
        p.rate_hz("simrobot.render_rate_hz", sim.render_rate_hz);
        if sim.engine == SimEngine::Mujoco {
            if sim.physics_rate_hz < MUJOCO_MIN_PHYSICS_RATE_HZ || sim.physics_rate_hz > 1000.0 {
                p.push(
                    "simrobot.physics_rate_hz",
                    format!(
                        "the MuJoCo engine runs 1 ms steps: {MUJOCO_MIN_PHYSICS_RATE_HZ}..=1000 Hz, got {}",
                        sim.physics_rate_hz
                    ),
                );
            }
            if sim.world_rate_hz > sim.physics_rate_hz {
                p.push(
                    "simrobot.world_rate_hz",
                    format!(
                        "at most simrobot.physics_rate_hz ({} Hz), got {}",
                        sim.physics_rate_hz, sim.world_rate_hz
                    ),
                );
            }
        }
        p.duration_s("simrobot.time_constant_s", sim.time_constant_s);
        p.non_negative("simrobot.initial_offset_rad", sim.initial_offset_rad);
        p.non_negative("simrobot.sway_amplitude_deg", sim.sway_amplitude_deg);
        p.duration_s("simrobot.sway_period_s", sim.sway_period_s);
    }
}
