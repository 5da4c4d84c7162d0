//! The method's evaluation in the task world (`eatrctl sim eval`, paper "Evaluation
//! protocol"): which trials are run, what each one records, and the metrics over them —
//! full-task, grasp and stage success, ID and OOD stage success, semantic compliance and
//! occlusion recovery, each with its Wilson 95% interval. Pure bookkeeping: the caller runs
//! the trials (lockstep episodes) and hands their outcomes in.
//!
//! ```
//! use eatr_sim::eval::{plan_trials, InstructionChoice, PositionChoice, Rate};
//!
//! let plan = plan_trials(100, 4, PositionChoice::Both, InstructionChoice::Colour).unwrap();
//! // ID and OOD alternate; each pair of positions gets each basket once.
//! assert_eq!(plan[0].positions.as_str(), "id");
//! assert_eq!(plan[1].positions.as_str(), "ood");
//! assert_eq!(plan[2].place_instruction.as_deref(), Some("put the bottle in the blue basket"));
//! let rate = Rate::of(3, 4);
//! assert_eq!(rate.rate, Some(0.75));
//! assert!(rate.lo.unwrap() < 0.75 && rate.hi.unwrap() > 0.75);
//! ```

use std::fmt;
use std::str::FromStr;

use crate::episode::{BasketColour, Condition, EpisodeSpec, PositionSet, Side};
use crate::instruction::{basket_target, BasketTarget};
use crate::outcome::{EpisodeResult, SubtaskResult};
use crate::SimError;

/// The most trials one evaluation runs.
pub const MAX_TRIALS: usize = 10_000;

/// Recovery under occlusion: a lift within this long of the trial's start (the bottle placed
/// at the occluded position), s — the method's timeout.
pub const RECOVERY_TIMEOUT_S: f64 = 90.0;

/// The normal quantile of a two-sided 95% interval.
const Z_95: f64 = 1.959_963_984_540_054;

/// Which bottle positions the trials use (`--positions`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PositionChoice {
    Id,
    Ood,
    /// ID and OOD alternately, trial by trial: an even split, as the method's protocol.
    Both,
}

/// What the `place` subtask's instruction names (`--instructions`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InstructionChoice {
    /// The task file's instruction, unchanged.
    Task,
    /// The basket on a side: left and right in turn.
    Side,
    /// The basket of a colour: red and blue in turn.
    Colour,
    /// Side and colour instructions in turn.
    Both,
}

/// The kind of basket an instruction names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InstructionKind {
    Side,
    Colour,
}

impl PositionChoice {
    pub fn as_str(self) -> &'static str {
        match self {
            PositionChoice::Id => "id",
            PositionChoice::Ood => "ood",
            PositionChoice::Both => "both",
        }
    }
}

impl FromStr for PositionChoice {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s {
            "id" => Ok(PositionChoice::Id),
            "ood" => Ok(PositionChoice::Ood),
            "both" => Ok(PositionChoice::Both),
            _ => Err(SimError::bad(
                "--positions",
                format!("{s:?} is not one of id, ood, both"),
            )),
        }
    }
}

impl fmt::Display for PositionChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl InstructionChoice {
    pub fn as_str(self) -> &'static str {
        match self {
            InstructionChoice::Task => "task",
            InstructionChoice::Side => "side",
            InstructionChoice::Colour => "colour",
            InstructionChoice::Both => "both",
        }
    }
}

impl InstructionChoice {
    /// The `place` instruction of the `k`-th trial (or demonstration run) of a set: the
    /// two baskets in turn, side and colour in turn for [`InstructionChoice::Both`];
    /// `None` for the task's own.
    pub fn place_instruction(self, k: usize) -> Option<&'static str> {
        match self {
            InstructionChoice::Task => None,
            InstructionChoice::Side => Some(place_instruction(InstructionKind::Side, k % 2 == 1)),
            InstructionChoice::Colour => {
                Some(place_instruction(InstructionKind::Colour, k % 2 == 1))
            }
            InstructionChoice::Both => {
                let kind = if k.is_multiple_of(2) {
                    InstructionKind::Side
                } else {
                    InstructionKind::Colour
                };
                Some(place_instruction(kind, (k / 2) % 2 == 1))
            }
        }
    }
}

