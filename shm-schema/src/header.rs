//! The header every eatr sample starts with.

use iceoryx2::prelude::ZeroCopySend;

use crate::SCHEMA_VERSION;

/// First field of every payload: schema version, sequence number and timestamp.
///
/// iceoryx2 puts no timestamp in its own sample header, so eatr carries one here.
/// `Default` is all zero (an invalid schema version): iceoryx2 initialises user headers with it
/// before eatr stamps them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::SampleHeader")]
pub struct SampleHeader {
    /// [`SCHEMA_VERSION`] of the writer; a reader drops (and counts) samples of another one.
    pub schema_version: u32,
    /// Reserved, zero. Keeps `seq` 8-byte aligned.
    pub reserved: u32,
    /// Per-writer sequence number, starting at 1 and incremented on every sample sent, so a
    /// reader sees gaps.
    pub seq: u64,
    /// When the sample's content was produced, `CLOCK_MONOTONIC` in ns.
    pub t_ns: u64,
}

impl SampleHeader {
    /// A header of this binary's schema version.
    pub fn new(seq: u64, t_ns: u64) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            reserved: 0,
            seq,
            t_ns,
        }
    }

    /// Whether the writer spoke this binary's schema.
    pub fn is_current(&self) -> bool {
        self.schema_version == SCHEMA_VERSION
    }
}
