//! The scripted expert: a privileged policy that reads the task truth, plans in task space with
//! MuJoCo's kinematics (damped least-squares IK on the grasp site's Jacobian) and publishes
//! 30-row action chunks of the 33 joint targets, exactly as the network does (row `k` targets
//! tick `obs_tick + k`), so the executor's stitching and safety chain run on its output.
//!
//! Phases: search (turn the head until the bottle is in the primary view), approach (reach and
//! lean to a pre-grasp behind the bottle, gripper open), grasp (move in, close, lift), place
//! (carry over the instructed basket, lower, open, back off), return (home). Phases advance on
//! the task truth; a bottle that slips out of the gripper, or that the release leaves outside
//! the basket, sends the expert back to approach (at most `max_attempts` attempts).
//!
//! The grasping hand is the one the instruction names, else the one on the target basket's
//! side when an instruction has named the basket, else the right one for a bottle in the ID
//! region (the demonstrations'), and the one on the bottle's side beyond it ([`unnamed_hand`]).
//! Until the gripper moves in, an instruction that names another basket or hand changes it.
//! The task names the basket only in `place`, after the grasp, so in the demonstrations the
//! hand is fixed by where the bottle is: a fixed hand inside the band, not a choice at its
//! centre line (the bottle's side of it is one patch column of the primary view, and a
//! network trained on that choice picked the hand at chance, BENCHMARKS.md).
//!
//! The joint targets it sends are the IK solution plus a gravity offset `tau_g(q) / kp` per
//! joint (computed with MuJoCo's inverse dynamics at the target pose, the held bottle included):
//! a PD actuator that is to rest at `q` under gravity must be commanded that far beyond it.

use eatr_rt_config::Config;
use eatr_shm_schema::{ActionChunk, ZeroValid, MAX_DOF};
use mujoco_rs::prelude::*;
use nalgebra::{DMatrix, DVector, Matrix3, UnitQuaternion, Vector3};

use crate::episode::{BasketColour, Side};
use crate::instruction::hand_named;
use crate::judge::SubtaskJudge;
use crate::mjcf::{
    MjcfOptions, BASKET_INNER_HALF_M, BASKET_WALL_THICKNESS_M, BOTTLE_HEIGHT_M, BOTTLE_MASS_KG,
    BOTTLE_RADIUS_M, CAMERA_TILT_RAD, PINION_RADIUS_M, TABLE_TOP_Z_M,
};
use crate::model::{self, ModelMap};
use crate::state::{JointState, Pose};
use crate::truth::TaskTruth;
use crate::SimError;

/// Rows per chunk and their spacing (the executor's tick), s.
pub const CHUNK_ROWS: usize = crate::live::EXPERT_CHUNK_ROWS;

/// The expert's phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Phase {
    Search,
    Approach,
    MoveIn,
    Close,
    Lift,
    Transport,
    Lower,
    Release,
    Retreat,
    Return,
    Done,
}

impl Phase {
    /// Its name in results (as serialised: kebab-case).
    pub fn as_str(self) -> &'static str {
        match self {
            Phase::Search => "search",
            Phase::Approach => "approach",
            Phase::MoveIn => "move-in",
            Phase::Close => "close",
            Phase::Lift => "lift",
            Phase::Transport => "transport",
            Phase::Lower => "lower",
            Phase::Release => "release",
            Phase::Retreat => "retreat",
            Phase::Return => "return",
            Phase::Done => "done",
        }
    }
}

/// The expert in a lockstep episode: privileged, it plans from the task truth.
impl crate::policy::LockstepPolicy for Expert {
    fn name(&self) -> String {
        "expert".into()
    }

    fn chunk(
        &mut self,
        input: &crate::policy::PolicyInput<'_>,
    ) -> Result<Box<ActionChunk>, SimError> {
        Ok(Expert::chunk(
            self,
            input.tick,
            input.truth,
            input.joints,
            input.instruction,
        ))
    }

    fn hand(&self) -> Option<Side> {
        self.hand
    }

    fn phase(&self) -> Option<&'static str> {
        Some(self.phase.as_str())
    }
}

/// Tuning of the expert.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertSettings {
    /// Cartesian speed of the grasp point, m/s.
    pub speed_m_s: f64,
    /// Slower speed near the bottle (move in, lower), m/s.
    pub fine_speed_m_s: f64,
    /// Joint speed when returning home and turning the head, rad/s.
    pub joint_speed_rad_s: f64,
    /// Gripper closing/opening speed, rad/s.
    pub gripper_speed_rad_s: f64,
    /// Waist lean and turn speed, rad/s.
    pub waist_speed_rad_s: f64,
    /// How fast the commanded hand orientation turns, rad/s.
    pub hand_turn_rad_s: f64,
    /// Pre-grasp distance behind the bottle's axis, m.
    pub pregrasp_m: f64,
    /// Grasp height above the bottle's centre, m.
    pub grasp_above_centre_m: f64,
    /// Carry height of the bottle's bottom above the table, m.
    pub carry_lift_m: f64,
    /// Release height of the bottle's bottom above the basket floor, m.
    pub release_lift_m: f64,
    /// Grasp attempts before giving up.
    pub max_attempts: u32,
}

