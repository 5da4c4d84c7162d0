//! Task truth: what a judge with privileged access sees in the world state. Pure functions of
//! a [`SimState`] (and the robot description), published as `eatr/sim/task` and used by the
//! task monitor, the scripted expert and the episode scoring.

use eatr_rt_config::Config;
use nalgebra::Vector3;

use crate::camera::{self, Intrinsics};
use crate::episode::{BasketColour, Condition, PositionSet, Side};
use crate::mjcf::{
    BASKET_INNER_HALF_M, BASKET_WALL_THICKNESS_M, BOTTLE_HEIGHT_M, BOTTLE_RADIUS_M,
    MOCAP_BASKET_BLUE, MOCAP_BASKET_RED, TABLE_TOP_Z_M,
};
use crate::state::{contact, Pose, SimState};

/// What the judge needs from the robot description.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskParams {
    /// Home pose of every configured joint (config order), rad.
    pub home_rad: Vec<f64>,
    /// Indices of the arm joints (shoulders to wrists, not the grippers) that `returned` checks.
    pub arm_joints: Vec<usize>,
    /// `returned`: every arm joint within this of home, rad.
    pub return_tolerance_rad: f64,
    /// `grasped`: the bottle's lowest point at least this far above the table, m.
    pub lift_m: f64,
    /// `placed_in`: the bottle slower than this, m/s.
    pub rest_speed_m_s: f64,
    pub intrinsics: Intrinsics,
}

impl TaskParams {
    pub fn from_config(config: &Config) -> Self {
        TaskParams {
            home_rad: config.robot.joints.iter().map(|j| j.home_rad).collect(),
            arm_joints: config
                .robot
                .joints
                .iter()
                .enumerate()
                .filter(|(_, j)| j.group == "arms" && !j.name.ends_with("_hand"))
                .map(|(i, _)| i)
                .collect(),
            return_tolerance_rad: 0.15,
            lift_m: 0.05,
            rest_speed_m_s: 0.1,
            intrinsics: Intrinsics::from_config(&config.camera),
        }
    }
}

/// The task's state at one instant.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TaskTruth {
    pub seed: u64,
    pub t_s: f64,
    pub condition: Condition,
    pub positions: PositionSet,
    pub bottle: Pose,
    /// Height of the bottle's lowest point above the table top, m.
    pub bottle_lift_m: f64,
    /// The bottle touches the left / right gripper.
    pub touching_gripper: [bool; 2],
    /// Lifted at least `lift_m` off the table while touching a gripper.
    pub grasped: bool,
    /// The gripper that holds it when grasped.
    pub grasping_hand: Option<Side>,
    /// Resting inside a basket (not held).
    pub placed_in: Option<BasketColour>,
    /// Every arm joint within the tolerance of home.
    pub returned: bool,
    /// The bottle's centre lies inside the left / right camera's frustum (occluders ignored).
    pub bottle_in_view: [bool; 2],
    /// Pixel of the bottle's centre per view (when in front of the camera).
    pub bottle_px: [Option<[f64; 2]>; 2],
    /// Distance of each gripper's grasp point from the bottle's axis at its height, m.
    pub hand_to_bottle_m: [f64; 2],
    /// Off the table (on the floor or falling).
    pub fallen: bool,
    /// Where the baskets stand (red, blue).
    pub baskets: [Pose; 2],
}

/// Height of the lowest point of the bottle (a cylinder) above the table top, m.
pub fn bottle_lift_m(bottle: &Pose) -> f64 {
    let axis = bottle.rotation() * Vector3::z();
    let az = axis.z.abs().min(1.0);
    let lowest =
        bottle.pos_m[2] - BOTTLE_HEIGHT_M / 2.0 * az - BOTTLE_RADIUS_M * (1.0 - az * az).sqrt();
    lowest - TABLE_TOP_Z_M
}

