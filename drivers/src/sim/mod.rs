//! The simulated robot: joint dynamics and IMU, free of IPC.

mod robot;

pub use robot::{ActuatorCommand, SimRobot};

/// What moves the simulated robot's joints: the first-order [`SimRobot`] here, or the MuJoCo
/// world of `eatr-sim`. The simulated actuators ([`crate::can::SimActuators`]) answer the CAN
/// bridge from it and hand it their commands.
pub trait JointPhysics: Send {
    /// Advances by `dt_s`; `command(j)` is joint j's latest command (`None`: passive motor).
    fn step(&mut self, dt_s: f64, command: &mut dyn FnMut(usize) -> Option<ActuatorCommand>);
    /// `(q_rad, dq_rad_s, tau_nm)` of configured joint `index`.
    fn joint(&self, index: usize) -> (f64, f64, f64);
    /// The base's (pelvis's) orientation w, x, y, z, as the IMU measures it.
    fn base_quat_wxyz(&self) -> [f64; 4];
}

impl JointPhysics for SimRobot {
    fn step(&mut self, dt_s: f64, command: &mut dyn FnMut(usize) -> Option<ActuatorCommand>) {
        SimRobot::step(self, dt_s, command);
    }
    fn joint(&self, index: usize) -> (f64, f64, f64) {
        SimRobot::joint(self, index)
    }
    fn base_quat_wxyz(&self) -> [f64; 4] {
        SimRobot::base_quat_wxyz(self)
    }
}

impl<P: JointPhysics + ?Sized> JointPhysics for Box<P> {
    fn step(&mut self, dt_s: f64, command: &mut dyn FnMut(usize) -> Option<ActuatorCommand>) {
        (**self).step(dt_s, command);
    }
    fn joint(&self, index: usize) -> (f64, f64, f64) {
        (**self).joint(index)
    }
    fn base_quat_wxyz(&self) -> [f64; 4] {
        (**self).base_quat_wxyz()
    }
}
