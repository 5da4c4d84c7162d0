//! The physics: the humanoid, the bottle and the scene in MuJoCo, driven by MIT-mode torques.
//!
//! ```no_run
//! use eatr_sim::{World, EpisodeSpec, Condition, PositionSet};
//! let config = eatr_rt_config::Config::load(None).unwrap();
//! let spec = EpisodeSpec::sample(7, Condition::Clean, PositionSet::Id);
//! let mut world = World::new(&config, spec).unwrap();
//! world.settle_at_home(&config, 1.0);
//! let joints = world.joint_state();
//! world.step(0.01, |j| Some(eatr_drivers::sim::ActuatorCommand {
//!     q_rad: joints.q_rad[j], dq_rad_s: 0.0,
//!     kp_nm_per_rad: config.robot.joints[j].kp_nm_per_rad,
//!     kd_nm_s_per_rad: config.robot.joints[j].kd_nm_s_per_rad, tau_ff_nm: 0.0 }));
//! let state = world.state();
//! assert!(state.t_s() > 1.0);
//! ```

use eatr_rt_config::Config;
use mujoco_rs::prelude::*;
use nalgebra::{Rotation3, UnitQuaternion};

use crate::actuator::{mit_torque_nm, MitCommand};
use crate::episode::{gait_offsets_rad, BasketColour, Condition, EpisodeSpec, PositionSet};
use crate::mjcf::{
    MjcfOptions, BOTTLE_HEIGHT_M, MOCAP_BASKET_BLUE, MOCAP_BASKET_RED, MOCAP_LAMP, MOCAP_OCCLUDER,
    MOCAP_TABLE, PINION_RADIUS_M, TABLE_CENTER_X_M, TABLE_TOP_Z_M,
};
use crate::model::{self, GeomClass, ModelMap};
use crate::occlusion::{self, place_occluder};
use crate::state::{contact, JointState, Pose, SimState, SIM_STATE_VERSION};
use crate::SimError;

/// The world of one episode.
pub struct World {
    data: MjData<Box<MjModel>>,
    map: ModelMap,
    spec: EpisodeSpec,
    options: MjcfOptions,
    commands: Vec<Option<MitCommand>>,
    tau_nm: Vec<f64>,
    steps: u64,
    occluder_active: bool,
    /// Physics steps where MuJoCo reported an instability (reset by MuJoCo's own checks).
    unstable_steps: u64,
}

/// The row-major 3x3 rotation matrix as a quaternion w, x, y, z.
pub(crate) fn mat_to_quat(m: &[f64; 9]) -> [f64; 4] {
    let r = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_row_slice(m));
    let q = UnitQuaternion::from_rotation_matrix(&r);
    [q.w, q.i, q.j, q.k]
}

impl World {
    /// The task world of `config` (fixed base) for episode `spec`, at the home pose.
    pub fn new(config: &Config, spec: EpisodeSpec) -> Result<Self, SimError> {
        Self::with_options(config, spec, MjcfOptions::default())
    }

    pub fn with_options(
        config: &Config,
        spec: EpisodeSpec,
        options: MjcfOptions,
    ) -> Result<Self, SimError> {
        let (model, map) = model::load(config, options)?;
        Self::from_model(config, spec, options, model, map)
    }

    /// The world from an MJCF file instead of the generated one (checked against the config).
    pub fn from_file(
        config: &Config,
        spec: EpisodeSpec,
        path: &std::path::Path,
    ) -> Result<Self, SimError> {
        let (model, map) = model::load_file(path, config)?;
        Self::from_model(config, spec, MjcfOptions::default(), model, map)
    }

