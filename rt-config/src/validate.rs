//! Semantic validation: every problem of a parsed config, each with its field path.
//!
//! Parsing already rejected wrong types and unknown fields; this pass checks what types cannot
//! express (finite, positive, ordered limits, unique names, a consistent state vector, bus load).
//! It collects every problem instead of stopping at the first, so one `eatrd check-config` run
//! shows everything to fix.

use crate::busload;
use crate::model::*;
use eatr_shm_schema::Role;
use std::collections::{HashMap, HashSet};
use std::fmt;

/// Capacity limits of the shared-memory schema, defined there once: a config that exceeds
/// them cannot be served.
pub use eatr_shm_schema::{MAX_BUSES, MAX_DOF, MAX_HORIZON, MAX_STATE};
/// Largest view the frame sample can carry, in pixels.
pub const MAX_VIEW_WIDTH_PX: u32 = eatr_shm_schema::MAX_VIEW_WIDTH_PX as u32;
/// Largest view the frame sample can carry, in pixels.
pub const MAX_VIEW_HEIGHT_PX: u32 = eatr_shm_schema::MAX_VIEW_HEIGHT_PX as u32;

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

#[derive(Default)]
struct Problems(Vec<Problem>);

impl Problems {
    fn push(&mut self, path: impl Into<String>, message: impl Into<String>) {
        self.0.push(Problem {
            path: path.into(),
            message: message.into(),
        });
    }

    fn positive(&mut self, path: impl Into<String>, value: f64) {
        if !(value.is_finite() && value > 0.0) {
            self.push(path, format!("must be finite and > 0, got {value}"));
        }
    }

    fn non_negative(&mut self, path: impl Into<String>, value: f64) {
        if !(value.is_finite() && value >= 0.0) {
            self.push(path, format!("must be finite and >= 0, got {value}"));
        }
    }

    fn finite(&mut self, path: impl Into<String>, value: f64) {
        if !value.is_finite() {
            self.push(path, format!("must be finite, got {value}"));
        }
    }

