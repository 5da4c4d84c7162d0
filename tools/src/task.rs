//! `eatrctl task status | done | skip | restart`: requests to the task sequencer over
//! `<prefix>/task/progress`, acknowledged like the executor's control requests.
//!
//! Exit codes: 0 done; 1 refused (the reason is printed); 2 bad arguments or config; 3 no task
//! sequencer runs; 4 no answer within the timeout.

use eatr_rt_config::Config;
use eatr_shm_schema::control_port::ControlError;
use eatr_shm_schema::task_port::TaskClient;
use eatr_shm_schema::{TaskPhase, TaskProgressKind, CURRENT_SUBTASK};
use std::time::Duration;

#[derive(clap::Subcommand, Debug)]
pub enum TaskCmd {
    /// Where the sequencer is: subtask, phase, epoch.
    Status {
        #[arg(long, default_value_t = 1000, value_name = "MS", value_parser = eatr_tools::args::timeout_ms)]
        timeout_ms: u64,
    },
    /// The current subtask is complete: switch to the next one (new instruction, new epoch).
    Done(ProgressArgs),
    /// Give the current subtask up and switch to the next one.
    Skip(ProgressArgs),
    /// Start the task again from its first subtask.
    Restart(ProgressArgs),
}

#[derive(clap::Args, Debug)]
pub struct ProgressArgs {
    /// Only if this subtask (0-based index) is still the current one; refused otherwise, so a
    /// late signal cannot complete the next subtask by mistake.
    #[arg(long, value_name = "K")]
    subtask: Option<u32>,
    /// Why, for the sequencer's log (at most 128 bytes).
    #[arg(long, default_value = "eatrctl", value_name = "TEXT")]
    note: String,
    #[arg(long, default_value_t = 1000, value_name = "MS", value_parser = eatr_tools::args::timeout_ms)]
    timeout_ms: u64,
}

pub fn run(config: &Config, cmd: TaskCmd) -> u8 {
    let (kind, subtask, note, timeout_ms) = match &cmd {
        TaskCmd::Status { timeout_ms } => (TaskProgressKind::Query, None, "", *timeout_ms),
        TaskCmd::Done(a) => (
            TaskProgressKind::Done,
            a.subtask,
            a.note.as_str(),
            a.timeout_ms,
        ),
        TaskCmd::Skip(a) => (
            TaskProgressKind::Skip,
            a.subtask,
            a.note.as_str(),
            a.timeout_ms,
        ),
        TaskCmd::Restart(a) => (
            TaskProgressKind::Restart,
            a.subtask,
            a.note.as_str(),
            a.timeout_ms,
        ),
    };
    if note.len() > eatr_shm_schema::MAX_TASK_NOTE_BYTES {
        eatr_tools::esay!(
            "eatrctl task: --note has {} bytes, at most {} fit",
            note.len(),
            eatr_shm_schema::MAX_TASK_NOTE_BYTES
        );
        return 2;
    }
    let result = crate::control::observer(config).and_then(|ipc| {
        let mut client = TaskClient::new(&ipc).map_err(|e| e.to_string())?;
        Ok(client.request(
            kind,
            subtask.unwrap_or(CURRENT_SUBTASK),
            note,
            Duration::from_millis(timeout_ms),
        ))
    });
    match result {
        Err(e) => {
            eatr_tools::esay!("eatrctl task {kind}: {e}");
            2
        }
        Ok(Err(e)) => {
            let hint = match e {
                ControlError::NoServer(_) => {
                    " (start one with `eatrd up --task FILE` or set task.file)"
                }
                _ => "",
            };
            eatr_tools::esay!("eatrctl task {kind}: {e}{hint}");
            crate::control::no_answer_code(&e)
        }
        Ok(Ok(response)) => {
            let phase = TaskPhase::try_from(response.phase).map_or("unknown", TaskPhase::as_str);
            let accepted = response.accepted == 1;
            eatr_tools::say!(
                "task {kind}: {} — {} (subtask {}/{}, {phase}, epoch {})",
                if accepted { "done" } else { "refused" },
                crate::printable::printable(response.message().unwrap_or("<unreadable message>")),
                response.subtask,
                response.subtask_count,
                response.epoch
            );
            u8::from(!accepted)
        }
    }
}
