//! `eatrctl sim eval` (issue 17) as a user runs it: lockstep trials of the scripted expert
//! and of a small network, the report's trials and summary, the summary recomputed here by
//! hand from the trial records (counts and Wilson intervals written out again), a trial the
//! same as `sim episode` of its scene, and bad arguments refused with what is wrong.

mod common;

use common::{eatrctl, init_tiny, run, temp_dir};
use serde_json::Value;
use std::path::Path;

fn path(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

fn read(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// The Wilson score interval at 95%, written out from its formula.
fn wilson(k: usize, n: usize) -> (f64, f64, f64) {
    let (p, n) = (k as f64 / n as f64, n as f64);
    let z = 1.959_964_f64;
    let denominator = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denominator;
    let half = z / denominator * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    (p, (centre - half).max(0.0), (centre + half).min(1.0))
}

/// `rate` is `k` of the `n` trials that `within` keeps, with its interval (null when none).
fn assert_rate(rate: &Value, trials: &[&Value], pass: impl Fn(&Value) -> bool, what: &str) {
    let n = trials.len();
    let k = trials.iter().filter(|t| pass(t)).count();
    assert_eq!(rate["n"], n, "{what}: {rate}");
    if n == 0 {
        assert!(rate["rate"].is_null() && rate["lo"].is_null() && rate["hi"].is_null());
        return;
    }
    let (p, lo, hi) = wilson(k, n);
    for (key, want) in [("rate", p), ("lo", lo), ("hi", hi)] {
        let got = rate[key].as_f64().unwrap_or(f64::NAN);
        assert!(
            (got - want).abs() < 1e-6,
            "{what}.{key}: {got} against {want}"
        );
    }
}

fn assert_summary_follows_from_trials(report: &Value) {
    let trials: Vec<&Value> = report["trials"].as_array().unwrap().iter().collect();
    let s = &report["summary"];
    let yes = |key: &'static str| move |t: &Value| t[key] == true;
    assert_rate(
        &s["full_task_success"],
        &trials,
        yes("success"),
        "full task",
    );
    assert_rate(&s["grasp_success"], &trials, yes("grasp"), "grasp");
    let of = |set: &str| -> Vec<&Value> {
        trials
            .iter()
            .copied()
            .filter(|t| t["positions"] == set)
            .collect()
    };
    assert_rate(&s["id_grasp_success"], &of("id"), yes("grasp"), "ID grasp");
    assert_rate(
        &s["ood_grasp_success"],
        &of("ood"),
        yes("grasp"),
        "OOD grasp",
    );
    // Stage success: the mean of grasp and full-task success, rate and bounds.
    for (stage, set) in [
        ("stage_success", trials.clone()),
        ("id_stage_success", of("id")),
        ("ood_stage_success", of("ood")),
    ] {
        if set.is_empty() {
            assert!(s[stage]["rate"].is_null(), "{stage}");
            continue;
        }
        let count = |key: &str| set.iter().filter(|t| t[key] == true).count();
        let (g, f) = (
            wilson(count("grasp"), set.len()),
            wilson(count("success"), set.len()),
        );
        let want = [(g.0 + f.0) / 2.0, (g.1 + f.1) / 2.0, (g.2 + f.2) / 2.0];
        for (key, want) in ["rate", "lo", "hi"].into_iter().zip(want) {
            let got = s[stage][key].as_f64().unwrap();
            assert!(
                (got - want).abs() < 1e-6,
                "{stage}.{key}: {got} against {want}"
            );
        }
    }
    // Compliance: over the trials that put the bottle in a basket.
    let placed: Vec<&Value> = trials
        .iter()
        .copied()
        .filter(|t| !t["placed_in"].is_null())
        .collect();
    assert_rate(
        &s["semantic_compliance"],
        &placed,
        |t| t["placed_in"] == t["instructed"],
        "compliance",
    );
    assert_rate(
        &s["hand_on_bottle_side"],
        &trials,
        |t| t["nearest_hand"] == t["bottle_side"],
        "hand",
    );
    let occluded = report["condition"] == "occluded";
    let recovery_set: Vec<&Value> = if occluded { trials.clone() } else { Vec::new() };
    assert_rate(
        &s["recovery_success"],
        &recovery_set,
        |t| !t["recovery_s"].is_null(),
        "recovery",
    );
    let times: Vec<f64> = trials
        .iter()
        .filter_map(|t| t["recovery_s"].as_f64())
        .collect();
    if times.is_empty() {
        assert!(s["mean_recovery_time_s"].is_null());
    } else {
        let mean = times.iter().sum::<f64>() / times.len() as f64;
        assert!((s["mean_recovery_time_s"].as_f64().unwrap() - mean).abs() < 1e-9);
    }
}

#[test]
fn the_experts_evaluation_splits_positions_and_instructions_and_sums_up_its_trials() {
    let dir = temp_dir("sim-eval-expert");
    let out = dir.0.join("expert.json");
    let printed = run(eatrctl().args([
        "sim",
        "eval",
        "--policy",
        "expert",
        "--trials",
        "4",
        "--seed",
        "20",
        "--positions",
        "both",
        "--instructions",
        "both",
        "--timeout-s",
        "60",
        "--jobs",
        "2",
        "--out",
        path(&out),
    ]));
    assert!(printed.contains("full-task success"), "{printed}");
    let report = read(&out);
    assert_eq!(report["policy"], "expert");
    assert_eq!(report["seed"], 20);
    assert_eq!(report["condition"], "clean");
    assert_eq!(report["positions"], "both");
    let trials = report["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 4);
    let texts = [
        "put the bottle in the left basket",
        "put the bottle in the left basket",
        "put the bottle in the red basket",
        "put the bottle in the red basket",
    ];
    for (k, trial) in trials.iter().enumerate() {
        for key in [
            "seed",
            "success",
            "grasp",
            "placed_in",
            "instructed",
            "returned",
            "t_grasp_s",
            "t_total_s",
            "recovery_s",
        ] {
            assert!(trial.get(key).is_some(), "trial {k} without {key}: {trial}");
        }
        assert_eq!(trial["seed"], 20 + k as u64);
        assert_eq!(trial["positions"], ["id", "ood"][k % 2], "{trial}");
        assert_eq!(trial["instruction"], texts[k], "{trial}");
        // The privileged expert does the task and follows the instruction.
        assert_eq!(trial["success"], true, "{trial}");
        assert_eq!(trial["placed_in"], trial["instructed"], "{trial}");
        assert_eq!(
            trial["nearest_hand"], trial["bottle_side"],
            "the hand on its side"
        );
        assert!(
            trial["recovery_s"].is_null(),
            "no recovery outside occlusion"
        );
    }
    // "red" names its basket in every scene.
    assert_eq!(trials[2]["instructed"], "red");
    assert_summary_follows_from_trials(&report);
}

#[test]
fn a_small_networks_occluded_trials_are_its_lockstep_episodes() {
    let dir = temp_dir("sim-eval-model");
    let weights = dir.0.join("tiny.safetensors");
    init_tiny("eatr", Some(4), &weights);
    let out = dir.0.join("tiny.json");
    run(eatrctl().args([
        "sim",
        "eval",
        "--weights",
        path(&weights),
        "--trials",
        "2",
        "--seed",
        "5",
        "--condition",
        "occluded",
        "--timeout-s",
        "2",
        "--out",
        path(&out),
    ]));
    let report = read(&out);
    assert_eq!(report["policy"], "eatr-tiny");
    assert_eq!(report["condition"], "occluded");
    assert_summary_follows_from_trials(&report);
    // Occluded: recovery is over every trial; in 2 s an untrained network lifts nothing.
    assert_eq!(report["summary"]["recovery_success"]["n"], 2);
    assert_eq!(report["summary"]["recovery_success"]["rate"], 0.0);
    // A trial is `sim episode` of its scene: the same noise, the same outcome.
    let episode = run(eatrctl().args([
        "sim",
        "episode",
        "--policy",
        "model",
        "--weights",
        path(&weights),
        "--seed",
        "6",
        "--condition",
        "occluded",
        "--timeout-s",
        "2",
        "--json",
    ]));
    let episode: Value =
        serde_json::from_str(episode.lines().find(|l| l.starts_with('{')).unwrap()).unwrap();
    let trial = &report["trials"][1];
    assert_eq!(trial["seed"], 6);
    for key in [
        "min_hand_to_bottle_m",
        "max_bottle_lift_m",
        "success",
        "grasp",
    ] {
        assert_eq!(trial[key], episode[key], "{key}");
    }
}

#[test]
fn bad_evaluation_arguments_are_refused_with_what_is_wrong() {
    let dir = temp_dir("sim-eval-bad");
    let out = dir.0.join("r.json");
    let refused = |args: &[&str], says: &str| {
        let output = eatrctl()
            .args(["sim", "eval", "--policy", "expert", "--seed", "0"])
            .args(args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    };
    refused(&["--trials", "0", "--out", path(&out)], "1..=10000");
    refused(
        &["--trials", "2", "--positions", "far", "--out", path(&out)],
        "id, ood, both",
    );
    refused(
        &[
            "--trials",
            "2",
            "--instructions",
            "sideways",
            "--out",
            path(&out),
        ],
        "task, side, colour, both",
    );
    refused(
        &["--trials", "2", "--jobs", "0", "--out", path(&out)],
        "1..=64",
    );
    refused(
        &[
            "--trials",
            "2",
            "--weights",
            "w.safetensors",
            "--out",
            path(&out),
        ],
        "--policy model",
    );
    refused(
        &["--trials", "2", "--out", "/nonexistent-eatr-dir/r.json"],
        "does not exist",
    );
    assert!(!out.exists(), "nothing written");
}

#[test]
fn demonstrations_can_take_the_instructions_an_evaluation_gives() {
    let dir = temp_dir("sim-eval-demo");
    let data = dir.0.join("demo");
    run(eatrctl().args([
        "demo",
        "--episodes",
        "2",
        "--seed",
        "30",
        "--place-instructions",
        "side",
        "--out",
        path(&data),
    ]));
    let info = run(eatrctl().args(["dataset", "info", path(&data), "--json"]));
    let info: Value = serde_json::from_str(info.trim()).unwrap();
    let tasks: Vec<&str> = info["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    // Run 1 is told "left", run 2 "right"; neither is told the task file's "blue".
    for text in [
        "put the bottle in the left basket",
        "put the bottle in the right basket",
    ] {
        assert!(tasks.contains(&text), "{text}: {tasks:?}");
    }
    assert!(
        !tasks.contains(&"put the bottle in the blue basket"),
        "{tasks:?}"
    );
    let output = eatrctl()
        .args([
            "demo",
            "--episodes",
            "1",
            "--place-instructions",
            "both",
            "--place-instruction",
            "put the bottle in the red basket",
            "--out",
        ])
        .arg(dir.0.join("other"))
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2), "one or the other");
}