    fn name(&mut self, path: impl Into<String>, value: &str) {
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
    validate_ipc(&config.ipc, &mut problems);
    validate_robot(config, &mut problems);
    validate_camera(&config.camera, &mut problems);
    if config.camera.sim.head_motion {
        for joint in crate::model::HEAD_MOTION_JOINTS {
            if !config.robot.joints.iter().any(|j| j.name == joint) {
                problems.push(
                    "camera.sim.head_motion",
                    format!("needs a joint named {joint:?} in robot.joints"),
                );
            }
        }
    }
    validate_policy(&config.policy, &mut problems);
    validate_executor(&config.executor, &mut problems);
    validate_proprio(config, &mut problems);
    validate_simrobot(&config.simrobot, &mut problems);
    validate_rt(&config.rt, &mut problems);
    validate_supervisor(&config.supervisor, &mut problems);
    validate_task(&config.task, &mut problems);
    problems.0
}

fn validate_supervisor(supervisor: &crate::model::SupervisorConfig, p: &mut Problems) {
    p.positive(
        "supervisor.restart_backoff_ms",
        supervisor.restart_backoff_ms,
    );
    p.positive(
        "supervisor.restart_backoff_max_ms",
        supervisor.restart_backoff_max_ms,
    );
    p.positive("supervisor.restart_window_s", supervisor.restart_window_s);
    p.positive("supervisor.ready_timeout_s", supervisor.ready_timeout_s);
    if supervisor.restart_backoff_max_ms < supervisor.restart_backoff_ms {
        p.push(
            "supervisor.restart_backoff_max_ms",
            format!(
                "must be >= restart_backoff_ms ({}), got {}",
                supervisor.restart_backoff_ms, supervisor.restart_backoff_max_ms
            ),
        );
    }
}

fn validate_task(task: &crate::model::TaskConfig, p: &mut Problems) {
    p.positive("task.rate_hz", task.rate_hz);
    if task.retry_ms == 0 {
        p.push("task.retry_ms", "must be > 0, got 0".to_string());
    }
}

fn validate_ipc(ipc: &IpcConfig, p: &mut Problems) {
    let prefix_ok = !ipc.service_prefix.is_empty()
        && ipc.service_prefix.len() <= 64
        && ipc
            .service_prefix
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if !prefix_ok {
        p.push(
            "ipc.service_prefix",
            format!(
                "must be 1..=64 characters of [A-Za-z0-9_-], got {:?}",
                ipc.service_prefix
            ),
        );
    }
    let iox_ok = !ipc.iceoryx2_prefix.is_empty()
        && ipc.iceoryx2_prefix.len() <= 32
        && ipc
            .iceoryx2_prefix
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if !iox_ok {
        p.push(
            "ipc.iceoryx2_prefix",
            format!(
                "must be 1..=32 characters of [A-Za-z0-9_-], got {:?}",
                ipc.iceoryx2_prefix
            ),
        );
    }
    if ipc.health_period_ms == 0 || ipc.health_period_ms > 10_000 {
        p.push(
            "ipc.health_period_ms",
            format!("must be in 1..=10000, got {}", ipc.health_period_ms),
        );
    }
}

fn validate_robot(config: &Config, p: &mut Problems) {
    let robot = &config.robot;
    if robot.name.trim().is_empty() {
        p.push("robot.name", "must not be empty");
    }
    let group_names = validate_groups(robot, p);
    let models = validate_actuator_models(robot, p);
    if robot.joints.is_empty() {
        p.push("robot.joints", "must list at least one joint");
    }
    if robot.joints.len() > MAX_DOF {
        p.push(
            "robot.joints",
            format!(
                "{} joints exceed the schema capacity MAX_DOF = {MAX_DOF}",
                robot.joints.len()
            ),
        );
    }

    let mut check = JointCheck {
        config,
        group_names: &group_names,
        models: &models,
        bus_names: config
            .proprio
            .buses
            .iter()
            .map(|b| b.name.as_str())
            .collect(),
        joint_names: HashSet::new(),
        motor_ids: HashMap::new(),
        index_owner: HashMap::new(),
        state_dim: robot.joints.len() + 4,
    };
    for (i, joint) in robot.joints.iter().enumerate() {
        check.joint(i, joint, p);
    }
    let (mut index_owner, state_dim) = (check.index_owner, check.state_dim);
    if !group_names.contains(robot.pose.group.as_str()) {
        p.push(
            "robot.pose.group",
            format!(
                "unknown group {:?}; robot.groups lists {:?}",
                robot.pose.group, robot.groups
            ),
        );
    }
    for (k, &index) in robot.pose.state_index_wxyz.iter().enumerate() {
        claim_state_index(
            &mut index_owner,
            index,
            state_dim,
            &format!("robot.pose.state_index_wxyz[{k}]"),
            p,
        );
    }
    if state_dim > MAX_STATE {
        p.push(
            "robot.joints",
            format!(
                "state vector of {state_dim} exceeds the schema capacity MAX_STATE = {MAX_STATE}"
            ),
        );
    }

    for (g, group) in robot.groups.iter().enumerate() {
        let used = robot.joints.iter().any(|j| &j.group == group) || &robot.pose.group == group;
        if !used {
            p.push(
                format!("robot.groups[{g}]"),
                format!("group {group:?} has no joint and is not the pose group"),
            );
        }
    }
}

/// `robot.groups`: named, unique, at least one; the set of names.
fn validate_groups<'a>(robot: &'a RobotConfig, p: &mut Problems) -> HashSet<&'a str> {
    let mut group_names = HashSet::new();
    for (i, group) in robot.groups.iter().enumerate() {
        p.name(format!("robot.groups[{i}]"), group);
        if !group_names.insert(group.as_str()) {
            p.push(
                format!("robot.groups[{i}]"),
                format!("duplicate group {group:?}"),
            );
        }
    }
    if robot.groups.is_empty() {
        p.push("robot.groups", "must list at least one body group");
    }

    group_names
}

