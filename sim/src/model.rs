//! Loading the MJCF and checking the compiled model against the config: where every configured
//! joint, the bottle, the mocap bodies, the cameras and the grasp sites live in MuJoCo's arrays.

use eatr_rt_config::Config;
use mujoco_rs::prelude::*;

use crate::camera::Intrinsics;
use crate::mjcf::{
    self, fovy_deg, MjcfOptions, BOTTLE_BODY, BOTTLE_JOINT, CAMERA_LEFT, CAMERA_RIGHT,
    GRASP_SITE_LEFT, GRASP_SITE_RIGHT, MOCAP_BODIES, TABLE_MATERIALS,
};
use crate::state::MAX_QPOS;
use crate::SimError;

/// What a geom is, for the bottle's contacts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GeomClass {
    Bottle,
    LeftGripper,
    RightGripper,
    Table,
    BasketRed,
    BasketBlue,
    Floor,
    Robot,
    Other,
}

/// Indices into a compiled model, checked against the config.
#[derive(Debug, Clone)]
pub struct ModelMap {
    /// Per configured joint (config order): MuJoCo joint id, qpos and dof address.
    pub joint_id: Vec<usize>,
    pub qpos_adr: Vec<usize>,
    pub dof_adr: Vec<usize>,
    /// Per configured joint: its position limits and effort, rad and N·m.
    pub range_rad: Vec<[f64; 2]>,
    pub effort_nm: Vec<f64>,
    /// The gripper jaws' qpos addresses per hand (left, right), each `[a, b]`.
    pub jaw_qpos_adr: [[usize; 2]; 2],
    pub bottle_body: usize,
    pub bottle_qpos_adr: usize,
    pub bottle_dof_adr: usize,
    pub pelvis_body: usize,
    /// Mocap ids in `MOCAP_BODIES` order.
    pub mocap_id: [usize; MOCAP_BODIES.len()],
    pub camera_id: [usize; 2],
    pub grasp_site_id: [usize; 2],
    pub table_top_geom: usize,
    pub table_material_id: [usize; TABLE_MATERIALS],
    pub geom_class: Vec<GeomClass>,
    /// Indices (config order) of head_yaw, head_pitch, waist_yaw, waist_pitch.
    pub gait_joints: [usize; 4],
    /// Indices (config order) of left_hand and right_hand.
    pub hand_joints: [usize; 2],
    pub nq: usize,
    pub nv: usize,
}

fn missing(source: &str, what: &str) -> SimError {
    SimError::ModelMismatch {
        source_name: source.into(),
        message: format!("it has no {what}"),
    }
}

fn config_index(config: &Config, name: &str) -> Result<usize, SimError> {
    config
        .robot
        .joints
        .iter()
        .position(|j| j.name == name)
        .ok_or_else(|| SimError::Config {
            field: "robot.joints".into(),
            message: format!("no joint named {name:?}"),
        })
}

/// Compiles MJCF text; MuJoCo's parser message names the element and the line.
pub fn compile(text: &str, source_name: &str) -> Result<MjModel, SimError> {
    MjModel::from_xml_string(text).map_err(|e| SimError::Mjcf {
        source_name: source_name.into(),
        message: match e {
            MjModelError::LoadFailed(m) => m,
            other => other.to_string(),
        },
    })
}

/// The generated task world for `config`.
pub fn load(config: &Config, options: MjcfOptions) -> Result<(MjModel, ModelMap), SimError> {
    let text = mjcf::scene_mjcf(config, options)?;
    let source = "generated task world (eatr_sim::mjcf)";
    let model = compile(&text, source)?;
    let map = ModelMap::check(&model, config, source)?;
    Ok((model, map))
}

/// A task world from an MJCF file (e.g. an edited copy of `eatrctl sim mjcf`), checked against
/// the config.
pub fn load_file(path: &std::path::Path, config: &Config) -> Result<(MjModel, ModelMap), SimError> {
    let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let source = path.display().to_string();
    let model = compile(&text, &source)?;
    let map = ModelMap::check(&model, config, &source)?;
    Ok((model, map))
}