    fn from_model(
        config: &Config,
        spec: EpisodeSpec,
        options: MjcfOptions,
        mut model: MjModel,
        map: ModelMap,
    ) -> Result<Self, SimError> {
        apply_look(
            &mut model,
            &map,
            spec.look.light_diffuse,
            spec.look.table_material,
        );
        let mut data = MjData::new(Box::new(model));
        let n = config.robot.joints.len();
        {
            let qpos = data.qpos_mut();
            for (i, j) in config.robot.joints.iter().enumerate() {
                qpos[map.qpos_adr[i]] = j.home_rad;
            }
            for (h, &hand) in map.hand_joints.iter().enumerate() {
                let jaw = PINION_RADIUS_M * config.robot.joints[hand].home_rad;
                for &adr in &map.jaw_qpos_adr[h] {
                    qpos[adr] = jaw;
                }
            }
            let b = map.bottle_qpos_adr;
            let half = spec.bottle_yaw_rad / 2.0;
            qpos[b..b + 7].copy_from_slice(&[
                spec.bottle_xy_m[0],
                spec.bottle_xy_m[1],
                TABLE_TOP_Z_M + BOTTLE_HEIGHT_M / 2.0 + 0.0005,
                half.cos(),
                0.0,
                0.0,
                half.sin(),
            ]);
        }
        let mut world = World {
            data,
            map,
            spec,
            options,
            commands: vec![None; n],
            tau_nm: vec![0.0; n],
            steps: 0,
            occluder_active: false,
            unstable_steps: 0,
        };
        world.set_mocap(MOCAP_TABLE, [TABLE_CENTER_X_M, 0.0, TABLE_TOP_Z_M]);
        world.set_mocap(MOCAP_BASKET_RED, spec.basket_xyz_m(BasketColour::Red));
        world.set_mocap(MOCAP_BASKET_BLUE, spec.basket_xyz_m(BasketColour::Blue));
        world.set_mocap(MOCAP_LAMP, spec.look.lamp_pos_m);
        world.set_mocap(MOCAP_OCCLUDER, occlusion::PARKED.pos_m);
        world.data.forward();
        world.update_occluder()?;
        Ok(world)
    }

    fn set_mocap(&mut self, k: usize, pos: [f64; 3]) {
        let m = self.map.mocap_id[k];
        self.data.mocap_pos_mut()[m] = pos;
        self.data.mocap_quat_mut()[m] = [1.0, 0.0, 0.0, 0.0];
    }

    pub fn spec(&self) -> &EpisodeSpec {
        &self.spec
    }

    pub fn options(&self) -> MjcfOptions {
        self.options
    }

    pub fn map(&self) -> &ModelMap {
        &self.map
    }

    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// Physics time, s.
    pub fn time_s(&self) -> f64 {
        self.data.ffi().time
    }

    /// The physics step, s.
    pub fn timestep_s(&self) -> f64 {
        self.data.model().opt().timestep
    }

    /// Physics steps where MuJoCo flagged bad accelerations (should stay 0).
    pub fn unstable_steps(&self) -> u64 {
        self.unstable_steps
    }

    /// Advances by `dt_s` (rounded to whole physics steps, at least one). `command(j)` is the
    /// latest MIT command of configured joint `j` (`None`: the motor is passive); each physics
    /// step applies `tau = kp (q* - q) + kd (dq* - dq) + tau_ff`, clamped to the joint's effort,
    /// from the measured q and dq of that step. In the head-motion condition the gait
    /// disturbance is added to the head and waist targets.
    pub fn step<C: Into<MitCommand>>(
        &mut self,
        dt_s: f64,
        mut command: impl FnMut(usize) -> Option<C>,
    ) {
        for (j, slot) in self.commands.iter_mut().enumerate() {
            *slot = command(j).map(Into::into);
        }
        let dt = self.timestep_s();
        let n = ((dt_s / dt).round() as u64).max(1);
        for _ in 0..n {
            self.physics_step();
        }
        // Kinematics of the new positions, so that state() reports where things are now.
        self.data.forward_kinematics();
        // Placement is checked at episode start (`new` fails when impossible); a pose where it
        // becomes impossible later (the bottle brought right up to the camera) parks the plate,
        // which `occluder_active` and the state report.
        let _ = self.update_occluder();
    }

    fn physics_step(&mut self) {
        let head_motion = self.spec.condition == Condition::HeadMotion;
        let gait = if head_motion {
            gait_offsets_rad(self.time_s(), self.spec.gait_phase_rad)
        } else {
            [0.0; 4]
        };
        for j in 0..self.commands.len() {
            let q = self.data.qpos()[self.map.qpos_adr[j]];
            let dq = self.data.qvel()[self.map.dof_adr[j]];
            let tau = match self.commands[j] {
                Some(mut c) => {
                    if head_motion && c.kp_nm_per_rad > 0.0 {
                        if let Some(k) = self.map.gait_joints.iter().position(|&g| g == j) {
                            c.q_rad += gait[k];
                        }
                    }
                    mit_torque_nm(&c, q, dq, self.map.effort_nm[j])
                }
                None => 0.0,
            };
            self.tau_nm[j] = tau;
            // Actuator j drives config joint j with gear 1: ctrl is the generalized force.
            self.data.ctrl_mut()[j] = tau;
        }
        self.data.step();
        self.steps += 1;
        let warnings = &self.data.ffi().warning;
        if warnings[MjtWarning::mjWARN_BADQACC as usize].number > 0 {
            self.unstable_steps += 1;
        }
    }

