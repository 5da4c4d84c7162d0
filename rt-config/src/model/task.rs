//! `[task]`: the sequencer's settings (the task file itself is [`crate::task`]).

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use crate::validate::Problems;

/// The task sequencer (`eatrd task`): steps through the subtasks of a task file, one
/// instruction at a time, switching on completion signals over `<prefix>/task/progress`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    /// The task file (see `config/tasks/`); relative paths are relative to the config file.
    /// Unset: `eatrd up` runs no sequencer and instructions come from `eatrctl instruct`.
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// Rate of the sequencer's loop (serving requests, publishing `task/state`), in Hz.
    #[serde(default = "default_task_rate_hz")]
    pub rate_hz: f64,
    /// How often the sequencer asks the executor again for an instruction it has not accepted
    /// yet (executor not running, or restarted), in ms.
    #[serde(default = "default_task_retry_ms")]
    pub retry_ms: u64,
}

fn default_task_rate_hz() -> f64 {
    10.0
}
fn default_task_retry_ms() -> u64 {
    500
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self {
            file: None,
            rate_hz: default_task_rate_hz(),
            retry_ms: default_task_retry_ms(),
        }
    }
}

impl TaskConfig {
    /// Problems of `[task]`.
    pub(crate) fn validate(&self, p: &mut Problems) {
        let task = self;
        p.rate_hz("task.rate_hz", task.rate_hz);
        if task.retry_ms == 0 {
            p.push("task.retry_ms", "must be > 0, got 0".to_string());
        }
    }
}