impl ModelMap {
    /// Checks `model` against `config` (joint names, order, limits, effort; cameras; the
    /// scene's bodies) and returns where everything is.
    pub fn check(model: &MjModel, config: &Config, source: &str) -> Result<Self, SimError> {
        let c = Checker {
            model,
            config,
            source,
        };
        let joints = c.actuated_joints()?;
        let jaw_qpos_adr = c.jaw_qpos_adr()?;
        let bottle_body = c.id(MjtObjBase::mjOBJ_BODY, BOTTLE_BODY, "body")?;
        let bottle_joint = c.bottle_joint()?;
        let mocap_id = c.mocap_ids()?;
        let camera_id = c.cameras()?;
        let grasp_site_id = [
            c.id(MjtObjBase::mjOBJ_SITE, GRASP_SITE_LEFT, "site")?,
            c.id(MjtObjBase::mjOBJ_SITE, GRASP_SITE_RIGHT, "site")?,
        ];
        c.id(MjtObjBase::mjOBJ_SITE, mjcf::IMU_SITE, "site")?;
        let table_top_geom = c.id(MjtObjBase::mjOBJ_GEOM, "table_top", "geom")?;
        let mut table_material_id = [0; TABLE_MATERIALS];
        for (k, m) in table_material_id.iter_mut().enumerate() {
            *m = c.id(MjtObjBase::mjOBJ_MATERIAL, &format!("table{k}"), "material")?;
        }
        let pelvis_body = c.id(MjtObjBase::mjOBJ_BODY, "pelvis", "body")?;
        let geom_class = geom_classes(model, pelvis_body);
        let nq = model.ffi().nq as usize;
        if nq > MAX_QPOS {
            return Err(c.mismatch(format!("{nq} qpos, more than SimState holds ({MAX_QPOS})")));
        }
        let qposadr = model.jnt_qposadr();
        let dofadr = model.jnt_dofadr();
        Ok(ModelMap {
            joint_id: joints.joint_id,
            qpos_adr: joints.qpos_adr,
            dof_adr: joints.dof_adr,
            range_rad: joints.range_rad,
            effort_nm: joints.effort_nm,
            jaw_qpos_adr,
            bottle_body,
            bottle_qpos_adr: qposadr[bottle_joint] as usize,
            bottle_dof_adr: dofadr[bottle_joint] as usize,
            pelvis_body,
            mocap_id,
            camera_id,
            grasp_site_id,
            table_top_geom,
            table_material_id,
            geom_class,
            gait_joints: [
                config_index(config, "head_yaw")?,
                config_index(config, "head_pitch")?,
                config_index(config, "waist_yaw")?,
                config_index(config, "waist_pitch")?,
            ],
            hand_joints: [
                config_index(config, "left_hand")?,
                config_index(config, "right_hand")?,
            ],
            nq,
            nv: model.ffi().nv as usize,
        })
    }
}

/// Where the configured joints are, per configured joint (config order).
struct ActuatedJoints {
    joint_id: Vec<usize>,
    qpos_adr: Vec<usize>,
    dof_adr: Vec<usize>,
    range_rad: Vec<[f64; 2]>,
    effort_nm: Vec<f64>,
}

/// One model checked against one config; errors name `source`.
struct Checker<'a> {
    model: &'a MjModel,
    config: &'a Config,
    source: &'a str,
}

