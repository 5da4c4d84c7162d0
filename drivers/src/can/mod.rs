//! CAN (DESIGN §6): the MIT-mode codec and the IMU frame ([`mit`]), frames in Linux's encoding
//! ([`frame`]), one transport interface ([`transport`]) with two implementations — kernel
//! SocketCAN ([`socketcan`]) and the shared-memory simulation bus ([`sim_bus`]) — the bridge's
//! logic (the layout and decoding in [`bridge`], the state [`assembler`], each bus's
//! [`monitor`], the [`guard`] on every command, one bus cycle in [`cycle`]) and the simulated
//! actuators ([`sim_actuators`]), and the decoding of `candump -L` logs with the codec and a
//! config's bus layout ([`candump`], `eatrctl can-decode`). Codec, bridge and actuator logic are
//! pure; only the two transports do I/O.

pub mod assembler;
pub mod bridge;
pub mod candump;
pub mod cycle;
pub mod frame;
pub mod guard;
pub mod mit;
pub mod monitor;
pub mod sim_actuators;
pub mod sim_bus;
pub mod socketcan;
pub mod transport;

pub use assembler::StateAssembler;
pub use bridge::{BusLayout, CanLayout, Decoded, InvalidFrame, JointSlot};
pub use cycle::{BridgeCounters, BridgeCycle, BusPlan};
pub use frame::{BusError, BusItem, CanFrame, Received};
pub use guard::{CommandGuard, GuardLimits};
pub use mit::{ActuatorRanges, DecodeError, ImuFrame, MitCommand, MitReply, SpecialFrame};
pub use monitor::{BusMonitor, BusState, BusTransition};
pub use sim_actuators::{apply_fault_spec, FaultSettings, SimActuators};
pub use sim_bus::SimCanBus;
pub use socketcan::SocketCanBus;
pub use transport::{CanBus, CanRx, CanTx, OpenError, RxError, RxFilter, TxError};

/// The transport of bus `index` of `config` (simulation or SocketCAN, as configured).
pub fn open_bus(
    config: &eatr_rt_config::Config,
    ipc: &eatr_shm_schema::ipc::IpcOptions,
    index: usize,
) -> Box<dyn CanBus> {
    let bus = &config.proprio.buses[index];
    match bus.transport {
        eatr_rt_config::BusTransport::Sim => Box::new(SimCanBus::new(ipc, &bus.name)),
        eatr_rt_config::BusTransport::Socketcan => {
            Box::new(SocketCanBus::new(&bus.name, &bus.interface))
        }
    }
}
