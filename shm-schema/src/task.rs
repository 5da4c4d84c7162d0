//! `eatr/task/instruction`: the language instruction the policy follows.

use iceoryx2::prelude::ZeroCopySend;

use crate::{read_text, write_text, SampleHeader};

/// Longest instruction, in bytes of UTF-8.
pub const MAX_INSTRUCTION_BYTES: usize = 256;

/// The current instruction.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::TaskInstruction")]
pub struct TaskInstruction {
    pub header: SampleHeader,
    /// Epoch the instruction starts.
    pub epoch: u32,
    /// Identifier of this instruction (stamped into chunks computed for it).
    pub id: u32,
    /// Bytes used in `text`.
    pub len: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// UTF-8 text, zero-padded.
    pub text: [u8; MAX_INSTRUCTION_BYTES],
}

impl TaskInstruction {
    /// Stores `text`, truncated at a character boundary to the capacity.
    pub fn set_text(&mut self, text: &str) {
        self.len = write_text(&mut self.text, text);
    }

    /// The text; `None` when the sample is corrupt.
    pub fn text(&self) -> Option<&str> {
        read_text(&self.text, self.len)
    }
}

/// Longest task or subtask name, in bytes of UTF-8.
pub const MAX_TASK_NAME_BYTES: usize = 64;
/// Longest note of a progress request or message of its answer, in bytes of UTF-8.
pub const MAX_TASK_NOTE_BYTES: usize = 128;
/// `subtask` of a [`TaskProgressRequest`] that means "whatever subtask is current".
pub const CURRENT_SUBTASK: u32 = u32::MAX;

/// A request to the task sequencer on `<prefix>/task/progress`.
///
/// A monitor that judged subtask `k` complete sends `Done` with `subtask = k`: if the sequencer
/// has moved on meanwhile (an operator skipped it), the request is refused instead of
/// completing the next subtask by mistake. [`CURRENT_SUBTASK`] skips that check (operators).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::TaskProgressRequest")]
pub struct TaskProgressRequest {
    pub header: SampleHeader,
    /// [`crate::TaskProgressKind`] as `u32`.
    pub kind: u32,
    /// Process id of the requester (for the log and the uid check).
    pub requester_pid: u32,
    /// The subtask index (0-based) the request refers to, or [`CURRENT_SUBTASK`].
    pub subtask: u32,
    /// Bytes used in `note`.
    pub len: u32,
    /// Why, in words (e.g. the monitor's judgement), UTF-8, zero-padded; logged.
    pub note: [u8; MAX_TASK_NOTE_BYTES],
}

impl TaskProgressRequest {
    pub fn kind(&self) -> Result<crate::TaskProgressKind, crate::UnknownWireValue> {
        crate::TaskProgressKind::try_from(self.kind)
    }

    pub fn set_note(&mut self, text: &str) {
        self.len = write_text(&mut self.note, text);
    }

    pub fn note(&self) -> Option<&str> {
        read_text(&self.note, self.len)
    }
}

/// The sequencer's answer.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::TaskProgressResponse")]
pub struct TaskProgressResponse {
    pub header: SampleHeader,
    /// 1 = done, 0 = refused (see `message`).
    pub accepted: u32,
    /// Current subtask index after the request (= `subtask_count` once the task finished).
    pub subtask: u32,
    pub subtask_count: u32,
    /// [`crate::TaskPhase`] after the request, as `u32`.
    pub phase: u32,
    /// Executor epoch of the current subtask's instruction (0 = not set yet).
    pub epoch: u32,
    /// Bytes used in `message`.
    pub len: u32,
    /// Human-readable outcome, UTF-8, zero-padded.
    pub message: [u8; MAX_TASK_NOTE_BYTES],
}

impl TaskProgressResponse {
    pub fn set_message(&mut self, text: &str) {
        self.len = write_text(&mut self.message, text);
    }

    pub fn message(&self) -> Option<&str> {
        read_text(&self.message, self.len)
    }

    pub fn phase(&self) -> Result<crate::TaskPhase, crate::UnknownWireValue> {
        crate::TaskPhase::try_from(self.phase)
    }
}

/// `eatr/task/state`: where the task sequencer is, published at 10 Hz and on every change.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::TaskState")]
pub struct TaskState {
    pub header: SampleHeader,
    /// Current subtask index (0-based; = `subtask_count` once finished).
    pub subtask: u32,
    pub subtask_count: u32,
    /// [`crate::TaskPhase`] as `u32`.
    pub phase: u32,
    /// Executor epoch of the current subtask's instruction (0 = not set yet).
    pub epoch: u32,
    /// Instruction id the executor gave the current subtask's instruction.
    pub instruction_id: u32,
    /// Bytes used in `task_name` and `subtask_name`.
    pub task_name_len: u32,
    pub subtask_name_len: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// `CLOCK_MONOTONIC` ns when the current subtask started (its instruction was accepted).
    pub subtask_started_ns: u64,
    /// Subtask switches since the sequencer started (done + skip + restart).
    pub switches: u64,
    pub task_name: [u8; MAX_TASK_NAME_BYTES],
    pub subtask_name: [u8; MAX_TASK_NAME_BYTES],
}

impl TaskState {
    pub fn phase(&self) -> Result<crate::TaskPhase, crate::UnknownWireValue> {
        crate::TaskPhase::try_from(self.phase)
    }

    pub fn set_names(&mut self, task: &str, subtask: &str) {
        self.task_name_len = write_text(&mut self.task_name, task);
        self.subtask_name_len = write_text(&mut self.subtask_name, subtask);
    }

    pub fn task_name(&self) -> Option<&str> {
        read_text(&self.task_name, self.task_name_len)
    }

    pub fn subtask_name(&self) -> Option<&str> {
        read_text(&self.subtask_name, self.subtask_name_len)
    }
}
