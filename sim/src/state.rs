//! The world state: what the physics publishes and what the renderer and the task truth read.
//!
//! Plain `#[repr(C)]` data with fixed capacities and explicit lengths (no pointers, no heap),
//! so it can become a shared-memory payload (`eatr/sim/state`) as it is: the capture process
//! renders from it with its own copy of the model.

use eatr_shm_schema::MAX_DOF;
use iceoryx2::prelude::ZeroCopySend;

use crate::episode::{Condition, PositionSet};
use crate::mjcf::MOCAP_BODIES;

/// Capacity of `qpos` (the humanoid's 33 joints, 4 gripper jaws, the bottle's free joint and an
/// optional free base use 51).
pub const MAX_QPOS: usize = 64;
/// Version of the [`SimState`] layout.
pub const SIM_STATE_VERSION: u32 = 1;
pub const N_MOCAP: usize = MOCAP_BODIES.len();

/// Position and orientation in the world frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, ZeroCopySend)]
#[type_name("eatr::SimPose")]
pub struct Pose {
    pub pos_m: [f64; 3],
    /// Unit quaternion w, x, y, z.
    pub quat_wxyz: [f64; 4],
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        pos_m: [0.0; 3],
        quat_wxyz: [1.0, 0.0, 0.0, 0.0],
    };

    /// The rotation as a nalgebra unit quaternion.
    pub fn rotation(&self) -> nalgebra::UnitQuaternion<f64> {
        let [w, x, y, z] = self.quat_wxyz;
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
    }

    pub fn position(&self) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::from(self.pos_m)
    }
}

/// Bits of [`SimState::bottle_contacts`]: what the bottle touches.
pub mod contact {
    pub const LEFT_GRIPPER: u32 = 1 << 0;
    pub const RIGHT_GRIPPER: u32 = 1 << 1;
    pub const TABLE: u32 = 1 << 2;
    pub const BASKET_RED: u32 = 1 << 3;
    pub const BASKET_BLUE: u32 = 1 << 4;
    pub const FLOOR: u32 = 1 << 5;
    /// Any other part of the robot.
    pub const ROBOT: u32 = 1 << 6;
}

/// The world at one instant.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("eatr::SimState")]
pub struct SimState {
    pub schema_version: u32,
    /// `Condition::code`.
    pub condition: u8,
    /// 0 = ID, 1 = OOD.
    pub positions: u8,
    /// 1 when the red basket is on the robot's left.
    pub red_on_left: u8,
    /// 1 while the occluder is placed in front of the primary camera.
    pub occluder_active: u8,
    pub seed: u64,
    /// Physics time since the episode began, ns.
    pub t_ns: u64,
    /// Physics steps since the episode began.
    pub steps: u64,
    /// Entries of `qpos` in use (MuJoCo's order).
    pub nq: u32,
    /// Joints in `joint_q_rad` / `joint_dq_rad_s` (config order).
    pub njoints: u32,
    pub qpos: [f64; MAX_QPOS],
    /// The configured joints' positions and velocities, in config order.
    pub joint_q_rad: [f64; MAX_DOF],
    pub joint_dq_rad_s: [f64; MAX_DOF],
    /// The torque each motor applied in the last physics step, N·m (config order).
    pub joint_tau_nm: [f64; MAX_DOF],
    pub base: Pose,
    pub bottle: Pose,
    pub bottle_vel_m_s: [f64; 3],
    /// The mocap bodies (`mjcf::MOCAP_BODIES` order): table, baskets, occluder, lamp.
    pub mocap: [Pose; N_MOCAP],
    /// The grasp points between each gripper's pads (left, right), m.
    pub grasp_site_m: [[f64; 3]; 2],
    /// Gripper openings (left, right): the configured hand joints, rad.
    pub hand_q_rad: [f64; 2],
    /// The two head cameras (primary = left, auxiliary = right): position and orientation
    /// of the MuJoCo camera frame (looks along its -z, image up is +y).
    pub cameras: [Pose; 2],
    /// `contact::*` bits.
    pub bottle_contacts: u32,
    /// `Look::table_material`.
    pub table_material: u32,
    /// Key light diffuse colour.
    pub light_diffuse: [f32; 3],
    pub _reserved: u32,
}

