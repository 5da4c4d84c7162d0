//! CAN: the MIT-mode actuator codec and the IMU frame, pure and free of I/O (the transports
//! and the bridge build on it).

pub mod mit;

pub use mit::{ActuatorRanges, DecodeError, ImuFrame, MitCommand, MitReply, SpecialFrame};
