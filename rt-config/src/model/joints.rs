//! `[[robot.joints]]`: every actuated joint, its limits and gains, and the checks of one joint
//! against the others, its actuator model and its bus.

use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};

use super::robot::claim_state_index;
use super::{ActuatorModel, RobotConfig};
use crate::validate::{Cross, Problems};

/// One actuated joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    /// Unique name, e.g. `left_hip_pitch`.
    pub name: String,
    /// One of `robot.groups`.
    pub group: String,
    /// Index of this joint's position in the policy's state vector.
    pub state_index: usize,
    pub limits: JointLimits,
    /// Name of the CAN bus (one of `proprio.buses[].name`).
    pub bus: String,
    /// CAN id of the actuator on its bus (1..=0x7FF, unique per bus).
    pub motor_id: u16,
    /// Name of one of `robot.actuator_models`.
    pub actuator: String,
    /// Nominal standing pose, in rad; the simulated robot starts near it.
    pub home_rad: f64,
    /// Position gain sent with every tracking command, in N·m/rad.
    pub kp_nm_per_rad: f64,
    /// Damping gain sent with every tracking command, in N·m·s/rad.
    pub kd_nm_s_per_rad: f64,
}

/// Hard limits of one joint. Every command the executor sends lies inside them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    pub pos_min_rad: f64,
    pub pos_max_rad: f64,
    /// Maximum speed, in rad/s (both directions).
    pub vel_rad_s: f64,
    /// Maximum torque, in N·m (both directions).
    pub effort_nm: f64,
}

/// What the checks of one joint need of the others.
pub(super) struct JointCheck<'a> {
    pub(super) robot: &'a RobotConfig,
    pub(super) cross: &'a Cross<'a>,
    pub(super) group_names: &'a HashSet<&'a str>,
    pub(super) models: &'a HashMap<&'a str, &'a ActuatorModel>,
    pub(super) joint_names: HashSet<&'a str>,
    pub(super) motor_ids: HashMap<(&'a str, u16), usize>,
    /// Which entry claims each state index: a joint `robot.joints[i]` or the pose.
    pub(super) index_owner: HashMap<usize, String>,
    pub(super) state_dim: usize,
}

impl<'a> JointCheck<'a> {
    /// `robot.joints[i]`: every field, and against the others.
    pub(super) fn joint(&mut self, i: usize, joint: &'a JointConfig, p: &mut Problems) {
        let path = format!("robot.joints[{i}]");
        self.identity(i, joint, p);
        self.limits_and_gains(&path, joint, p);
        self.cross
            .joint_bus_and_motor(i, &path, joint, &mut self.motor_ids, p);
        self.actuator_ranges(&path, joint, p);
    }

    /// Name, group and state index.
    fn identity(&mut self, i: usize, joint: &'a JointConfig, p: &mut Problems) {
        let robot = self.robot;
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
        self.cross.joint_range_leaves_margin(&lpath, limits, p);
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
