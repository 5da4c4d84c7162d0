//! Physics-ish joint dynamics of the simulated humanoid.
//!
//! Each joint tracks its MIT-mode command (`q_target`, `dq_ff`, `kp`, `kd`) as a first-order
//! system whose time constant is `time_constant_s` at the joint's nominal gain and grows as the
//! commanded gain shrinks; the speed is limited to the joint's velocity limit and the implied
//! torque to its effort limit, and the position stops at the joint limits. With zero stiffness
//! (a damping command) the joint coasts and its velocity decays with the commanded damping.
//! The base sways gently in roll and pitch, which the IMU quaternion reports.
//!
//! ```
//! use eatr_drivers::sim::{ActuatorCommand, SimRobot};
//! let config = eatr_rt_config::Config::load(None).unwrap();
//! let mut robot = SimRobot::new(&config);
//! let target = config.robot.joints[0].home_rad + 0.1;
//! let command = ActuatorCommand { q_rad: target, dq_rad_s: 0.0,
//!     kp_nm_per_rad: config.robot.joints[0].kp_nm_per_rad, kd_nm_s_per_rad: 1.0, tau_ff_nm: 0.0 };
//! for _ in 0..400 { robot.step(1.0 / 400.0, |j| (j == 0).then_some(command)); }
//! assert!((robot.q_rad()[0] - target).abs() < 1e-3);
//! ```

use eatr_rt_config::{Config, JointLimits};

/// The command of one actuator (MIT mode).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorCommand {
    pub q_rad: f64,
    pub dq_rad_s: f64,
    pub kp_nm_per_rad: f64,
    pub kd_nm_s_per_rad: f64,
    /// Feed-forward torque, N·m (the MIT frame's torque field).
    pub tau_ff_nm: f64,
}

#[derive(Debug, Clone)]
struct Joint {
    limits: JointLimits,
    nominal_kp_nm_per_rad: f64,
    q_rad: f64,
    dq_rad_s: f64,
    tau_nm: f64,
}

/// Reflected inertia used for the torque and the coasting decay, in kg·m².
const LINK_INERTIA_KG_M2: f64 = 0.05;

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct SimRobot {
    joints: Vec<Joint>,
    time_constant_s: f64,
    sway_amplitude_rad: f64,
    sway_period_s: f64,
    t_s: f64,
    q_cache: Vec<f64>,
}

impl SimRobot {
    /// The robot of `config`, at `home_rad` plus a seeded offset of up to
    /// `simrobot.initial_offset_rad` per joint (inside the limits).
    pub fn new(config: &Config) -> Self {
        let sim = &config.simrobot;
        let mut rng = sim.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let joints: Vec<Joint> = config
            .robot
            .joints
            .iter()
            .map(|j| {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                let unit = (rng >> 11) as f64 / (1u64 << 53) as f64;
                let offset = (2.0 * unit - 1.0) * sim.initial_offset_rad;
                Joint {
                    limits: j.limits.clone(),
                    nominal_kp_nm_per_rad: j.kp_nm_per_rad.max(1e-6),
                    q_rad: (j.home_rad + offset).clamp(j.limits.pos_min_rad, j.limits.pos_max_rad),
                    dq_rad_s: 0.0,
                    tau_nm: 0.0,
                }
            })
            .collect();
        let n = joints.len();
        Self {
            joints,
            time_constant_s: sim.time_constant_s,
            sway_amplitude_rad: sim.sway_amplitude_deg.to_radians(),
            sway_period_s: sim.sway_period_s,
            t_s: 0.0,
            q_cache: vec![0.0; n],
        }
    }

    /// Advances by `dt_s`; `command(j)` is joint j's latest command (`None`: passive).
    pub fn step(&mut self, dt_s: f64, mut command: impl FnMut(usize) -> Option<ActuatorCommand>) {
        self.t_s += dt_s;
        for (index, joint) in self.joints.iter_mut().enumerate() {
            let (dq, tau) = match command(index) {
                Some(cmd) if cmd.kp_nm_per_rad > 0.0 => {
                    let tau_s =
                        self.time_constant_s * joint.nominal_kp_nm_per_rad / cmd.kp_nm_per_rad;
                    let wanted = (cmd.q_rad - joint.q_rad) / tau_s.max(dt_s) + cmd.dq_rad_s;
                    let vel = wanted.clamp(-joint.limits.vel_rad_s, joint.limits.vel_rad_s);
                    let tau = cmd.kp_nm_per_rad * (cmd.q_rad - joint.q_rad)
                        + cmd.kd_nm_s_per_rad * (cmd.dq_rad_s - joint.dq_rad_s)
                        + cmd.tau_ff_nm;
                    let effort = joint.limits.effort_nm;
                    // Torque-limited: the joint can only accelerate as fast as the effort allows.
                    let max_dv = effort / LINK_INERTIA_KG_M2 * dt_s;
                    let vel = vel.clamp(joint.dq_rad_s - max_dv, joint.dq_rad_s + max_dv);
                    (vel, tau.clamp(-effort, effort))
                }
                Some(cmd) => {
                    let decay = (-cmd.kd_nm_s_per_rad / LINK_INERTIA_KG_M2 * dt_s).exp();
                    let vel = joint.dq_rad_s * decay;
                    (vel, -cmd.kd_nm_s_per_rad * joint.dq_rad_s)
                }
                None => {
                    // Unpowered: friction brings the joint to rest.
                    (joint.dq_rad_s * (-dt_s / 0.05).exp(), 0.0)
                }
            };
            let q = joint.q_rad + dq * dt_s;
            let clamped = q.clamp(joint.limits.pos_min_rad, joint.limits.pos_max_rad);
            joint.dq_rad_s = if clamped != q { 0.0 } else { dq };
            joint.q_rad = clamped;
            joint.tau_nm = tau;
        }
    }

