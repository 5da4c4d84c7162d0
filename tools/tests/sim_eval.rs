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
        &s["hand_as_expert"],
        &trials,
        |t| t["nearest_hand"] == t["expert_hand"],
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
        assert_eq!(trial["nearest_hand"], trial["expert_hand"], "its own hand");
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

/// `--live`: the expert's trial through `eatrd up --sim`, the sequencer and the task monitor,
/// scored from what the running system publishes. The live system is not deterministic (chunks
/// meet ticks by the wall clock), so what is asserted is what every run of the expert does:
/// it grasps, the subtasks are timed in order, and nothing of the trial's system is left in
/// shared memory (the domain's last segment goes only once no node of it is alive).
#[test]
fn a_live_trial_runs_the_whole_system_and_leaves_nothing_behind() {
    let dir = temp_dir("sim-eval-live");
    let out = dir.0.join("live.json");
    let printed = run(eatrctl().args([
        "sim",
        "eval",
        "--policy",
        "expert",
        "--live",
        "--trials",
        "1",
        "--seed",
        "7",
        "--timeout-s",
        "60",
        "--out",
        path(&out),
    ]));
    assert!(printed.contains("full-task success"), "{printed}");
    let report = read(&out);
    assert_eq!(report["mode"], "live");
    assert!(report["latency_ms"].is_null(), "nothing charged live");
    let trial = &report["trials"][0];
    assert_eq!(trial["seed"], 7);
    assert_eq!(trial["grasp"], true, "{trial}");
    let t_grasp = trial["t_grasp_s"].as_f64().unwrap();
    assert!(t_grasp > 0.0 && t_grasp < 60.0, "{trial}");
    assert!(
        trial["min_hand_to_bottle_m"].as_f64().unwrap() < 0.05,
        "{trial}"
    );
    let subtasks = trial["subtasks"].as_array().unwrap();
    let names: Vec<&str> = subtasks
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["search", "approach", "grasp", "place", "return"]);
    // Done in order, each no earlier than the one before; the bottle was lifted by the
    // time `grasp` was judged done.
    let times: Vec<Option<f64>> = subtasks.iter().map(|s| s["t_s"].as_f64()).collect();
    assert!(times[2].is_some(), "grasp judged done: {trial}");
    assert!(times.windows(2).all(|w| match w {
        [Some(a), Some(b)] => a <= b,
        [None, Some(_)] => false,
        _ => true,
    }));
    assert!(times[2].unwrap() >= t_grasp, "{trial}");
    assert_eq!(
        trial["success"],
        times.iter().all(Option::is_some),
        "success is every subtask done: {trial}"
    );
    // What the running system measured of itself over the trial: the policy published.
    let live = &trial["live"];
    assert!(live["policy_chunks"].as_u64().unwrap() > 0, "{trial}");
    assert!(live["policy_rate_hz"].as_f64().unwrap() > 0.0, "{trial}");
    assert!(live["executor_deadline_misses"].is_u64(), "{trial}");
    assert_summary_follows_from_trials(&report);

    // The trial's own config, task file and logs stay for whoever looks into it.
    let trial_dir = dir.0.join("live.json.live").join("trial-000");
    let config = std::fs::read_to_string(trial_dir.join("config.toml")).unwrap();
    assert!(config.contains("seed = 7"), "{config}");
    let up_log = std::fs::read_to_string(trial_dir.join("up.log")).unwrap();
    assert!(up_log.contains("set_instruction"), "{up_log}");
    // Its domain is gone from /dev/shm: every process of it ended and cleaned up.
    let table: toml::Table = config.parse().unwrap();
    let prefix = table["ipc"]["iceoryx2_prefix"]
        .as_str()
        .unwrap()
        .to_string();
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with(&prefix))
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}

/// The processes of `/proc` whose command line names `needle`.
fn processes_naming(needle: &str) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .map(|cmdline| String::from_utf8_lossy(&cmdline).contains(needle))
                .unwrap_or(false)
        })
        .collect()
}

