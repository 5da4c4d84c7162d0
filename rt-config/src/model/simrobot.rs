//! `[simrobot]`: the simulated robot that stands in for the hardware under `--sim`.

use serde::{Deserialize, Serialize};

use crate::validate::Problems;

/// The simulated robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimRobotConfig {
    /// Integration rate of the joint dynamics, in Hz.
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
    /// Seed of the initial offsets.
    #[serde(default = "default_seed")]
    pub seed: u64,
}

impl Default for SimRobotConfig {
    fn default() -> Self {
        Self {
            physics_rate_hz: default_physics_rate(),
            time_constant_s: default_time_constant(),
            initial_offset_rad: default_initial_offset(),
            sway_amplitude_deg: default_sway_amp(),
            sway_period_s: default_sway_period(),
            seed: default_seed(),
        }
    }
}

fn default_physics_rate() -> f64 {
    400.0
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
        p.duration_s("simrobot.time_constant_s", sim.time_constant_s);
        p.non_negative("simrobot.initial_offset_rad", sim.initial_offset_rad);
        p.non_negative("simrobot.sway_amplitude_deg", sim.sway_amplitude_deg);
        p.duration_s("simrobot.sway_period_s", sim.sway_period_s);
    }
}
