//! eatr's sources and sinks, free of IPC: the synthetic stereo camera, the simulated robot and
//! the CAN frame codec.
//! The roles in `eatr-daemon` wire them to shared memory.

pub mod camera;
pub mod can;
pub mod sim;
