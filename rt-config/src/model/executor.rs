//! `[executor]`: the control loop's rate, chunk geometry, deadlines and safety margins.

use serde::{Deserialize, Serialize};

use crate::validate::{Problems, MAX_HORIZON, MAX_SAFE_RECOVERIES, MAX_WAYPOINTS};

/// The executor: tick rate, chunk geometry, deadlines and safety margins.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExecutorConfig {
    /// Control tick rate, in Hz.
    #[serde(default = "default_exec_rate")]
    pub rate_hz: f64,
    /// Rate at which commands are sent (a multiple of `rate_hz`; upsampled along the
    /// trajectory), in Hz.
    #[serde(default = "default_exec_rate")]
    pub command_rate_hz: f64,
    /// Rows per policy chunk.
    #[serde(default = "default_horizon")]
    pub horizon: usize,
    /// Ticks after the current one that a new chunk may not change.
    #[serde(default = "default_commit")]
    pub commit_ticks: usize,
    /// Ticks over which a new chunk is blended in.
    #[serde(default = "default_blend")]
    pub blend_steps: usize,
    /// Waypoints sampled for the blending B-spline.
    #[serde(default = "default_waypoints")]
    pub waypoints: usize,
    /// Fewest ticks between two chunk transitions.
    #[serde(default = "default_min_transition")]
    pub min_ticks_between_transitions: usize,
    /// No fresh chunk for this long: the executor drains the buffer, in ms.
    #[serde(default = "default_chunk_deadline")]
    pub chunk_deadline_ms: f64,
    /// Proprioception older than this puts the robot in SAFE, in ms.
    #[serde(default = "default_proprio_timeout")]
    pub proprio_timeout_ms: f64,
    /// Commands stay this far inside the position limits, in rad.
    #[serde(default = "default_margin")]
    pub limit_margin_rad: f64,
    /// Optional acceleration limit for every joint, in rad/s².
    #[serde(default)]
    pub accel_limit_rad_s2: Option<f64>,
    /// Damping gain of the SAFE command (zero stiffness), in N·m·s/rad.
    #[serde(default = "default_safe_kd")]
    pub safe_damping_nm_s_per_rad: f64,
    /// Duration of the ramp from the measured pose when motion starts, in s.
    #[serde(default = "default_startup_ramp")]
    pub startup_ramp_s: f64,
    /// When the buffer runs out (HOLD), time to bring a joint moving at its velocity limit to
    /// rest, in s (the acceleration limit is used instead where configured).
    #[serde(default = "default_hold_stop")]
    pub hold_stop_s: f64,
    /// A measured joint speed above this multiple of the joint's velocity limit trips the
    /// executor into SAFE until an explicit resume.
    #[serde(default = "default_trip_factor")]
    pub trip_velocity_factor: f64,
    /// SAFE left on its own (fresh, valid proprioception back) more than this many times
    /// within `safe_recovery_window_s` stays SAFE until an operator's `reset` or `resume`: a
    /// motor or bus that keeps dropping out must not cycle the robot SAFE <-> STARTING for
    /// ever. In 1..=64.
    #[serde(default = "default_max_safe_recoveries")]
    pub max_safe_recoveries: usize,
    /// The window of `max_safe_recoveries`, in s.
    #[serde(default = "default_safe_recovery_window")]
    pub safe_recovery_window_s: f64,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        Self {
            rate_hz: default_exec_rate(),
            command_rate_hz: default_exec_rate(),
            horizon: default_horizon(),
            commit_ticks: default_commit(),
            blend_steps: default_blend(),
            waypoints: default_waypoints(),
            min_ticks_between_transitions: default_min_transition(),
            chunk_deadline_ms: default_chunk_deadline(),
            proprio_timeout_ms: default_proprio_timeout(),
            limit_margin_rad: default_margin(),
            accel_limit_rad_s2: None,
            safe_damping_nm_s_per_rad: default_safe_kd(),
            startup_ramp_s: default_startup_ramp(),
            hold_stop_s: default_hold_stop(),
            trip_velocity_factor: default_trip_factor(),
            max_safe_recoveries: default_max_safe_recoveries(),
            safe_recovery_window_s: default_safe_recovery_window(),
        }
    }
}

