//! Semantic validation: every problem of a parsed config, each with its field path.
//!
//! Parsing already rejected wrong types and unknown fields; this pass checks what types cannot
//! express (finite, positive, ordered limits, unique names, a consistent state vector, bus load).
//! It collects every problem instead of stopping at the first, so one `eatrd check-config` run
//! shows everything to fix.
//!
//! Each table checks itself, next to its types in [`crate::model`]; what relates two tables is
//! here, in `Cross`, so a change of one table shows which others it touches. The tables are
//! checked in one fixed order, and the cross-table checks run where they always did, so the
//! list of problems keeps its order from one release to the next.

use crate::busload;
use crate::model::{Config, JointConfig, JointLimits, HEAD_MOTION_JOINTS};
use std::collections::{HashMap, HashSet};
use std::fmt;

/// Capacity limits of the shared-memory schema, defined there once: a config that exceeds
/// them cannot be served.
pub use eatr_shm_schema::{
    MAX_BUSES, MAX_DOF, MAX_HORIZON, MAX_SAFE_RECOVERIES, MAX_STATE, MAX_WAYPOINTS,
};
/// Largest view the frame sample can carry, in pixels.
pub const MAX_VIEW_WIDTH_PX: u32 = eatr_shm_schema::MAX_VIEW_WIDTH_PX as u32;
/// Largest view the frame sample can carry, in pixels.
pub const MAX_VIEW_HEIGHT_PX: u32 = eatr_shm_schema::MAX_VIEW_HEIGHT_PX as u32;

/// What a state may age on the policy host besides the link's delay and the period it is
/// forwarded at (`remote.state_hz`): the remote role's loop on both hosts, in ms.
pub const REMOTE_STATE_MARGIN_MS: f64 = 15.0;
/// What a frame may age besides the link's delay (the camera's period, encoding and
/// decoding), in ms.
pub const REMOTE_FRAME_MARGIN_MS: f64 = 100.0;
/// What encoding, decoding and both hosts' loops add to a frame's age beside a state's, in ms.
pub const REMOTE_SKEW_MARGIN_MS: f64 = 30.0;
/// The policy's inference time the robot's chunk deadline allows besides the link, in ms.
pub const REMOTE_INFERENCE_MARGIN_MS: f64 = 150.0;

/// One thing wrong with a config, at a field path like `robot.joints[4].limits.vel_rad_s`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    pub path: String,
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path, self.message)
    }
}

/// The problems found so far, and the checks every table uses to add to them.
/// Every loop rate of the config, in Hz (`*_rate_hz`).
pub const RATE_HZ: (f64, f64) = (0.01, 100_000.0);
/// Every timeout and period in ms (`*_ms`): up to a day.
pub const DURATION_MS: (f64, f64) = (0.001, 86_400_000.0);
/// Every duration in s (`*_s`): up to a day.
pub const DURATION_S: (f64, f64) = (0.000_001, 86_400.0);

#[derive(Default)]
pub(crate) struct Problems(Vec<Problem>);

impl Problems {
    pub(crate) fn push(&mut self, path: impl Into<String>, message: impl Into<String>) {
        self.0.push(Problem {
            path: path.into(),
            message: message.into(),
        });
    }

    /// A loop rate the system can run: no timer period that rounds to 0 ns or wraps, in Hz.
    pub(crate) fn rate_hz(&mut self, path: impl Into<String>, value: f64) {
        self.within(path, value, RATE_HZ, "Hz");
    }

    /// A timeout or period in ms the system can wait for (a day at most: longer is a
    /// number that was meant in other units).
    pub(crate) fn duration_ms(&mut self, path: impl Into<String>, value: f64) {
        self.within(path, value, DURATION_MS, "ms");
    }

    /// A duration in s the system can wait for.
    pub(crate) fn duration_s(&mut self, path: impl Into<String>, value: f64) {
        self.within(path, value, DURATION_S, "s");
    }

    /// A delay that may be 0, in ms, up to a day.
    pub(crate) fn delay_ms(&mut self, path: impl Into<String>, value: f64) {
        self.within(path, value, (0.0, DURATION_MS.1), "ms");
    }

    /// A delay that may be 0, in s, up to a day.
    pub(crate) fn delay_s(&mut self, path: impl Into<String>, value: f64) {
        self.within(path, value, (0.0, DURATION_S.1), "s");
    }

    /// A value in `lo..=hi` of `unit` (the range a table defines for one field).
    pub(crate) fn within(
        &mut self,
        path: impl Into<String>,
        value: f64,
        (lo, hi): (f64, f64),
        unit: &str,
    ) {
        if !(value.is_finite() && (lo..=hi).contains(&value)) {
            self.push(path, format!("must be in {lo}..={hi} {unit}, got {value}"));
        }
    }

    pub(crate) fn positive(&mut self, path: impl Into<String>, value: f64) {
        if !(value.is_finite() && value > 0.0) {
            self.push(path, format!("must be finite and > 0, got {value}"));
        }
    }