/// Polls `done` every 50 ms for up to `limit_s`: a child's log and `/proc` give no event to
/// wait on.
fn within(limit_s: u64, mut done: impl FnMut() -> bool) -> bool {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(limit_s);
    while std::time::Instant::now() < deadline {
        if done() {
            return true;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    done()
}

/// `eatrctl sim eval --live` killed mid-trial (SIGKILL: no clean-up of its own runs) takes
/// the system it started with it: no role outlives it.
#[test]
fn a_killed_live_evaluation_leaves_no_process_behind() {
    let dir = temp_dir("sim-eval-live-killed");
    let out = dir.0.join("killed.json");
    let mut evaluation = eatrctl()
        .args([
            "sim",
            "eval",
            "--policy",
            "expert",
            "--live",
            "--trials",
            "1",
            "--seed",
            "7",
            "--timeout-s",
            "120",
            "--out",
            path(&out),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let trial_dir = dir.0.join("killed.json.live").join("trial-000");
    let config = trial_dir.join("config.toml");
    let needle = path(&config).to_string();
    // The system runs: the sequencer is up and some role has the trial's config.
    let running = within(90, || {
        std::fs::read_to_string(trial_dir.join("up.log"))
            .is_ok_and(|log| log.contains("sequencer ready"))
    });
    assert!(running, "the trial's system did not start");
    assert!(
        !processes_naming(&needle).is_empty(),
        "no process runs the trial"
    );
    evaluation.kill().unwrap();
    evaluation.wait().unwrap();
    let gone = within(30, || processes_naming(&needle).is_empty());
    assert!(gone, "left running: {:?}", processes_naming(&needle));
    assert!(!out.exists(), "no report from a killed evaluation");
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
    refused(
        &[
            "--trials",
            "2",
            "--live",
            "--jobs",
            "2",
            "--out",
            path(&out),
        ],
        "one trial at a time",
    );
    refused(
        &[
            "--trials",
            "2",
            "--live",
            "--latency-ms",
            "3",
            "--out",
            path(&out),
        ],
        "takes the time it takes",
    );
    assert!(!out.exists(), "nothing written");
}

#[test]
fn demonstrations_can_take_the_instructions_an_evaluation_gives() {
    let dir = temp_dir("sim-eval-demo");
    let data = dir.0.join("demo");
    let printed = run(eatrctl().args([
        "demo",
        "--episodes",
        "2",
        "--seed",
        "30",
        "--place-instructions",
        "side",
        "--occluded-every",
        "2",
        "--out",
        path(&data),
    ]));
    // Run 2 of 2 is occluded.
    assert!(printed.contains("of 2 runs (1 occluded)"), "{printed}");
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

/// A trial record as `sim eval` writes it, built by hand.
fn record(seed: u64, positions: &str, kind: &str, grasp: bool, placed: Option<&str>) -> Value {
    let instructed = "red";
    let success = placed == Some(instructed);
    serde_json::json!({
        "seed": seed, "positions": positions,
        "instruction": if kind == "side" { "put the bottle in the left basket" }
                       else { "put the bottle in the red basket" },
        "instruction_kind": kind, "success": success, "grasp": grasp,
        "placed_in": placed, "instructed": instructed, "returned": success,
        "t_grasp_s": if grasp { Some(9.0) } else { None },
        "t_total_s": if success { Some(21.0) } else { None },
        "recovery_s": if grasp { Some(12.5) } else { None },
        "interventions": 0, "subtasks": [], "min_hand_to_bottle_m": 0.02,
        "max_bottle_lift_m": 0.1, "nearest_hand": "left", "expert_hand": "left", "wall_s": 1.0
    })
}

fn eval_file(policy: &str, condition: &str, trials: Vec<Value>) -> String {
    serde_json::json!({
        "policy": policy, "weights": null, "seed": 0, "condition": condition,
        "positions": "both", "instructions": "both", "timeout_s": 60.0, "latency_ms": 50.0,
        "mode": "lockstep", "trials": trials, "summary": {}
    })
    .to_string()
}

#[test]
fn the_study_report_pools_training_seeds_into_the_methods_tables() {
    let dir = temp_dir("sim-report");
    let eval = dir.0.join("study/eval");
    std::fs::create_dir_all(&eval).unwrap();
    let write = |name: &str, text: String| std::fs::write(eval.join(name), text).unwrap();
    // EATR seed 0: ID grasped and placed as told, OOD grasped and placed in the wrong basket;
    // seed 1: ID missed, OOD placed as told. Pooled over the seeds: full-task 2 of 4, grasp 3
    // of 4, ID grasp 1 of 2, OOD 2 of 2.
    write(
        "eatr.seed0.clean.json",
        eval_file(
            "eatr-tiny",
            "clean",
            vec![
                record(0, "id", "side", true, Some("red")),
                record(1, "ood", "colour", true, Some("blue")),
            ],
        ),
    );
    write(
        "eatr.seed1.clean.json",
        eval_file(
            "eatr-tiny",
            "clean",
            vec![
                record(0, "id", "side", false, None),
                record(1, "ood", "colour", true, Some("red")),
            ],
        ),
    );
    write(
        "expert.clean.json",
        eval_file(
            "expert",
            "clean",
            vec![
                record(0, "id", "side", true, Some("red")),
                record(1, "ood", "colour", true, Some("red")),
            ],
        ),
    );
    write(
        "eatr.seed0.occluded.json",
        eval_file(
            "eatr-tiny",
            "occluded",
            vec![record(0, "id", "colour", true, Some("red"))],
        ),
    );
    // A file still being written (dot name) is not read.
    write(".cvat.seed0.clean.json", "{".into());
    let out = dir.0.join("docs/results.md");
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    let plots = dir.0.join("docs/results");
    run(eatrctl().args([
        "sim",
        "report",
        "--dir",
        path(&dir.0.join("study")),
        "--plots",
        path(&plots),
        "--out",
        path(&out),
    ]));
    let md = std::fs::read_to_string(&out).unwrap();
    let row = |table: &str, name: &str| -> Vec<String> {
        let section = md.split("## ").find(|s| s.starts_with(table)).unwrap();
        let line = section
            .lines()
            .find(|l| l.starts_with(&format!("| {name} |")))
            .unwrap_or_else(|| panic!("{table}: no row {name}\n{section}"));
        line.trim_matches('|')
            .split(" | ")
            .map(|c| c.trim().to_string())
            .collect()
    };
    let (p, lo, hi) = wilson(2, 4);
    let main = row("Main comparison", "EATR-Stereo");
    assert_eq!(
        main[1],
        format!(
            "{:.1}% (2/4) [{:.1}–{:.1}]",
            100.0 * p,
            100.0 * lo,
            100.0 * hi
        )
    );
    assert!(main[2].starts_with("75.0% (3/4)"), "{main:?}");
    // Stage: the mean of 75% and 50%.
    assert!(main[3].starts_with("62.5% ["), "{main:?}");
    assert_eq!(main[6], "s0: 50.0%, s1: 50.0%");
    assert!(row("Main comparison", "GR00T")[1..]
        .iter()
        .all(|c| c == "—"));
    let position = row("Position generalisation", "EATR-Stereo");
    assert!(position[1].starts_with("50.0% (1/2)"), "{position:?}");
    assert!(position[2].starts_with("100.0% (2/2)"), "{position:?}");
    assert_eq!(position[3], "-50.0");
    // Placed: side 1 (red, instructed red), colour 2 (blue, red): 1/1 and 1/2.
    assert!(position[4].starts_with("100.0% (1/1)"), "{position:?}");
    assert!(position[5].starts_with("50.0% (1/2)"), "{position:?}");
    let occlusion = row("Occlusion recovery", "EATR-Stereo");
    assert!(occlusion[1].starts_with("100.0% (1/1)"), "{occlusion:?}");
    assert_eq!(occlusion[2], "12.5");
    assert!(md.contains("![Full-task success per condition](results/success-per-condition.svg)"));
    for plot in ["success-per-condition.svg", "recovery-times.svg"] {
        let svg = std::fs::read_to_string(plots.join(plot)).unwrap();
        assert!(svg.contains("EATR-Stereo"), "{plot}");
    }

    // Evaluations of other trials in one condition are refused, by file.
    write(
        "cvat.seed0.clean.json",
        eval_file(
            "cvat-tiny",
            "clean",
            vec![record(0, "id", "side", true, Some("red"))],
        ),
    );
    let output = eatrctl()
        .args([
            "sim",
            "report",
            "--dir",
            path(&dir.0.join("study")),
            "--out",
        ])
        .arg(dir.0.join("other.md"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("cvat.seed0.clean.json") && stderr.contains("trial count"),
        "{stderr}"
    );
    assert!(!dir.0.join("other.md").exists());
}