fn default_exec_rate() -> f64 {
    10.0
}
fn default_horizon() -> usize {
    30
}
fn default_commit() -> usize {
    1
}
fn default_blend() -> usize {
    8
}
fn default_waypoints() -> usize {
    8
}
fn default_min_transition() -> usize {
    1
}
fn default_chunk_deadline() -> f64 {
    350.0
}
fn default_proprio_timeout() -> f64 {
    50.0
}
fn default_margin() -> f64 {
    0.02
}
fn default_safe_kd() -> f64 {
    2.0
}
fn default_startup_ramp() -> f64 {
    2.0
}
fn default_hold_stop() -> f64 {
    0.5
}
fn default_trip_factor() -> f64 {
    1.5
}
fn default_max_safe_recoveries() -> usize {
    5
}
fn default_safe_recovery_window() -> f64 {
    60.0
}

impl ExecutorConfig {
    /// Problems of `[executor]`: rates, a chunk window that fits the horizon, margins.
    pub(crate) fn validate(&self, p: &mut Problems) {
        let executor = self;
        p.rate_hz("executor.rate_hz", executor.rate_hz);
        p.rate_hz("executor.command_rate_hz", executor.command_rate_hz);
        if executor.rate_hz.is_finite()
            && executor.rate_hz > 0.0
            && executor.command_rate_hz.is_finite()
            && executor.command_rate_hz > 0.0
        {
            let ratio = executor.command_rate_hz / executor.rate_hz;
            if ratio < 1.0 || (ratio - ratio.round()).abs() > 1e-9 {
                p.push(
                    "executor.command_rate_hz",
                    format!(
                        "must be a whole multiple of executor.rate_hz ({}), got {}",
                        executor.rate_hz, executor.command_rate_hz
                    ),
                );
            }
        }
        if executor.horizon == 0 || executor.horizon > MAX_HORIZON {
            p.push(
                "executor.horizon",
                format!("must be in 1..={MAX_HORIZON}, got {}", executor.horizon),
            );
        }
        if executor.commit_ticks == 0 {
            p.push(
                "executor.commit_ticks",
                "must be >= 1: the current tick's command is already on the bus",
            );
        }
        if executor.blend_steps == 0 {
            p.push("executor.blend_steps", "must be >= 1");
        }
        if !(2..=MAX_WAYPOINTS).contains(&executor.waypoints) {
            p.push(
                "executor.waypoints",
                format!("must be in 2..={MAX_WAYPOINTS}, got {}", executor.waypoints),
            );
        }
        if executor.commit_ticks + executor.blend_steps >= executor.horizon {
            p.push(
            "executor.blend_steps",
            format!(
                "commit_ticks ({}) + blend_steps ({}) must be < horizon ({}) so a chunk can cover the window",
                executor.commit_ticks, executor.blend_steps, executor.horizon
            ),
        );
        }
        if executor.min_ticks_between_transitions == 0 {
            p.push("executor.min_ticks_between_transitions", "must be >= 1");
        }
        p.duration_ms("executor.chunk_deadline_ms", executor.chunk_deadline_ms);
        p.duration_ms("executor.proprio_timeout_ms", executor.proprio_timeout_ms);
        p.non_negative("executor.limit_margin_rad", executor.limit_margin_rad);
        if let Some(accel) = executor.accel_limit_rad_s2 {
            p.positive("executor.accel_limit_rad_s2", accel);
        }
        p.non_negative(
            "executor.safe_damping_nm_s_per_rad",
            executor.safe_damping_nm_s_per_rad,
        );
        p.duration_s("executor.startup_ramp_s", executor.startup_ramp_s);
        p.duration_s("executor.hold_stop_s", executor.hold_stop_s);
        if !(1..=MAX_SAFE_RECOVERIES).contains(&executor.max_safe_recoveries) {
            p.push(
                "executor.max_safe_recoveries",
                format!(
                    "must be in 1..={MAX_SAFE_RECOVERIES}, got {}",
                    executor.max_safe_recoveries
                ),
            );
        }
        p.duration_s(
            "executor.safe_recovery_window_s",
            executor.safe_recovery_window_s,
        );
        if !(executor.trip_velocity_factor.is_finite() && executor.trip_velocity_factor >= 1.0) {
            p.push(
                "executor.trip_velocity_factor",
                format!(
                    "must be finite and >= 1 (a multiple of each joint's velocity limit), got {}",
                    executor.trip_velocity_factor
                ),
            );
        }
    }
}