    pub(crate) fn non_negative(&mut self, path: impl Into<String>, value: f64) {
        if !(value.is_finite() && value >= 0.0) {
            self.push(path, format!("must be finite and >= 0, got {value}"));
        }
    }

    pub(crate) fn finite(&mut self, path: impl Into<String>, value: f64) {
        if !value.is_finite() {
            self.push(path, format!("must be finite, got {value}"));
        }
    }

    pub(crate) fn name(&mut self, path: impl Into<String>, value: &str) {
        let ok = !value.is_empty()
            && value
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !ok {
            self.push(
                path,
                format!("must be non-empty and use only [A-Za-z0-9_-], got {value:?}"),
            );
        }
    }
}

/// Every problem of `config`; empty when it is usable.
pub fn validate(config: &Config) -> Vec<Problem> {
    let mut problems = Problems::default();
    let p = &mut problems;
    let cross = Cross::new(config);
    config.ipc.validate(p);
    config.robot.validate(&cross, p);
    config.camera.validate(p);
    cross.head_motion_joints(p);
    config.policy.validate(p);
    config.executor.validate(p);
    config.proprio.validate(&cross, p);
    config.simrobot.validate(p);
    config.rt.validate(p);
    config.supervisor.validate(p);
    cross.silent_timeout_outlasts_health_period(p);
    config.task.validate(p);
    config.remote.validate(p);
    cross.remote_timeouts_cover_the_link(p);
    problems.0
}

/// The checks that relate two tables. The table validators call them at the point where their
/// problems have always been reported.
pub(crate) struct Cross<'a> {
    config: &'a Config,
    /// `proprio.buses[].name`, which joints refer to.
    bus_names: HashSet<&'a str>,
}

impl<'a> Cross<'a> {
    fn new(config: &'a Config) -> Self {
        Self {
            config,
            bus_names: config
                .proprio
                .buses
                .iter()
                .map(|b| b.name.as_str())
                .collect(),
        }
    }

    /// `camera.sim.head_motion` follows joints that `robot.joints` must have.
    fn head_motion_joints(&self, problems: &mut Problems) {
        let config = self.config;
        if config.camera.sim.head_motion {
            for joint in HEAD_MOTION_JOINTS {
                if !config.robot.joints.iter().any(|j| j.name == joint) {
                    problems.push(
                        "camera.sim.head_motion",
                        format!("needs a joint named {joint:?} in robot.joints"),
                    );
                }
            }
        }
    }

    /// A joint's position range must leave room inside `executor.limit_margin_rad`.
    pub(crate) fn joint_range_leaves_margin(
        &self,
        lpath: &str,
        limits: &JointLimits,
        p: &mut Problems,
    ) {
        let config = self.config;
        let margin = config.executor.limit_margin_rad;
        if limits.pos_min_rad.is_finite()
            && limits.pos_max_rad.is_finite()
            && margin.is_finite()
            && limits.pos_max_rad - limits.pos_min_rad <= 2.0 * margin
        {
            p.push(
                lpath,
                format!(
                    "range [{}, {}] leaves nothing inside executor.limit_margin_rad = {margin}",
                    limits.pos_min_rad, limits.pos_max_rad
                ),
            );
        }
    }

    /// The bus and a motor id unique on it, clear of the feedback and IMU ids.
    pub(crate) fn joint_bus_and_motor<'j>(
        &self,
        i: usize,
        path: &str,
        joint: &'j JointConfig,
        motor_ids: &mut HashMap<(&'j str, u16), usize>,
        p: &mut Problems,
    ) {
        let (config, bus_names) = (self.config, &self.bus_names);
        if !bus_names.contains(joint.bus.as_str()) {
            p.push(
                format!("{path}.bus"),
                format!(
                    "unknown bus {:?}; proprio.buses has no such name",
                    joint.bus
                ),
            );
        }
        if joint.motor_id == 0 || joint.motor_id > 0xFF {
            p.push(
            format!("{path}.motor_id"),
            format!(
                "must be in 1..=255 (a CAN id, and the one byte a reply names its motor with), got {}",
                joint.motor_id
            ),
        );
        } else if joint.motor_id == config.proprio.feedback_id {
            p.push(
                format!("{path}.motor_id"),
                format!(
                    "collides with proprio.feedback_id = {}",
                    config.proprio.feedback_id
                ),
            );
        } else if joint.bus == config.proprio.imu_bus && joint.motor_id == config.proprio.imu_id {
            p.push(
                format!("{path}.motor_id"),
                format!(
                    "collides with proprio.imu_id = {} on bus {:?}",
                    config.proprio.imu_id, joint.bus
                ),
            );
        }
        if let Some(first) = motor_ids.insert((joint.bus.as_str(), joint.motor_id), i) {
            p.push(
                format!("{path}.motor_id"),
                format!(
                    "motor id {} is already used on bus {:?} by robot.joints[{first}]",
                    joint.motor_id, joint.bus
                ),
            );
        }
    }

