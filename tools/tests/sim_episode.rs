//! `eatrctl sim episode` with either policy in lockstep: the scripted expert, and the network
//! (`--policy model`), which sees the rendered head views and the joints; several episodes in
//! one run; the same seed gives the same episode; bad arguments are refused with what is
//! wrong.

mod common;

use common::{eatrctl, run, temp_dir};
use std::path::Path;

fn path(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

/// Every line of `sim episode --json`, parsed; `wall_s` removed (it is the only field that
/// is not a function of the seed).
fn episodes(output: &str) -> Vec<serde_json::Value> {
    output
        .lines()
        .filter(|line| line.starts_with('{'))
        .map(|line| {
            let mut json: serde_json::Value = serde_json::from_str(line).expect("a JSON line");
            json.as_object_mut().unwrap().remove("wall_s");
            json
        })
        .collect()
}

#[test]
fn the_network_drives_lockstep_episodes_the_same_way_from_the_same_seed() {
    let dir = temp_dir("sim-episode-model");
    let weights = dir.0.join("tiny.safetensors");
    run(eatrctl().args([
        "model",
        "init",
        "--preset",
        "tiny",
        "--seed",
        "4",
        "--out",
        path(&weights),
    ]));
    let episode = || {
        run(eatrctl().args([
            "sim",
            "episode",
            "--policy",
            "model",
            "--weights",
            path(&weights),
            "--seed",
            "7",
            "--episodes",
            "2",
            "--timeout-s",
            "1.5",
            "--json",
        ]))
    };
    let output = episode();
    let first = episodes(&output);
    assert_eq!(first.len(), 2, "{output}");
    for (json, seed) in first.iter().zip([7, 8]) {
        assert_eq!(json["policy"], "eatr-tiny", "{json}");
        assert_eq!(json["seed"], seed, "{json}");
        // 1.5 s at 10 Hz with 50 ms charged per step: a chunk from every tick but the first.
        let accepted = json["chunks_accepted"].as_u64().unwrap();
        assert!(
            accepted >= 10,
            "the executor took the network's chunks: {json}"
        );
        assert_eq!(json["chunks_rejected"], 0, "{json}");
        let near = json["min_hand_to_bottle_m"].as_f64().unwrap();
        assert!(near > 0.0 && near < 2.0, "{json}");
        assert!(json["executor_clamps_by_kind"]["pos"].is_u64(), "{json}");
        // The network has no phases (the expert's timeline is the expert's).
        assert!(json["final_phase"].is_null(), "{json}");
        assert_eq!(json["phases"], serde_json::json!([]), "{json}");
    }
    assert!(
        output.contains("/2 succeeded"),
        "a summary of the episodes: {output}"
    );
    let again = episodes(&episode());
    assert_eq!(
        first, again,
        "the same seeds and weights give the same episodes"
    );
}

#[test]
fn the_expert_still_runs_and_reports_its_phases_and_its_trace() {
    let dir = temp_dir("sim-episode-trace");
    let trace = dir.0.join("trace.jsonl");
    let output = run(eatrctl().args([
        "sim",
        "episode",
        "--seed",
        "2",
        "--timeout-s",
        "1",
        "--json",
        "--trace",
        path(&trace),
    ]));
    let json = &episodes(&output)[0];
    assert_eq!(json["policy"], "expert", "{json}");
    assert!(json["final_phase"].is_string(), "{json}");
    assert!(json["phases"][0][0] == "search", "{json}");
    // One line per executor tick of the second, counted from 0, the joints as read and the
    // command as sent.
    let text = std::fs::read_to_string(&trace).unwrap();
    let ticks: Vec<serde_json::Value> = text
        .lines()
        .map(|line| serde_json::from_str(line).expect("a JSON line"))
        .collect();
    assert_eq!(ticks.len(), 10, "{text}");
    for (k, tick) in ticks.iter().enumerate() {
        assert_eq!(tick["seed"], 2, "{tick}");
        assert_eq!(tick["tick"], k as u64, "{tick}");
        assert_eq!(tick["q_rad"].as_array().unwrap().len(), 33, "{tick}");
        assert_eq!(tick["q_target_rad"].as_array().unwrap().len(), 33, "{tick}");
        assert_eq!(tick["grasp_site_m"].as_array().unwrap().len(), 2, "{tick}");
        assert_eq!(tick["bottle_m"].as_array().unwrap().len(), 3, "{tick}");
        assert!(
            tick["instruction"].as_str().is_some_and(|t| !t.is_empty()),
            "{tick}"
        );
    }
    // The expert's arm moves within the second: the trace is the episode, not a copy of one
    // tick.
    assert_ne!(ticks[0]["q_target_rad"], ticks[9]["q_target_rad"], "{text}");
}

#[test]
fn bad_policies_and_weights_are_refused_with_what_is_wrong() {
    let dir = temp_dir("sim-episode-bad");
    let refuse = |args: &[&str], wanted: &str| {
        let out = eatrctl()
            .args(["sim", "episode", "--seed", "0", "--timeout-s", "1"])
            .args(args)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {text}");
        assert!(
            text.contains(wanted),
            "{args:?}: wanted {wanted:?} in {text}"
        );
    };
    refuse(&["--policy", "oracle"], "oracle");
    let nowhere = dir.0.join("no-such-folder").join("trace.jsonl");
    refuse(&["--trace", path(&nowhere)], "no-such-folder");
    let missing = dir.0.join("missing.safetensors");
    refuse(
        &["--policy", "model", "--weights", path(&missing)],
        "missing.safetensors",
    );
    let garbage = dir.0.join("garbage.safetensors");
    std::fs::write(&garbage, b"not a weights file").unwrap();
    refuse(
        &["--policy", "model", "--weights", path(&garbage)],
        "garbage.safetensors",
    );
    refuse(
        &["--weights", path(&garbage)],
        "--weights and --encoders are for --policy model",
    );
    refuse(&["--episodes", "0"], "--episodes");
}