/// `robot.actuator_models`: named, unique, positive ranges; the models by name.
fn validate_actuator_models<'a>(
    robot: &'a RobotConfig,
    p: &mut Problems,
) -> HashMap<&'a str, &'a ActuatorModel> {
    let mut models = HashMap::new();
    for (i, model) in robot.actuator_models.iter().enumerate() {
        let path = format!("robot.actuator_models[{i}]");
        p.name(format!("{path}.name"), &model.name);
        if models.insert(model.name.as_str(), model).is_some() {
            p.push(
                format!("{path}.name"),
                format!("duplicate actuator model {:?}", model.name),
            );
        }
        p.positive(format!("{path}.pos_range_rad"), model.pos_range_rad);
        p.positive(format!("{path}.vel_range_rad_s"), model.vel_range_rad_s);
        p.positive(format!("{path}.effort_range_nm"), model.effort_range_nm);
        p.positive(format!("{path}.kp_max_nm_per_rad"), model.kp_max_nm_per_rad);
        p.positive(
            format!("{path}.kd_max_nm_s_per_rad"),
            model.kd_max_nm_s_per_rad,
        );
    }

    models
}

/// What the checks of one joint need of the others.
struct JointCheck<'a> {
    config: &'a Config,
    group_names: &'a HashSet<&'a str>,
    models: &'a HashMap<&'a str, &'a ActuatorModel>,
    bus_names: HashSet<&'a str>,
    joint_names: HashSet<&'a str>,
    motor_ids: HashMap<(&'a str, u16), usize>,
    /// Which entry claims each state index: a joint `robot.joints[i]` or the pose.
    index_owner: HashMap<usize, String>,
    state_dim: usize,
}

impl<'a> JointCheck<'a> {
    /// `robot.joints[i]`: every field, and against the others.
    fn joint(&mut self, i: usize, joint: &'a JointConfig, p: &mut Problems) {
        let path = format!("robot.joints[{i}]");
        self.identity(i, joint, p);
        self.limits_and_gains(&path, joint, p);
        self.bus_and_motor(i, &path, joint, p);
        self.actuator_ranges(&path, joint, p);
    }

    /// Name, group and state index.
    fn identity(&mut self, i: usize, joint: &'a JointConfig, p: &mut Problems) {
        let robot = &self.config.robot;
        let (group_names, joint_names, index_owner, state_dim) = (
            self.group_names,
            &mut self.joint_names,
            &mut self.index_owner,
            self.state_dim,
        );
        let path = format!("robot.joints[{i}]");
        p.name(format!("{path}.name"), &joint.name);
        if !joint_names.insert(joint.name.as_str()) {
            p.push(
                format!("{path}.name"),
                format!("duplicate joint name {:?}", joint.name),
            );
        }
        if !group_names.contains(joint.group.as_str()) {
            p.push(
                format!("{path}.group"),
                format!(
                    "unknown group {:?}; robot.groups lists {:?}",
                    joint.group, robot.groups
                ),
            );
        }
        claim_state_index(
            index_owner,
            joint.state_index,
            state_dim,
            &format!("{path}.state_index"),
            p,
        );
    }

    /// Position and speed limits, the home pose, the gains.
    fn limits_and_gains(&self, path: &str, joint: &JointConfig, p: &mut Problems) {
        let config = self.config;
        let limits = &joint.limits;
        let lpath = format!("{path}.limits");
        p.finite(format!("{lpath}.pos_min_rad"), limits.pos_min_rad);
        p.finite(format!("{lpath}.pos_max_rad"), limits.pos_max_rad);
        if limits.pos_min_rad.is_finite()
            && limits.pos_max_rad.is_finite()
            && limits.pos_min_rad >= limits.pos_max_rad
        {
            p.push(
                format!("{lpath}.pos_min_rad"),
                format!(
                    "must be < pos_max_rad ({}), got {}",
                    limits.pos_max_rad, limits.pos_min_rad
                ),
            );
        }
        let margin = config.executor.limit_margin_rad;
        if limits.pos_min_rad.is_finite()
            && limits.pos_max_rad.is_finite()
            && margin.is_finite()
            && limits.pos_max_rad - limits.pos_min_rad <= 2.0 * margin
        {
            p.push(
                lpath.clone(),
                format!(
                    "range [{}, {}] leaves nothing inside executor.limit_margin_rad = {margin}",
                    limits.pos_min_rad, limits.pos_max_rad
                ),
            );
        }
        p.positive(format!("{lpath}.vel_rad_s"), limits.vel_rad_s);
        p.positive(format!("{lpath}.effort_nm"), limits.effort_nm);

        p.finite(format!("{path}.home_rad"), joint.home_rad);
        if joint.home_rad.is_finite()
            && (joint.home_rad < limits.pos_min_rad || joint.home_rad > limits.pos_max_rad)
        {
            p.push(
                format!("{path}.home_rad"),
                format!(
                    "must lie within limits [{}, {}], got {}",
                    limits.pos_min_rad, limits.pos_max_rad, joint.home_rad
                ),
            );
        }
        p.non_negative(format!("{path}.kp_nm_per_rad"), joint.kp_nm_per_rad);
        p.non_negative(format!("{path}.kd_nm_s_per_rad"), joint.kd_nm_s_per_rad);
    }