    /// `proprio.command_timeout_ms` must outlast the executor's command period, or every
    /// command would count as stale.
    pub(crate) fn command_timeout_outlasts_command_period(&self, p: &mut Problems) {
        let (config, proprio) = (self.config, &self.config.proprio);
        let command_period_ms = 1000.0 / config.executor.command_rate_hz;
        if proprio.command_timeout_ms.is_finite() && proprio.command_timeout_ms <= command_period_ms
        {
            p.push(
            "proprio.command_timeout_ms",
            format!(
                "must be longer than the executor's command period ({command_period_ms:.1} ms), got {}",
                proprio.command_timeout_ms
            ),
        );
        }
    }

    /// `supervisor.silent_timeout_s` must span several health periods, or a healthy role
    /// would be killed between two of its samples.
    fn silent_timeout_outlasts_health_period(&self, p: &mut Problems) {
        let config = self.config;
        let periods_ms = 5.0 * config.ipc.health_period_ms as f64;
        let silent_ms = config.supervisor.silent_timeout_s * 1000.0;
        if silent_ms.is_finite() && silent_ms < periods_ms {
            p.push(
                "supervisor.silent_timeout_s",
                format!(
                    "must be at least 5 health periods (5 x ipc.health_period_ms = {:.1} s), got {}",
                    periods_ms / 1000.0,
                    config.supervisor.silent_timeout_s
                ),
            );
        }
    }

    /// The joints on each bus must fit its bit rate (`proprio.max_bus_load_pct`).
    /// A remote link adds its delay to what the policy host reads and to when the robot gets
    /// its chunks: the timeouts that measure them must cover it (docs/remote.md, "Timeouts").
    pub(crate) fn remote_timeouts_cover_the_link(&self, p: &mut Problems) {
        let config = self.config;
        let delay_ms = config.remote.link_delay_ms;
        if !delay_ms.is_finite() {
            return;
        }
        if config.remote.side == crate::RemoteSide::Policy
            && config.policy.kind == crate::PolicyKind::Expert
        {
            p.push(
                "policy.kind",
                "\"expert\" reads the simulated world's truth on the robot's host: it cannot run on a policy host (use model or scripted)",
            );
        }
        let mut at_least = |path: &str, value: f64, need: f64, why: &str| {
            if value.is_finite() && value < need {
                p.push(
                    path,
                    format!(
                        "is {value} ms, less than the {need} ms {why} with remote.link_delay_ms = {delay_ms}: raise it to at least {need}"
                    ),
                );
            }
        };
        match config.remote.side {
            crate::RemoteSide::Off => {}
            crate::RemoteSide::Policy => {
                let state_period_ms = 1000.0 / config.remote.state_hz.max(1e-3);
                at_least(
                    "policy.state_timeout_ms",
                    config.policy.state_timeout_ms,
                    state_period_ms + delay_ms + REMOTE_STATE_MARGIN_MS,
                    "a state is old when it arrives (remote.state_hz's period, the delay, the loops)",
                );
                at_least(
                    "policy.camera_timeout_ms",
                    config.policy.camera_timeout_ms,
                    delay_ms + REMOTE_FRAME_MARGIN_MS,
                    "a frame is old when it arrives",
                );
                // Locally the camera renders just before the policy observes; across hosts
                // the two schedules have any phase, so the newest frame can be a whole camera
                // period older than the newest state, plus what encoding and the link add.
                let frame_period_ms =
                    1000.0 / config.camera.rate_hz.min(config.policy.rate_hz).max(1e-3);
                at_least(
                    "policy.max_skew_ms",
                    config.policy.max_skew_ms,
                    frame_period_ms + delay_ms + REMOTE_SKEW_MARGIN_MS,
                    "between the newest frame and the newest state",
                );
            }
            crate::RemoteSide::Robot => {
                let period_ms = 1000.0 / config.policy.rate_hz;
                at_least(
                    "executor.chunk_deadline_ms",
                    config.executor.chunk_deadline_ms,
                    period_ms + 2.0 * delay_ms + REMOTE_INFERENCE_MARGIN_MS,
                    "between two chunks (the policy's period, the delay both ways, its inference)",
                );
            }
        }
    }

    pub(crate) fn bus_loads(&self, p: &mut Problems) {
        let (config, proprio) = (self.config, &self.config.proprio);
        if proprio.bus_rate_hz.is_finite() && proprio.imu_rate_hz.is_finite() {
            for load in busload::estimate(config) {
                if load.load_pct > proprio.max_bus_load_pct {
                    p.push(
                    format!("proprio.buses[{}]", load.bus_index),
                    format!(
                        "bus {:?} would be loaded {:.1}% ({} joints at {} Hz{}), above proprio.max_bus_load_pct = {}; move joints to another bus or lower proprio.bus_rate_hz",
                        load.bus,
                        load.load_pct,
                        load.joints,
                        proprio.bus_rate_hz,
                        if load.carries_imu { " plus the IMU" } else { "" },
                        proprio.max_bus_load_pct
                    ),
                );
                }
            }
        }
    }
}