/// Whether the bottle rests inside the basket whose mocap pose is `basket`.
fn inside_basket(bottle: &Pose, basket: &Pose, lift_m: f64) -> bool {
    let rel = basket.rotation().inverse() * (bottle.position() - basket.position());
    let floor_top_m = basket.pos_m[2] + BASKET_WALL_THICKNESS_M - TABLE_TOP_Z_M;
    rel.x.abs() <= BASKET_INNER_HALF_M
        && rel.y.abs() <= BASKET_INNER_HALF_M
        && lift_m >= floor_top_m - 0.01
        && lift_m <= floor_top_m + 0.03
}

/// The task truth of `state`.
pub fn task_truth(state: &SimState, params: &TaskParams) -> TaskTruth {
    let bottle = state.bottle;
    let lift = bottle_lift_m(&bottle);
    let touching = [
        state.bottle_contacts & contact::LEFT_GRIPPER != 0,
        state.bottle_contacts & contact::RIGHT_GRIPPER != 0,
    ];
    let grasped = lift >= params.lift_m && (touching[0] || touching[1]);
    let grasping_hand = grasped.then(|| if touching[1] { Side::Right } else { Side::Left });
    let speed = Vector3::from(state.bottle_vel_m_s).norm();
    let resting = !touching[0] && !touching[1] && speed < params.rest_speed_m_s;
    let placed_in = if !resting {
        None
    } else if inside_basket(&bottle, &state.mocap[MOCAP_BASKET_RED], lift) {
        Some(BasketColour::Red)
    } else if inside_basket(&bottle, &state.mocap[MOCAP_BASKET_BLUE], lift) {
        Some(BasketColour::Blue)
    } else {
        None
    };
    let q = state.joint_q();
    let returned = !params.arm_joints.is_empty()
        && params.arm_joints.iter().all(|&j| {
            j < q.len()
                && j < params.home_rad.len()
                && (q[j] - params.home_rad[j]).abs() <= params.return_tolerance_rad
        });
    let centre = bottle.position();
    let px = [0, 1].map(|v| camera::project(&state.cameras[v], &params.intrinsics, &centre));
    let in_view = px.map(|p| p.is_some_and(|p| params.intrinsics.inside(p)));
    let hand_to_bottle_m = [0, 1].map(|h| {
        let g = Vector3::from(state.grasp_site_m[h]);
        let axis = bottle.rotation() * Vector3::z();
        let d = g - centre;
        let along = d
            .dot(&axis)
            .clamp(-BOTTLE_HEIGHT_M / 2.0, BOTTLE_HEIGHT_M / 2.0);
        (d - axis * along).norm()
    });
    TaskTruth {
        seed: state.seed,
        t_s: state.t_s(),
        condition: state.condition(),
        positions: state.positions(),
        bottle,
        bottle_lift_m: lift,
        touching_gripper: touching,
        grasped,
        grasping_hand,
        placed_in,
        returned,
        bottle_in_view: in_view,
        bottle_px: px,
        hand_to_bottle_m,
        fallen: lift < -0.05 || state.bottle_contacts & contact::FLOOR != 0,
        baskets: [
            state.mocap[MOCAP_BASKET_RED],
            state.mocap[MOCAP_BASKET_BLUE],
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::{EpisodeSpec, BASKET_ABS_Y_M, BASKET_X_M};
    use crate::mjcf::{MOCAP_BASKET_BLUE, MOCAP_BASKET_RED};

    fn setup() -> (Config, TaskParams, SimState) {
        let config = Config::load(None).unwrap();
        let params = TaskParams::from_config(&config);
        let mut s = SimState::empty();
        s.njoints = config.robot.joints.len() as u32;
        for (i, j) in config.robot.joints.iter().enumerate() {
            s.joint_q_rad[i] = j.home_rad;
        }
        s.mocap[MOCAP_BASKET_RED].pos_m = [BASKET_X_M, BASKET_ABS_Y_M, TABLE_TOP_Z_M];
        s.mocap[MOCAP_BASKET_BLUE].pos_m = [BASKET_X_M, -BASKET_ABS_Y_M, TABLE_TOP_Z_M];
        s.bottle.pos_m = [0.45, 0.0, TABLE_TOP_Z_M + BOTTLE_HEIGHT_M / 2.0];
        // Cameras 1.5 m up looking straight down at the table (camera -z = world -z).
        s.cameras[0].pos_m = [0.45, 0.03, 1.5];
        s.cameras[1].pos_m = [0.45, -0.03, 1.5];
        (config, params, s)
    }

    #[test]
    fn on_the_table_nothing_is_done_yet() {
        let (_, params, s) = setup();
        let t = task_truth(&s, &params);
        assert!(t.bottle_lift_m.abs() < 1e-12);
        assert!(!t.grasped && t.placed_in.is_none() && !t.fallen);
        assert!(t.returned, "home pose");
        assert_eq!(t.bottle_in_view, [true, true]);
    }

    #[test]
    fn grasped_needs_both_the_lift_and_the_touch() {
        let (_, params, mut s) = setup();
        s.bottle.pos_m[2] += 0.06;
        assert!(
            !task_truth(&s, &params).grasped,
            "lifted but not touched (falling)"
        );
        s.bottle_contacts = contact::RIGHT_GRIPPER;
        let t = task_truth(&s, &params);
        assert!(t.grasped);
        assert_eq!(t.grasping_hand, Some(Side::Right));
        s.bottle.pos_m[2] -= 0.02;
        assert!(
            !task_truth(&s, &params).grasped,
            "4 cm is below the 5 cm lift"
        );
    }

    #[test]
    fn placed_in_names_the_basket_it_rests_in() {
        let (_, params, mut s) = setup();
        let floor = TABLE_TOP_Z_M + BASKET_WALL_THICKNESS_M;
        s.bottle.pos_m = [
            BASKET_X_M + 0.02,
            -BASKET_ABS_Y_M,
            floor + BOTTLE_HEIGHT_M / 2.0,
        ];
        assert_eq!(task_truth(&s, &params).placed_in, Some(BasketColour::Blue));
        // Still held: not placed.
        s.bottle_contacts = contact::LEFT_GRIPPER;
        assert_eq!(task_truth(&s, &params).placed_in, None);
        s.bottle_contacts = 0;
        // Moving fast: not resting.
        s.bottle_vel_m_s = [0.0, 0.0, -0.5];
        assert_eq!(task_truth(&s, &params).placed_in, None);
        s.bottle_vel_m_s = [0.0; 3];
        // Lying on its side inside the red basket.
        s.bottle.pos_m = [BASKET_X_M, BASKET_ABS_Y_M, floor + BOTTLE_RADIUS_M];
        let half = std::f64::consts::FRAC_PI_4;
        s.bottle.quat_wxyz = [half.cos(), half.sin(), 0.0, 0.0];
        assert_eq!(task_truth(&s, &params).placed_in, Some(BasketColour::Red));
        // Outside the walls: on the table beside it.
        s.bottle.pos_m[1] = BASKET_ABS_Y_M - 0.12;
        s.bottle.pos_m[2] = TABLE_TOP_Z_M + BOTTLE_RADIUS_M;
        assert_eq!(task_truth(&s, &params).placed_in, None);
    }

    #[test]
    fn returned_checks_every_arm_joint() {
        let (config, params, mut s) = setup();
        let elbow = config
            .robot
            .joints
            .iter()
            .position(|j| j.name == "right_elbow")
            .unwrap();
        s.joint_q_rad[elbow] += 0.2;
        assert!(!task_truth(&s, &params).returned);
        s.joint_q_rad[elbow] -= 0.1;
        assert!(task_truth(&s, &params).returned);
        // The grippers and the legs are not arm joints.
        let hand = config
            .robot
            .joints
            .iter()
            .position(|j| j.name == "left_hand")
            .unwrap();
        s.joint_q_rad[hand] = 1.0;
        assert!(task_truth(&s, &params).returned);
    }

    #[test]
    fn fallen_and_out_of_view() {
        let (_, params, mut s) = setup();
        s.bottle.pos_m = [2.5, 2.5, BOTTLE_RADIUS_M];
        let t = task_truth(&s, &params);
        assert!(t.fallen);
        assert_eq!(t.bottle_in_view, [false, false]);
        let _ = EpisodeSpec::sample(0, Condition::Clean, PositionSet::Id);
    }
}