    /// The bus and a motor id unique on it, clear of the feedback and IMU ids.
    fn bus_and_motor(&mut self, i: usize, path: &str, joint: &'a JointConfig, p: &mut Problems) {
        let (config, bus_names, motor_ids) = (self.config, &self.bus_names, &mut self.motor_ids);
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

    /// Limits and gains inside the actuator model's encodable ranges.
    fn actuator_ranges(&self, path: &str, joint: &JointConfig, p: &mut Problems) {
        let (models, limits) = (self.models, &joint.limits);
        let lpath = format!("{path}.limits");
        match models.get(joint.actuator.as_str()) {
            None => p.push(
                format!("{path}.actuator"),
                format!(
                    "unknown actuator model {:?}; robot.actuator_models has no such name",
                    joint.actuator
                ),
            ),
            Some(model) => {
                // A limit beyond the encodable range would silently saturate on the bus.
                let pos_extent = limits.pos_min_rad.abs().max(limits.pos_max_rad.abs());
                if pos_extent > model.pos_range_rad {
                    p.push(
                    lpath.clone(),
                    format!(
                        "position limits reach {pos_extent} rad, beyond actuator model {:?} range ±{}",
                        model.name, model.pos_range_rad
                    ),
                );
                }
                if limits.vel_rad_s > model.vel_range_rad_s {
                    p.push(
                        format!("{lpath}.vel_rad_s"),
                        format!(
                            "{} exceeds actuator model {:?} range ±{}",
                            limits.vel_rad_s, model.name, model.vel_range_rad_s
                        ),
                    );
                }
                if limits.effort_nm > model.effort_range_nm {
                    p.push(
                        format!("{lpath}.effort_nm"),
                        format!(
                            "{} exceeds actuator model {:?} range ±{}",
                            limits.effort_nm, model.name, model.effort_range_nm
                        ),
                    );
                }
                if joint.kp_nm_per_rad > model.kp_max_nm_per_rad {
                    p.push(
                        format!("{path}.kp_nm_per_rad"),
                        format!(
                            "{} exceeds actuator model {:?} maximum {}",
                            joint.kp_nm_per_rad, model.name, model.kp_max_nm_per_rad
                        ),
                    );
                }
                if joint.kd_nm_s_per_rad > model.kd_max_nm_s_per_rad {
                    p.push(
                        format!("{path}.kd_nm_s_per_rad"),
                        format!(
                            "{} exceeds actuator model {:?} maximum {}",
                            joint.kd_nm_s_per_rad, model.name, model.kd_max_nm_s_per_rad
                        ),
                    );
                }
            }
        }
    }
}

fn claim_state_index(
    owner: &mut HashMap<usize, String>,
    index: usize,
    state_dim: usize,
    path: &str,
    p: &mut Problems,
) {
    if index >= state_dim {
        p.push(
            path,
            format!("must be < {state_dim} (joints + 4 quaternion components), got {index}"),
        );
    } else if let Some(previous) = owner.get(&index) {
        p.push(
            path,
            format!("state index {index} is already used by {previous}"),
        );
    } else {
        owner.insert(index, path.trim_end_matches(".state_index").to_string());
    }
}

fn validate_camera(camera: &CameraConfig, p: &mut Problems) {
    let v = &camera.v4l2;
    if camera.source == CameraSource::V4l2 {
        if v.layout == V4l2Layout::Dual && v.right_device.is_none() {
            p.push(
                "camera.v4l2.right_device",
                "layout = \"dual\" needs the auxiliary (right) device, e.g. \"/dev/video2\""
                    .to_string(),
            );
        }
        if v.capture_width_px == 0 || v.capture_height_px == 0 {
            p.push(
                "camera.v4l2.capture_width_px",
                "capture size must be > 0".to_string(),
            );
        }
        if v.buffers < 2 {
            p.push(
                "camera.v4l2.buffers",
                format!("must be >= 2, got {}", v.buffers),
            );
        }
        p.positive("camera.v4l2.sync_tolerance_ms", v.sync_tolerance_ms);
        if v.frame_timeout_ms == 0 || v.reopen_ms == 0 {
            p.push(
                "camera.v4l2.frame_timeout_ms",
                "frame_timeout_ms and reopen_ms must be > 0".to_string(),
            );
        }
    }
    if let Some(o) = &camera.sim.occlusion {
        p.non_negative("camera.sim.occlusion.start_s", o.start_s);
        if !(o.duration_s.is_finite() && o.duration_s >= 0.0) {
            p.push(
                "camera.sim.occlusion.duration_s",
                format!(
                    "must be >= 0 (0 = until capture stops), got {}",
                    o.duration_s
                ),
            );
        }
        p.positive("camera.sim.occlusion.distance_m", o.distance_m);
        p.positive("camera.sim.occlusion.radius_m", o.radius_m);
        if o.offset_m.iter().any(|v| !v.is_finite()) {
            p.push(
                "camera.sim.occlusion.offset_m",
                format!("must be finite, got {:?}", o.offset_m),
            );
        }
    }
    if camera.source == CameraSource::Replay && camera.replay.file.is_none() {
        p.push(
            "camera.replay.file",
            "camera.source = \"replay\" needs a recording: set camera.replay.file or run with --replay FILE".to_string(),
        );
    }
    if camera.width_px == 0 || camera.width_px > MAX_VIEW_WIDTH_PX {
        p.push(
            "camera.width_px",
            format!(
                "must be in 1..={MAX_VIEW_WIDTH_PX}, got {}",
                camera.width_px
            ),
        );
    }
    if camera.height_px == 0 || camera.height_px > MAX_VIEW_HEIGHT_PX {
        p.push(
            "camera.height_px",
            format!(
                "must be in 1..={MAX_VIEW_HEIGHT_PX}, got {}",
                camera.height_px
            ),
        );
    }
    p.positive("camera.rate_hz", camera.rate_hz);
    p.positive("camera.baseline_m", camera.baseline_m);
    if !(camera.hfov_deg.is_finite() && camera.hfov_deg > 1.0 && camera.hfov_deg < 179.0) {
        p.push(
            "camera.hfov_deg",
            format!("must be in (1, 179), got {}", camera.hfov_deg),
        );
    }
    let sim = &camera.sim;
    p.positive("camera.sim.camera_height_m", sim.camera_height_m);
    if !(sim.camera_pitch_deg.is_finite() && (0.0..90.0).contains(&sim.camera_pitch_deg)) {
        p.push(
            "camera.sim.camera_pitch_deg",
            format!("must be in [0, 90), got {}", sim.camera_pitch_deg),
        );
    }
    p.finite("camera.sim.bottle_xy_m[0]", sim.bottle_xy_m[0]);
    p.finite("camera.sim.bottle_xy_m[1]", sim.bottle_xy_m[1]);
    p.non_negative("camera.sim.noise_std", sim.noise_std);
}

fn validate_policy(policy: &PolicyConfig, p: &mut Problems) {
    p.positive("policy.rate_hz", policy.rate_hz);
    p.positive("policy.camera_timeout_ms", policy.camera_timeout_ms);
    p.positive("policy.state_timeout_ms", policy.state_timeout_ms);
    p.positive("policy.max_skew_ms", policy.max_skew_ms);
    if policy.instruction.len() > 256 {
        p.push(
            "policy.instruction",
            format!(
                "must be at most 256 bytes of UTF-8, got {}",
                policy.instruction.len()
            ),
        );
    }
    let model = &policy.model;
    if !crate::model::MODEL_VARIANTS.contains(&model.variant.as_str()) {
        p.push(
            "policy.model.variant",
            format!(
                "unknown variant {:?}; expected one of {}",
                model.variant,
                crate::model::MODEL_VARIANTS.join(", ")
            ),
        );
    }
    if !crate::model::MODEL_PRESETS.contains(&model.preset.as_str()) {
        p.push(
            "policy.model.preset",
            format!(
                "unknown preset {:?}; expected one of {}",
                model.preset,
                crate::model::MODEL_PRESETS.join(", ")
            ),
        );
    }
    if ![16, 32].contains(&model.feature_stride) {
        p.push(
            "policy.model.feature_stride",
            format!("must be 16 or 32, got {}", model.feature_stride),
        );
    }
    let replay = &policy.replay;
    if replay.source == ReplaySource::File && replay.file.is_none() {
        p.push(
            "policy.replay.file",
            "required when policy.replay.source = \"file\"",
        );
    }
    p.positive("policy.replay.reach_period_s", replay.reach_period_s);
    p.non_negative(
        "policy.replay.reach_amplitude_rad",
        replay.reach_amplitude_rad,
    );
    p.positive("policy.replay.ramp_in_s", replay.ramp_in_s);
    p.non_negative("policy.replay.latency_ms", replay.latency_ms);
    p.non_negative("policy.replay.compute_ms", replay.compute_ms);
}

fn validate_executor(executor: &ExecutorConfig, p: &mut Problems) {
    p.positive("executor.rate_hz", executor.rate_hz);
    p.positive("executor.command_rate_hz", executor.command_rate_hz);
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
    if executor.waypoints < 2 {
        p.push(
            "executor.waypoints",
            format!("must be >= 2, got {}", executor.waypoints),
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
    p.positive("executor.chunk_deadline_ms", executor.chunk_deadline_ms);
    p.positive("executor.proprio_timeout_ms", executor.proprio_timeout_ms);
    p.non_negative("executor.limit_margin_rad", executor.limit_margin_rad);
    if let Some(accel) = executor.accel_limit_rad_s2 {
        p.positive("executor.accel_limit_rad_s2", accel);
    }
    p.non_negative(
        "executor.safe_damping_nm_s_per_rad",
        executor.safe_damping_nm_s_per_rad,
    );
    p.positive("executor.startup_ramp_s", executor.startup_ramp_s);
    p.positive("executor.hold_stop_s", executor.hold_stop_s);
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

fn validate_proprio(config: &Config, p: &mut Problems) {
    let proprio = &config.proprio;
    p.positive("proprio.bus_rate_hz", proprio.bus_rate_hz);
    p.positive("proprio.joint_timeout_ms", proprio.joint_timeout_ms);
    p.positive("proprio.reply_window_ms", proprio.reply_window_ms);
    p.positive("proprio.command_timeout_ms", proprio.command_timeout_ms);
    p.positive("proprio.bus_retry_ms", proprio.bus_retry_ms);
    let command_period_ms = 1000.0 / config.executor.command_rate_hz;
    if proprio.command_timeout_ms.is_finite() && proprio.command_timeout_ms <= command_period_ms {
        p.push(
            "proprio.command_timeout_ms",
            format!(
                "must be longer than the executor's command period ({command_period_ms:.1} ms), got {}",
                proprio.command_timeout_ms
            ),
        );
    }
    let cycle_ms = 1000.0 / proprio.bus_rate_hz;
    if proprio.reply_window_ms.is_finite() && proprio.reply_window_ms >= cycle_ms {
        p.push(
            "proprio.reply_window_ms",
            format!(
                "must be shorter than one bus cycle ({cycle_ms:.2} ms at {} Hz), got {}",
                proprio.bus_rate_hz, proprio.reply_window_ms
            ),
        );
    }
    p.positive("proprio.imu_rate_hz", proprio.imu_rate_hz);
    p.positive("proprio.max_bus_load_pct", proprio.max_bus_load_pct);
    if proprio.feedback_id > 0x7FF {
        p.push(
            "proprio.feedback_id",
            format!(
                "must be a standard CAN id <= 0x7FF, got {}",
                proprio.feedback_id
            ),
        );
    }
    if proprio.imu_id == 0 || proprio.imu_id > 0x7FF || proprio.imu_id == proprio.feedback_id {
        p.push(
            "proprio.imu_id",
            format!(
                "must be a standard CAN id in 1..=0x7FF other than feedback_id, got {}",
                proprio.imu_id
            ),
        );
    }
    if proprio.buses.is_empty() {
        p.push("proprio.buses", "must list at least one bus");
    }
    if proprio.buses.len() > MAX_BUSES {
        p.push(
            "proprio.buses",
            format!(
                "{} buses exceed the schema capacity MAX_BUSES = {MAX_BUSES}",
                proprio.buses.len()
            ),
        );
    }
    let mut names = HashSet::new();
    let mut interfaces = HashSet::new();
    for (i, bus) in proprio.buses.iter().enumerate() {
        let path = format!("proprio.buses[{i}]");
        p.name(format!("{path}.name"), &bus.name);
        if !names.insert(bus.name.as_str()) {
            p.push(
                format!("{path}.name"),
                format!("duplicate bus {:?}", bus.name),
            );
        }
        if bus.interface.is_empty() || bus.interface.len() > 15 {
            p.push(
                format!("{path}.interface"),
                format!(
                    "must be a kernel interface name of 1..=15 bytes, got {:?}",
                    bus.interface
                ),
            );
        }
        if !interfaces.insert(bus.interface.as_str()) {
            p.push(
                format!("{path}.interface"),
                format!("interface {:?} is used by two buses", bus.interface),
            );
        }
        if bus.bitrate_bps == 0 || bus.bitrate_bps > 1_000_000 {
            p.push(
                format!("{path}.bitrate_bps"),
                format!(
                    "must be in 1..=1000000 for classic CAN, got {}",
                    bus.bitrate_bps
                ),
            );
        }
    }
    if !names.contains(proprio.imu_bus.as_str()) {
        p.push(
            "proprio.imu_bus",
            format!(
                "unknown bus {:?}; proprio.buses has no such name",
                proprio.imu_bus
            ),
        );
    }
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

fn validate_simrobot(sim: &SimRobotConfig, p: &mut Problems) {
    p.positive("simrobot.physics_rate_hz", sim.physics_rate_hz);
    p.positive("simrobot.time_constant_s", sim.time_constant_s);
    p.non_negative("simrobot.initial_offset_rad", sim.initial_offset_rad);
    p.non_negative("simrobot.sway_amplitude_deg", sim.sway_amplitude_deg);
    p.positive("simrobot.sway_period_s", sim.sway_period_s);
}

fn validate_rt(rt: &RtConfig, p: &mut Problems) {
    let ncpu = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    for (role, cfg) in rt.roles() {
        if let Some(priority) = cfg.fifo_priority {
            if !(1..=99).contains(&priority) {
                p.push(
                    format!("rt.{role}.fifo_priority"),
                    format!("must be in 1..=99, got {priority}"),
                );
            }
        }
        for (i, &cpu) in cfg.cpus.iter().enumerate() {
            // Not an error: the config may be written for the robot computer, which has more
            // CPUs than this machine; the role warns at start-up instead.
            if cpu >= 1024 {
                p.push(
                    format!("rt.{role}.cpus[{i}]"),
                    format!("must be < 1024, got {cpu} (this machine has {ncpu})"),
                );
            }
        }
    }
}

impl RtConfig {
    /// The settings of `role`. A role added to [`Role`] must be added here: the match is
    /// exhaustive, so no role silently gets the defaults.
    pub fn role(&self, role: Role) -> &RtRoleConfig {
        match role {
            Role::Capture => &self.capture,
            Role::Proprio => &self.proprio,
            Role::Policy => &self.policy,
            Role::Executor => &self.executor,
            Role::Simrobot => &self.simrobot,
            Role::Task => &self.task,
            Role::Supervisor => &self.supervisor,
        }
    }

    /// `(role name, settings)` for every role.
    pub fn roles(&self) -> impl Iterator<Item = (&'static str, &RtRoleConfig)> {
        Role::ALL.iter().map(|&r| (r.as_str(), self.role(r)))
    }
}