impl Default for ExpertSettings {
    fn default() -> Self {
        ExpertSettings {
            speed_m_s: 0.25,
            fine_speed_m_s: 0.12,
            joint_speed_rad_s: 0.8,
            gripper_speed_rad_s: 2.0,
            waist_speed_rad_s: 0.3,
            hand_turn_rad_s: 1.2,
            pregrasp_m: 0.13,
            grasp_above_centre_m: 0.04,
            carry_lift_m: 0.13,
            release_lift_m: 0.025,
            max_attempts: 3,
        }
    }
}

/// A task-space goal of the grasping hand.
#[derive(Debug, Clone, Copy)]
struct Goal {
    pos: Vector3<f64>,
    speed_m_s: f64,
}

/// What the expert reads off one observation to plan its chunk.
#[derive(Debug, Clone, Copy)]
struct Observed {
    /// The grasping hand's index (0 left, 1 right).
    h: usize,
    /// The target basket's pose, once an instruction named one.
    basket: Option<Pose>,
    /// The grasp point at the measured pose.
    hand_now: Vector3<f64>,
    bottle: Vector3<f64>,
    grasp_point: Vector3<f64>,
    /// Time in the phase, s.
    since: f64,
}

/// The commanded grasp point and hand orientation along a chunk's path.
struct Commanded {
    p: Vector3<f64>,
    r: UnitQuaternion<f64>,
}

/// The scripted expert.
pub struct Expert {
    data: MjData<Box<MjModel>>,
    map: ModelMap,
    settings: ExpertSettings,
    dt_s: f64,
    home_rad: Vec<f64>,
    kp: Vec<f64>,
    limits: Vec<[f64; 2]>,
    /// What the IK may use: the limits less the executor's margin and a little more, and for
    /// the waist's pitch less its gravity sag at full lean (the offset must still fit).
    ik_range: Vec<[f64; 2]>,
    /// The executor's limit margin: targets stay inside it, so it never has to clamp them.
    margin_rad: f64,
    /// Config indices of each arm's 7 joints (left, right).
    arm: [[usize; 7]; 2],
    waist: [usize; 3],
    head: [usize; 2],
    phase: Phase,
    phase_since_s: f64,
    hand: Option<Side>,
    /// The hand came from an instruction that named it (it then stays).
    hand_named: bool,
    target: Option<BasketColour>,
    /// Approach direction (horizontal unit vector) fixed at the start of an attempt.
    approach_dir: Vector3<f64>,
    /// Where the grasp point was when the gripper let go.
    retreat_from: Vector3<f64>,
    attempts: u32,
    /// The last chunk's joint rows (without gravity offset) and its obs_tick.
    last_rows: Vec<[f64; MAX_DOF]>,
    last_obs_tick: Option<u64>,
    jac_p: Vec<f64>,
    jac_r: Vec<f64>,
}

pub use crate::episode::unnamed_hand;

fn side_index(side: Side) -> usize {
    match side {
        Side::Left => 0,
        Side::Right => 1,
    }
}

impl Expert {
    pub fn new(config: &Config) -> Result<Self, SimError> {
        Self::with_settings(config, ExpertSettings::default(), MjcfOptions::default())
    }