impl FromStr for InstructionChoice {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s {
            "task" => Ok(InstructionChoice::Task),
            "side" => Ok(InstructionChoice::Side),
            "colour" | "color" => Ok(InstructionChoice::Colour),
            "both" => Ok(InstructionChoice::Both),
            _ => Err(SimError::bad(
                "--instructions",
                format!("{s:?} is not one of task, side, colour, both"),
            )),
        }
    }
}

impl fmt::Display for InstructionChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One trial to run: its scene and what the `place` subtask is told.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialPlan {
    /// 0-based, in the order the trials are reported.
    pub index: usize,
    /// The scene's seed (`sim episode --seed`): trial `index` of an evaluation from seed `S`
    /// is scene `S + index`, the same for every policy.
    pub seed: u64,
    pub positions: PositionSet,
    /// `None`: the task's own.
    pub place_instruction: Option<String>,
}

/// The `place` instruction naming a basket by side or by colour.
pub fn place_instruction(kind: InstructionKind, second: bool) -> &'static str {
    match (kind, second) {
        (InstructionKind::Side, false) => "put the bottle in the left basket",
        (InstructionKind::Side, true) => "put the bottle in the right basket",
        (InstructionKind::Colour, false) => "put the bottle in the red basket",
        (InstructionKind::Colour, true) => "put the bottle in the blue basket",
    }
}

/// The trials of an evaluation from `seed`: scenes `seed, seed + 1, ...`; with
/// [`PositionChoice::Both`] ID and OOD alternate, and within each position set the
/// instructions cycle (side and colour in turn for [`InstructionChoice::Both`], each with
/// its two baskets in turn), so every combination is as evenly split as `trials` allows.
pub fn plan_trials(
    seed: u64,
    trials: usize,
    positions: PositionChoice,
    instructions: InstructionChoice,
) -> Result<Vec<TrialPlan>, SimError> {
    if trials == 0 || trials > MAX_TRIALS {
        return Err(SimError::bad(
            "--trials",
            format!("must be 1..={MAX_TRIALS}, got {trials}"),
        ));
    }
    if seed.checked_add(trials as u64 - 1).is_none() {
        return Err(SimError::bad(
            "--seed",
            format!("{seed} + {trials} trials overflows"),
        ));
    }
    Ok((0..trials)
        .map(|index| {
            let (positions, k) = match positions {
                PositionChoice::Id => (PositionSet::Id, index),
                PositionChoice::Ood => (PositionSet::Ood, index),
                PositionChoice::Both => (
                    if index.is_multiple_of(2) {
                        PositionSet::Id
                    } else {
                        PositionSet::Ood
                    },
                    index / 2,
                ),
            };
            TrialPlan {
                index,
                seed: seed + index as u64,
                positions,
                place_instruction: instructions.place_instruction(k).map(str::to_string),
            }
        })
        .collect())
}

/// What one trial did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Trial {
    pub seed: u64,
    pub positions: PositionSet,
    /// The instruction that named the basket (the `place` subtask's).
    pub instruction: String,
    pub instruction_kind: InstructionKind,
    /// The bottle rests in the instructed basket and the arms are back home.
    pub success: bool,
    /// The bottle was lifted in a gripper at some point.
    pub grasp: bool,
    /// Where the bottle rests at the end: `"red"`, `"blue"` or null.
    pub placed_in: Option<BasketColour>,
    /// The basket the instruction names in this scene.
    pub instructed: BasketColour,
    pub returned: bool,
    pub t_grasp_s: Option<f64>,
    pub t_total_s: Option<f64>,
    /// Occluded condition: the time of the lift when it came within
    /// [`RECOVERY_TIMEOUT_S`]; null otherwise (and in every other condition).
    pub recovery_s: Option<f64>,
    /// Operator interventions (none in simulation; the method allows two per trial).
    pub interventions: u32,
    pub subtasks: Vec<SubtaskResult>,
    pub min_hand_to_bottle_m: f64,
    pub max_bottle_lift_m: f64,
    /// The gripper that came closest to the bottle, and the hand the expert grasps with in
    /// this scene (`sim episode`'s fields of the same names).
    pub nearest_hand: Option<Side>,
    pub expert_hand: Side,
    /// Wall time the trial took, s.
    pub wall_s: f64,
    /// What the running system measured of itself over a live trial (`--live`); absent in
    /// lockstep, where the policy is charged a fixed time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub live: Option<LiveStats>,
}

