//! `eatr/executor/state`: the executor's clock and mode, for the policy and tools.

use iceoryx2::prelude::ZeroCopySend;

use crate::{Mode, SampleHeader, UnknownWireValue};

/// Published once per tick.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::ExecutorState")]
pub struct ExecutorState {
    /// `t_ns` is the scheduled time of `tick`.
    pub header: SampleHeader,
    /// Current control tick.
    pub tick: u64,
    /// Tick period, in ns.
    pub tick_period_ns: u64,
    /// `obs_tick` of the chunk the trajectory came from last (0 = none yet).
    pub last_chunk_obs_tick: u64,
    /// `header.seq` of that chunk.
    pub last_chunk_seq: u64,
    /// Current epoch; chunks must carry it.
    pub epoch: u32,
    /// [`Mode`] as `u32`.
    pub mode: u32,
    /// Ticks of trajectory buffered from `tick` on.
    pub buffer_depth_ticks: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl ExecutorState {
    pub fn mode(&self) -> Result<Mode, UnknownWireValue> {
        Mode::try_from(self.mode)
    }
}
