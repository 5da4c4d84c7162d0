//! Task files: the subtasks of a long-horizon task, each with the instruction the policy
//! follows while it runs. `eatrd task` steps through them (see `config/tasks/`).
//!
//! ```
//! use eatr_rt_config::task::TaskFile;
//! let task = TaskFile::from_toml_str(
//!     r#"
//!     name = "tidy"
//!     [[subtask]]
//!     name = "grasp"
//!     instruction = "grasp the bottle"
//!     "#,
//!     "inline",
//! )
//! .unwrap();
//! assert_eq!(task.subtask[0].instruction, "grasp the bottle");
//! ```

use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::{parse_toml, ConfigError, Problem};

/// Longest task or subtask name, in bytes (what `eatr/task/state` carries).
pub const MAX_TASK_NAME_BYTES: usize = 64;
/// Longest instruction, in bytes (what `eatr/task/instruction` carries).
pub const MAX_INSTRUCTION_BYTES: usize = 256;

/// A task: subtasks run in order, each until a completion signal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskFile {
    /// Shown in status and logs.
    pub name: String,
    /// What the task is for, for people.
    #[serde(default)]
    pub description: String,
    /// The subtasks, in order (`[[subtask]]` tables).
    pub subtask: Vec<Subtask>,
}

/// One subtask.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Subtask {
    /// Short name, unique in the task (e.g. `grasp`).
    pub name: String,
    /// The instruction the policy follows during this subtask.
    pub instruction: String,
}

/// The method's task, built in: what the MuJoCo simulation runs when no `task.file` is set.
pub const BOTTLE_TO_BASKET_TOML: &str = include_str!("../../config/tasks/bottle-to-basket.toml");
/// How the built-in task is named where a file path would be.
pub const BOTTLE_TO_BASKET_ORIGIN: &str =
    "built-in bottle-to-basket (config/tasks/bottle-to-basket.toml)";

impl TaskFile {
    /// The built-in bottle-to-basket task.
    pub fn bottle_to_basket() -> TaskFile {
        Self::from_toml_str(BOTTLE_TO_BASKET_TOML, BOTTLE_TO_BASKET_ORIGIN)
            .expect("the shipped task file is valid (tested)")
    }

    /// Reads and validates a task file.
    pub fn load(path: &Path) -> Result<TaskFile, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates task-file text; `origin` names it in messages.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<TaskFile, ConfigError> {
        let task: TaskFile = parse_toml(text, origin)?;
        let problems = task.problems();
        if problems.is_empty() {
            Ok(task)
        } else {
            Err(ConfigError::Invalid {
                origin: origin.to_string(),
                problems,
            })
        }
    }

    /// Every semantic problem, with its field path.
    pub fn problems(&self) -> Vec<Problem> {
        let mut problems = Vec::new();
        let mut problem = |path: String, message: String| problems.push(Problem { path, message });
        check_name("name", &self.name, &mut problem);
        if self.subtask.is_empty() {
            problem(
                "subtask".into(),
                "a task needs at least one [[subtask]] with a name and an instruction".into(),
            );
        }
        for (i, subtask) in self.subtask.iter().enumerate() {
            check_name(&format!("subtask[{i}].name"), &subtask.name, &mut problem);
            if let Some(first) = self.subtask[..i]
                .iter()
                .position(|s| s.name == subtask.name)
            {
                problem(
                    format!("subtask[{i}].name"),
                    format!(
                        "{:?} is also the name of subtask[{first}]; names must be unique",
                        subtask.name
                    ),
                );
            }
            let instruction = subtask.instruction.trim();
            if instruction.is_empty() {
                problem(
                    format!("subtask[{i}].instruction"),
                    "must not be empty".into(),
                );
            } else if subtask.instruction.len() > MAX_INSTRUCTION_BYTES {
                problem(
                    format!("subtask[{i}].instruction"),
                    format!(
                        "has {} bytes, at most {MAX_INSTRUCTION_BYTES} fit",
                        subtask.instruction.len()
                    ),
                );
            }
        }
        problems
    }
}

fn check_name(path: &str, name: &str, problem: &mut impl FnMut(String, String)) {
    if name.trim().is_empty() {
        problem(path.into(), "must not be empty".into());
    } else if name.len() > MAX_TASK_NAME_BYTES {
        problem(
            path.into(),
            format!(
                "has {} bytes, at most {MAX_TASK_NAME_BYTES} fit",
                name.len()
            ),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_task_file_is_valid_and_has_the_five_subtasks_of_the_method() {
        let task = TaskFile::from_toml_str(
            include_str!("../../config/tasks/bottle-to-basket.toml"),
            "bottle-to-basket.toml",
        )
        .unwrap();
        let names: Vec<&str> = task.subtask.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["search", "approach", "grasp", "place", "return"]);
    }

    #[test]
    fn problems_name_the_field() {
        let text = "name = \"t\"\n[[subtask]]\nname = \"a\"\ninstruction = \" \"\n\
                    [[subtask]]\nname = \"a\"\ninstruction = \"go\"\n";
        let Err(ConfigError::Invalid { problems, .. }) = TaskFile::from_toml_str(text, "t.toml")
        else {
            panic!("expected problems");
        };
        let text: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
        assert_eq!(
            text,
            [
                "subtask[0].instruction: must not be empty",
                "subtask[1].name: \"a\" is also the name of subtask[0]; names must be unique",
            ]
        );
    }

    #[test]
    fn a_typo_is_an_error_with_its_line() {
        let text = "name = \"t\"\n[[subtask]]\nname = \"a\"\ninstrucion = \"go\"\n";
        let err = TaskFile::from_toml_str(text, "t.toml")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("t.toml:4:1: subtask[0]"), "{err}");
        assert!(err.contains("instrucion"), "{err}");
        let empty = TaskFile::from_toml_str("name = \"t\"\nsubtask = []\n", "t.toml");
        assert!(
            empty
                .unwrap_err()
                .to_string()
                .contains("at least one [[subtask]]"),
            "empty task accepted"
        );
    }
}
