//! What the executor core needs to know, and nothing more: per-joint limits and gains, the
//! tick geometry and the timeouts. [`ExecutorParams::from_config`] reads them from a config;
//! a lockstep simulation or a test builds them directly.
//!
//! ```
//! let config = eatr_rt_config::Config::load(None).unwrap();
//! let params = eatr_executor::ExecutorParams::from_config(&config);
//! assert_eq!(params.joints.len(), config.robot.dof());
//! assert_eq!(params.rate_hz, 10.0);
//! ```

use eatr_rt_config::Config;

/// One joint as the executor sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct JointParams {
    pub pos_min_rad: f64,
    pub pos_max_rad: f64,
    /// Speed limit (both directions), rad/s.
    pub vel_rad_s: f64,
    /// Gains of every tracking command.
    pub kp_nm_per_rad: f64,
    pub kd_nm_s_per_rad: f64,
}

/// The executor's parameters (`[executor]` of the config, the robot's joints, and the one
/// bridge setting the command invariant depends on).
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutorParams {
    /// In the robot's joint order.
    pub joints: Vec<JointParams>,
    /// Control tick rate, Hz.
    pub rate_hz: f64,
    /// Command rate, a multiple of `rate_hz`, Hz.
    pub command_rate_hz: f64,
    /// Ticks after the current one a new chunk may not change.
    pub commit_ticks: usize,
    /// Ticks over which a new chunk is blended in.
    pub blend_steps: usize,
    /// Waypoints of the blending B-spline.
    pub waypoints: usize,
    pub min_ticks_between_transitions: usize,
    pub chunk_deadline_ms: f64,
    pub proprio_timeout_ms: f64,
    pub limit_margin_rad: f64,
    pub accel_limit_rad_s2: Option<f64>,
    pub safe_damping_nm_s_per_rad: f64,
    pub startup_ramp_s: f64,
    pub hold_stop_s: f64,
    pub trip_velocity_factor: f64,
    /// SAFE left on its own this many times within `safe_recovery_window_s` latches it.
    pub max_safe_recoveries: usize,
    pub safe_recovery_window_s: f64,
    /// The CAN bridge damps the robot after the executor has been silent this long
    /// (`proprio.command_timeout_ms`), ms.
    pub bridge_command_timeout_ms: f64,
}

impl ExecutorParams {
    /// The parameters of a (validated) config.
    pub fn from_config(config: &Config) -> Self {
        let exec = &config.executor;
        Self {
            joints: config
                .robot
                .joints
                .iter()
                .map(|j| JointParams {
                    pos_min_rad: j.limits.pos_min_rad,
                    pos_max_rad: j.limits.pos_max_rad,
                    vel_rad_s: j.limits.vel_rad_s,
                    kp_nm_per_rad: j.kp_nm_per_rad,
                    kd_nm_s_per_rad: j.kd_nm_s_per_rad,
                })
                .collect(),
            rate_hz: exec.rate_hz,
            command_rate_hz: exec.command_rate_hz,
            commit_ticks: exec.commit_ticks,
            blend_steps: exec.blend_steps,
            waypoints: exec.waypoints,
            min_ticks_between_transitions: exec.min_ticks_between_transitions,
            chunk_deadline_ms: exec.chunk_deadline_ms,
            proprio_timeout_ms: exec.proprio_timeout_ms,
            limit_margin_rad: exec.limit_margin_rad,
            accel_limit_rad_s2: exec.accel_limit_rad_s2,
            safe_damping_nm_s_per_rad: exec.safe_damping_nm_s_per_rad,
            startup_ramp_s: exec.startup_ramp_s,
            hold_stop_s: exec.hold_stop_s,
            trip_velocity_factor: exec.trip_velocity_factor,
            max_safe_recoveries: exec.max_safe_recoveries,
            safe_recovery_window_s: exec.safe_recovery_window_s,
            bridge_command_timeout_ms: config.proprio.command_timeout_ms,
        }
    }

    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Control tick, s.
    pub fn tick_s(&self) -> f64 {
        1.0 / self.rate_hz
    }
}
