//! Classic CAN frames as the transports carry them, in Linux's `struct can_frame` encoding
//! (flags in the top bits of the identifier), and the error frames the kernel reports.

/// Extended (29-bit) identifier flag of a Linux `can_id`.
pub const CAN_EFF_FLAG: u32 = 0x8000_0000;
/// Remote-transmission-request flag.
pub const CAN_RTR_FLAG: u32 = 0x4000_0000;
/// Error-frame flag: the frame is a report of the controller, not bus traffic.
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;
/// Mask of a standard identifier.
pub const CAN_SFF_MASK: u32 = 0x7FF;

/// Error classes in an error frame's identifier (Linux `CAN_ERR_*`).
pub mod err_class {
    pub const TX_TIMEOUT: u32 = 0x001;
    pub const LOST_ARBITRATION: u32 = 0x002;
    /// Controller problems; details in data byte 1.
    pub const CONTROLLER: u32 = 0x004;
    pub const PROTOCOL: u32 = 0x008;
    pub const TRANSCEIVER: u32 = 0x010;
    pub const NO_ACK: u32 = 0x020;
    pub const BUS_OFF: u32 = 0x040;
    pub const BUS_ERROR: u32 = 0x080;
    pub const RESTARTED: u32 = 0x100;
    /// Every class: the error mask a receiver sets to see them all.
    pub const ALL: u32 = 0x1FFF_FFFF;
}

/// Controller status bits in data byte 1 of a `CONTROLLER` error frame.
pub mod err_controller {
    pub const RX_WARNING: u8 = 0x04;
    pub const TX_WARNING: u8 = 0x08;
    pub const RX_PASSIVE: u8 = 0x10;
    pub const TX_PASSIVE: u8 = 0x20;
    /// Back to error-active.
    pub const ACTIVE: u8 = 0x40;
}

/// A classic data frame with an 11-bit identifier: all the MIT protocol uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanFrame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

/// Why a frame cannot be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("CAN id {0:#x} is not a standard 11-bit id (at most 0x7FF)")]
    IdTooLarge(u32),
    #[error("a classic CAN frame carries at most 8 data bytes, got {0}")]
    TooLong(usize),
}

impl CanFrame {
    pub fn new(id: u16, data: &[u8]) -> Result<Self, FrameError> {
        if u32::from(id) > CAN_SFF_MASK {
            return Err(FrameError::IdTooLarge(u32::from(id)));
        }
        if data.len() > 8 {
            return Err(FrameError::TooLong(data.len()));
        }
        let mut bytes = [0u8; 8];
        bytes[..data.len()].copy_from_slice(data);
        Ok(Self {
            id,
            len: data.len() as u8,
            data: bytes,
        })
    }

    pub fn id(&self) -> u16 {
        self.id
    }

    /// The same data under another standard id (masked to 11 bits).
    pub fn with_id(mut self, id: u16) -> Self {
        self.id = id & CAN_SFF_MASK as u16;
        self
    }

    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    /// Linux encoding: `(can_id, len, data)`.
    pub fn to_raw(&self) -> (u32, u8, [u8; 8]) {
        (u32::from(self.id), self.len, self.data)
    }
}

/// An error frame: what the controller reports about the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BusError {
    /// `err_class` bits.
    pub class: u32,
    pub data: [u8; 8],
}

impl BusError {
    pub fn bus_off() -> Self {
        Self {
            class: err_class::BUS_OFF,
            data: [0; 8],
        }
    }

    pub fn restarted() -> Self {
        Self {
            class: err_class::RESTARTED,
            data: [0; 8],
        }
    }

    pub fn is_bus_off(&self) -> bool {
        self.class & err_class::BUS_OFF != 0
    }

    pub fn is_restarted(&self) -> bool {
        self.class & err_class::RESTARTED != 0
            || (self.class & err_class::CONTROLLER != 0
                && self.data[1] & err_controller::ACTIVE != 0)
    }

    pub fn is_error_passive(&self) -> bool {
        self.class & err_class::CONTROLLER != 0
            && self.data[1] & (err_controller::RX_PASSIVE | err_controller::TX_PASSIVE) != 0
    }

    /// Linux encoding: `(can_id, len, data)`.
    pub fn to_raw(&self) -> (u32, u8, [u8; 8]) {
        (CAN_ERR_FLAG | (self.class & err_class::ALL), 8, self.data)
    }
}

/// What a receiver can get from a bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusItem {
    Frame(CanFrame),
    Error(BusError),
    /// An extended-id or remote frame: legal on the bus, not part of the MIT protocol.
    Foreign {
        can_id: u32,
    },
    /// A frame whose DLC exceeds 8 (corrupt encoding).
    Malformed {
        can_id: u32,
        len: u8,
    },
}

impl BusItem {
    /// Decodes Linux's encoding.
    pub fn from_raw(can_id: u32, len: u8, data: [u8; 8]) -> Self {
        if can_id & CAN_ERR_FLAG != 0 {
            return BusItem::Error(BusError {
                class: can_id & err_class::ALL,
                data,
            });
        }
        if can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG) != 0 {
            return BusItem::Foreign { can_id };
        }
        if len > 8 {
            return BusItem::Malformed { can_id, len };
        }
        BusItem::Frame(CanFrame {
            id: (can_id & CAN_SFF_MASK) as u16,
            len,
            data,
        })
    }
}

/// A received item and when it arrived (`CLOCK_MONOTONIC`, ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Received {
    pub item: BusItem,
    pub t_ns: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_keep_their_bytes_and_refuse_bad_ids_and_lengths() {
        let frame = CanFrame::new(0x07A, &[1, 2, 3]).unwrap();
        assert_eq!(frame.data(), &[1, 2, 3]);
        assert_eq!(frame.to_raw(), (0x7A, 3, [1, 2, 3, 0, 0, 0, 0, 0]));
        assert_eq!(
            CanFrame::new(0x800, &[]),
            Err(FrameError::IdTooLarge(0x800))
        );
        assert_eq!(CanFrame::new(1, &[0; 9]), Err(FrameError::TooLong(9)));
    }

    #[test]
    fn raw_encoding_tells_errors_foreign_and_malformed_frames_apart() {
        let (id, len, data) = BusError::bus_off().to_raw();
        assert_eq!(id, 0x2000_0040);
        let BusItem::Error(error) = BusItem::from_raw(id, len, data) else {
            panic!("error frame expected");
        };
        assert!(error.is_bus_off() && !error.is_restarted());
        assert!(matches!(
            BusItem::from_raw(CAN_EFF_FLAG | 0x1234, 8, [0; 8]),
            BusItem::Foreign { .. }
        ));
        assert!(matches!(
            BusItem::from_raw(5, 12, [0; 8]),
            BusItem::Malformed { len: 12, .. }
        ));
        let mut passive = [0u8; 8];
        passive[1] = err_controller::TX_PASSIVE;
        let error = BusError {
            class: err_class::CONTROLLER,
            data: passive,
        };
        assert!(error.is_error_passive());
        let (id, len, data) = CanFrame::new(3, &[9; 8]).unwrap().to_raw();
        assert_eq!(
            BusItem::from_raw(id, len, data),
            BusItem::Frame(CanFrame::new(3, &[9; 8]).unwrap())
        );
    }
}