/// A live trial's policy and executor as their health showed them over the trial (from the
/// first subtask's start to the end; start-up not counted).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LiveStats {
    /// Chunks the policy published, and their rate over the trial, Hz.
    pub policy_chunks: u64,
    pub policy_rate_hz: f64,
    /// Policy cycles longer than the policy's period, and periods skipped by a late wake-up.
    pub policy_overruns: u64,
    pub policy_missed_periods: u64,
    /// Observation to chunk at the end of the trial (the role's recent window), ms.
    pub policy_latency_ms_p50: f64,
    pub policy_latency_ms_p99: f64,
    /// Executor ticks past their deadline over the trial.
    pub executor_deadline_misses: u64,
}

impl Trial {
    /// The trial of `plan` from its lockstep episode in `condition`; `instruction` is the
    /// `place` instruction in force (the plan's, else the task's).
    pub fn from_episode(
        plan: &TrialPlan,
        condition: Condition,
        instruction: &str,
        episode: &EpisodeResult,
    ) -> Result<Trial, SimError> {
        let target = basket_target(instruction).ok_or_else(|| {
            SimError::bad(
                "place instruction",
                format!("{instruction:?} names no basket"),
            )
        })?;
        let spec = EpisodeSpec::sample(plan.seed, condition, plan.positions);
        let recovery_s = match condition {
            Condition::Occluded => episode.t_grasp_s.filter(|&t| t <= RECOVERY_TIMEOUT_S),
            _ => None,
        };
        Ok(Trial {
            seed: plan.seed,
            positions: plan.positions,
            instruction: instruction.to_string(),
            instruction_kind: match target {
                BasketTarget::Side(_) => InstructionKind::Side,
                BasketTarget::Colour(_) => InstructionKind::Colour,
            },
            success: episode.success,
            grasp: episode.grasp,
            placed_in: episode.placed_in,
            instructed: target.colour(&spec),
            returned: episode.returned,
            t_grasp_s: episode.t_grasp_s,
            t_total_s: episode.t_total_s,
            recovery_s,
            interventions: 0,
            subtasks: episode.subtasks.clone(),
            min_hand_to_bottle_m: episode.min_hand_to_bottle_m,
            max_bottle_lift_m: episode.max_bottle_lift_m,
            nearest_hand: episode.nearest_hand,
            expert_hand: episode.expert_hand,
            wall_s: episode.wall_s,
            live: None,
        })
    }
}

/// A rate with its Wilson 95% interval; `rate`, `lo` and `hi` are null when `n` is 0.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Rate {
    pub rate: Option<f64>,
    pub lo: Option<f64>,
    pub hi: Option<f64>,
    /// Trials it is over, and how many of them count.
    pub n: usize,
    pub k: usize,
}

impl Rate {
    /// `k` of `n`, with the Wilson score interval at 95%.
    pub fn of(k: usize, n: usize) -> Rate {
        if n == 0 {
            return Rate {
                rate: None,
                lo: None,
                hi: None,
                n,
                k,
            };
        }
        let (nf, p) = (n as f64, k as f64 / n as f64);
        let z2 = Z_95 * Z_95;
        let centre = (p + z2 / (2.0 * nf)) / (1.0 + z2 / nf);
        let half = Z_95 * (p * (1.0 - p) / nf + z2 / (4.0 * nf * nf)).sqrt() / (1.0 + z2 / nf);
        Rate {
            rate: Some(p),
            // At k = 0 and k = n the bound is exactly 0 or 1 (no float dust).
            lo: Some(if k == 0 {
                0.0
            } else {
                (centre - half).max(0.0)
            }),
            hi: Some(if k == n {
                1.0
            } else {
                (centre + half).min(1.0)
            }),
            n,
            k,
        }
    }

    /// The method's stage success: the mean of the grasp and full-task rates over the same
    /// trials, its interval the mean of theirs (the two outcomes of a trial are not
    /// independent, so they are not pooled into one binomial). `k` counts both outcomes.
    pub fn stage(grasp: Rate, full: Rate) -> Rate {
        let mean = |a: Option<f64>, b: Option<f64>| Some((a? + b?) / 2.0);
        Rate {
            rate: mean(grasp.rate, full.rate),
            lo: mean(grasp.lo, full.lo),
            hi: mean(grasp.hi, full.hi),
            n: grasp.n,
            k: grasp.k + full.k,
        }
    }
}

