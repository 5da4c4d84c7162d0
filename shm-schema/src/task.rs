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
