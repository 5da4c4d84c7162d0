//! The humanoid and the task scene as MJCF, written from primitives.
//!
//! The kinematic tree (link lengths, masses, joint axes) is fixed here; what the robot
//! description owns comes from [`Config`]: joint names, position limits (`range`), effort
//! limits (`actuatorfrcrange` and the motor's `ctrlrange`), the stereo rig (`camera.baseline_m`,
//! `hfov_deg`, `width_px` x `height_px`). The generated text is plain MJCF that MuJoCo compiles
//! (`eatrctl sim mjcf` prints it); [`crate::validate`] checks a compiled model against the config.
//!
//! Frames: world x forward (away from the robot, toward the table), y left, z up. Every joint's
//! axis is explicit below. Sign conventions (right-hand rule about the axis): hip/knee/ankle
//! pitch about +y (positive swings the foot back; the home crouch is -0.3/+0.6/-0.3), hip/ankle
//! roll about +x (positive moves the foot to the robot's left), yaw about +z, shoulder pitch
//! about +y (negative raises the arm forward), shoulder roll about +x (positive to the left),
//! elbow about -y (positive flexes the forearm forward), waist pitch and head pitch about +y
//! (positive leans forward / looks down).
//!
//! MuJoCo orders joints by the body tree (legs, waist, arms, head); the config orders them
//! legs, arms, hands, head, waist. The `<actuator>` list is in config order, so actuator `i`
//! drives config joint `i`: that is the mapping every eatr sample uses.
//!
//! Each hand (`left_hand`, `right_hand`) is a 1-DoF parallel gripper: the configured hinge is a
//! pinion that drives two jaws on slide joints (`<side>_hand_jaw_a`, `_jaw_b`) through
//! joint-coupling equality constraints, `jaw = PINION_RADIUS_M * q_hand`, so `q_hand = 0` is
//! open and the limit closes it. The bottle is held by friction on the pads alone.

use eatr_rt_config::{CameraConfig, Config, JointConfig};

use crate::SimError;

/// Physics step, s (1 kHz: contacts of a friction grasp stay stable, and the MIT law is
/// recomputed every step).
pub const TIMESTEP_S: f64 = 0.001;

/// Height of the pelvis frame above the floor on its fixed mount, m.
pub const PELVIS_HEIGHT_M: f64 = 0.95;
/// Waist joints above the pelvis frame, m.
pub const WAIST_HEIGHT_M: f64 = 0.08;
/// Shoulder joints relative to the torso (waist_pitch) frame, m.
pub const SHOULDER_OFFSET_M: [f64; 3] = [0.0, 0.19, 0.36];
pub const UPPER_ARM_M: f64 = 0.28;
pub const FOREARM_M: f64 = 0.27;
/// Wrist yaw joint to the grasp point between the finger pads, m.
pub const GRASP_OFFSET_M: f64 = 0.11;
/// Neck (head_yaw) relative to the torso frame, m.
pub const NECK_OFFSET_M: [f64; 3] = [0.0, 0.0, 0.44];
/// Optical centres relative to the head_pitch frame (midpoint of the two), m.
pub const CAMERA_MOUNT_M: [f64; 3] = [0.11, 0.0, 0.08];
/// The rig is tilted down on the head by this much (looks at the table at home), rad.
pub const CAMERA_TILT_RAD: f64 = 0.6;
/// Pinion radius of the grippers: jaw travel per rad of `*_hand`, m.
pub const PINION_RADIUS_M: f64 = 0.045;
/// Gap between the pads when the gripper is open (`q_hand = 0`), m.
pub const GRIPPER_OPEN_GAP_M: f64 = 0.12;

/// Scene geometry (the table, the bottle and the baskets).
pub const TABLE_TOP_Z_M: f64 = 0.80;
pub const TABLE_CENTER_X_M: f64 = 0.55;
pub const TABLE_HALF_SIZE_M: [f64; 2] = [0.30, 0.60];
pub const BOTTLE_RADIUS_M: f64 = 0.033;
pub const BOTTLE_HEIGHT_M: f64 = 0.20;
pub const BOTTLE_MASS_KG: f64 = 0.3;
/// Inner half-size of a basket's floor, m.
pub const BASKET_INNER_HALF_M: f64 = 0.085;
pub const BASKET_WALL_HEIGHT_M: f64 = 0.07;
pub const BASKET_WALL_THICKNESS_M: f64 = 0.01;
/// Number of table materials (textures) an episode picks from.
pub const TABLE_MATERIALS: usize = 4;