    /// Keeps the occluder across the primary camera's line of sight (occluded condition).
    fn update_occluder(&mut self) -> Result<(), SimError> {
        if self.spec.condition != Condition::Occluded {
            return Ok(());
        }
        let cams = self.camera_poses();
        let bottle = self.bottle_pose();
        let m = self.map.mocap_id[MOCAP_OCCLUDER];
        match place_occluder(&cams, &bottle) {
            Some(p) => {
                self.data.mocap_pos_mut()[m] = p.pose.pos_m;
                self.data.mocap_quat_mut()[m] = p.pose.quat_wxyz;
                self.occluder_active = true;
                Ok(())
            }
            None => {
                self.data.mocap_pos_mut()[m] = occlusion::PARKED.pos_m;
                self.occluder_active = false;
                Err(SimError::Episode {
                    seed: self.spec.seed,
                    message: "no occluder placement hides the bottle from the primary view only"
                        .into(),
                })
            }
        }
    }

    /// Whether the occluder is placed now.
    pub fn occluder_active(&self) -> bool {
        self.occluder_active
    }

    fn camera_poses(&self) -> [Pose; 2] {
        let xpos = self.data.cam_xpos();
        let xmat = self.data.cam_xmat();
        self.map.camera_id.map(|c| Pose {
            pos_m: xpos[c],
            quat_wxyz: mat_to_quat(&xmat[c]),
        })
    }

    fn bottle_pose(&self) -> Pose {
        let b = self.map.bottle_qpos_adr;
        let q = &self.data.qpos()[b..b + 7];
        Pose {
            pos_m: [q[0], q[1], q[2]],
            quat_wxyz: [q[3], q[4], q[5], q[6]],
        }
    }

    /// Holds the home pose with the configured gains for `duration_s` (the robot settles
    /// under gravity before an episode starts).
    pub fn settle_at_home(&mut self, config: &Config, duration_s: f64) {
        let q: Vec<f64> = config.robot.joints.iter().map(|j| j.home_rad).collect();
        self.hold(config, &q, duration_s);
    }

    /// Holds `q_rad` (config order) with the configured gains for `duration_s`.
    pub fn hold(&mut self, config: &Config, q_rad: &[f64], duration_s: f64) {
        let joints = &config.robot.joints;
        self.step(duration_s, |j| {
            Some(MitCommand {
                q_rad: q_rad[j],
                dq_rad_s: 0.0,
                kp_nm_per_rad: joints[j].kp_nm_per_rad,
                kd_nm_s_per_rad: joints[j].kd_nm_s_per_rad,
                tau_ff_nm: 0.0,
            })
        });
    }

    /// `(q_rad, dq_rad_s, tau_nm)` of configured joint `j` (what its motor measures).
    pub fn joint(&self, j: usize) -> (f64, f64, f64) {
        (
            self.data.qpos()[self.map.qpos_adr[j]],
            self.data.qvel()[self.map.dof_adr[j]],
            self.tau_nm[j],
        )
    }

    /// The pelvis's orientation w, x, y, z (where the IMU sits).
    pub fn base_quat_wxyz(&self) -> [f64; 4] {
        self.data.xquat()[self.map.pelvis_body]
    }

    /// The configured joints' measured state (config order) and the IMU's quaternion.
    pub fn joint_state(&self) -> JointState {
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        JointState {
            q_rad: self.map.qpos_adr.iter().map(|&a| qpos[a]).collect(),
            dq_rad_s: self.map.dof_adr.iter().map(|&a| qvel[a]).collect(),
            tau_nm: self.tau_nm.clone(),
            base_quat_wxyz: self.data.xquat()[self.map.pelvis_body],
        }
    }

