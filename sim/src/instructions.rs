//! What a lockstep episode's policy is told, and when: the task file's instruction of the
//! subtask in progress (as the task sequencer gives them in the running system), or one
//! instruction for the whole episode.

use eatr_rt_config::Config;

use crate::SimError;

/// The names of the task's five subtasks, in order.
pub const SUBTASKS: [&str; 5] = ["search", "approach", "grasp", "place", "return"];

/// What an episode's policy is told, and when.
#[derive(Debug, Clone, PartialEq)]
pub enum Instructions {
    /// One instruction for the whole episode (it names the basket).
    One(String),
    /// One instruction per subtask, in [`SUBTASKS`] order: the one of the subtask in progress
    /// is in force, switched the tick its predecessor is judged done — as the task sequencer
    /// gives them in the running system (`config/tasks/bottle-to-basket.toml`).
    PerSubtask(Vec<String>),
}

impl Instructions {
    /// The task of the config, subtask by subtask: `task.file`, else the built-in
    /// bottle-to-basket task (what `eatrd up --sim` runs). Its subtasks must be the five this
    /// world judges, in order.
    pub fn of_task(config: &Config) -> Result<Self, SimError> {
        use eatr_rt_config::task::{TaskFile, BOTTLE_TO_BASKET_ORIGIN};
        let bad = |message: String| SimError::bad("task", message);
        let (task, origin) = match &config.task.file {
            Some(path) => (
                TaskFile::load(path).map_err(|e| bad(e.to_string()))?,
                path.display().to_string(),
            ),
            None => (
                TaskFile::bottle_to_basket(),
                BOTTLE_TO_BASKET_ORIGIN.to_string(),
            ),
        };
        let names: Vec<&str> = task.subtask.iter().map(|s| s.name.as_str()).collect();
        if names != SUBTASKS {
            return Err(bad(format!(
                "{origin}: its subtasks are {names:?}; the lockstep world judges {SUBTASKS:?}, \
                 in that order (give one instruction for the episode with --instruction)"
            )));
        }
        Ok(Instructions::PerSubtask(
            task.subtask.into_iter().map(|s| s.instruction).collect(),
        ))
    }

    /// The same, with `text` as the `place` subtask's instruction (one instruction for the
    /// whole episode stays as it is: it has no place of its own).
    pub fn with_place(self, text: &str) -> Self {
        match self {
            Instructions::One(one) => Instructions::One(one),
            Instructions::PerSubtask(mut texts) => {
                if let Some(k) = SUBTASKS.iter().position(|&s| s == "place") {
                    if let Some(slot) = texts.get_mut(k) {
                        *slot = text.to_string();
                    }
                }
                Instructions::PerSubtask(texts)
            }
        }
    }

    /// The instruction in force while subtask `subtask` (index into [`SUBTASKS`]) is in
    /// progress; `None` (all done): the last one.
    pub fn in_force(&self, subtask: Option<usize>) -> &str {
        match self {
            Instructions::One(text) => text,
            Instructions::PerSubtask(texts) => {
                let last = texts.len().saturating_sub(1);
                texts
                    .get(subtask.unwrap_or(last).min(last))
                    .map_or("", String::as_str)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_subtask_in_progress_picks_its_instruction_and_the_last_stays_after_the_end() {
        let config = Config::load(None).unwrap();
        let task = Instructions::of_task(&config).unwrap();
        let Instructions::PerSubtask(texts) = &task else {
            panic!("{task:?}");
        };
        assert_eq!(texts.len(), SUBTASKS.len());
        assert_eq!(task.in_force(Some(0)), "look around for the bottle");
        assert_eq!(task.in_force(Some(3)), "put the bottle in the blue basket");
        assert_eq!(task.in_force(None), "return to the start position");
        let red = task.clone().with_place("put the bottle in the red basket");
        assert_eq!(red.in_force(Some(3)), "put the bottle in the red basket");
        assert_eq!(red.in_force(Some(2)), "grasp the bottle");
        let one = Instructions::One("put it in the red basket".into());
        assert_eq!(one.in_force(Some(2)), "put it in the red basket");
        assert_eq!(one.in_force(None), "put it in the red basket");
    }
}