/// The mocap bodies, in `SimState::mocap` order.
pub const MOCAP_BODIES: [&str; 5] = ["table", "basket_red", "basket_blue", "occluder", "lamp"];
pub const MOCAP_TABLE: usize = 0;
pub const MOCAP_BASKET_RED: usize = 1;
pub const MOCAP_BASKET_BLUE: usize = 2;
pub const MOCAP_OCCLUDER: usize = 3;
pub const MOCAP_LAMP: usize = 4;

/// Camera names in the MJCF: the primary (left) and auxiliary (right) view.
pub const CAMERA_LEFT: &str = "head_left";
pub const CAMERA_RIGHT: &str = "head_right";
/// Grasp sites between the pads of each gripper.
pub const GRASP_SITE_LEFT: &str = "left_grasp";
pub const GRASP_SITE_RIGHT: &str = "right_grasp";
pub const IMU_SITE: &str = "imu";
pub const BOTTLE_BODY: &str = "bottle";
pub const BOTTLE_JOINT: &str = "bottle_free";
pub const BASE_JOINT: &str = "base";
/// Geom group of the bottle's geoms (ray casts select it alone; groups 0-2 are drawn).
pub const BOTTLE_GEOM_GROUP: usize = 2;

/// The 33 joints the MJCF humanoid has, by name (the config must have exactly these).
pub const HUMANOID_JOINTS: [&str; 33] = [
    "left_hip_pitch",
    "left_hip_roll",
    "left_hip_yaw",
    "left_knee",
    "left_ankle_pitch",
    "left_ankle_roll",
    "right_hip_pitch",
    "right_hip_roll",
    "right_hip_yaw",
    "right_knee",
    "right_ankle_pitch",
    "right_ankle_roll",
    "left_shoulder_pitch",
    "left_shoulder_roll",
    "left_shoulder_yaw",
    "left_elbow",
    "left_wrist_roll",
    "left_wrist_pitch",
    "left_wrist_yaw",
    "right_shoulder_pitch",
    "right_shoulder_roll",
    "right_shoulder_yaw",
    "right_elbow",
    "right_wrist_roll",
    "right_wrist_pitch",
    "right_wrist_yaw",
    "left_hand",
    "right_hand",
    "head_yaw",
    "head_pitch",
    "waist_yaw",
    "waist_roll",
    "waist_pitch",
];

/// How the pelvis is held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BaseMount {
    /// Welded to a stand (the task is manipulation): the legs hold their home pose under the
    /// same PD commands as every other joint.
    #[default]
    Fixed,
    /// A free joint (`base`, 7 qpos in front of the rest) for later whole-body work.
    Free,
}

/// What the MJCF is generated for.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MjcfOptions {
    pub base: BaseMount,
}

/// Vertical field of view, in degrees, of a pinhole camera with horizontal field of view
/// `hfov_deg` and the given aspect.
pub fn fovy_deg(hfov_deg: f64, width_px: u32, height_px: u32) -> f64 {
    let half = (hfov_deg.to_radians() / 2.0).tan() * f64::from(height_px) / f64::from(width_px);
    2.0 * half.atan().to_degrees()
}

fn joint_of<'c>(config: &'c Config, name: &str) -> Result<&'c JointConfig, SimError> {
    config
        .robot
        .joints
        .iter()
        .find(|j| j.name == name)
        .ok_or_else(|| SimError::Config {
            field: "robot.joints".into(),
            message: format!(
                "the MuJoCo humanoid needs a joint named {name:?}, the config has none"
            ),
        })
}

