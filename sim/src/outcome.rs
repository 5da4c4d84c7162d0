//! What one lockstep episode did ([`EpisodeResult`], `eatrctl sim episode --json`): plain
//! data, so that the evaluation's bookkeeping ([`crate::eval`]) reads it without MuJoCo.

use crate::episode::{BasketColour, Side};

/// One subtask's outcome.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SubtaskResult {
    pub name: String,
    pub done: bool,
    /// Episode time when it was done, s.
    pub t_s: Option<f64>,
}

/// One episode's outcome (`eatrctl sim episode --json` prints it).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpisodeResult {
    /// The policy that drove it (`expert`, or the network's model id).
    pub policy: String,
    pub seed: u64,
    pub condition: String,
    pub positions: String,
    /// The instruction that named the basket the episode is judged against (the last to
    /// name one), and every instruction given, in order.
    pub instruction: String,
    pub instructions: Vec<String>,
    /// The bottle rests in the instructed basket and the arms are back home.
    pub success: bool,
    /// The bottle was grasped at some point.
    pub grasp: bool,
    /// Where the bottle rests at the end.
    pub placed_in: Option<BasketColour>,
    pub returned: bool,
    pub t_grasp_s: Option<f64>,
    /// The closest either gripper came to the bottle's axis over the episode, m, and the
    /// highest the bottle was lifted, m: how near a policy that did not succeed came.
    pub min_hand_to_bottle_m: f64,
    pub max_bottle_lift_m: f64,
    /// The gripper that came closest (`null` for an episode of no tick), and the hand the
    /// expert grasps with in this scene when the task names the basket only after the grasp
    /// (the right one, unless the bottle lies outside the ID region on the left): the two
    /// differing says a policy reached with another hand than its demonstrations.
    pub nearest_hand: Option<Side>,
    pub expert_hand: Side,
    /// Episode time to success, s.
    pub t_total_s: Option<f64>,
    pub subtasks: Vec<SubtaskResult>,
    /// Simulated time run, s, and the wall time it took.
    pub sim_s: f64,
    pub wall_s: f64,
    pub chunks_accepted: u64,
    pub chunks_rejected: u64,
    pub executor_clamps: u64,
    /// The clamps by kind (`pos`, `vel`, `acc`) and the joints clamped most (at most three,
    /// by name, with their counts of every kind): where a policy pushed against the limits.
    pub executor_clamps_by_kind: std::collections::BTreeMap<&'static str, u64>,
    pub most_clamped_joints: Vec<(String, u64)>,
    /// The policy's phase at the end (the expert's; `null` for a policy without phases).
    pub final_phase: Option<&'static str>,
    /// The policy's phases and when each began (episode time, s); empty without phases.
    pub phases: Vec<(&'static str, f64)>,
}
