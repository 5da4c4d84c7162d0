//! The task sequencer's logic, without I/O: which subtask is current, what a completion
//! signal does, when to (re)ask the executor for the current subtask's instruction, and how
//! an operator's own instruction is told apart from ours. `roles::task` wires it to
//! `task/progress`, `control`, `task/instruction`, `executor/state` and `task/state`.
//!
//! The executor owns epochs and publishes `task/instruction` (DESIGN §3): the sequencer never
//! publishes an instruction itself, it asks the executor through `eatr/control`, so every
//! switch bumps the epoch exactly as `eatrctl instruct` does.
//!
//! ```
//! use eatr_executor::sequencer::{Sequencer, Signal};
//! use eatr_rt_config::task::TaskFile;
//! use eatr_shm_schema::{TaskPhase, CURRENT_SUBTASK};
//! let task = TaskFile::from_toml_str(
//!     "name = \"t\"\n[[subtask]]\nname = \"a\"\ninstruction = \"go\"\n",
//!     "t.toml",
//! )
//! .unwrap();
//! let mut sequencer = Sequencer::new(task, 500_000_000);
//! assert_eq!(sequencer.instruction_due(0), Some("go"));
//! sequencer.instruction_accepted(7, 0);
//! assert_eq!(sequencer.phase(), TaskPhase::Running);
//! let answer = sequencer.signal(Signal::Done, CURRENT_SUBTASK);
//! assert!(answer.accepted);
//! assert_eq!(sequencer.phase(), TaskPhase::Finished);
//! ```

use eatr_rt_config::task::TaskFile;
use eatr_shm_schema::task_port::TaskAnswer;
use eatr_shm_schema::{TaskPhase, CURRENT_SUBTASK};

/// A completion signal (`task/progress` kinds that change something).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// The subtask is complete.
    Done,
    /// The subtask is given up.
    Skip,
    /// Start over from the first subtask.
    Restart,
}

/// One step of the sequencer, for the log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Switch {
    pub from: u32,
    pub to: u32,
    pub signal: Signal,
}

/// Where the task is.
#[derive(Debug, Clone)]
pub struct Sequencer {
    task: TaskFile,
    current: u32,
    phase: TaskPhase,
    /// Executor epoch the current instruction started (0 = not accepted yet).
    epoch: u32,
    instruction_id: u32,
    subtask_started_ns: u64,
    switches: u64,
    retry_ns: u64,
    /// When the executor was last asked for the current instruction.
    last_request_ns: Option<u64>,
}

impl Sequencer {
    /// A sequencer at the first subtask of `task`; an unanswered or refused instruction is
    /// asked for again every `retry_ns`.
    pub fn new(task: TaskFile, retry_ns: u64) -> Self {
        Self {
            task,
            current: 0,
            phase: TaskPhase::Pending,
            epoch: 0,
            instruction_id: 0,
            subtask_started_ns: 0,
            switches: 0,
            retry_ns,
            last_request_ns: None,
        }
    }

    pub fn task(&self) -> &TaskFile {
        &self.task
    }

    /// Current subtask index (= `subtask_count` once finished).
    pub fn current(&self) -> u32 {
        self.current
    }

    pub fn subtask_count(&self) -> u32 {
        self.task.subtask.len() as u32
    }

    pub fn phase(&self) -> TaskPhase {
        self.phase
    }

    /// Executor epoch of the current subtask's instruction (0 = not accepted yet).
    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    pub fn instruction_id(&self) -> u32 {
        self.instruction_id
    }

    /// When the current subtask's instruction was accepted (0 = not yet).
    pub fn subtask_started_ns(&self) -> u64 {
        self.subtask_started_ns
    }

    /// Switches so far (done, skip and restart).
    pub fn switches(&self) -> u64 {
        self.switches
    }

    /// Name of the current subtask (`finished` once every subtask is through).
    pub fn subtask_name(&self) -> &str {
        self.task
            .subtask
            .get(self.current as usize)
            .map_or("finished", |s| s.name.as_str())
    }

