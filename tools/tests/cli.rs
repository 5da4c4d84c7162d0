//! `eatrctl` without a running system and with bad input.

use std::process::Command;

fn config_with_prefix(prefix: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/humanoid-33dof.toml"
    ))
    .unwrap()
    .replacen(
        "service_prefix = \"eatr\"",
        &format!("service_prefix = \"{prefix}\""),
        1,
    );
    let path = std::env::temp_dir().join(format!("{prefix}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn status_exits_3_when_nothing_runs() {
    let path = config_with_prefix(&format!("eatrctl-none-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_eatrctl"))
        .args(["status", "--json", "--config"])
        .arg(&path)
        .output()
        .unwrap();
    std::fs::remove_file(&path).unwrap();
    assert_eq!(out.status.code(), Some(3));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["state"], "stopped");
    assert_eq!(json["roles"]["executor"]["alive"], false);
}

#[test]
fn a_bad_config_or_argument_exits_2() {
    let out = Command::new(env!("CARGO_BIN_EXE_eatrctl"))
        .args(["status", "--config", "/nonexistent/eatr.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr)
        .contains("cannot read config file /nonexistent/eatr.toml"));
    let out = Command::new(env!("CARGO_BIN_EXE_eatrctl"))
        .args(["status", "--timeout-ms", "soon"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

fn stitch(args: &[&str], stdin: Option<&str>) -> (i32, String, String) {
    use std::io::Write;
    let mut child = Command::new(env!("CARGO_BIN_EXE_eatrctl"))
        .arg("stitch")
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    if let Some(text) = stdin {
        child
            .stdin
            .take()
            .unwrap()
            .write_all(text.as_bytes())
            .unwrap();
    }
    drop(child.stdin.take());
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

const EXAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/stitch-example.json");

#[test]
fn stitch_prints_the_transition_of_the_example_case() {
    let (code, stdout, stderr) = stitch(&["--input", EXAMPLE], None);
    assert_eq!(code, 0, "{stderr}");
    let out: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let case: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(EXAMPLE).unwrap()).unwrap();
    assert_eq!(out["accepted"], true);
    assert_eq!(out["reason"], serde_json::Value::Null);
    assert_eq!(
        (
            out["start_tick"].as_u64(),
            out["blend_start_tick"].as_u64(),
            out["blend_end_tick"].as_u64()
        ),
        (Some(96), Some(104), Some(112))
    );
    let trajectory = out["trajectory"].as_array().unwrap();
    // Ticks 96..104 are the committed rows, ticks from 112 the chunk rows, exactly.
    for tick in 96..104 {
        assert_eq!(trajectory[tick - 96], case["committed"][tick - 96]);
    }
    let obs = case["chunk_obs_tick"].as_u64().unwrap() as usize;
    for tick in 112..obs + 30 {
        assert_eq!(trajectory[tick - 96], case["chunk"][tick - obs]);
    }
    assert_eq!(trajectory.len(), obs + 30 - 96);
    assert_eq!(out["clamps"], 0);
}

#[test]
fn stitch_plots_the_chosen_joints() {
    let svg = std::env::temp_dir().join(format!("eatrctl-stitch-{}.svg", std::process::id()));
    let (code, _, stderr) = stitch(
        &[
            "--input",
            EXAMPLE,
            "--plot",
            svg.to_str().unwrap(),
            "--joints",
            "3,17",
        ],
        None,
    );
    assert_eq!(code, 0, "{stderr}");
    let text = std::fs::read_to_string(&svg).unwrap();
    std::fs::remove_file(&svg).unwrap();
    assert!(text.starts_with("<svg"), "not an SVG");
    for label in [
        "joint 3:",
        "joint 17:",
        "naive switch",
        "stitched",
        "blending window",
    ] {
        assert!(text.contains(label), "missing {label:?}");
    }
    let (code, _, stderr) = stitch(
        &["--input", EXAMPLE, "--plot", "/tmp/x.svg", "--joints", "40"],
        None,
    );
    assert_eq!(code, 2);
    assert!(stderr.contains("joint 40 does not exist"), "{stderr}");
}

#[test]
fn stitch_refuses_a_late_chunk_and_keeps_the_committed_trajectory() {
    let mut case: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(EXAMPLE).unwrap()).unwrap();
    case["chunk_obs_tick"] = serde_json::json!(70);
    let (code, stdout, _) = stitch(&["--input", "-"], Some(&case.to_string()));
    assert_eq!(code, 0);
    let out: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(out["accepted"], false);
    assert!(out["reason"]
        .as_str()
        .unwrap()
        .contains("before the end of the blending window"));
    assert_eq!(out["trajectory"], case["committed"]);
}

#[test]
fn stitch_names_the_field_of_malformed_input() {
    let mut case: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(EXAMPLE).unwrap()).unwrap();
    case["committed"][2][5] = serde_json::json!("fast");
    let (code, _, stderr) = stitch(&["--input", "-"], Some(&case.to_string()));
    assert_eq!(code, 2);
    assert!(stderr.contains("committed[2][5]"), "{stderr}");
    let (code, _, stderr) = stitch(&["--input", "-"], Some("{\"dt\": 0.1, \"commit_tick\": 1}"));
    assert_eq!(code, 2);
    assert!(stderr.contains("commit_tick"), "{stderr}");
    let (code, _, stderr) = stitch(&["--input", "-"], Some("{ not json"));
    assert_eq!(code, 2);
    assert!(
        stderr.contains("<stdin>") || stderr.contains("-:1:"),
        "{stderr}"
    );
    let (code, _, stderr) = stitch(&["--input", "/nonexistent/case.json"], None);
    assert_eq!(code, 2);
    assert!(
        stderr.contains("cannot read /nonexistent/case.json"),
        "{stderr}"
    );
}