impl Checker<'_> {
    fn mismatch(&self, message: String) -> SimError {
        SimError::ModelMismatch {
            source_name: self.source.into(),
            message,
        }
    }

    fn id(&self, kind: MjtObjBase, name: &str, what: &str) -> Result<usize, SimError> {
        self.model
            .name_to_id(kind, name)
            .ok_or_else(|| missing(self.source, &format!("{what} {name:?}")))
    }

    /// Actuator `i` drives config joint `i`, a limited hinge with the configured range, at
    /// the configured effort.
    fn actuated_joints(&self) -> Result<ActuatedJoints, SimError> {
        let (model, config) = (self.model, self.config);
        let nu = model.ffi().nu as usize;
        if nu != config.robot.joints.len() {
            return Err(self.mismatch(format!(
                "{nu} actuators for {} configured joints",
                config.robot.joints.len()
            )));
        }
        let trn = model.actuator_trnid();
        let ctrlrange = model.actuator_ctrlrange();
        let jnt_range = model.jnt_range();
        let qposadr = model.jnt_qposadr();
        let dofadr = model.jnt_dofadr();
        let (mut joint_id, mut qpos_adr, mut dof_adr, mut range_rad, mut effort_nm) =
            (vec![], vec![], vec![], vec![], vec![]);
        for (i, j) in config.robot.joints.iter().enumerate() {
            let jid = self.id(MjtObjBase::mjOBJ_JOINT, &j.name, "joint")?;
            // Actuator i must drive config joint i: that is the order every sample uses.
            let driven = trn[i][0] as usize;
            let driven_name = model
                .id_to_name(MjtObjBase::mjOBJ_JOINT, driven)
                .unwrap_or("?");
            if driven != jid {
                return Err(self.mismatch(format!(
                    "actuator {i} drives joint {driven_name:?}, but config joint {i} is {:?} (actuators must follow robot.joints order)",
                    j.name
                )));
            }
            if model.jnt_type()[jid] != MjtJoint::mjJNT_HINGE {
                return Err(self.mismatch(format!("joint {:?} is not a hinge", j.name)));
            }
            let [lo, hi] = jnt_range[jid];
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * (1.0 + b.abs());
            if !model.jnt_limited()[jid] {
                return Err(self.mismatch(format!("joint {:?} has no range (limits)", j.name)));
            }
            if !(close(lo, j.limits.pos_min_rad) && close(hi, j.limits.pos_max_rad)) {
                return Err(self.mismatch(format!(
                    "joint {:?} range is [{lo}, {hi}] rad, the config says [{}, {}]",
                    j.name, j.limits.pos_min_rad, j.limits.pos_max_rad
                )));
            }
            let [clo, chi] = ctrlrange[i];
            if !(close(clo, -j.limits.effort_nm) && close(chi, j.limits.effort_nm)) {
                return Err(self.mismatch(format!(
                    "actuator {:?} torque range is [{clo}, {chi}] N·m, the config's effort is {}",
                    j.name, j.limits.effort_nm
                )));
            }
            joint_id.push(jid);
            qpos_adr.push(qposadr[jid] as usize);
            dof_adr.push(dofadr[jid] as usize);
            range_rad.push([lo, hi]);
            effort_nm.push(j.limits.effort_nm);
        }
        Ok(ActuatedJoints {
            joint_id,
            qpos_adr,
            dof_adr,
            range_rad,
            effort_nm,
        })
    }

    /// The gripper jaws' qpos addresses, `[[left a, left b], [right a, right b]]`.
    fn jaw_qpos_adr(&self) -> Result<[[usize; 2]; 2], SimError> {
        let qposadr = self.model.jnt_qposadr();
        let jaw = |side: &str, j: &str| -> Result<usize, SimError> {
            let jid = self.id(
                MjtObjBase::mjOBJ_JOINT,
                &format!("{side}_hand_jaw_{j}"),
                "gripper jaw",
            )?;
            Ok(qposadr[jid] as usize)
        };
        Ok([
            [jaw("left", "a")?, jaw("left", "b")?],
            [jaw("right", "a")?, jaw("right", "b")?],
        ])
    }

    /// The bottle's joint: a free joint.
    fn bottle_joint(&self) -> Result<usize, SimError> {
        let bottle_joint = self.id(MjtObjBase::mjOBJ_JOINT, BOTTLE_JOINT, "joint")?;
        if self.model.jnt_type()[bottle_joint] != MjtJoint::mjJNT_FREE {
            return Err(self.mismatch(format!("{BOTTLE_JOINT:?} is not a free joint")));
        }
        Ok(bottle_joint)
    }

    /// The mocap ids of `MOCAP_BODIES`, each a mocap body.
    fn mocap_ids(&self) -> Result<[usize; MOCAP_BODIES.len()], SimError> {
        let mut mocap_id = [0; MOCAP_BODIES.len()];
        for (k, name) in MOCAP_BODIES.iter().enumerate() {
            let b = self.id(MjtObjBase::mjOBJ_BODY, name, "body")?;
            let m = self.model.body_mocapid()[b];
            if m < 0 {
                return Err(self.mismatch(format!("body {name:?} is not a mocap body")));
            }
            mocap_id[k] = m as usize;
        }
        Ok(mocap_id)
    }

    /// The two cameras: the configured field of view, the baseline apart, on one body, and an
    /// offscreen buffer that holds the views.
    fn cameras(&self) -> Result<[usize; 2], SimError> {
        let model = self.model;
        let cam = &self.config.camera;
        let camera_id = [
            self.id(MjtObjBase::mjOBJ_CAMERA, CAMERA_LEFT, "camera")?,
            self.id(MjtObjBase::mjOBJ_CAMERA, CAMERA_RIGHT, "camera")?,
        ];
        let want_fovy = fovy_deg(cam.hfov_deg, cam.width_px, cam.height_px);
        for (k, &c) in camera_id.iter().enumerate() {
            let fovy = model.cam_fovy()[c];
            if (fovy - want_fovy).abs() > 1e-6 {
                return Err(self.mismatch(format!(
                    "camera {:?} has fovy {fovy} deg, camera.hfov_deg {} at {}x{} needs {want_fovy}",
                    [CAMERA_LEFT, CAMERA_RIGHT][k],
                    cam.hfov_deg,
                    cam.width_px,
                    cam.height_px
                )));
            }
        }
        let cam_pos = model.cam_pos();
        let baseline = {
            let (a, b) = (cam_pos[camera_id[0]], cam_pos[camera_id[1]]);
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        };
        if (baseline - cam.baseline_m).abs() > 1e-9 {
            return Err(self.mismatch(format!(
                "the cameras are {baseline} m apart, camera.baseline_m is {}",
                cam.baseline_m
            )));
        }
        if model.cam_bodyid()[camera_id[0]] != model.cam_bodyid()[camera_id[1]] {
            return Err(self.mismatch("the two cameras are not on one body (the head)".into()));
        }
        let global = &model.vis().global;
        if (global.offwidth as u32) < cam.width_px || (global.offheight as u32) < cam.height_px {
            return Err(self.mismatch(format!(
                "<visual><global offwidth/offheight> {}x{} is smaller than the views {}x{}",
                global.offwidth, global.offheight, cam.width_px, cam.height_px
            )));
        }
        Ok(camera_id)
    }
}