    /// Joint positions, in rad.
    pub fn q_rad(&mut self) -> &[f64] {
        for (q, j) in self.q_cache.iter_mut().zip(&self.joints) {
            *q = j.q_rad;
        }
        &self.q_cache
    }

    /// `(q_rad, dq_rad_s, tau_nm)` of joint `index`.
    pub fn joint(&self, index: usize) -> (f64, f64, f64) {
        let j = &self.joints[index];
        (j.q_rad, j.dq_rad_s, j.tau_nm)
    }

    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Base orientation w, x, y, z: a gentle roll/pitch sway.
    pub fn base_quat_wxyz(&self) -> [f64; 4] {
        let phase = std::f64::consts::TAU * self.t_s / self.sway_period_s;
        let roll = self.sway_amplitude_rad * phase.sin();
        let pitch = 0.7 * self.sway_amplitude_rad * (0.7 * phase + 1.0).sin();
        let (sr, cr) = (roll / 2.0).sin_cos();
        let (sp, cp) = (pitch / 2.0).sin_cos();
        // Yaw zero: q = q_pitch(y) * q_roll(x).
        [cr * cp, sr * cp, cr * sp, -sr * sp]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> Config {
        Config::load(None).unwrap()
    }

    #[test]
    fn tracking_respects_the_velocity_limit_and_converges() {
        let config = config();
        let mut robot = SimRobot::new(&config);
        let joint = &config.robot.joints[3];
        let target = joint.limits.pos_max_rad - 0.1;
        let cmd = ActuatorCommand {
            q_rad: target,
            dq_rad_s: 0.0,
            kp_nm_per_rad: joint.kp_nm_per_rad,
            kd_nm_s_per_rad: joint.kd_nm_s_per_rad,
            tau_ff_nm: 0.0,
        };
        let dt = 1.0 / 400.0;
        let mut previous = robot.joint(3).0;
        for _ in 0..800 {
            robot.step(dt, |j| (j == 3).then_some(cmd));
            let q = robot.joint(3).0;
            assert!((q - previous).abs() / dt <= joint.limits.vel_rad_s + 1e-9);
            previous = q;
        }
        assert!((robot.joint(3).0 - target).abs() < 1e-3);
    }

    #[test]
    fn positions_stay_inside_the_limits() {
        let config = config();
        let mut robot = SimRobot::new(&config);
        let cmd = ActuatorCommand {
            q_rad: 100.0,
            dq_rad_s: 0.0,
            kp_nm_per_rad: 50.0,
            kd_nm_s_per_rad: 1.0,
            tau_ff_nm: 0.0,
        };
        for _ in 0..2000 {
            robot.step(0.0025, |_| Some(cmd));
        }
        for (i, j) in config.robot.joints.iter().enumerate() {
            assert_eq!(robot.joint(i).0, j.limits.pos_max_rad, "{}", j.name);
        }
    }

    #[test]
    fn damping_brings_a_moving_joint_to_rest_without_stiffness() {
        let config = config();
        let mut robot = SimRobot::new(&config);
        let drive = ActuatorCommand {
            q_rad: 1.0,
            dq_rad_s: 0.0,
            kp_nm_per_rad: 150.0,
            kd_nm_s_per_rad: 3.0,
            tau_ff_nm: 0.0,
        };
        for _ in 0..10 {
            robot.step(0.0025, |_| Some(drive));
        }
        assert!(robot.joint(0).1.abs() > 0.1);
        let damp = ActuatorCommand {
            kp_nm_per_rad: 0.0,
            kd_nm_s_per_rad: 2.0,
            ..drive
        };
        for _ in 0..200 {
            robot.step(0.0025, |_| Some(damp));
        }
        assert!(robot.joint(0).1.abs() < 1e-6);
        assert!(
            robot.joint(0).2.abs() < 1e-4,
            "torque decays with the velocity"
        );
    }

    #[test]
    fn the_imu_quaternion_is_unit_and_sways() {
        let mut robot = SimRobot::new(&config());
        let mut min_w: f64 = 1.0;
        for _ in 0..1600 {
            robot.step(0.0025, |_| None);
            let q = robot.base_quat_wxyz();
            let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            assert!((norm - 1.0).abs() < 1e-12);
            min_w = min_w.min(q[0]);
        }
        assert!(min_w < 1.0 - 1e-6, "the base must sway");
    }

    #[test]
    fn the_initial_pose_is_offset_from_home_within_limits() {
        let config = config();
        let mut robot = SimRobot::new(&config);
        let q = robot.q_rad().to_vec();
        let mut offsets = 0;
        for (j, joint) in config.robot.joints.iter().enumerate() {
            assert!(q[j] >= joint.limits.pos_min_rad && q[j] <= joint.limits.pos_max_rad);
            assert!((q[j] - joint.home_rad).abs() <= config.simrobot.initial_offset_rad + 1e-12);
            offsets += usize::from((q[j] - joint.home_rad).abs() > 1e-4);
        }
        assert!(offsets > 20);
    }
}
