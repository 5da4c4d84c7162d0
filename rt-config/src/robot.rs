//! Derived views of the robot description: state layout and body-group index lists.

use crate::model::{JointConfig, RobotConfig};

/// One body group with the state-vector indices it owns, in ascending order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BodyGroup {
    pub name: String,
    pub state_indices: Vec<usize>,
}

impl RobotConfig {
    /// Number of actuated joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// The joint names in config order (the order of every per-joint array).
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }

    /// Width of the policy's state vector: every joint position plus the base quaternion.
    pub fn state_dim(&self) -> usize {
        self.joints.len() + 4
    }

    /// The body groups in `groups` order, each with its state indices (the index lists of the
    /// body-segmented state encoder).
    pub fn body_groups(&self) -> Vec<BodyGroup> {
        self.groups
            .iter()
            .map(|name| {
                let mut state_indices: Vec<usize> = self
                    .joints
                    .iter()
                    .filter(|j| &j.group == name)
                    .map(|j| j.state_index)
                    .collect();
                if &self.pose.group == name {
                    state_indices.extend_from_slice(&self.pose.state_index_wxyz);
                }
                state_indices.sort_unstable();
                BodyGroup {
                    name: name.clone(),
                    state_indices,
                }
            })
            .collect()
    }

    /// The joint called `name` and its position in `joints`.
    pub fn joint(&self, name: &str) -> Option<(usize, &JointConfig)> {
        self.joints.iter().enumerate().find(|(_, j)| j.name == name)
    }

    /// Lower command bound of every joint: the position limit moved inward by `margin_rad`.
    pub fn command_min_rad(&self, margin_rad: f64) -> impl Iterator<Item = f64> + '_ {
        self.joints
            .iter()
            .map(move |j| j.limits.pos_min_rad + margin_rad)
    }

    /// Upper command bound of every joint: the position limit moved inward by `margin_rad`.
    pub fn command_max_rad(&self, margin_rad: f64) -> impl Iterator<Item = f64> + '_ {
        self.joints
            .iter()
            .map(move |j| j.limits.pos_max_rad - margin_rad)
    }
}
