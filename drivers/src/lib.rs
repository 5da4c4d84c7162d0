//! eatr's sources and sinks, free of IPC: the synthetic stereo camera and the simulated robot.
//! The roles in `eatr-daemon` wire them to shared memory.

pub mod camera;
pub mod sim;