/// Each geom's class, for the bottle's contacts.
fn geom_classes(model: &MjModel, pelvis_body: usize) -> Vec<GeomClass> {
    let nbody = model.ffi().nbody as usize;
    // Body class by name, then each geom by its body (and the robot by its root).
    let body_class: Vec<GeomClass> = (0..nbody)
        .map(|b| {
            let name = model.id_to_name(MjtObjBase::mjOBJ_BODY, b).unwrap_or("");
            let root = model.body_rootid()[b] as usize;
            match name {
                BOTTLE_BODY => GeomClass::Bottle,
                "table" => GeomClass::Table,
                "basket_red" => GeomClass::BasketRed,
                "basket_blue" => GeomClass::BasketBlue,
                n if n.starts_with("left_jaw") || n == "left_wrist" => GeomClass::LeftGripper,
                n if n.starts_with("right_jaw") || n == "right_wrist" => GeomClass::RightGripper,
                _ if root == pelvis_body => GeomClass::Robot,
                _ => GeomClass::Other,
            }
        })
        .collect();
    let floor = model.name_to_id(MjtObjBase::mjOBJ_GEOM, "floor");
    (0..model.ffi().ngeom as usize)
        .map(|g| {
            if Some(g) == floor {
                GeomClass::Floor
            } else {
                body_class[model.geom_bodyid()[g] as usize]
            }
        })
        .collect()
}

/// The views' intrinsics.
pub fn intrinsics(config: &Config) -> Intrinsics {
    Intrinsics::from_config(&config.camera)
}
