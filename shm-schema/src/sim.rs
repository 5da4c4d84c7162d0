//! `eatr/sim/can/<bus>`: a simulated CAN bus in shared memory (simulation only).
//!
//! Every participant of a bus (the proprio bridge, the simulated actuators and IMU, tools)
//! publishes the frames it puts on the bus as a [`SimCanBatch`] and subscribes to the bus: like
//! a vcan interface, every reader sees every frame (`sender` names the port that sent it, for
//! diagnosis). After each batch the sender notifies `eatr/sim/can/<bus>/wake` so readers block
//! instead of polling. Frames keep the Linux `can_frame` encoding (flags in `can_id`), so the
//! codec path is the same as on SocketCAN.

use iceoryx2::prelude::ZeroCopySend;

use crate::SampleHeader;

/// Most frames in one batch.
pub const MAX_SIM_CAN_BATCH: usize = 64;

/// One classic CAN frame as Linux's `struct can_frame` carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::SimCanFrame")]
pub struct SimCanFrame {
    /// Identifier with the Linux flags: bit 31 extended, bit 30 remote, bit 29 error frame.
    pub can_id: u32,
    /// Data bytes used (DLC), 0..=8.
    pub len: u8,
    pub reserved: [u8; 3],
    pub data: [u8; 8],
}

/// Frames one participant put on a simulated bus, in bus order.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::SimCanBatch")]
pub struct SimCanBatch {
    /// `t_ns` is when the frames went on the bus.
    pub header: SampleHeader,
    /// Unique id of the sending port (process id in the high 32 bits).
    pub sender: u64,
    /// Frames used in `frames`.
    pub n_frames: u32,
    /// Reserved, zero.
    pub reserved: u32,
    pub frames: [SimCanFrame; MAX_SIM_CAN_BATCH],
}

impl SimCanBatch {
    /// The frames in use.
    pub fn frames(&self) -> &[SimCanFrame] {
        &self.frames[..(self.n_frames as usize).min(MAX_SIM_CAN_BATCH)]
    }
}