/// The method's metrics over a set of trials.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Summary {
    pub trials: usize,
    pub full_task_success: Rate,
    pub grasp_success: Rate,
    pub stage_success: Rate,
    pub id_stage_success: Rate,
    pub ood_stage_success: Rate,
    pub id_grasp_success: Rate,
    pub ood_grasp_success: Rate,
    /// Over the trials that placed the bottle in a basket: it is the instructed one.
    pub semantic_compliance: Rate,
    pub side_compliance: Rate,
    pub colour_compliance: Rate,
    /// Occluded condition only (`n` 0 otherwise): a lift within [`RECOVERY_TIMEOUT_S`].
    pub recovery_success: Rate,
    /// Over all trials: the gripper that came closest to the bottle is the one the expert
    /// grasps with in that scene — where a policy that fails `grasp` went wrong.
    pub hand_as_expert: Rate,
    /// Mean recovery time over the recovered trials, s; null when none recovered.
    pub mean_recovery_time_s: Option<f64>,
    /// Mean times over the trials that reached them, s.
    pub mean_t_grasp_s: Option<f64>,
    pub mean_t_total_s: Option<f64>,
}

fn count(trials: &[&Trial], pass: impl Fn(&Trial) -> bool) -> Rate {
    Rate::of(trials.iter().filter(|t| pass(t)).count(), trials.len())
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

impl Summary {
    /// The metrics over `trials`, run in `condition`.
    pub fn of(trials: &[Trial], condition: Condition) -> Summary {
        let all: Vec<&Trial> = trials.iter().collect();
        let of_set = |set: PositionSet| -> Vec<&Trial> {
            trials.iter().filter(|t| t.positions == set).collect()
        };
        let (id, ood) = (of_set(PositionSet::Id), of_set(PositionSet::Ood));
        let stage =
            |set: &[&Trial]| Rate::stage(count(set, |t| t.grasp), count(set, |t| t.success));
        let placed = |kind: Option<InstructionKind>| -> Vec<&Trial> {
            trials
                .iter()
                .filter(|t| t.placed_in.is_some() && kind.is_none_or(|k| t.instruction_kind == k))
                .collect()
        };
        let complied = |t: &Trial| t.placed_in == Some(t.instructed);
        let occluded: Vec<&Trial> = match condition {
            Condition::Occluded => all.clone(),
            _ => Vec::new(),
        };
        let full = count(&all, |t| t.success);
        let grasp = count(&all, |t| t.grasp);
        Summary {
            trials: trials.len(),
            full_task_success: full,
            grasp_success: grasp,
            stage_success: Rate::stage(grasp, full),
            id_stage_success: stage(&id),
            ood_stage_success: stage(&ood),
            id_grasp_success: count(&id, |t| t.grasp),
            ood_grasp_success: count(&ood, |t| t.grasp),
            semantic_compliance: count(&placed(None), complied),
            side_compliance: count(&placed(Some(InstructionKind::Side)), complied),
            colour_compliance: count(&placed(Some(InstructionKind::Colour)), complied),
            recovery_success: count(&occluded, |t| t.recovery_s.is_some()),
            hand_as_expert: count(&all, |t| t.nearest_hand == Some(t.expert_hand)),
            mean_recovery_time_s: mean(occluded.iter().filter_map(|t| t.recovery_s)),
            mean_t_grasp_s: mean(trials.iter().filter_map(|t| t.t_grasp_s)),
            mean_t_total_s: mean(trials.iter().filter_map(|t| t.t_total_s)),
        }
    }
}

/// `sim eval --out F.json`: the evaluation's settings, every trial and the summary.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Report {
    /// `expert` or the network's model id.
    pub policy: String,
    /// The weights file, for a network.
    pub weights: Option<String>,
    pub seed: u64,
    pub condition: String,
    pub positions: String,
    pub instructions: String,
    pub timeout_s: f64,
    /// The policy time charged per step in lockstep, ms; `null` live (the policy's own).
    pub latency_ms: Option<f64>,
    /// `lockstep`: world, policy and executor stepped together in simulated time; `live`:
    /// through the running system in real time (`--live`).
    pub mode: &'static str,
    pub trials: Vec<Trial>,
    pub summary: Summary,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(positions: PositionSet, grasp: bool, success: bool) -> Trial {
        Trial {
            seed: 0,
            positions,
            instruction: "put the bottle in the red basket".into(),
            instruction_kind: InstructionKind::Colour,
            success,
            grasp,
            placed_in: success.then_some(BasketColour::Red),
            instructed: BasketColour::Red,
            returned: success,
            t_grasp_s: grasp.then_some(10.0),
            t_total_s: success.then_some(20.0),
            recovery_s: None,
            interventions: 0,
            subtasks: Vec::new(),
            min_hand_to_bottle_m: 0.0,
            max_bottle_lift_m: 0.0,
            nearest_hand: Some(Side::Left),
            expert_hand: if grasp { Side::Left } else { Side::Right },
            wall_s: 1.0,
            live: None,
        }
    }

    #[test]
    fn wilson_intervals_match_their_closed_form() {
        // 8 of 20: the textbook values (e.g. Newcombe 1998) 0.2188 .. 0.6134.
        let r = Rate::of(8, 20);
        assert!((r.lo.unwrap() - 0.2188).abs() < 5e-4, "{r:?}");
        assert!((r.hi.unwrap() - 0.6134).abs() < 5e-4, "{r:?}");
        // 0 of 10 and 10 of 10 stay inside [0, 1], with a one-sided width.
        let none = Rate::of(0, 10);
        assert_eq!((none.rate, none.lo), (Some(0.0), Some(0.0)));
        assert!((none.hi.unwrap() - 0.2775).abs() < 5e-4, "{none:?}");
        let all = Rate::of(10, 10);
        assert_eq!(all.hi, Some(1.0));
        assert!((all.lo.unwrap() - 0.7225).abs() < 5e-4, "{all:?}");
        let empty = Rate::of(0, 0);
        assert_eq!(
            (empty.rate, empty.lo, empty.hi, empty.n),
            (None, None, None, 0)
        );
    }

    #[test]
    fn stage_success_is_the_mean_of_grasp_and_full_task() {
        let trials = [
            trial(PositionSet::Id, true, true),
            trial(PositionSet::Id, true, false),
            trial(PositionSet::Ood, false, false),
            trial(PositionSet::Ood, true, false),
        ];
        let s = Summary::of(&trials, Condition::Clean);
        assert_eq!(s.grasp_success.rate, Some(0.75));
        assert_eq!(s.full_task_success.rate, Some(0.25));
        assert_eq!(s.stage_success.rate, Some(0.5));
        assert_eq!(s.id_stage_success.rate, Some(0.75));
        assert_eq!(s.ood_stage_success.rate, Some(0.25));
        assert_eq!(s.ood_grasp_success.rate, Some(0.5));
        // Compliance only over trials that placed the bottle; none recovered outside occlusion.
        assert_eq!(s.semantic_compliance.n, 1);
        assert_eq!(s.recovery_success.n, 0);
        assert_eq!(s.recovery_success.rate, None);
        assert_eq!(s.mean_recovery_time_s, None);
        assert_eq!(
            s.hand_as_expert.k, 3,
            "the three that grasped took the expert's hand"
        );
    }

    #[test]
    fn plans_split_positions_and_instructions_evenly() {
        let plan = plan_trials(7, 8, PositionChoice::Both, InstructionChoice::Both).unwrap();
        assert_eq!(
            plan.iter().map(|p| p.seed).collect::<Vec<_>>(),
            (7..15).collect::<Vec<_>>()
        );
        for set in [PositionSet::Id, PositionSet::Ood] {
            let mut texts: Vec<&str> = plan
                .iter()
                .filter(|p| p.positions == set)
                .map(|p| p.place_instruction.as_deref().unwrap())
                .collect();
            texts.sort_unstable();
            assert_eq!(
                texts,
                [
                    "put the bottle in the blue basket",
                    "put the bottle in the left basket",
                    "put the bottle in the red basket",
                    "put the bottle in the right basket"
                ],
                "{set:?}"
            );
        }
        let task = plan_trials(0, 3, PositionChoice::Ood, InstructionChoice::Task).unwrap();
        assert!(task
            .iter()
            .all(|p| p.place_instruction.is_none() && p.positions == PositionSet::Ood));
        assert!(plan_trials(u64::MAX, 2, PositionChoice::Id, InstructionChoice::Task).is_err());
        assert!(plan_trials(0, 0, PositionChoice::Id, InstructionChoice::Task).is_err());
        assert!("sideways".parse::<InstructionChoice>().is_err());
    }
}