    fn instruction(&self) -> Option<&str> {
        self.task
            .subtask
            .get(self.current as usize)
            .map(|s| s.instruction.as_str())
    }

    /// The instruction to send to the executor now, if one is due: the current one while it
    /// is not accepted, at most once per retry period.
    pub fn instruction_due(&mut self, now_ns: u64) -> Option<&str> {
        if self.phase != TaskPhase::Pending {
            return None;
        }
        if let Some(last) = self.last_request_ns {
            if now_ns.saturating_sub(last) < self.retry_ns {
                return None;
            }
        }
        self.last_request_ns = Some(now_ns);
        self.instruction()
    }

    /// The executor accepted the current instruction in `epoch`.
    pub fn instruction_accepted(&mut self, epoch: u32, now_ns: u64) {
        if self.phase == TaskPhase::Pending {
            self.phase = TaskPhase::Running;
            self.epoch = epoch;
            self.subtask_started_ns = now_ns;
        }
    }

    /// An instruction appeared on `task/instruction`. Ours (same epoch) gives its id; another
    /// one while ours runs means an operator took over: the sequencer waits instead of
    /// fighting.
    pub fn instruction_published(&mut self, epoch: u32, id: u32, text: &str) {
        if self.phase == TaskPhase::Running || self.phase == TaskPhase::Overridden {
            if epoch == self.epoch && Some(text) == self.instruction() {
                self.instruction_id = id;
            } else if epoch > self.epoch {
                self.phase = TaskPhase::Overridden;
            }
        }
    }

    /// The executor's current epoch. Lower than ours means the executor restarted and lost
    /// our instruction: ask again.
    pub fn executor_epoch(&mut self, epoch: u32) {
        let ours_in_force = matches!(self.phase, TaskPhase::Running | TaskPhase::Overridden);
        if ours_in_force && epoch < self.epoch {
            self.begin_subtask();
        }
    }

    fn begin_subtask(&mut self) {
        self.epoch = 0;
        self.instruction_id = 0;
        self.last_request_ns = None;
        self.phase = if self.current >= self.subtask_count() {
            TaskPhase::Finished
        } else {
            TaskPhase::Pending
        };
    }

    /// Applies a signal about `subtask` ([`CURRENT_SUBTASK`] = whatever is current).
    pub fn signal(&mut self, signal: Signal, subtask: u32) -> TaskAnswer {
        let before = self.current;
        let refusal = if subtask != CURRENT_SUBTASK && subtask != self.current {
            Some(format!(
                "refused: subtask {subtask} is not current (the task is at {} {:?})",
                self.current,
                self.subtask_name()
            ))
        } else if signal != Signal::Restart && self.phase == TaskPhase::Finished {
            Some("refused: the task is finished; restart it to run it again".to_string())
        } else {
            None
        };
        if let Some(message) = refusal {
            return self.answer(false, message);
        }
        self.current = match signal {
            Signal::Done | Signal::Skip => self.current + 1,
            Signal::Restart => 0,
        };
        self.switches += 1;
        self.begin_subtask();
        let verb = match signal {
            Signal::Done => "done",
            Signal::Skip => "skipped",
            Signal::Restart => "restarted",
        };
        let message = if self.phase == TaskPhase::Finished {
            format!("subtask {before} {verb}; the task is finished")
        } else if signal == Signal::Restart {
            format!(
                "task restarted at subtask 0 {:?}",
                self.subtask_name().to_string()
            )
        } else {
            format!(
                "subtask {before} {verb}; now subtask {} {:?}",
                self.current,
                self.subtask_name().to_string()
            )
        };
        self.answer(true, message)
    }

    /// The answer to a query.
    pub fn query(&self) -> TaskAnswer {
        self.answer(
            true,
            format!(
                "subtask {}/{} {:?}, {}",
                self.current,
                self.subtask_count(),
                self.subtask_name(),
                self.phase
            ),
        )
    }

