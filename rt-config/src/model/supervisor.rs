//! `[supervisor]` and `[supervisor.restart]`: how `eatrd up` restarts roles that die.

use serde::{Deserialize, Serialize};

use crate::validate::Problems;

/// What `eatrd up` does when a role dies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Restart after any exit the supervisor did not ask for (exit code or signal).
    OnFailure,
    /// Never restart: the role's death stops the whole system.
    Never,
}

/// One role's restart policy (`[supervisor.restart]`); a role not listed restarts on failure.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RestartPolicies {
    pub capture: Option<RestartPolicy>,
    pub proprio: Option<RestartPolicy>,
    pub policy: Option<RestartPolicy>,
    pub executor: Option<RestartPolicy>,
    pub simrobot: Option<RestartPolicy>,
    pub task: Option<RestartPolicy>,
    pub remote: Option<RestartPolicy>,
}

impl RestartPolicies {
    /// The policy of the role named `role` (`on-failure` unless configured).
    pub fn of(&self, role: &str) -> RestartPolicy {
        let configured = match role {
            "capture" => self.capture,
            "proprio" => self.proprio,
            "policy" => self.policy,
            "executor" => self.executor,
            "simrobot" => self.simrobot,
            "task" => self.task,
            "remote" => self.remote,
            _ => None,
        };
        configured.unwrap_or(RestartPolicy::OnFailure)
    }
}

/// The supervisor (`eatrd up`): restarts with exponential backoff, at most `max_restarts` per
/// role within `restart_window_s`; one more failure stops the system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Delay before the first restart of a role, in ms; doubled for each further restart in
    /// the window.
    #[serde(default = "default_backoff_ms")]
    pub restart_backoff_ms: f64,
    /// Longest delay before a restart, in ms.
    #[serde(default = "default_backoff_max_ms")]
    pub restart_backoff_max_ms: f64,
    /// Restarts of one role allowed within `restart_window_s`.
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    /// Window over which restarts are counted, in s.
    #[serde(default = "default_restart_window")]
    pub restart_window_s: f64,
    /// Longest wait for a (re)started role's first health sample, in s.
    #[serde(default = "default_ready_timeout")]
    pub ready_timeout_s: f64,
    /// A running role (alive, once ready) that sends no health sample for this long is
    /// treated as failed: killed and restarted under its restart policy, in s. Longer than
    /// any stall a role must ride through and than a policy step of the slowest preset.
    #[serde(default = "default_silent_timeout")]
    pub silent_timeout_s: f64,
    #[serde(default)]
    pub restart: RestartPolicies,
}

fn default_backoff_ms() -> f64 {
    200.0
}
fn default_backoff_max_ms() -> f64 {
    5000.0
}
fn default_max_restarts() -> u32 {
    5
}
fn default_silent_timeout() -> f64 {
    10.0
}
fn default_restart_window() -> f64 {
    60.0
}
fn default_ready_timeout() -> f64 {
    20.0
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            restart_backoff_ms: default_backoff_ms(),
            restart_backoff_max_ms: default_backoff_max_ms(),
            max_restarts: default_max_restarts(),
            restart_window_s: default_restart_window(),
            ready_timeout_s: default_ready_timeout(),
            silent_timeout_s: default_silent_timeout(),
            restart: RestartPolicies::default(),
        }
    }
}

impl SupervisorConfig {
    /// Problems of `[supervisor]`: positive times, a backoff that can grow.
    pub(crate) fn validate(&self, p: &mut Problems) {
        let supervisor = self;
        p.duration_ms(
            "supervisor.restart_backoff_ms",
            supervisor.restart_backoff_ms,
        );
        p.duration_ms(
            "supervisor.restart_backoff_max_ms",
            supervisor.restart_backoff_max_ms,
        );
        p.duration_s("supervisor.restart_window_s", supervisor.restart_window_s);
        p.duration_s("supervisor.ready_timeout_s", supervisor.ready_timeout_s);
        p.duration_s("supervisor.silent_timeout_s", supervisor.silent_timeout_s);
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
}
