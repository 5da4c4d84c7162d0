//! One interface for every CAN transport: kernel SocketCAN ([`super::socketcan`]) and the
//! shared-memory simulation bus ([`super::sim_bus`]). The bridge and the simulated actuators are
//! written against these traits only, so the codec path is identical on both.
//!
//! A bus is opened per thread: the cycle thread owns a [`CanTx`], each receive thread a
//! [`CanRx`] (iceoryx2 ports and raw sockets are used by one thread each).

use std::time::Duration;

use super::frame::{BusError, CanFrame, Received};

/// Which standard ids a receiver wants (error frames always pass).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RxFilter {
    All,
    Ids(Vec<u16>),
}

impl RxFilter {
    pub fn accepts(&self, id: u16) -> bool {
        match self {
            RxFilter::All => true,
            RxFilter::Ids(ids) => ids.contains(&id),
        }
    }
}

/// Why a bus could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error(
        "CAN interface {interface:?} does not exist: create it (`ip link add dev {interface} type vcan` \
         for a virtual bus, or load the adapter's driver) and bring it up with \
         `ip link set {interface} up type can bitrate 1000000`"
    )]
    NoSuchInterface { interface: String },
    #[error(
        "this kernel has no SocketCAN (opening a CAN socket on {interface:?} failed: {reason}); \
         run with --sim, or load the `can` and `can-raw` modules"
    )]
    NoSocketCan { interface: String, reason: String },
    #[error("cannot open CAN bus {bus:?}: {reason}")]
    Other { bus: String, reason: String },
}

/// Why a frame could not be sent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TxError {
    /// The transmit queue is full: the bus is overloaded or the controller is bus-off.
    #[error("transmit queue full (bus overloaded or bus-off)")]
    QueueFull,
    /// The interface is down or gone.
    #[error("interface down: {0}")]
    Down(String),
    #[error("send failed: {0}")]
    Other(String),
}

/// Why receiving failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RxError {
    #[error("interface down: {0}")]
    Down(String),
    #[error("receive failed: {0}")]
    Other(String),
}

/// The sending side of one bus.
pub trait CanTx {
    /// Queues `frame` for the bus. Transports that batch send on [`CanTx::flush`].
    fn send(&mut self, frame: &CanFrame) -> Result<(), TxError>;
    /// Puts an error frame on the bus: only the simulation can (a simulated controller
    /// reporting bus-off); SocketCAN refuses unless the interface is virtual.
    fn send_error(&mut self, error: &BusError) -> Result<(), TxError>;
    /// Hands every queued frame to the bus.
    fn flush(&mut self) -> Result<(), TxError> {
        Ok(())
    }
}

/// The receiving side of one bus.
pub trait CanRx {
    /// The next frame or error frame, waiting at most `timeout`; `None` on timeout.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, RxError>;
}

/// A configured bus that can be opened by any thread.
pub trait CanBus: Send + Sync {
    /// The config's bus name, e.g. `can0`.
    fn name(&self) -> &str;
    /// Human-readable transport, e.g. `socketcan vcan0` or `sim eatr/sim/can/can0`.
    fn describe(&self) -> String;
    fn open_tx(&self) -> Result<Box<dyn CanTx>, OpenError>;
    fn open_rx(&self, filter: RxFilter) -> Result<Box<dyn CanRx>, OpenError>;
}
