//! Kernel SocketCAN transport (`socketcan` crate, classic frames on raw sockets).
//!
//! The transmit socket is non-blocking and receives nothing (a full transmit queue is reported,
//! never waited on, so the bus cycle keeps its period). Each receive socket filters the ids
//! its reader wants in the kernel and subscribes to every error class, so bus-off, restarts and
//! error-passive transitions reach the bridge as [`BusError`]s.

use std::io;
use std::os::fd::AsRawFd;
use std::time::Duration;

use socketcan::{
    CanDataFrame, CanErrorFrame, CanFilter, CanSocket, EmbeddedFrame, Socket, SocketOptions,
    StandardId,
};

use super::frame::{err_class, BusError, BusItem, CanFrame, Received, CAN_SFF_MASK};
use super::transport::{CanBus, CanRx, CanTx, OpenError, RxError, RxFilter, TxError};

/// Linux's `CAN_EFF_FLAG | CAN_RTR_FLAG`: the filter mask bits that keep extended and remote
/// frames out of a standard-id filter.
const FILTER_FLAG_BITS: u32 = 0xC000_0000;

/// A bus on a kernel CAN interface (`can0`, `vcan0`, ...).
#[derive(Debug, Clone)]
pub struct SocketCanBus {
    name: String,
    interface: String,
}

impl SocketCanBus {
    pub fn new(name: &str, interface: &str) -> Self {
        Self {
            name: name.to_string(),
            interface: interface.to_string(),
        }
    }

    fn open_socket(&self) -> Result<CanSocket, OpenError> {
        // Tell "no CAN in this kernel" from "no such interface": the interface lookup comes
        // first in `CanSocket::open` and would hide the first.
        // SAFETY: plain socket(2) call; the descriptor is closed at once.
        let probe = unsafe { libc::socket(libc::AF_CAN, libc::SOCK_RAW, libc::CAN_RAW) };
        if probe < 0 {
            return Err(OpenError::NoSocketCan {
                interface: self.interface.clone(),
                reason: io::Error::last_os_error().to_string(),
            });
        }
        // SAFETY: `probe` is a descriptor this function owns.
        unsafe { libc::close(probe) };
        CanSocket::open(&self.interface).map_err(|e| match e.raw_os_error() {
            Some(libc::ENODEV) | Some(libc::ENXIO) => OpenError::NoSuchInterface {
                interface: self.interface.clone(),
            },
            _ if e.kind() == io::ErrorKind::NotFound => OpenError::NoSuchInterface {
                interface: self.interface.clone(),
            },
            _ => self.other(e),
        })
    }

    fn other(&self, e: impl std::fmt::Display) -> OpenError {
        OpenError::Other {
            bus: self.name.clone(),
            reason: format!("{}: {e}", self.interface),
        }
    }
}

impl CanBus for SocketCanBus {
    fn name(&self) -> &str {
        &self.name
    }

    fn describe(&self) -> String {
        format!("socketcan {}", self.interface)
    }

    fn open_tx(&self) -> Result<Box<dyn CanTx>, OpenError> {
        let socket = self.open_socket()?;
        socket.set_filter_drop_all().map_err(|e| self.other(e))?;
        socket.set_error_filter(0).map_err(|e| self.other(e))?;
        socket.set_nonblocking(true).map_err(|e| self.other(e))?;
        Ok(Box::new(SocketCanTx {
            socket,
            interface: self.interface.clone(),
        }))
    }

    fn open_rx(&self, filter: RxFilter) -> Result<Box<dyn CanRx>, OpenError> {
        let socket = self.open_socket()?;
        match &filter {
            RxFilter::All => socket.set_filter_accept_all(),
            RxFilter::Ids(ids) => {
                let filters: Vec<CanFilter> = ids
                    .iter()
                    .map(|&id| CanFilter::new(u32::from(id), CAN_SFF_MASK | FILTER_FLAG_BITS))
                    .collect();
                socket.set_filters(&filters)
            }
        }
        .map_err(|e| self.other(e))?;
        socket
            .set_error_filter(err_class::ALL)
            .map_err(|e| self.other(e))?;
        socket.set_nonblocking(true).map_err(|e| self.other(e))?;
        Ok(Box::new(SocketCanRx {
            socket,
            interface: self.interface.clone(),
        }))
    }
}

struct SocketCanTx {
    socket: CanSocket,
    interface: String,
}

fn tx_error(interface: &str, e: io::Error) -> TxError {
    match e.raw_os_error() {
        Some(libc::ENOBUFS) | Some(libc::EAGAIN) => TxError::QueueFull,
        Some(libc::ENETDOWN) | Some(libc::ENODEV) | Some(libc::ENXIO) => {
            TxError::Down(format!("{interface}: {e}"))
        }
        _ => TxError::Other(format!("{interface}: {e}")),
    }
}

impl CanTx for SocketCanTx {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        let id = StandardId::new(frame.id())
            .ok_or_else(|| TxError::Other(format!("{:#x} is not a standard id", frame.id())))?;
        let data = CanDataFrame::new(id, frame.data())
            .ok_or_else(|| TxError::Other(format!("{} data bytes", frame.data().len())))?;
        self.socket
            .write_frame(&data)
            .map_err(|e| tx_error(&self.interface, e))
    }

    fn send_error(&mut self, error: &BusError) -> Result<(), TxError> {
        let (can_id, _, data) = error.to_raw();
        let frame = CanErrorFrame::new_error(can_id, &data)
            .map_err(|e| TxError::Other(format!("error frame: {e}")))?;
        self.socket
            .write_frame(&frame)
            .map_err(|e| tx_error(&self.interface, e))
    }
}

struct SocketCanRx {
    socket: CanSocket,
    interface: String,
}

impl SocketCanRx {
    fn rx_error(&self, e: io::Error) -> RxError {
        match e.raw_os_error() {
            Some(libc::ENETDOWN) | Some(libc::ENODEV) | Some(libc::ENXIO) => {
                RxError::Down(format!("{}: {e}", self.interface))
            }
            _ => RxError::Other(format!("{}: {e}", self.interface)),
        }
    }

    fn try_read(&self) -> Result<Option<Received>, RxError> {
        match self.socket.read_raw_frame() {
            Ok(raw) => Ok(Some(Received {
                item: BusItem::from_raw(raw.can_id, raw.can_dlc, raw.data),
                t_ns: eatr_shm_schema::ipc::monotonic_ns(),
            })),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(None),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => Ok(None),
            Err(e) => Err(self.rx_error(e)),
        }
    }
}

impl CanRx for SocketCanRx {
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, RxError> {
        if let Some(received) = self.try_read()? {
            return Ok(Some(received));
        }
        let mut poll = libc::pollfd {
            fd: self.socket.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let spec = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask.
        let ready = unsafe { libc::ppoll(&mut poll, 1, &spec, std::ptr::null()) };
        if ready < 0 {
            let e = io::Error::last_os_error();
            if e.kind() == io::ErrorKind::Interrupted {
                return Ok(None);
            }
            return Err(self.rx_error(e));
        }
        if ready == 0 {
            return Ok(None);
        }
        self.try_read()
    }
}