/// Checks that the config's joints are exactly the humanoid's (any order).
pub fn check_joint_set(config: &Config) -> Result<(), SimError> {
    for name in HUMANOID_JOINTS {
        joint_of(config, name)?;
    }
    for (i, j) in config.robot.joints.iter().enumerate() {
        if !HUMANOID_JOINTS.contains(&j.name.as_str()) {
            return Err(SimError::Config {
                field: format!("robot.joints[{i}].name"),
                message: format!(
                    "{:?} is not a joint of the MuJoCo humanoid (it has: {})",
                    j.name,
                    HUMANOID_JOINTS.join(", ")
                ),
            });
        }
    }
    if config.camera.width_px == 0 || config.camera.height_px == 0 {
        return Err(SimError::Config {
            field: "camera.width_px".into(),
            message: "the views need a non-zero size".into(),
        });
    }
    if !(config.camera.hfov_deg > 1.0 && config.camera.hfov_deg < 170.0) {
        return Err(SimError::Config {
            field: "camera.hfov_deg".into(),
            message: format!("must lie in (1, 170), got {}", config.camera.hfov_deg),
        });
    }
    if !(config.camera.baseline_m > 0.0 && config.camera.baseline_m < 0.17) {
        return Err(SimError::Config {
            field: "camera.baseline_m".into(),
            message: format!(
                "must lie in (0, 0.17) m to fit on the head, got {}",
                config.camera.baseline_m
            ),
        });
    }
    Ok(())
}

/// Writes XML with indentation.
struct Xml {
    out: String,
    depth: usize,
}

impl Xml {
    fn line(&mut self, text: &str) {
        for _ in 0..self.depth {
            self.out.push_str("  ");
        }
        self.out.push_str(text);
        self.out.push('\n');
    }
    fn open(&mut self, text: &str) {
        self.line(text);
        self.depth += 1;
    }
    fn close(&mut self, tag: &str) {
        self.depth -= 1;
        self.line(&format!("</{tag}>"));
    }
}

