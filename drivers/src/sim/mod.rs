//! The simulated robot: joint dynamics and IMU, free of IPC.

mod robot;

pub use robot::{ActuatorCommand, SimRobot};
