//! The method's study (issue 17, `eatrctl sim report`): every configuration and the expert,
//! each evaluated by `sim eval` on the same trials, pooled over its training seeds into the
//! method's four tables — the main comparison, the ablation, position generalisation with
//! semantic compliance, and occlusion recovery. Pure: the caller reads the evaluation files
//! and writes what this returns.
//!
//! ```
//! use eatr_sim::study::Study;
//! use eatr_sim::Condition;
//!
//! let study = Study::new(vec![]).unwrap();
//! // No evaluations yet: every cell of every table is empty, and says so.
//! let table = study.main_table(Condition::Clean);
//! assert_eq!(table.rows.len(), 6);
//! assert!(table.rows.iter().all(|(_, cells)| cells.iter().all(|c| c == "—")));
//! ```

use std::collections::BTreeMap;

use crate::eval::{Rate, Summary, Trial};
use crate::{Condition, SimError};

/// The configurations of the method's main comparison, in its order.
pub const MAIN: [&str; 5] = ["mono", "wide", "gr00t", "stereopolicy", "eatr"];
/// The configurations of its ablation.
pub const ABLATION: [&str; 5] = ["main-xattn", "cvat", "cvat-flat", "stereo-route", "eatr"];
/// All nine, in the order of the method's position and semantic table (the config's order).
pub const ALL: [&str; 9] = eatr_rt_config::MODEL_VARIANTS;
/// The scripted, privileged policy every table ends with: the task's ceiling.
pub const EXPERT: &str = "expert";

/// The method's name of a configuration.
pub fn display_name(label: &str) -> &str {
    match label {
        "mono" => "GR00T-Mono",
        "wide" => "GR00T-Wide",
        "gr00t" => "GR00T",
        "stereopolicy" => "StereoPolicy",
        "main-xattn" => "Main-XAttn",
        "cvat" => "CVAT",
        "cvat-flat" => "CVAT-Flat",
        "stereo-route" => "Stereo-Route",
        "eatr" => "EATR-Stereo",
        "expert" => "expert (privileged)",
        other => other,
    }
}

/// The settings of one `sim eval` run, as its `--out` file holds them (the summary is not
/// read back: it is recomputed from the trials, pooled).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct EvalFile {
    pub policy: String,
    #[serde(default)]
    pub weights: Option<String>,
    pub seed: u64,
    pub condition: Condition,
    pub positions: String,
    pub instructions: String,
    pub timeout_s: f64,
    /// `null` for a live evaluation (no charged latency).
    pub latency_ms: Option<f64>,
    pub trials: Vec<Trial>,
}

/// One evaluation of the study: which configuration, which training seed, what it did.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// A variant's name (`eatr`, `cvat-flat`, ...) or `expert`.
    pub label: String,
    /// The training seed of the weights; none for the expert.
    pub train_seed: Option<u64>,
    /// Where it was read from, for messages.
    pub source: String,
    pub file: EvalFile,
}

impl Evaluation {
    /// The evaluation in a file named `<label>.seed<k>.<condition>.json` (a network) or
    /// `expert.<condition>.json`, as `tools/study/run.sh` writes them.
    pub fn parse(file_name: &str, json: &str) -> Result<Evaluation, SimError> {
        let bad = |why: String| SimError::bad(file_name, why);
        let stem = file_name
            .strip_suffix(".json")
            .ok_or_else(|| bad("is not a .json file".into()))?;
        let parts: Vec<&str> = stem.split('.').collect();
        let (label, train_seed, condition) = match parts.as_slice() {
            [label, seed, condition] => {
                let seed = seed
                    .strip_prefix("seed")
                    .and_then(|s| s.parse::<u64>().ok())
                    .ok_or_else(|| bad(format!("`{seed}` is not seed<k>")))?;
                (*label, Some(seed), *condition)
            }
            [label, condition] if *label == EXPERT => (*label, None, *condition),
            _ => {
                return Err(bad(
                    "is named neither <variant>.seed<k>.<condition>.json nor \
                     expert.<condition>.json"
                        .into(),
                ))
            }
        };
        if label != EXPERT && !ALL.contains(&label) {
            return Err(bad(format!(
                "`{label}` is not one of the configurations ({})",
                ALL.join(", ")
            )));
        }
        let file: EvalFile = serde_json::from_str(json)
            .map_err(|e| bad(format!("is not a `sim eval` report: {e}")))?;
        let named: Condition = condition.parse()?;
        if named != file.condition {
            return Err(bad(format!(
                "is named for the {} condition but holds {} trials",
                named.as_str(),
                file.condition.as_str()
            )));
        }
        if (label == EXPERT) != (file.policy == EXPERT) {
            return Err(bad(format!(
                "is named `{label}` but its policy is `{}`",
                file.policy
            )));
        }
        if file.trials.is_empty() {
            return Err(bad("has no trials".into()));
        }
        Ok(Evaluation {
            label: label.to_string(),
            train_seed,
            source: file_name.to_string(),
            file,
        })
    }
}

