//! `[robot]`, `[[robot.actuator_models]]` and `[robot.pose]`: the robot description and the
//! layout of the policy's state vector. The joints, `[[robot.joints]]`, have their own file.

use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};

use super::joints::JointCheck;
use super::JointConfig;
use crate::validate::{Cross, Problems, MAX_DOF, MAX_STATE};

/// The robot: joints, body groups and the base-orientation part of the state vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Human-readable robot name, shown by `eatrctl status`.
    pub name: String,
    /// Body groups in the order the policy's body-segmented encoder reads them
    /// (POLICY-SPEC: legs, arms, head, waist, pose).
    pub groups: Vec<String>,
    /// Actuator models referenced by `joints[].actuator`; they fix the MIT-mode scaling ranges.
    pub actuator_models: Vec<ActuatorModel>,
    /// Every actuated joint. The order of this list is the order of `q` in every eatr sample.
    pub joints: Vec<JointConfig>,
    /// Where the base-orientation quaternion sits in the state vector.
    pub pose: PoseConfig,
}

/// Ranges of one actuator model, used for MIT-mode float <-> uint scaling (symmetric ranges).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorModel {
    pub name: String,
    /// Position range `[-pos_range_rad, +pos_range_rad]` encoded in 16 bits.
    pub pos_range_rad: f64,
    /// Velocity range `[-vel_range_rad_s, +vel_range_rad_s]` encoded in 12 bits.
    pub vel_range_rad_s: f64,
    /// Torque range `[-effort_range_nm, +effort_range_nm]` encoded in 12 bits.
    pub effort_range_nm: f64,
    /// Stiffness range `[0, kp_max_nm_per_rad]` encoded in 12 bits.
    pub kp_max_nm_per_rad: f64,
    /// Damping range `[0, kd_max_nm_s_per_rad]` encoded in 12 bits.
    pub kd_max_nm_s_per_rad: f64,
}

/// Base orientation in the state vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    /// Group the quaternion belongs to (one of `robot.groups`).
    pub group: String,
    /// State-vector indices of the quaternion components w, x, y, z.
    pub state_index_wxyz: [usize; 4],
}

impl RobotConfig {
    /// Problems of `[robot]`, its actuator models, joints and pose; `cross` checks each joint
    /// against the buses and the executor's margin.
    pub(crate) fn validate(&self, cross: &Cross, p: &mut Problems) {
        let robot = self;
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
            robot,
            cross,
            group_names: &group_names,
            models: &models,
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

pub(super) fn claim_state_index(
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