fn v3(v: [f64; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

/// One hinge joint from the config (`range` and `actuatorfrcrange` from its limits).
fn hinge(
    x: &mut Xml,
    config: &Config,
    name: &str,
    axis: [f64; 3],
    class: &str,
) -> Result<(), SimError> {
    let j = joint_of(config, name)?;
    x.line(&format!(
        r#"<joint name="{name}" class="{class}" axis="{}" range="{} {}" actuatorfrcrange="{} {}"/>"#,
        v3(axis),
        j.limits.pos_min_rad,
        j.limits.pos_max_rad,
        -j.limits.effort_nm,
        j.limits.effort_nm
    ));
    Ok(())
}

/// A capsule link from `from` to `to` (body frame) of `mass_kg`.
fn link(x: &mut Xml, from: [f64; 3], to: [f64; 3], radius_m: f64, mass_kg: f64) {
    x.line(&format!(
        r#"<geom type="capsule" fromto="{} {}" size="{radius_m}" mass="{mass_kg}" material="robot"/>"#,
        v3(from),
        v3(to)
    ));
}

fn leg(x: &mut Xml, config: &Config, side: &str, y: f64) -> Result<(), SimError> {
    x.open(&format!(r#"<body name="{side}_thigh" pos="0 {y} -0.06">"#));
    hinge(
        x,
        config,
        &format!("{side}_hip_pitch"),
        [0.0, 1.0, 0.0],
        "leg",
    )?;
    hinge(
        x,
        config,
        &format!("{side}_hip_roll"),
        [1.0, 0.0, 0.0],
        "leg",
    )?;
    hinge(
        x,
        config,
        &format!("{side}_hip_yaw"),
        [0.0, 0.0, 1.0],
        "leg",
    )?;
    link(x, [0.0; 3], [0.0, 0.0, -0.40], 0.055, 3.0);
    x.open(r#"<body name="SIDE_shank" pos="0 0 -0.40">"#.replace("SIDE", side).as_str());
    hinge(x, config, &format!("{side}_knee"), [0.0, 1.0, 0.0], "leg")?;
    link(x, [0.0; 3], [0.0, 0.0, -0.40], 0.045, 2.0);
    x.open(r#"<body name="SIDE_foot" pos="0 0 -0.40">"#.replace("SIDE", side).as_str());
    hinge(
        x,
        config,
        &format!("{side}_ankle_pitch"),
        [0.0, 1.0, 0.0],
        "leg",
    )?;
    hinge(
        x,
        config,
        &format!("{side}_ankle_roll"),
        [1.0, 0.0, 0.0],
        "leg",
    )?;
    x.line(r#"<geom type="box" pos="0.04 0 -0.035" size="0.11 0.05 0.02" mass="0.6" material="robot_dark"/>"#);
    x.close("body");
    x.close("body");
    x.close("body");
    Ok(())
}

fn arm(x: &mut Xml, config: &Config, side: &str, sign: f64) -> Result<(), SimError> {
    let [sx, sy, sz] = SHOULDER_OFFSET_M;
    x.open(&format!(
        r#"<body name="{side}_upper_arm" pos="{sx} {} {sz}">"#,
        sign * sy
    ));
    hinge(
        x,
        config,
        &format!("{side}_shoulder_pitch"),
        [0.0, 1.0, 0.0],
        "arm",
    )?;
    hinge(
        x,
        config,
        &format!("{side}_shoulder_roll"),
        [1.0, 0.0, 0.0],
        "arm",
    )?;
    hinge(
        x,
        config,
        &format!("{side}_shoulder_yaw"),
        [0.0, 0.0, 1.0],
        "arm",
    )?;
    x.line(r#"<geom type="sphere" size="0.05" mass="0.3" material="robot_dark"/>"#);
    link(x, [0.0; 3], [0.0, 0.0, -UPPER_ARM_M], 0.04, 1.0);
    x.open(&format!(
        r#"<body name="{side}_forearm" pos="0 0 {}">"#,
        -UPPER_ARM_M
    ));
    hinge(x, config, &format!("{side}_elbow"), [0.0, -1.0, 0.0], "arm")?;
    link(x, [0.0; 3], [0.0, 0.0, -FOREARM_M], 0.035, 0.7);
    x.open(&format!(
        r#"<body name="{side}_wrist" pos="0 0 {}">"#,
        -FOREARM_M
    ));
    hinge(
        x,
        config,
        &format!("{side}_wrist_roll"),
        [0.0, 0.0, 1.0],
        "wrist",
    )?;
    hinge(
        x,
        config,
        &format!("{side}_wrist_pitch"),
        [0.0, 1.0, 0.0],
        "wrist",
    )?;
    hinge(
        x,
        config,
        &format!("{side}_wrist_yaw"),
        [1.0, 0.0, 0.0],
        "wrist",
    )?;
    // The palm: jaws slide along the hand's y axis, fingers point along -z.
    x.line(r#"<geom type="box" pos="0 0 -0.025" size="0.025 0.07 0.025" mass="0.3" material="robot_dark"/>"#);
    x.line(&format!(
        r#"<site name="{side}_grasp" pos="0 0 {}" size="0.008" rgba="0 1 0 0"/>"#,
        -GRASP_OFFSET_M
    ));
    // The pinion the configured hand joint turns (its inertia is the actuator's armature).
    x.open(&format!(r#"<body name="{side}_pinion" pos="0 0 -0.03">"#));
    hinge(x, config, &format!("{side}_hand"), [1.0, 0.0, 0.0], "hand")?;
    x.line(r#"<geom type="cylinder" size="0.012 0.01" euler="0 1.5708 0" mass="0.02" contype="0" conaffinity="0" material="robot"/>"#);
    x.close("body");
    let half_gap = GRIPPER_OPEN_GAP_M / 2.0;
    for (jaw, dir) in [("a", 1.0), ("b", -1.0)] {
        x.open(&format!(
            r#"<body name="{side}_jaw_{jaw}" pos="0 {} -0.05">"#,
            dir * half_gap
        ));
        // Slides inward (toward the other jaw) as the pinion turns.
        x.line(&format!(
            r#"<joint name="{side}_hand_jaw_{jaw}" type="slide" axis="0 {} 0" range="0 {}" class="jaw"/>"#,
            -dir,
            PINION_RADIUS_M * 1.25
        ));
        x.line(&format!(
            r#"<geom type="box" pos="0 {} -0.05" size="0.018 0.008 0.05" mass="0.05" class="pad"/>"#,
            dir * 0.008
        ));
        x.close("body");
    }
    x.close("body");
    x.close("body");
    x.close("body");
    Ok(())
}

/// The complete task world: floor, the humanoid on its mount, the table, the bottle, the two
/// baskets, the occluder and the lamp (mocap bodies placed per episode).
pub fn scene_mjcf(config: &Config, options: MjcfOptions) -> Result<String, SimError> {
    check_joint_set(config)?;
    let mut x = Xml {
        out: String::new(),
        depth: 0,
    };
    x.open(r#"<mujoco model="eatr-humanoid-33dof-task">"#);
    options_and_visual(&mut x, &config.camera);
    defaults(&mut x);
    assets(&mut x);
    x.open("<worldbody>");
    x.line(r#"<geom name="floor" type="plane" size="5 5 0.1" material="floor" class="object"/>"#);
    humanoid(&mut x, config, options)?;
    // The task scene (poses set per episode through the mocap bodies).
    table(&mut x);
    bottle(&mut x);
    baskets(&mut x);
    occluder(&mut x);
    lamp(&mut x);
    x.close("worldbody");
    gripper_couplings(&mut x);
    actuators(&mut x, config);
    imu_sensors(&mut x);
    x.close("mujoco");
    Ok(x.out)
}

/// The compiler and physics options, and the offscreen rendering's quality and buffer size.
fn options_and_visual(x: &mut Xml, cam: &CameraConfig) {
    x.line(r#"<compiler angle="radian" autolimits="true"/>"#);
    x.line(&format!(
        r#"<option timestep="{TIMESTEP_S}" integrator="implicitfast" cone="elliptic" impratio="10"/>"#
    ));
    x.open("<visual>");
    // No multisampling and no shadow map: Mesa's software rasteriser renders a 320x240 view
    // in ~24 ms instead of ~430 ms with MuJoCo's defaults.
    x.line(r#"<quality offsamples="0" shadowsize="0"/>"#);
    x.line(&format!(
        r#"<global offwidth="{}" offheight="{}"/>"#,
        cam.width_px.max(640),
        cam.height_px.max(480)
    ));
    x.line(r#"<map znear="0.01" zfar="20"/>"#);
    x.line(r#"<headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0 0 0"/>"#);
    x.close("visual");
}

/// The default classes: the robot's joints and geoms by part, the finger pads, the objects.
fn defaults(x: &mut Xml) {
    x.open("<default>");
    // Robot geoms collide with the world (table, bottle, baskets) but not with each other.
    x.open(r#"<default class="robot">"#);
    x.line(r#"<geom contype="2" conaffinity="1" condim="3" friction="0.8 0.01 0.001"/>"#);
    // Armature: the actuators' reflected rotor inertia; damping: the gearbox's viscous loss.
    x.open(r#"<default class="leg">"#);
    x.line(r#"<joint armature="0.05" damping="1.0"/>"#);
    x.close("default");
    x.open(r#"<default class="arm">"#);
    x.line(r#"<joint armature="0.04" damping="1.0"/>"#);
    x.close("default");
    x.open(r#"<default class="wrist">"#);
    x.line(r#"<joint armature="0.01" damping="0.3"/>"#);
    x.close("default");
    x.open(r#"<default class="neck">"#);
    x.line(r#"<joint armature="0.01" damping="0.2"/>"#);
    x.close("default");
    x.open(r#"<default class="hand">"#);
    x.line(r#"<joint armature="0.004" damping="0.05"/>"#);
    x.close("default");
    x.open(r#"<default class="jaw">"#);
    x.line(r#"<joint armature="0.01" damping="0.5"/>"#);
    x.close("default");
    // Finger pads: high friction, torsional friction (condim 4), stiff contacts.
    x.open(r#"<default class="pad">"#);
    x.line(r#"<geom condim="4" friction="1.5 0.02 0.001" solref="0.004 1" solimp="0.95 0.99 0.001" material="pad"/>"#);
    x.close("default");
    x.close("default");
    x.open(r#"<default class="object">"#);
    x.line(r#"<geom contype="1" conaffinity="1" condim="4" friction="1.0 0.01 0.001" solref="0.004 1"/>"#);
    x.close("default");
    x.close("default");
}

/// Materials and textures: the floor, the robot, the pads and the table tops.
fn assets(x: &mut Xml) {
    x.open("<asset>");
    x.line(r#"<texture name="floor" type="2d" builtin="checker" rgb1="0.42 0.42 0.40" rgb2="0.30 0.30 0.29" width="256" height="256"/>"#);
    x.line(r#"<material name="floor" texture="floor" texrepeat="8 8"/>"#);
    x.line(r#"<material name="robot" rgba="0.78 0.79 0.82 1"/>"#);
    x.line(r#"<material name="robot_dark" rgba="0.22 0.23 0.26 1"/>"#);
    x.line(r#"<material name="pad" rgba="0.12 0.12 0.12 1"/>"#);
    // Table tops an episode picks from: wood grain, a checker cloth, a gradient, speckled.
    x.line(r#"<texture name="table0" type="2d" builtin="flat" rgb1="0.55 0.38 0.22" mark="random" random="0.08" markrgb="0.45 0.30 0.16" width="256" height="256"/>"#);
    x.line(r#"<texture name="table1" type="2d" builtin="checker" rgb1="0.80 0.78 0.72" rgb2="0.62 0.60 0.55" width="128" height="128"/>"#);
    x.line(r#"<texture name="table2" type="2d" builtin="gradient" rgb1="0.70 0.70 0.68" rgb2="0.45 0.47 0.50" width="256" height="256"/>"#);
    x.line(r#"<texture name="table3" type="2d" builtin="flat" rgb1="0.35 0.40 0.36" mark="random" random="0.2" markrgb="0.55 0.58 0.52" width="256" height="256"/>"#);
    for i in 0..TABLE_MATERIALS {
        x.line(&format!(
            r#"<material name="table{i}" texture="table{i}" texrepeat="3 3"/>"#
        ));
    }
    x.close("asset");
}

/// The humanoid on its mount, from the pelvis up to the head.
fn humanoid(x: &mut Xml, config: &Config, options: MjcfOptions) -> Result<(), SimError> {
    x.open(&format!(
        r#"<body name="pelvis" pos="0 0 {PELVIS_HEIGHT_M}" childclass="robot">"#
    ));
    match options.base {
        BaseMount::Fixed => {
            // The stand the pelvis is bolted to (behind the robot; visual and collision).
            x.line(&format!(
                r#"<geom name="mount" type="cylinder" pos="-0.25 0 {}" size="0.04 {}" material="robot_dark"/>"#,
                -PELVIS_HEIGHT_M / 2.0,
                PELVIS_HEIGHT_M / 2.0
            ));
            x.line(
                r#"<geom type="box" pos="-0.16 0 0" size="0.09 0.03 0.03" material="robot_dark"/>"#,
            );
        }
        BaseMount::Free => x.line(&format!(r#"<freejoint name="{BASE_JOINT}"/>"#)),
    }
    x.line(r#"<geom type="box" size="0.09 0.14 0.06" mass="6" material="robot"/>"#);
    x.line(&format!(
        r#"<site name="{IMU_SITE}" pos="0 0 0" size="0.01"/>"#
    ));
    leg(x, config, "left", 0.09)?;
    leg(x, config, "right", -0.09)?;
    x.open(&format!(
        r#"<body name="waist_yaw_link" pos="0 0 {WAIST_HEIGHT_M}">"#
    ));
    hinge(x, config, "waist_yaw", [0.0, 0.0, 1.0], "leg")?;
    x.line(r#"<geom type="cylinder" size="0.06 0.02" mass="0.8" material="robot_dark"/>"#);
    x.open(r#"<body name="waist_roll_link">"#);
    hinge(x, config, "waist_roll", [1.0, 0.0, 0.0], "leg")?;
    // The roll stage between the two waist joints: a short drum.
    x.line(r#"<geom type="cylinder" euler="1.5708 0 0" size="0.05 0.04" mass="0.5" material="robot_dark"/>"#);
    x.open(r#"<body name="torso">"#);
    hinge(x, config, "waist_pitch", [0.0, 1.0, 0.0], "leg")?;
    x.line(r#"<geom type="box" pos="0 0 0.22" size="0.09 0.15 0.16" mass="8" material="robot"/>"#);
    arm(x, config, "left", 1.0)?;
    arm(x, config, "right", -1.0)?;
    x.open(&format!(
        r#"<body name="neck" pos="{}">"#,
        v3(NECK_OFFSET_M)
    ));
    hinge(x, config, "head_yaw", [0.0, 0.0, 1.0], "neck")?;
    x.line(r#"<geom type="cylinder" pos="0 0 0.02" size="0.03 0.02" mass="0.2" material="robot_dark"/>"#);
    head(x, config)?;
    x.close("body");
    x.close("body");
    x.close("body");
    x.close("body");
    x.close("body");
    Ok(())
}

/// The head on the neck's yaw joint, with the stereo rig.
fn head(x: &mut Xml, config: &Config) -> Result<(), SimError> {
    x.open(r#"<body name="head" pos="0 0 0.05">"#);
    hinge(x, config, "head_pitch", [0.0, 1.0, 0.0], "neck")?;
    x.line(r#"<geom type="sphere" pos="0 0 0.08" size="0.095" mass="1.3" material="robot"/>"#);
    x.line(r#"<geom type="box" pos="0.085 0 0.08" size="0.02 0.07 0.025" mass="0.2" material="robot_dark"/>"#);
    stereo_rig(x, &config.camera);
    x.close("body");
    Ok(())
}

/// The two cameras on the head.
fn stereo_rig(x: &mut Xml, cam: &CameraConfig) {
    // The stereo rig: cameras look along the head's +x (MuJoCo cameras look along their -z,
    // up +y), tilted down by CAMERA_TILT_RAD; left (+y) is the primary view.
    let fovy = fovy_deg(cam.hfov_deg, cam.width_px, cam.height_px);
    let (st, ct) = CAMERA_TILT_RAD.sin_cos();
    // Camera x axis = -y_head (image right); y axis = up tilted forward by the tilt.
    let xyaxes = format!("0 -1 0 {} 0 {}", st, ct);
    for (name, y) in [
        (CAMERA_LEFT, cam.baseline_m / 2.0),
        (CAMERA_RIGHT, -cam.baseline_m / 2.0),
    ] {
        x.line(&format!(
            r#"<camera name="{name}" pos="{} {y} {}" xyaxes="{xyaxes}" fovy="{fovy}" resolution="{} {}"/>"#,
            CAMERA_MOUNT_M[0],
            CAMERA_MOUNT_M[2],
            cam.width_px,
            cam.height_px
        ));
    }
}

/// The table: its top and four legs.
fn table(x: &mut Xml) {
    let [thx, thy] = TABLE_HALF_SIZE_M;
    x.open(&format!(
        r#"<body name="table" mocap="true" pos="{TABLE_CENTER_X_M} 0 {TABLE_TOP_Z_M}" childclass="object">"#
    ));
    x.line(&format!(
        r#"<geom name="table_top" type="box" pos="0 0 -0.02" size="{thx} {thy} 0.02" material="table0"/>"#
    ));
    let leg_h = (TABLE_TOP_Z_M - 0.04) / 2.0;
    for (lx, ly) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        x.line(&format!(
            r#"<geom type="box" pos="{} {} {}" size="0.025 0.025 {leg_h}" rgba="0.25 0.2 0.15 1"/>"#,
            lx * (thx - 0.04),
            ly * (thy - 0.04),
            -0.04 - leg_h
        ));
    }
    x.close("body");
}

/// The bottle on its free joint (placed per episode).
fn bottle(x: &mut Xml) {
    x.open(&format!(
        r#"<body name="{BOTTLE_BODY}" pos="{} 0 {}" childclass="object">"#,
        TABLE_CENTER_X_M - 0.1,
        TABLE_TOP_Z_M + BOTTLE_HEIGHT_M / 2.0
    ));
    x.line(&format!(r#"<freejoint name="{BOTTLE_JOINT}"/>"#));
    x.line(&format!(
        r#"<geom name="bottle_body" type="cylinder" size="{BOTTLE_RADIUS_M} {}" mass="{BOTTLE_MASS_KG}" rgba="0.15 0.65 0.35 1" group="{BOTTLE_GEOM_GROUP}"/>"#,
        BOTTLE_HEIGHT_M / 2.0
    ));
    // Cap: visual only, so the grasp is on the cylinder.
    x.line(&format!(
        r#"<geom name="bottle_cap" type="cylinder" pos="0 0 {}" size="0.014 0.012" contype="0" conaffinity="0" mass="0.001" rgba="0.9 0.9 0.92 1" group="{BOTTLE_GEOM_GROUP}"/>"#,
        BOTTLE_HEIGHT_M / 2.0 + 0.012
    ));
    x.close("body");
}

/// The red and the blue basket: a floor and four walls each.
fn baskets(x: &mut Xml) {
    for (name, rgba) in [
        ("basket_red", "0.85 0.12 0.10 1"),
        ("basket_blue", "0.12 0.25 0.85 1"),
    ] {
        x.open(&format!(
            r#"<body name="{name}" mocap="true" pos="0.45 0 {TABLE_TOP_Z_M}" childclass="object">"#
        ));
        let t = BASKET_WALL_THICKNESS_M;
        let h = BASKET_WALL_HEIGHT_M;
        let a = BASKET_INNER_HALF_M;
        x.line(&format!(
            r#"<geom type="box" pos="0 0 {}" size="{} {} {}" rgba="{rgba}"/>"#,
            t / 2.0,
            a + t,
            a + t,
            t / 2.0
        ));
        for (px, py, sx, sy) in [
            (a + t / 2.0, 0.0, t / 2.0, a + t),
            (-(a + t / 2.0), 0.0, t / 2.0, a + t),
            (0.0, a + t / 2.0, a + t, t / 2.0),
            (0.0, -(a + t / 2.0), a + t, t / 2.0),
        ] {
            x.line(&format!(
                r#"<geom type="box" pos="{px} {py} {}" size="{sx} {sy} {}" rgba="{rgba}"/>"#,
                h / 2.0,
                h / 2.0
            ));
        }
        x.close("body");
    }
}

/// The occluder: a hand-sized plate, visual only (the arm passes through it), parked under
/// the floor when the episode has no occlusion.
fn occluder(x: &mut Xml) {
    x.open(r#"<body name="occluder" mocap="true" pos="0 0 -5">"#);
    x.line(r#"<geom name="occluder" type="box" size="0.004 0.045 0.06" contype="0" conaffinity="0" rgba="0.86 0.66 0.55 1"/>"#);
    x.close("body");
}

/// The key light, on a mocap body so an episode can move it.
fn lamp(x: &mut Xml) {
    x.open(r#"<body name="lamp" mocap="true" pos="0.3 0.4 2.6">"#);
    x.line(r#"<light name="key" pos="0 0 0" dir="0.1 -0.15 -1" diffuse="0.7 0.7 0.7" specular="0.1 0.1 0.1" castshadow="false"/>"#);
    x.close("body");
}

/// Jaws follow the pinion: jaw = PINION_RADIUS_M * q_hand (stiff coupling).
fn gripper_couplings(x: &mut Xml) {
    x.open("<equality>");
    for side in ["left", "right"] {
        for jaw in ["a", "b"] {
            x.line(&format!(
                r#"<joint joint1="{side}_hand_jaw_{jaw}" joint2="{side}_hand" polycoef="0 {PINION_RADIUS_M} 0 0 0" solref="0.003 1"/>"#
            ));
        }
    }
    x.close("equality");
}

/// One motor per configured joint, in config order: actuator i drives config joint i with
/// the MIT-mode torque, limited to the joint's effort.
fn actuators(x: &mut Xml, config: &Config) {
    x.open("<actuator>");
    for j in &config.robot.joints {
        x.line(&format!(
            r#"<motor name="{0}" joint="{0}" gear="1" ctrlrange="{1} {2}"/>"#,
            j.name, -j.limits.effort_nm, j.limits.effort_nm
        ));
    }
    x.close("actuator");
}

/// The IMU's orientation, angular velocity and acceleration.
fn imu_sensors(x: &mut Xml) {
    x.open("<sensor>");
    x.line(&format!(
        r#"<framequat name="imu_quat" objtype="site" objname="{IMU_SITE}"/>"#
    ));
    x.line(&format!(r#"<gyro name="imu_gyro" site="{IMU_SITE}"/>"#));
    x.line(&format!(
        r#"<accelerometer name="imu_accel" site="{IMU_SITE}"/>"#
    ));
    x.close("sensor");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fovy_of_the_default_rig() {
        // 90 deg horizontal at 4:3: tan(half vertical) = 0.75.
        let f = fovy_deg(90.0, 320, 240);
        assert!((f - 2.0 * 0.75f64.atan().to_degrees()).abs() < 1e-12);
    }

    #[test]
    fn the_text_carries_every_configured_limit() {
        let config = Config::load(None).unwrap();
        let text = scene_mjcf(&config, MjcfOptions::default()).unwrap();
        for j in &config.robot.joints {
            let needle = format!(r#"<joint name="{}" "#, j.name);
            let line = text.lines().find(|l| l.contains(&needle)).unwrap();
            assert!(line.contains(&format!(
                r#"range="{} {}""#,
                j.limits.pos_min_rad, j.limits.pos_max_rad
            )));
            assert!(line.contains(&format!(
                r#"actuatorfrcrange="{} {}""#,
                -j.limits.effort_nm, j.limits.effort_nm
            )));
        }
        assert!(text.contains(r#"offsamples="0""#) && text.contains(r#"shadowsize="0""#));
    }

    #[test]
    fn a_config_without_a_humanoid_joint_is_refused_by_name() {
        let mut config = Config::load(None).unwrap();
        config.robot.joints[3].name = "left_kneecap".into();
        let err = scene_mjcf(&config, MjcfOptions::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("left_knee"), "{err}");
    }
}