/// A table of the report: a caption, column headers and one row per configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    pub caption: String,
    pub columns: Vec<String>,
    pub rows: Vec<(String, Vec<String>)>,
    /// Where a difference between EATR-Stereo and another configuration is inside the 95%
    /// intervals (or outside them), one sentence each.
    pub remarks: Vec<String>,
}

impl Table {
    /// GitHub-flavoured Markdown.
    pub fn markdown(&self) -> String {
        let mut out = String::new();
        out.push_str(&format!("| Method | {} |\n", self.columns.join(" | ")));
        out.push_str(&format!("|---|{}\n", "---|".repeat(self.columns.len())));
        for (name, cells) in &self.rows {
            out.push_str(&format!("| {name} | {} |\n", cells.join(" | ")));
        }
        out
    }
}

/// A table column: its header, the metric it shows and how a cell writes it
/// ([`rate_cell`], or [`stage_cell`] for a stage rate, which has no count of its own).
type Column = (&'static str, fn(&Summary) -> Rate, fn(Rate) -> String);

/// `labels`, then the expert: the rows of every table, in order.
pub fn with_expert(labels: &[&'static str]) -> Vec<&'static str> {
    labels
        .iter()
        .copied()
        .chain(std::iter::once(EXPERT))
        .collect()
}

/// The evaluations of a study, grouped by configuration and condition.
#[derive(Debug, Clone, Default)]
pub struct Study {
    groups: BTreeMap<(String, Condition), Vec<Evaluation>>,
}

/// The metrics of one configuration in one condition: pooled over its training seeds, and
/// each seed's own.
#[derive(Debug, Clone, PartialEq)]
pub struct Pooled {
    pub summary: Summary,
    pub per_seed: Vec<(Option<u64>, Summary)>,
    pub trials: Vec<Trial>,
}

impl Study {
    /// A study of `evaluations`. Every evaluation of one condition must have run the same
    /// trials — seeds, positions, instructions, timeout, charged latency — or the tables
    /// would compare different things; a configuration's training seed may appear once.
    pub fn new(evaluations: Vec<Evaluation>) -> Result<Study, SimError> {
        let mut first: BTreeMap<Condition, &Evaluation> = BTreeMap::new();
        for evaluation in &evaluations {
            match first.get(&evaluation.file.condition) {
                Some(reference) => check_same_trials(reference, evaluation)?,
                None => {
                    first.insert(evaluation.file.condition, evaluation);
                }
            }
        }
        let mut groups: BTreeMap<(String, Condition), Vec<Evaluation>> = BTreeMap::new();
        for evaluation in evaluations {
            let condition = evaluation.file.condition;
            let group = groups
                .entry((evaluation.label.clone(), condition))
                .or_default();
            if group.iter().any(|e| e.train_seed == evaluation.train_seed) {
                return Err(SimError::bad(
                    &evaluation.source,
                    format!(
                        "a second evaluation of {} with the same training seed in the {} \
                         condition",
                        evaluation.label,
                        condition.as_str()
                    ),
                ));
            }
            group.push(evaluation);
        }
        for group in groups.values_mut() {
            group.sort_by_key(|e| e.train_seed);
        }
        Ok(Study { groups })
    }

    /// How many evaluations there are.
    pub fn len(&self) -> usize {
        self.groups.values().map(Vec::len).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The conditions any configuration was evaluated in.
    pub fn conditions(&self) -> Vec<Condition> {
        let mut out: Vec<Condition> = self.groups.keys().map(|(_, c)| *c).collect();
        out.sort();
        out.dedup();
        out
    }

    /// Every evaluation, in file-name order of configuration.
    pub fn evaluations(&self) -> impl Iterator<Item = &Evaluation> {
        self.groups.values().flatten()
    }

    /// One configuration's metrics in `condition`, pooled over its training seeds (its
    /// trials side by side: each seed ran the same scenes).
    pub fn pooled(&self, label: &str, condition: Condition) -> Option<Pooled> {
        let group = self.groups.get(&(label.to_string(), condition))?;
        let trials: Vec<Trial> = group
            .iter()
            .flat_map(|e| e.file.trials.iter().cloned())
            .collect();
        Some(Pooled {
            summary: Summary::of(&trials, condition),
            per_seed: group
                .iter()
                .map(|e| (e.train_seed, Summary::of(&e.file.trials, condition)))
                .collect(),
            trials,
        })
    }

    /// The main comparison: full-task, grasp, stage, ID and OOD stage success.
    pub fn main_table(&self, condition: Condition) -> Table {
        let mut table = self.rate_table(
            &MAIN,
            condition,
            &[
                ("Full-task success", |s| s.full_task_success, rate_cell),
                ("Grasp success", |s| s.grasp_success, rate_cell),
                ("Stage success", |s| s.stage_success, stage_cell),
                ("ID stage success", |s| s.id_stage_success, stage_cell),
                ("OOD stage success", |s| s.ood_stage_success, stage_cell),
            ],
        );
        table.caption = format!(
            "Main comparison, {} condition: the baselines and EATR-Stereo.",
            condition.as_str()
        );
        table.remarks = self.remarks(&MAIN, condition, "full-task success", |s| {
            s.full_task_success
        });
        table
    }

    /// The ablation: full-task, grasp and stage success.
    pub fn ablation_table(&self, condition: Condition) -> Table {
        let mut table = self.rate_table(
            &ABLATION,
            condition,
            &[
                ("Full-task success", |s| s.full_task_success, rate_cell),
                ("Grasp success", |s| s.grasp_success, rate_cell),
                ("Stage success", |s| s.stage_success, stage_cell),
            ],
        );
        table.caption = format!(
            "Ablation, {} condition: primary-token preservation, the CVAT stream and \
             body-segmented routing.",
            condition.as_str()
        );
        table.remarks = self.remarks(&ABLATION, condition, "full-task success", |s| {
            s.full_task_success
        });
        table
    }

    /// Position generalisation and semantic compliance: ID and OOD grasp success, the gap
    /// in percentage points, compliance with side and with colour instructions.
    pub fn position_semantic_table(&self, condition: Condition) -> Table {
        let columns = [
            "ID grasp",
            "OOD grasp",
            "Gap (pp)",
            "Left/Right compliance",
            "Colour compliance",
        ];
        let rows = self.rows(&ALL, condition, columns.len(), |p| {
            let s = &p.summary;
            let gap = match (s.id_grasp_success.rate, s.ood_grasp_success.rate) {
                (Some(id), Some(ood)) => format!("{:.1}", 100.0 * (id - ood)),
                _ => "—".into(),
            };
            vec![
                rate_cell(s.id_grasp_success),
                rate_cell(s.ood_grasp_success),
                gap,
                rate_cell(s.side_compliance),
                rate_cell(s.colour_compliance),
            ]
        });
        Table {
            caption: format!(
                "Position generalisation and semantic compliance, {} condition. Compliance is \
                 over the trials that placed the bottle in a basket.",
                condition.as_str()
            ),
            columns: columns.iter().map(|c| c.to_string()).collect(),
            rows,
            remarks: self.remarks(&ALL, condition, "OOD grasp success", |s| {
                s.ood_grasp_success
            }),
        }
    }

    /// Occlusion recovery: a lift within 90 s, and the mean time over the recovered trials.
    pub fn occlusion_table(&self) -> Table {
        let condition = Condition::Occluded;
        let rows = self.rows(&ALL, condition, 3, |p| {
            vec![
                rate_cell(p.summary.recovery_success),
                p.summary
                    .mean_recovery_time_s
                    .map_or("—".into(), |t| format!("{t:.1}")),
                rate_cell(p.summary.full_task_success),
            ]
        });
        Table {
            caption: "Severe asymmetric-occlusion recovery: the bottle hidden in the primary \
                      view, partly visible in the auxiliary one. Mean time over the recovered \
                      trials only; a recovery is a lift within 90 s."
                .into(),
            columns: vec![
                "Recovery success".into(),
                "Mean time (s)".into(),
                "Full-task success".into(),
            ],
            rows,
            remarks: self.remarks(&ALL, condition, "recovery success", |s| s.recovery_success),
        }
    }

    /// One row per configuration of `labels` and the expert: `cells` of its pooled metrics,
    /// or `width` dashes where it has not been evaluated in `condition`.
    fn rows(
        &self,
        labels: &[&'static str],
        condition: Condition,
        width: usize,
        cells: impl Fn(&Pooled) -> Vec<String>,
    ) -> Vec<(String, Vec<String>)> {
        with_expert(labels)
            .into_iter()
            .map(|label| {
                let cells = match self.pooled(label, condition) {
                    None => vec!["—".to_string(); width],
                    Some(p) => cells(&p),
                };
                (display_name(label).to_string(), cells)
            })
            .collect()
    }

    fn rate_table(
        &self,
        labels: &[&'static str],
        condition: Condition,
        columns: &[Column],
    ) -> Table {
        let rows = self.rows(labels, condition, columns.len() + 1, |p| {
            let mut cells: Vec<String> = columns
                .iter()
                .map(|(_, metric, cell)| cell(metric(&p.summary)))
                .collect();
            cells.push(per_seed_cell(p, columns[0].1));
            cells
        });
        let mut header: Vec<String> = columns.iter().map(|(name, ..)| name.to_string()).collect();
        header.push(format!("{} per training seed", columns[0].0));
        Table {
            caption: String::new(),
            columns: header,
            rows,
            remarks: Vec::new(),
        }
    }

    /// EATR-Stereo against each other configuration of `labels` on one metric: the
    /// difference is "inside the intervals" when the two Wilson 95% intervals overlap (a
    /// conservative reading: overlapping intervals do not prove equality, and separate ones
    /// are a difference at better than 95%).
    fn remarks(
        &self,
        labels: &[&str],
        condition: Condition,
        metric_name: &str,
        metric: fn(&Summary) -> Rate,
    ) -> Vec<String> {
        let Some(eatr) = self.pooled("eatr", condition) else {
            return Vec::new();
        };
        let ours = metric(&eatr.summary);
        let (Some(our_rate), Some(our_lo), Some(our_hi)) = (ours.rate, ours.lo, ours.hi) else {
            return Vec::new();
        };
        labels
            .iter()
            .filter(|l| **l != "eatr")
            .filter_map(|label| {
                let theirs = metric(&self.pooled(label, condition)?.summary);
                let (rate, lo, hi) = (theirs.rate?, theirs.lo?, theirs.hi?);
                let verdict = if our_lo > hi {
                    "EATR-Stereo higher, outside the intervals"
                } else if our_hi < lo {
                    "EATR-Stereo lower, outside the intervals"
                } else {
                    "inside the intervals"
                };
                Some(format!(
                    "{metric_name}: EATR-Stereo {} against {} {} — {verdict}.",
                    percent(our_rate),
                    display_name(label),
                    percent(rate)
                ))
            })
            .collect()
    }
}

fn check_same_trials(first: &Evaluation, other: &Evaluation) -> Result<(), SimError> {
    let (a, b) = (&first.file, &other.file);
    let differs = |what: &str, x: String, y: String| {
        SimError::bad(
            &other.source,
            format!(
                "its {what} ({y}) differs from {}'s ({x}): every configuration must run the \
                 same trials in one condition",
                first.source
            ),
        )
    };
    if a.seed != b.seed {
        return Err(differs(
            "first seed",
            a.seed.to_string(),
            b.seed.to_string(),
        ));
    }
    if a.trials.len() != b.trials.len() {
        return Err(differs(
            "trial count",
            a.trials.len().to_string(),
            b.trials.len().to_string(),
        ));
    }
    if a.positions != b.positions {
        return Err(differs(
            "positions",
            a.positions.clone(),
            b.positions.clone(),
        ));
    }
    if a.instructions != b.instructions {
        return Err(differs(
            "instructions",
            a.instructions.clone(),
            b.instructions.clone(),
        ));
    }
    if a.timeout_s != b.timeout_s {
        return Err(differs(
            "timeout",
            format!("{} s", a.timeout_s),
            format!("{} s", b.timeout_s),
        ));
    }
    if a.latency_ms != b.latency_ms {
        let shown = |l: Option<f64>| l.map_or("none (live)".to_string(), |ms| format!("{ms} ms"));
        return Err(differs(
            "charged latency",
            shown(a.latency_ms),
            shown(b.latency_ms),
        ));
    }
    Ok(())
}

fn percent(rate: f64) -> String {
    format!("{:.1}%", 100.0 * rate)
}

/// `45.0% (9/20) [25.8–65.8]`: the rate, its count and its Wilson 95% interval.
pub fn rate_cell(rate: Rate) -> String {
    match (rate.rate, rate.lo, rate.hi) {
        (Some(r), Some(lo), Some(hi)) => format!(
            "{} ({}/{}) [{:.1}–{:.1}]",
            percent(r),
            rate.k,
            rate.n,
            100.0 * lo,
            100.0 * hi
        ),
        _ => "— (0 trials)".into(),
    }
}

/// `45.0% [25.8–65.8] over 20`: a stage rate (the mean of two rates of the same trials, so
/// no count of its own) and the mean of their intervals.
pub fn stage_cell(rate: Rate) -> String {
    match (rate.rate, rate.lo, rate.hi) {
        (Some(r), Some(lo), Some(hi)) => format!(
            "{} [{:.1}–{:.1}] of {}",
            percent(r),
            100.0 * lo,
            100.0 * hi,
            rate.n
        ),
        _ => "— (0 trials)".into(),
    }
}

fn per_seed_cell(pooled: &Pooled, metric: fn(&Summary) -> Rate) -> String {
    pooled
        .per_seed
        .iter()
        .map(|(seed, summary)| {
            let rate = metric(summary);
            let value = rate.rate.map_or("—".into(), percent);
            match seed {
                Some(seed) => format!("s{seed}: {value}"),
                None => value,
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::InstructionKind;
    use crate::{BasketColour, PositionSet, Side};

    fn trial(seed: u64, positions: PositionSet, grasp: bool, success: bool) -> Trial {
        Trial {
            seed,
            positions,
            instruction: "put the bottle in the left basket".into(),
            instruction_kind: InstructionKind::Side,
            success,
            grasp,
            placed_in: grasp.then_some(if success {
                BasketColour::Red
            } else {
                BasketColour::Blue
            }),
            instructed: BasketColour::Red,
            returned: success,
            t_grasp_s: grasp.then_some(8.0),
            t_total_s: success.then_some(20.0),
            recovery_s: grasp.then_some(8.0),
            interventions: 0,
            subtasks: Vec::new(),
            min_hand_to_bottle_m: 0.01,
            max_bottle_lift_m: 0.1,
            nearest_hand: Some(Side::Left),
            expert_hand: Side::Left,
            wall_s: 1.0,
            live: None,
        }
    }

    fn json(policy: &str, condition: &str, trials: &[Trial]) -> String {
        serde_json::json!({
            "policy": policy, "weights": null, "seed": 0, "condition": condition,
            "positions": "both", "instructions": "side", "timeout_s": 60.0,
            "latency_ms": 50.0, "mode": "lockstep", "trials": trials, "summary": {}
        })
        .to_string()
    }

    #[test]
    fn seeds_are_pooled_and_kept_apart() {
        let a = [
            trial(0, PositionSet::Id, true, true),
            trial(1, PositionSet::Ood, true, false),
        ];
        let b = [
            trial(0, PositionSet::Id, false, false),
            trial(1, PositionSet::Ood, true, true),
        ];
        let study = Study::new(vec![
            Evaluation::parse("eatr.seed0.clean.json", &json("m", "clean", &a)).unwrap(),
            Evaluation::parse("eatr.seed1.clean.json", &json("m", "clean", &b)).unwrap(),
        ])
        .unwrap();
        let pooled = study.pooled("eatr", Condition::Clean).unwrap();
        assert_eq!(pooled.summary.full_task_success.k, 2);
        assert_eq!(pooled.summary.full_task_success.n, 4);
        assert_eq!(pooled.summary.grasp_success.k, 3);
        assert_eq!(pooled.per_seed.len(), 2);
        assert_eq!(pooled.per_seed[1].1.ood_grasp_success.k, 1);
        let table = study.main_table(Condition::Clean);
        let eatr = &table.rows[4];
        assert_eq!(eatr.0, "EATR-Stereo");
        assert!(eatr.1[0].starts_with("50.0% (2/4) ["), "{:?}", eatr.1);
        assert_eq!(eatr.1[5], "s0: 50.0%, s1: 50.0%");
        // Side compliance: 3 placed, 2 in the instructed (red) basket.
        let position = study.position_semantic_table(Condition::Clean);
        let row = &position.rows[8].1;
        assert!(row[3].starts_with("66.7% (2/3)"), "{row:?}");
        // ID grasp 1 of 2, OOD 2 of 2: the gap is ID minus OOD.
        assert_eq!(row[2], "-50.0", "{row:?}");
    }

    #[test]
    fn remarks_say_when_a_difference_is_inside_the_intervals() {
        let many = |success: bool| -> Vec<Trial> {
            (0..40)
                .map(|s| trial(s, PositionSet::Id, true, success))
                .collect()
        };
        let eval = |name: &str, success: bool| {
            Evaluation::parse(name, &json("m", "clean", &many(success))).unwrap()
        };
        let study = Study::new(vec![
            eval("eatr.seed0.clean.json", true),
            eval("cvat.seed0.clean.json", false),
            eval("stereo-route.seed0.clean.json", true),
        ])
        .unwrap();
        let remarks = study.ablation_table(Condition::Clean).remarks;
        assert_eq!(remarks.len(), 2, "{remarks:?}");
        assert!(
            remarks[0].contains("CVAT 0.0%") && remarks[0].contains("higher, outside"),
            "{remarks:?}"
        );
        assert!(
            remarks[1].contains("Stereo-Route") && remarks[1].contains("inside the intervals"),
            "{remarks:?}"
        );
    }

    #[test]
    fn files_must_run_the_same_trials_and_be_named_for_what_they_hold() {
        let t = [trial(0, PositionSet::Id, true, true)];
        let ok = Evaluation::parse("eatr.seed0.clean.json", &json("m", "clean", &t)).unwrap();
        let mut other =
            Evaluation::parse("cvat.seed0.clean.json", &json("m", "clean", &t)).unwrap();
        other.file.timeout_s = 120.0;
        let error = Study::new(vec![ok.clone(), other]).unwrap_err().to_string();
        assert!(error.contains("timeout"), "{error}");
        let twice = Study::new(vec![ok.clone(), ok.clone()])
            .unwrap_err()
            .to_string();
        assert!(twice.contains("same training seed"), "{twice}");
        for (name, body, why) in [
            (
                "eatr.seed0.occluded.json",
                json("m", "clean", &t),
                "named for",
            ),
            ("eatr.clean.json", json("m", "clean", &t), "named neither"),
            (
                "nope.seed0.clean.json",
                json("m", "clean", &t),
                "not one of",
            ),
            ("expert.clean.json", json("m", "clean", &t), "its policy"),
            ("eatr.seedX.clean.json", json("m", "clean", &t), "seed<k>"),
            (
                "eatr.seed0.clean.json",
                json("m", "clean", &[]),
                "no trials",
            ),
            (
                "eatr.seed0.clean.json",
                "{}".into(),
                "not a `sim eval` report",
            ),
        ] {
            let error = Evaluation::parse(name, &body).unwrap_err().to_string();
            assert!(
                error.contains(why) && error.contains(name),
                "{name}: {error}"
            );
        }
    }
}
