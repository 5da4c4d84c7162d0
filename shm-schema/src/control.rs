//! `eatr/control`: request-response service of the executor (e-stop, resume, reset,
//! instruction).

use iceoryx2::prelude::ZeroCopySend;

use crate::{
    read_text, write_text, ControlKind, SampleHeader, UnknownWireValue, MAX_INSTRUCTION_BYTES,
};

/// Longest response message, in bytes.
pub const MAX_CONTROL_MESSAGE_BYTES: usize = 128;

/// A request to the executor.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::ControlRequest")]
pub struct ControlRequest {
    pub header: SampleHeader,
    /// [`ControlKind`] as `u32`.
    pub kind: u32,
    /// Process id of the requester (for the log).
    pub requester_pid: u32,
    /// Bytes used in `text`.
    pub len: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Instruction text for `SetInstruction`, UTF-8, zero-padded.
    pub text: [u8; MAX_INSTRUCTION_BYTES],
}

impl ControlRequest {
    pub fn kind(&self) -> Result<ControlKind, UnknownWireValue> {
        ControlKind::try_from(self.kind)
    }

    pub fn set_text(&mut self, text: &str) {
        self.len = write_text(&mut self.text, text);
    }

    pub fn text(&self) -> Option<&str> {
        read_text(&self.text, self.len)
    }
}

/// The executor's answer.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::ControlResponse")]
pub struct ControlResponse {
    pub header: SampleHeader,
    /// 1 = done, 0 = refused (see `message`).
    pub accepted: u32,
    /// Epoch after the request.
    pub epoch: u32,
    /// [`crate::Mode`] after the request, as `u32`.
    pub mode: u32,
    /// Bytes used in `message`.
    pub len: u32,
    /// Human-readable outcome, UTF-8, zero-padded.
    pub message: [u8; MAX_CONTROL_MESSAGE_BYTES],
}

impl ControlResponse {
    pub fn set_message(&mut self, text: &str) {
        self.len = write_text(&mut self.message, text);
    }

    pub fn message(&self) -> Option<&str> {
        read_text(&self.message, self.len)
    }
}