    pub fn with_settings(
        config: &Config,
        settings: ExpertSettings,
        options: MjcfOptions,
    ) -> Result<Self, SimError> {
        let (model, map) = model::load(config, options)?;
        let idx = |name: &str| {
            config
                .robot
                .joints
                .iter()
                .position(|j| j.name == name)
                .ok_or_else(|| SimError::Config {
                    field: "robot.joints".into(),
                    message: format!("the expert needs a joint named {name:?}"),
                })
        };
        let arm_of = |side: &str| -> Result<[usize; 7], SimError> {
            let names = [
                "shoulder_pitch",
                "shoulder_roll",
                "shoulder_yaw",
                "elbow",
                "wrist_roll",
                "wrist_pitch",
                "wrist_yaw",
            ];
            let mut out = [0; 7];
            for (k, n) in names.iter().enumerate() {
                out[k] = idx(&format!("{side}_{n}"))?;
            }
            Ok(out)
        };
        let nv = map.nv;
        Ok(Expert {
            data: MjData::new(Box::new(model)),
            settings,
            dt_s: 1.0 / config.executor.rate_hz,
            home_rad: config.robot.joints.iter().map(|j| j.home_rad).collect(),
            kp: config
                .robot
                .joints
                .iter()
                .map(|j| j.kp_nm_per_rad)
                .collect(),
            limits: config
                .robot
                .joints
                .iter()
                .map(|j| [j.limits.pos_min_rad, j.limits.pos_max_rad])
                .collect(),
            ik_range: config
                .robot
                .joints
                .iter()
                .map(|j| {
                    let m = config.executor.limit_margin_rad + 0.02;
                    let sag = if j.name == "waist_pitch" { 0.12 } else { 0.0 };
                    [j.limits.pos_min_rad + m, j.limits.pos_max_rad - m - sag]
                })
                .collect(),
            margin_rad: config.executor.limit_margin_rad + 0.005,
            arm: [arm_of("left")?, arm_of("right")?],
            waist: [idx("waist_yaw")?, idx("waist_roll")?, idx("waist_pitch")?],
            head: [idx("head_yaw")?, idx("head_pitch")?],
            map,
            phase: Phase::Search,
            phase_since_s: 0.0,
            hand: None,
            hand_named: false,
            target: None,
            approach_dir: Vector3::x(),
            retreat_from: Vector3::zeros(),
            attempts: 0,
            last_rows: Vec::new(),
            last_obs_tick: None,
            jac_p: vec![0.0; 3 * nv],
            jac_r: vec![0.0; 3 * nv],
        })
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The basket the expert is placing into, once an instruction named one.
    pub fn target(&self) -> Option<BasketColour> {
        self.target
    }

    pub fn hand(&self) -> Option<Side> {
        self.hand
    }

    fn set_phase(&mut self, phase: Phase, t_s: f64) {
        if phase != self.phase {
            self.phase = phase;
            self.phase_since_s = t_s;
        }
    }

    /// Puts the kinematic model at `q` (config order) and computes positions and Jacobian inputs.
    fn pose(&mut self, q: &[f64]) {
        let map = &self.map;
        {
            let qpos = self.data.qpos_mut();
            for (j, &a) in map.qpos_adr.iter().enumerate() {
                qpos[a] = q[j];
            }
            for (h, &hand) in map.hand_joints.iter().enumerate() {
                for &adr in &map.jaw_qpos_adr[h] {
                    qpos[adr] = PINION_RADIUS_M * q[hand];
                }
            }
        }
        self.data.kinematics();
        self.data.com_pos();
    }

    fn site(&self, h: usize) -> (Vector3<f64>, Matrix3<f64>) {
        let s = self.map.grasp_site_id[h];
        let p = Vector3::from(self.data.site_xpos()[s]);
        let r = Matrix3::from_row_slice(&self.data.site_xmat()[s]);
        (p, r)
    }

    /// Damped least squares on the grasp site of hand `h` over its arm and the waist's yaw and
    /// pitch (weighted less, so the arm does most of the reach and the waist leans when needed).
    fn ik(
        &mut self,
        h: usize,
        q: &mut [f64],
        target_p: &Vector3<f64>,
        target_r: &Matrix3<f64>,
        free_yaw: bool,
        iterations: usize,
    ) -> f64 {
        let active: Vec<usize> = self.arm[h].to_vec();
        let weight = [1.0; 7];
        let orient_weight = 0.35;
        let lambda2 = 0.02f64.powi(2);
        let nv = self.map.nv;
        // The position error of the last iterate, m.
        let mut err_norm = f64::MAX;
        for _ in 0..iterations {
            self.pose(q);
            let (p, r) = self.site(h);
            let e_p = target_p - p;
            let mut e_r = Vector3::zeros();
            if free_yaw {
                // Only the hand's x axis (the closing jaws' normal) must point up: the bottle
                // stays upright, and the turn about the vertical is the arm's to choose.
                e_r = r.column(0).cross(&target_r.column(0));
            } else {
                for i in 0..3 {
                    e_r += r.column(i).cross(&target_r.column(i));
                }
                e_r *= 0.5;
            }
            err_norm = e_p.norm();
            if e_p.norm() < 5e-4 && e_r.norm() < 5e-3 {
                break;
            }
            let site = self.map.grasp_site_id[h];
            let (jp, jr) = self.data.jac_site(true, true, site);
            self.jac_p.copy_from_slice(&jp[..3 * nv]);
            self.jac_r.copy_from_slice(&jr[..3 * nv]);
            let n = active.len();
            let mut jac = DMatrix::<f64>::zeros(6, n);
            for (k, &j) in active.iter().enumerate() {
                let dof = self.map.dof_adr[j];
                for row in 0..3 {
                    jac[(row, k)] = self.jac_p[row * nv + dof] * weight[k];
                    let w = if free_yaw && row == 2 {
                        0.0
                    } else {
                        orient_weight
                    };
                    jac[(row + 3, k)] = w * self.jac_r[row * nv + dof] * weight[k];
                }
            }
            let e = DVector::from_column_slice(&[
                e_p.x,
                e_p.y,
                e_p.z,
                orient_weight * e_r.x,
                orient_weight * e_r.y,
                if free_yaw { 0.0 } else { orient_weight * e_r.z },
            ]);
            let jjt = &jac * jac.transpose() + DMatrix::<f64>::identity(6, 6) * lambda2;
            let Some(solved) = jjt.lu().solve(&e) else {
                break;
            };
            let dq = jac.transpose() * solved;
            for (k, &j) in active.iter().enumerate() {
                let step = (dq[k] * weight[k]).clamp(-0.25, 0.25);
                let [lo, hi] = self.ik_range[j];
                q[j] = (q[j] + step).clamp(lo, hi);
            }
        }
        err_norm
    }

    /// Gravity torques at `q` (config order), the held bottle included: MuJoCo's bias forces
    /// with zero velocity.
    fn gravity_offsets(&mut self, q: &[f64], holding: Option<usize>, out: &mut [f64]) {
        self.pose(q);
        let nv = self.map.nv;
        self.data.qvel_mut().fill(0.0);
        let bias = self.data.rne(false);
        let mut tau: Vec<f64> = self.map.dof_adr.iter().map(|&d| bias[d]).collect();
        if let Some(h) = holding {
            let site = self.map.grasp_site_id[h];
            let (jp, _) = self.data.jac_site(true, false, site);
            let g = BOTTLE_MASS_KG * 9.81;
            for (j, &d) in self.map.dof_adr.iter().enumerate() {
                // J^T (0, 0, -m g) is the load's generalized force; the motors hold it back.
                tau[j] += jp[2 * nv + d] * g;
            }
        }
        for j in 0..out.len() {
            out[j] = tau[j] / self.kp[j].max(1e-6);
        }
    }

    /// The hand's orientation for a side grasp along `dir` (horizontal): fingers point along
    /// `dir`, the jaws close horizontally, the hand's x axis points up.
    fn grasp_rotation(dir: &Vector3<f64>) -> Matrix3<f64> {
        let z = -dir;
        let x = Vector3::z();
        let y = z.cross(&x);
        Matrix3::from_columns(&[x, y, z])
    }

    /// The next chunk for the observation at `obs_tick`: `truth` and `joints` are what the
    /// world shows then, `instruction` the instruction in force. The chunk's `epoch`,
    /// `instruction_id` and times are the caller's to stamp.
    pub fn chunk(
        &mut self,
        obs_tick: u64,
        truth: &TaskTruth,
        joints: &JointState,
        instruction: &str,
    ) -> Box<ActionChunk> {
        let basket = self.choose_target(instruction, truth);
        let h = self.choose_hand(instruction, truth, basket);
        let q0 = self.plan_start(obs_tick, joints);
        self.pose(&joints.q_rad);
        let (hand_now, _) = self.site(h);
        let bottle = truth.bottle.position();
        let seen = Observed {
            h,
            basket,
            hand_now,
            bottle,
            grasp_point: bottle + Vector3::new(0.0, 0.0, self.settings.grasp_above_centre_m),
            // Time in the phase as it was at the observation: the retreat's goal keys on it
            // even when the transitions below change the phase.
            since: truth.t_s - self.phase_since_s,
        };
        self.advance_phase(truth, &seen);

        let head_target = self.head_target(&seen);
        let gripper_goal = self.gripper_goal(h);
        let goal = self.phase_goal(&q0, truth, &seen);
        let holding =
            matches!(self.phase, Phase::Lift | Phase::Transport | Phase::Lower).then_some(h);
        let rows = self.plan_rows(h, &q0, goal, head_target, gripper_goal);
        self.last_rows = rows.clone();
        self.last_obs_tick = Some(obs_tick);
        self.action_chunk(obs_tick, &rows, holding)
    }

    /// The basket the instruction names, if it names one (it then stays the target), and that
    /// basket's pose in `truth`.
    fn choose_target(&mut self, instruction: &str, truth: &TaskTruth) -> Option<Pose> {
        if let Some(colour) = SubtaskJudge::target(instruction, truth) {
            self.target = Some(colour);
        }
        self.target.map(|c| match c {
            BasketColour::Red => truth.baskets[0],
            BasketColour::Blue => truth.baskets[1],
        })
    }

    /// The grasping hand's index: the one an instruction names (it then stays), else the one
    /// on the basket's side, else on the bottle's. Until the gripper moves in, a later
    /// instruction may still change it: the first chunks may come before the task's first
    /// instruction, or an instruction may name the basket only after the search.
    fn choose_hand(&mut self, instruction: &str, truth: &TaskTruth, basket: Option<Pose>) -> usize {
        let named = hand_named(instruction);
        let open = matches!(self.phase, Phase::Search | Phase::Approach);
        if self.hand.is_none() || (open && !(self.hand_named && named.is_none())) {
            let side = named.unwrap_or_else(|| match basket {
                Some(b) if b.pos_m[1] > 0.0 => Side::Left,
                Some(_) => Side::Right,
                None => unnamed_hand([truth.bottle.pos_m[0], truth.bottle.pos_m[1]]),
            });
            let changed = self.hand.is_some_and(|h| h != side);
            self.hand = Some(side);
            self.hand_named |= named.is_some();
            if changed && self.phase == Phase::Approach {
                // The same attempt, begun again with the other arm.
                self.aim_approach(&truth.bottle.position(), side_index(side));
                self.phase_since_s = truth.t_s;
            }
        }
        let side = self.hand.unwrap_or(Side::Right);
        side_index(side)
    }

    /// Where the plan continues from: the last chunk's row for this tick (the commanded
    /// trajectory the executor follows), else the measured pose.
    fn plan_start(&self, obs_tick: u64, joints: &JointState) -> Vec<f64> {
        let dof = self.home_rad.len();
        let mut q0: Vec<f64> = joints.q_rad.clone();
        if let Some(last) = self.last_obs_tick {
            if let Some(row) = obs_tick
                .checked_sub(last)
                .and_then(|k| self.last_rows.get(k as usize))
            {
                q0.copy_from_slice(&row[..dof]);
            }
        }
        q0
    }

    /// The phase transitions, from the truth.
    fn advance_phase(&mut self, truth: &TaskTruth, seen: &Observed) {
        let t_s = truth.t_s;
        let s = self.settings;
        let Observed {
            h,
            basket,
            hand_now,
            bottle,
            grasp_point,
            since,
        } = *seen;
        if truth.fallen && !matches!(self.phase, Phase::Return | Phase::Done) {
            self.set_phase(Phase::Return, t_s);
        }
        match self.phase {
            Phase::Search => {
                if truth.bottle_in_view[0] && since >= 1.0 {
                    self.start_attempt(&bottle, h, t_s);
                }
            }
            Phase::Approach => {
                let pre = grasp_point - self.approach_dir * s.pregrasp_m;
                if (hand_now - pre).norm() < 0.02 || since > 6.0 {
                    self.set_phase(Phase::MoveIn, t_s);
                }
            }
            Phase::MoveIn => {
                if (hand_now - grasp_point).norm() < 0.012 || since > 3.0 {
                    self.set_phase(Phase::Close, t_s);
                }
            }
            Phase::Close => {
                if since > 1.0 {
                    self.set_phase(Phase::Lift, t_s);
                }
            }
            Phase::Lift => {
                if truth.grasped && truth.bottle_lift_m > s.carry_lift_m - 0.03 {
                    self.set_phase(Phase::Transport, t_s);
                } else if since > 3.0 || (since > 1.0 && !truth.touching_gripper[h]) {
                    self.retry(&bottle, h, t_s);
                }
            }
            Phase::Transport | Phase::Lower => {
                if !truth.touching_gripper[h] && truth.bottle_lift_m < 0.02 {
                    // Dropped on the way.
                    self.retry(&bottle, h, t_s);
                } else if let Some(b) = basket {
                    let lowering = self.phase == Phase::Lower;
                    let goal = self.place_goal(&b.position(), lowering, truth);
                    let reached = if lowering { 0.015 } else { 0.025 };
                    // A goal the arm cannot quite reach (a carry across the body) still ends
                    // the phase once the bottle hangs over the basket's floor: opening then
                    // drops it inside. Released anywhere else it would miss, so only a long
                    // wait lets go there (and the retreat then tries again).
                    let over = Self::over_basket(&truth.bottle.position(), &b);
                    if (hand_now - goal).norm() < reached || (since > 6.0 && over) || since > 15.0 {
                        let next = if self.phase == Phase::Transport {
                            Phase::Lower
                        } else {
                            Phase::Release
                        };
                        self.set_phase(next, t_s);
                    }
                }
            }
            Phase::Release => {
                if since > 0.8 {
                    self.retreat_from = hand_now;
                    self.set_phase(Phase::Retreat, t_s);
                }
            }
            Phase::Retreat => {
                if since > 3.4 {
                    let placed = self.target.is_some() && truth.placed_in == self.target;
                    if placed || truth.fallen {
                        self.set_phase(Phase::Return, t_s);
                    } else {
                        // It missed (on the rim, beside the basket): pick it up again.
                        self.retry(&bottle, h, t_s);
                    }
                }
            }
            Phase::Return => {
                if truth.returned && since > 1.0 {
                    self.set_phase(Phase::Done, t_s);
                }
            }
            Phase::Done => {}
        }
    }

    /// Where the head looks in this phase (`None`: home).
    fn head_target(&self, seen: &Observed) -> Option<Vector3<f64>> {
        match self.phase {
            Phase::Transport | Phase::Lower | Phase::Release => seen
                .basket
                .map(|b| b.position() + Vector3::new(0.0, 0.0, 0.1)),
            Phase::Return | Phase::Done | Phase::Retreat => None,
            _ => Some(seen.bottle),
        }
    }

    /// The grasping hand's gripper position in this phase, rad.
    fn gripper_goal(&self, h: usize) -> f64 {
        match self.phase {
            Phase::Search => self.home_rad[self.map.hand_joints[h]],
            Phase::Approach | Phase::MoveIn | Phase::Release | Phase::Retreat => 0.0,
            Phase::Close | Phase::Lift | Phase::Transport | Phase::Lower => {
                self.limits[self.map.hand_joints[h]][1]
            }
            Phase::Return | Phase::Done => self.home_rad[self.map.hand_joints[h]],
        }
    }

    /// The task-space goal of the grasping hand in this phase (`None`: no reach).
    fn phase_goal(&mut self, q0: &[f64], truth: &TaskTruth, seen: &Observed) -> Option<Goal> {
        let s = self.settings;
        let h = seen.h;
        let (hand_now, grasp_point, since) = (seen.hand_now, seen.grasp_point, seen.since);
        match self.phase {
            Phase::Approach => {
                // From the hanging arm, rise above the table's edge first, then reach forward.
                let pre = grasp_point - self.approach_dir * s.pregrasp_m;
                let (commanded, _) = {
                    self.pose(q0);
                    self.site(h)
                };
                let pos = if commanded.z < pre.z - 0.03 {
                    Vector3::new(commanded.x.min(0.2), commanded.y, pre.z)
                } else {
                    pre
                };
                Some(Goal {
                    pos,
                    speed_m_s: s.speed_m_s,
                })
            }
            Phase::MoveIn | Phase::Close => Some(Goal {
                pos: grasp_point,
                speed_m_s: s.fine_speed_m_s,
            }),
            Phase::Lift => Some(Goal {
                pos: Vector3::new(
                    hand_now.x,
                    hand_now.y,
                    TABLE_TOP_Z_M
                        + s.carry_lift_m
                        + BOTTLE_HEIGHT_M / 2.0
                        + s.grasp_above_centre_m
                        + 0.01,
                ),
                speed_m_s: s.fine_speed_m_s,
            }),
            Phase::Transport | Phase::Lower => seen.basket.map(|b| Goal {
                pos: self.place_goal(&b.position(), self.phase == Phase::Lower, truth),
                speed_m_s: if self.phase == Phase::Lower {
                    s.fine_speed_m_s
                } else {
                    s.speed_m_s
                },
            }),
            Phase::Release => None,
            // Straight up, jaws open, clear of the bottle's top and the basket's walls, before
            // the arm swings home.
            // then back toward the body at that height: the swing home starts clear of both.
            Phase::Retreat => Some(Goal {
                pos: if since < 1.4 {
                    self.retreat_from + Vector3::new(0.0, 0.0, 0.16)
                } else {
                    Vector3::new(0.22, self.retreat_from.y, self.retreat_from.z + 0.16)
                },
                speed_m_s: s.fine_speed_m_s,
            }),
            _ => None,
        }
    }

    /// The chunk's joint rows (without gravity offset): row 0 is where the plan continues
    /// from, each later row one tick further.
    fn plan_rows(
        &mut self,
        h: usize,
        q0: &[f64],
        goal: Option<Goal>,
        head_target: Option<Vector3<f64>>,
        gripper_goal: f64,
    ) -> Vec<[f64; MAX_DOF]> {
        let dof = self.home_rad.len();
        let s = self.settings;
        let mut rows = vec![[0.0f64; MAX_DOF]; CHUNK_ROWS];
        let mut q = q0.to_vec();
        // Joints the plan does not move go (smoothly) home.
        let moving: Vec<usize> = self.arm[h]
            .iter()
            .copied()
            .chain([self.waist[0], self.waist[2]])
            .collect();
        let r_goal = Self::grasp_rotation(&self.approach_dir);
        // The commanded grasp point at the start (the continuing plan), in task space.
        self.pose(&q);
        let (p_start, r_start) = self.site(h);
        // The commanded orientation turns toward the goal at a bounded rate, so every row's IK
        // target is one the arm can reach from the last (the home pose cannot hold the hand
        // level, and a level hand far from home cannot be reached in one step).
        let mut cmd = Commanded {
            p: p_start,
            r: UnitQuaternion::from_matrix(&r_start),
        };
        let r_goal_q = UnitQuaternion::from_matrix(&r_goal);
        let mut grip = q[self.map.hand_joints[h]];
        for (k, row) in rows.iter_mut().enumerate() {
            if k > 0 {
                let dt = self.dt_s;
                match goal {
                    Some(g) => self.reach_step(h, &mut q, &g, &mut cmd, &r_goal_q),
                    None => {
                        if matches!(self.phase, Phase::Search | Phase::Return | Phase::Done) {
                            for &j in &moving {
                                q[j] = toward(q[j], self.home_rad[j], s.joint_speed_rad_s * dt);
                            }
                        }
                    }
                }
                for j in 0..dof {
                    if !moving.contains(&j)
                        && !self.head.contains(&j)
                        && j != self.map.hand_joints[h]
                    {
                        q[j] = toward(q[j], self.home_rad[j], s.joint_speed_rad_s * dt);
                    }
                }
                grip = toward(grip, gripper_goal, s.gripper_speed_rad_s * dt);
                q[self.map.hand_joints[h]] = grip;
                self.head_step(&mut q, head_target);
            }
            row[..dof].copy_from_slice(&q);
        }
        rows
    }

    /// One tick of the reach toward `g`: the waist's posture, then the IK for the next point
    /// on the path with the orientation turned a bounded step toward `r_goal`.
    fn reach_step(
        &mut self,
        h: usize,
        q: &mut [f64],
        g: &Goal,
        cmd: &mut Commanded,
        r_goal: &UnitQuaternion<f64>,
    ) {
        let s = self.settings;
        let dt = self.dt_s;
        let d = g.pos - cmd.p;
        let step = g.speed_m_s * dt;
        // The waist leans and turns toward the goal first (a posture, not
        // part of the IK: the arm then solves a reach it can make).
        let (yaw, pitch) = self.waist_posture(h, &g.pos);
        let turn = s.waist_speed_rad_s * dt;
        q[self.waist[0]] = toward(q[self.waist[0]], yaw, turn);
        q[self.waist[2]] = toward(q[self.waist[2]], pitch, turn);
        let next = cmd.p
            + if d.norm() > step {
                d * (step / d.norm())
            } else {
                d
            };
        let free_yaw = matches!(
            self.phase,
            Phase::Lift | Phase::Transport | Phase::Lower | Phase::Retreat
        );
        let angle = cmd.r.angle_to(r_goal);
        let turn_rad = s.hand_turn_rad_s * dt;
        let r_next = if angle > turn_rad {
            cmd.r.slerp(r_goal, turn_rad / angle)
        } else {
            *r_goal
        };
        let r_target = r_next.to_rotation_matrix().into_inner();
        let residual = self.ik(h, q, &next, &r_target, free_yaw, 15);
        cmd.r = r_next;
        // Advance along the path only while the arm keeps up with it.
        if residual < 0.03 {
            cmd.p = next;
        }
    }

    /// One tick of the head: aim the rig at the target, or go home.
    fn head_step(&mut self, q: &mut [f64], head_target: Option<Vector3<f64>>) {
        let s = self.settings;
        let dt = self.dt_s;
        let (yaw, pitch) = match head_target {
            Some(p) => self.aim_head(q, &p),
            None => (self.home_rad[self.head[0]], self.home_rad[self.head[1]]),
        };
        let turn = s.joint_speed_rad_s * dt;
        q[self.head[0]] = toward(q[self.head[0]], yaw, turn);
        q[self.head[1]] = toward(q[self.head[1]], pitch, turn);
    }

    /// The chunk of `rows` as targets: each row plus its gravity offset, inside the limits
    /// less the executor's margin.
    fn action_chunk(
        &mut self,
        obs_tick: u64,
        rows: &[[f64; MAX_DOF]],
        holding: Option<usize>,
    ) -> Box<ActionChunk> {
        let dof = self.home_rad.len();
        let mut offsets = vec![0.0; dof];
        let mut chunk = ActionChunk::zeroed_box();
        chunk.obs_tick = obs_tick;
        chunk.horizon = CHUNK_ROWS as u32;
        chunk.dof = dof as u32;
        let name = b"expert";
        chunk.model_id[..name.len()].copy_from_slice(name);
        for (k, row) in rows.iter().enumerate() {
            self.gravity_offsets(&row[..dof], holding, &mut offsets);
            for j in 0..dof {
                let [lo, hi] = self.limits[j];
                let m = self.margin_rad;
                chunk.targets_rad[k][j] = (row[j] + offsets[j]).clamp(lo + m, hi - m) as f32;
            }
        }
        chunk
    }

    /// Waist yaw and pitch for a reach of hand `h` to `target`: lean in proportion to how far
    /// the target lies beyond a comfortable reach from the shoulder, turn a little toward it.
    fn waist_posture(&self, h: usize, target: &Vector3<f64>) -> (f64, f64) {
        let shoulder_y = if h == 0 { 0.19 } else { -0.19 };
        let reach = (target.x.powi(2) + (target.y - shoulder_y).powi(2)).sqrt();
        let [plo, phi] = self.ik_range[self.waist[2]];
        let pitch = ((reach - 0.33) * 1.6).clamp(plo.max(0.0), phi);
        let yaw = (0.35 * target.y.atan2(target.x.max(0.1))).clamp(-0.35, 0.35);
        (yaw, pitch)
    }

    fn start_attempt(&mut self, bottle: &Vector3<f64>, h: usize, t_s: f64) {
        self.aim_approach(bottle, h);
        self.attempts += 1;
        self.set_phase(Phase::Approach, t_s);
    }

    fn aim_approach(&mut self, bottle: &Vector3<f64>, h: usize) {
        // Approach along the line from the shoulder's side of the torso to the bottle, so the
        // wrist stays comfortable on either side.
        let shoulder_y = if h == 0 { 0.19 } else { -0.19 };
        let d = Vector3::new(bottle.x, bottle.y - 0.6 * shoulder_y, 0.0);
        self.approach_dir = d.try_normalize(1e-9).unwrap_or_else(Vector3::x);
    }

    fn retry(&mut self, bottle: &Vector3<f64>, h: usize, t_s: f64) {
        if self.attempts < self.settings.max_attempts {
            self.start_attempt(bottle, h, t_s);
        } else {
            self.set_phase(Phase::Return, t_s);
        }
    }

    /// Whether the bottle's axis passes over the basket's floor, a radius inside its walls.
    fn over_basket(bottle: &Vector3<f64>, basket: &Pose) -> bool {
        let rel = basket.rotation().inverse() * (bottle - basket.position());
        let inside = BASKET_INNER_HALF_M - BOTTLE_RADIUS_M;
        rel.x.abs() <= inside && rel.y.abs() <= inside
    }

    /// The grasp point over the basket: above it while carrying, low enough to drop the bottle
    /// a short way when lowering.
    fn place_goal(
        &self,
        basket: &Vector3<f64>,
        lowering: bool,
        _truth: &TaskTruth,
    ) -> Vector3<f64> {
        let s = &self.settings;
        let floor = basket.z + BASKET_WALL_THICKNESS_M;
        let lift = if lowering {
            s.release_lift_m
        } else {
            s.carry_lift_m
        };
        let bottom = if lowering {
            floor + lift
        } else {
            TABLE_TOP_Z_M + lift
        };
        // The bottle's centre over the basket's centre.
        Vector3::new(
            basket.x,
            basket.y,
            bottom + BOTTLE_HEIGHT_M / 2.0 + s.grasp_above_centre_m,
        )
    }

    /// Head yaw and pitch that point the rig's optical axis at `target` with the body at `q`.
    fn aim_head(&mut self, q: &[f64], target: &Vector3<f64>) -> (f64, f64) {
        let mut qq = q.to_vec();
        qq[self.head[0]] = 0.0;
        qq[self.head[1]] = 0.0;
        self.pose(&qq);
        // The neck's frame with the head at zero.
        let neck = self
            .data
            .model()
            .name_to_id(MjtObjBase::mjOBJ_BODY, "neck")
            .expect("checked model has a neck");
        let p = Vector3::from(self.data.xpos()[neck]);
        let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            self.data.xquat()[neck][0],
            self.data.xquat()[neck][1],
            self.data.xquat()[neck][2],
            self.data.xquat()[neck][3],
        ));
        let local = r.inverse() * (target - p - r * Vector3::new(0.0, 0.0, 0.13));
        let yaw = local.y.atan2(local.x);
        let pitch =
            (-local.z).atan2((local.x * local.x + local.y * local.y).sqrt()) - CAMERA_TILT_RAD;
        let [ylo, yhi] = self.limits[self.head[0]];
        let [plo, phi] = self.limits[self.head[1]];
        (
            yaw.clamp(ylo + 0.03, yhi - 0.03),
            pitch.clamp(plo + 0.03, phi - 0.03),
        )
    }
}

fn toward(from: f64, to: f64, max_step: f64) -> f64 {
    from + (to - from).clamp(-max_step, max_step)
}