impl SimState {
    /// A zeroed state (no joints, identity poses).
    pub fn empty() -> Self {
        SimState {
            schema_version: SIM_STATE_VERSION,
            condition: 0,
            positions: 0,
            red_on_left: 0,
            occluder_active: 0,
            seed: 0,
            t_ns: 0,
            steps: 0,
            nq: 0,
            njoints: 0,
            qpos: [0.0; MAX_QPOS],
            joint_q_rad: [0.0; MAX_DOF],
            joint_dq_rad_s: [0.0; MAX_DOF],
            joint_tau_nm: [0.0; MAX_DOF],
            base: Pose::IDENTITY,
            bottle: Pose::IDENTITY,
            bottle_vel_m_s: [0.0; 3],
            mocap: [Pose::IDENTITY; N_MOCAP],
            grasp_site_m: [[0.0; 3]; 2],
            hand_q_rad: [0.0; 2],
            cameras: [Pose::IDENTITY; 2],
            bottle_contacts: 0,
            table_material: 0,
            light_diffuse: [0.7; 3],
            _reserved: 0,
        }
    }

    pub fn t_s(&self) -> f64 {
        self.t_ns as f64 * 1e-9
    }

    /// Checks a state read from outside (shared memory, a file) before anything indexes with
    /// its lengths or feeds its numbers to the physics: the layout version, `nq` and `njoints`
    /// within their capacities, every number used finite, the codes known.
    pub fn check(&self) -> Result<(), String> {
        if self.schema_version != SIM_STATE_VERSION {
            return Err(format!(
                "world state of layout version {}, this binary reads {SIM_STATE_VERSION}",
                self.schema_version
            ));
        }
        if self.nq as usize > MAX_QPOS {
            return Err(format!("nq = {} exceeds {MAX_QPOS}", self.nq));
        }
        if self.njoints as usize > MAX_DOF {
            return Err(format!("njoints = {} exceeds {MAX_DOF}", self.njoints));
        }
        if Condition::from_code(self.condition).is_none() || self.positions > 1 {
            return Err(format!(
                "unknown condition {} or position set {}",
                self.condition, self.positions
            ));
        }
        let n = self.njoints as usize;
        let poses = [self.base, self.bottle]
            .into_iter()
            .chain(self.mocap)
            .chain(self.cameras);
        let finite = self.qpos[..self.nq as usize]
            .iter()
            .chain(&self.joint_q_rad[..n])
            .chain(&self.joint_dq_rad_s[..n])
            .chain(&self.bottle_vel_m_s)
            .chain(self.grasp_site_m.iter().flatten())
            .all(|v| v.is_finite())
            && poses
                .into_iter()
                .all(|p| p.pos_m.iter().chain(&p.quat_wxyz).all(|v| v.is_finite()));
        if !finite {
            return Err("a position, velocity or pose is not finite".into());
        }
        Ok(())
    }

    pub fn condition(&self) -> Condition {
        Condition::from_code(self.condition).unwrap_or_default()
    }

    pub fn positions(&self) -> PositionSet {
        if self.positions == 1 {
            PositionSet::Ood
        } else {
            PositionSet::Id
        }
    }

    pub fn joint_q(&self) -> &[f64] {
        &self.joint_q_rad[..(self.njoints as usize).min(MAX_DOF)]
    }

    pub fn joint_dq(&self) -> &[f64] {
        &self.joint_dq_rad_s[..(self.njoints as usize).min(MAX_DOF)]
    }
}

/// The configured joints' measured state (config order), what proprioception reports.
#[derive(Debug, Clone, PartialEq)]
pub struct JointState {
    pub q_rad: Vec<f64>,
    pub dq_rad_s: Vec<f64>,
    pub tau_nm: Vec<f64>,
    /// Base orientation w, x, y, z (the IMU).
    pub base_quat_wxyz: [f64; 4],
}

impl JointState {
    pub fn from_state(state: &SimState) -> Self {
        let n = (state.njoints as usize).min(MAX_DOF);
        JointState {
            q_rad: state.joint_q_rad[..n].to_vec(),
            dq_rad_s: state.joint_dq_rad_s[..n].to_vec(),
            tau_nm: state.joint_tau_nm[..n].to_vec(),
            base_quat_wxyz: state.base.quat_wxyz,
        }
    }
}
