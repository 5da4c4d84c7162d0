//! `[rt.<role>]`: each role's real-time settings (applied by [`crate::rt`]).

use serde::{Deserialize, Serialize};

use crate::validate::Problems;
use eatr_shm_schema::Role;

/// Real-time settings of every role.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RtConfig {
    #[serde(default)]
    pub capture: RtRoleConfig,
    #[serde(default)]
    pub proprio: RtRoleConfig,
    #[serde(default)]
    pub policy: RtRoleConfig,
    #[serde(default)]
    pub executor: RtRoleConfig,
    #[serde(default)]
    pub simrobot: RtRoleConfig,
    #[serde(default)]
    pub task: RtRoleConfig,
    #[serde(default)]
    pub remote: RtRoleConfig,
    /// `eatrd up` itself.
    #[serde(default)]
    pub supervisor: RtRoleConfig,
}

/// Real-time settings of one role.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RtRoleConfig {
    /// Lock all current and future memory (`mlockall`) so page faults never stall the loop.
    #[serde(default)]
    pub lock_memory: bool,
    /// SCHED_FIFO priority (1..=99) of the role's main loop; absent = normal scheduling.
    #[serde(default)]
    pub fifo_priority: Option<i32>,
    /// CPUs the role may run on; empty = all.
    #[serde(default)]
    pub cpus: Vec<usize>,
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
            Role::Remote => &self.remote,
            Role::Supervisor => &self.supervisor,
        }
    }

    /// `(role name, settings)` for every role.
    pub fn roles(&self) -> impl Iterator<Item = (&'static str, &RtRoleConfig)> {
        Role::ALL.iter().map(|&r| (r.as_str(), self.role(r)))
    }
}

impl RtConfig {
    /// Problems of `[rt.*]`: priorities in range, CPU numbers that can exist.
    pub(crate) fn validate(&self, p: &mut Problems) {
        let rt = self;
        let ncpu = crate::rt::cpus_online();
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
}