    fn answer(&self, accepted: bool, message: String) -> TaskAnswer {
        TaskAnswer {
            accepted,
            subtask: self.current,
            subtask_count: self.subtask_count(),
            phase: self.phase,
            epoch: self.epoch,
            message,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RETRY_NS: u64 = 500_000_000;

    fn five() -> Sequencer {
        let task = TaskFile::from_toml_str(
            include_str!("../../config/tasks/bottle-to-basket.toml"),
            "bottle-to-basket.toml",
        )
        .unwrap();
        Sequencer::new(task, RETRY_NS)
    }

    /// Asks for, and has accepted, the current instruction in `epoch`.
    fn accept(s: &mut Sequencer, epoch: u32, now_ns: u64) -> String {
        let text = s
            .instruction_due(now_ns)
            .expect("instruction due")
            .to_string();
        s.instruction_accepted(epoch, now_ns);
        s.instruction_published(epoch, epoch * 10, &text);
        text
    }

    #[test]
    fn done_walks_through_every_subtask_and_each_switch_asks_for_the_next_instruction() {
        let mut s = five();
        let mut seen = Vec::new();
        for k in 0..5u32 {
            seen.push(accept(&mut s, k + 1, u64::from(k) * 1000));
            assert_eq!(
                (s.phase(), s.epoch(), s.instruction_id()),
                (TaskPhase::Running, k + 1, (k + 1) * 10)
            );
            assert_eq!(
                s.instruction_due(u64::from(k) * 1000 + 10 * RETRY_NS),
                None,
                "asked again while running"
            );
            assert!(s.signal(Signal::Done, k).accepted);
        }
        assert_eq!(seen[3], "put the bottle in the blue basket");
        assert_eq!(
            (s.phase(), s.current(), s.switches()),
            (TaskPhase::Finished, 5, 5)
        );
        assert_eq!(s.instruction_due(u64::MAX), None);
        let after = s.signal(Signal::Done, CURRENT_SUBTASK);
        assert!(
            !after.accepted && after.message.contains("finished"),
            "{after:?}"
        );
        assert!(s.signal(Signal::Restart, CURRENT_SUBTASK).accepted);
        assert_eq!((s.phase(), s.current()), (TaskPhase::Pending, 0));
    }

    #[test]
    fn a_late_judgement_about_a_subtask_no_longer_current_is_refused() {
        let mut s = five();
        accept(&mut s, 1, 0);
        assert!(s.signal(Signal::Skip, CURRENT_SUBTASK).accepted);
        let late = s.signal(Signal::Done, 0);
        assert!(!late.accepted, "{late:?}");
        assert!(
            late.message.contains("subtask 0 is not current"),
            "{}",
            late.message
        );
        assert_eq!(s.current(), 1);
    }

    #[test]
    fn an_unanswered_instruction_is_asked_for_again_after_the_retry_period() {
        let mut s = five();
        assert!(s.instruction_due(0).is_some());
        assert_eq!(s.instruction_due(RETRY_NS - 1), None);
        assert!(s.instruction_due(RETRY_NS).is_some());
    }

    #[test]
    fn an_operator_instruction_overrides_until_the_next_signal() {
        let mut s = five();
        accept(&mut s, 3, 0);
        s.instruction_published(4, 31, "wave");
        assert_eq!(s.phase(), TaskPhase::Overridden);
        assert_eq!(
            s.instruction_due(10 * RETRY_NS),
            None,
            "fought the operator"
        );
        assert!(s.signal(Signal::Done, 0).accepted);
        assert_eq!(
            s.instruction_due(10 * RETRY_NS),
            Some("reach toward the bottle, leaning in")
        );
    }

    #[test]
    fn an_executor_restart_makes_the_sequencer_ask_again() {
        let mut s = five();
        accept(&mut s, 9, 0);
        s.executor_epoch(9);
        assert_eq!(s.phase(), TaskPhase::Running);
        s.executor_epoch(1);
        assert_eq!(s.phase(), TaskPhase::Pending);
        assert_eq!(s.instruction_due(1), Some("look around for the bottle"));
    }
}