    /// The world state now (see [`SimState`]).
    pub fn state(&self) -> SimState {
        let mut s = SimState::empty();
        self.state_into(&mut s);
        s
    }

    /// Writes the world state into `s` (no allocation: for a loaned shared-memory sample).
    pub fn state_into(&self, s: &mut SimState) {
        let d = &self.data;
        let map = &self.map;
        s.schema_version = SIM_STATE_VERSION;
        s.condition = self.spec.condition.code();
        s.positions = u8::from(self.spec.positions == PositionSet::Ood);
        s.red_on_left = u8::from(self.spec.red_on_left);
        s.occluder_active = u8::from(self.occluder_active);
        s.seed = self.spec.seed;
        s.t_ns = (self.time_s() * 1e9).round() as u64;
        s.steps = self.steps;
        s.nq = map.nq as u32;
        s.qpos[..map.nq].copy_from_slice(d.qpos());
        s.qpos[map.nq..].fill(0.0);
        let n = map.qpos_adr.len();
        s.njoints = n as u32;
        for j in 0..n {
            s.joint_q_rad[j] = d.qpos()[map.qpos_adr[j]];
            s.joint_dq_rad_s[j] = d.qvel()[map.dof_adr[j]];
            s.joint_tau_nm[j] = self.tau_nm[j];
        }
        s.base = Pose {
            pos_m: d.xpos()[map.pelvis_body],
            quat_wxyz: d.xquat()[map.pelvis_body],
        };
        s.bottle = self.bottle_pose();
        let v = map.bottle_dof_adr;
        s.bottle_vel_m_s = [d.qvel()[v], d.qvel()[v + 1], d.qvel()[v + 2]];
        for (k, &m) in map.mocap_id.iter().enumerate() {
            s.mocap[k] = Pose {
                pos_m: d.mocap_pos()[m],
                quat_wxyz: d.mocap_quat()[m],
            };
        }
        for h in 0..2 {
            s.grasp_site_m[h] = d.site_xpos()[map.grasp_site_id[h]];
            s.hand_q_rad[h] = d.qpos()[map.qpos_adr[map.hand_joints[h]]];
        }
        s.cameras = self.camera_poses();
        s.bottle_contacts = self.bottle_contacts();
        s.table_material = self.spec.look.table_material;
        s.light_diffuse = self.spec.look.light_diffuse;
    }

    fn bottle_contacts(&self) -> u32 {
        let mut bits = 0;
        for c in self.data.contact() {
            let (a, b) = (c.geom1 as usize, c.geom2 as usize);
            let class = |g: usize| {
                self.map
                    .geom_class
                    .get(g)
                    .copied()
                    .unwrap_or(GeomClass::Other)
            };
            let other = match (class(a), class(b)) {
                (GeomClass::Bottle, o) | (o, GeomClass::Bottle) => o,
                _ => continue,
            };
            // Only contacts that touch (not those merely inside the margin).
            if c.dist > 0.001 {
                continue;
            }
            bits |= match other {
                GeomClass::LeftGripper => contact::LEFT_GRIPPER,
                GeomClass::RightGripper => contact::RIGHT_GRIPPER,
                GeomClass::Table => contact::TABLE,
                GeomClass::BasketRed => contact::BASKET_RED,
                GeomClass::BasketBlue => contact::BASKET_BLUE,
                GeomClass::Floor => contact::FLOOR,
                GeomClass::Robot => contact::ROBOT,
                GeomClass::Bottle | GeomClass::Other => 0,
            };
        }
        bits
    }
}

/// Sets the episode's light colour and table material on a model (the world's and each
/// renderer's own copy).
pub(crate) fn apply_look(
    model: &mut MjModel,
    map: &ModelMap,
    light_diffuse: [f32; 3],
    table_material: u32,
) {
    if let Some(light) = model.light_diffuse_mut().first_mut() {
        *light = light_diffuse;
    }
    let k = (table_material as usize).min(map.table_material_id.len() - 1);
    let mat = map.table_material_id[k] as i32;
    // SAFETY: `mat` is the id of a material of this model (checked in ModelMap::check), so the
    // renderer's unchecked index into the material arrays stays in bounds.
    unsafe {
        model.geom_matid_mut()[map.table_top_geom] = mat;
    }
}
