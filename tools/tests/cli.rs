//! `eatrctl` without a running system and with bad input.

mod common;

use std::process::Command;

fn config_with_prefix(prefix: &str) -> std::path::PathBuf {
    common::config_with_prefixes(prefix, None)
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
    // A directory as the CAN log: refused with what to give instead (it used to print read
    // errors without end).
    let dir = std::env::temp_dir();
    let out = Command::new(env!("CARGO_BIN_EXE_eatrctl"))
        .arg("can-decode")
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("is a directory"));
    assert!(out.stdout.is_empty());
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
        // A tool that refuses an input past its size limit stops reading it: the rest of the
        // write meets a closed pipe, which is its answer, not an error of this test.
        match child.stdin.take().unwrap().write_all(text.as_bytes()) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {}
            Err(e) => panic!("writing the case to eatrctl: {e}"),
        }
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
fn stitch_hands_back_rows_it_did_not_change_bit_for_bit() {
    let mut case: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(EXAMPLE).unwrap()).unwrap();
    // Values over the whole mantissa (a fixed LCG), written in their shortest exact form: the
    // ones a parser that is not exact gets wrong by an ulp.
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let rows: Vec<Vec<f64>> = case["committed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|row| row.as_array().unwrap().iter().map(|_| next()).collect())
        .collect();
    case["committed"] = serde_json::json!(rows);
    case["chunk_obs_tick"] = serde_json::json!(70);
    let (code, stdout, stderr) = stitch(&["--input", "-"], Some(&case.to_string()));
    assert_eq!(code, 0, "{stderr}");
    let out: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(out["accepted"], false);
    let trajectory = out["trajectory"].as_array().unwrap();
    assert_eq!(trajectory.len(), rows.len());
    for (tick, (got, sent)) in trajectory.iter().zip(&rows).enumerate() {
        for (joint, (got, sent)) in got.as_array().unwrap().iter().zip(sent).enumerate() {
            assert_eq!(
                got.as_f64().unwrap().to_bits(),
                sent.to_bits(),
                "row {tick} joint {joint}: {got} for {sent:?}"
            );
        }
    }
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

#[test]
fn stitch_refuses_numbers_it_cannot_run_with_their_range() {
    // Each of these once allocated tens of GB, never returned or overflowed a tick.
    for (field, value, range) in [
        ("waypoints", serde_json::json!(30_000_000u64), "2..=64"),
        ("blend_steps", serde_json::json!(30_000_000u64), "1..=64"),
        ("commit_ticks", serde_json::json!(0), "1..=64"),
        (
            "now_tick",
            serde_json::json!(u64::MAX - 1),
            "at most 9007199254740991",
        ),
    ] {
        let mut case: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(EXAMPLE).unwrap()).unwrap();
        case[field] = value;
        let (code, stdout, stderr) = stitch(&["--input", "-"], Some(&case.to_string()));
        assert_eq!(code, 2, "{field}: {stdout}");
        assert!(
            stderr.contains(field) && stderr.contains(range),
            "{field}: {stderr}"
        );
    }
    // A case bigger than any the executor could hold is refused before it is parsed.
    let huge = format!("{{\"dt\": 0.1, \"pad\": \"{}\"}}", "x".repeat(17 << 20));
    let (code, _, stderr) = stitch(&["--input", "-"], Some(&huge));
    assert_eq!(code, 2);
    assert!(stderr.contains("larger than"), "{stderr}");
}

#[test]
fn can_decode_turns_a_candump_log_into_json_and_goes_on_after_errors() {
    use eatr_drivers::can::{ActuatorRanges, ImuFrame, MitCommand, MitReply, SpecialFrame};
    // The `leg` actuator model of the default config.
    let large = ActuatorRanges {
        pos_rad: 12.5,
        vel_rad_s: 45.0,
        effort_nm: 54.0,
        kp_max: 500.0,
        kd_max: 5.0,
    };
    let hex = |bytes: &[u8]| bytes.iter().map(|b| format!("{b:02X}")).collect::<String>();
    let cmd = MitCommand {
        q_rad: -0.3,
        dq_rad_s: 1.0,
        kp: 150.0,
        kd: 3.0,
        tau_nm: 0.0,
    };
    let reply = MitReply {
        motor_id: 1,
        q_rad: -0.29,
        dq_rad_s: 0.5,
        tau_nm: 2.0,
    };
    let imu = ImuFrame {
        quat_wxyz: [1.0, 0.0, 0.0, 0.0],
    };
    let log = [
        // left_hip_pitch: can0, motor 1, actuator `leg`.
        format!("(1700000000.000100) can0 001#{}", hex(&cmd.encode(&large))),
        format!(
            "(1700000000.000200) can0 000#{}",
            hex(&reply.encode(&large))
        ),
        // The IMU is on can3 with id 0x07A; the log calls the interface vcan3.
        format!("(1700000000.000300) vcan3 07A#{}", hex(&imu.encode())),
        format!(
            "(1700000000.000400) can0 001#{}",
            hex(&SpecialFrame::Enter.encode())
        ),
        "(1700000000.000500) can0 05A#0102".to_string(),
        "garbage".to_string(),
        format!("(1700000000.000600) can0 001#{}", hex(&cmd.encode(&large))),
    ]
    .join("\n");
    let mut child = Command::new(env!("CARGO_BIN_EXE_eatrctl"))
        .args(["can-decode", "--iface", "vcan3=can3", "-"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    child
        .stdin
        .take()
        .unwrap()
        .write_all(log.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(0));
    let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 7);
    let c = &lines[0];
    assert_eq!(
        (
            c["kind"].as_str(),
            c["joint"].as_str(),
            c["bus"].as_str(),
            c["id"].as_u64()
        ),
        (
            Some("joint_command"),
            Some("left_hip_pitch"),
            Some("can0"),
            Some(1)
        )
    );
    assert!(
        (c["q"].as_f64().unwrap() + 0.3).abs() < 2e-4
            && (c["kp"].as_f64().unwrap() - 150.0).abs() < 0.07
    );
    assert_eq!(c["t"].as_f64(), Some(1700000000.0001));
    let r = &lines[1];
    assert_eq!(
        (r["kind"].as_str(), r["joint"].as_str()),
        (Some("joint_reply"), Some("left_hip_pitch"))
    );
    assert!((r["tau"].as_f64().unwrap() - 2.0).abs() < 0.04);
    assert_eq!(lines[2]["kind"], "imu");
    assert_eq!(lines[2]["quat"][0], 1.0);
    assert_eq!(
        (lines[3]["kind"].as_str(), lines[3]["op"].as_str()),
        (Some("special"), Some("enter"))
    );
    assert_eq!(
        (lines[4]["kind"].as_str(), lines[4]["line"].as_u64()),
        (Some("error"), Some(5))
    );
    assert!(
        lines[4]["error"]
            .as_str()
            .unwrap()
            .contains("0x5a on bus can0"),
        "{}",
        lines[4]
    );
    assert_eq!(
        (lines[5]["kind"].as_str(), lines[5]["line"].as_u64()),
        (Some("error"), Some(6))
    );
    assert_eq!(
        lines[6]["kind"], "joint_command",
        "decoding goes on after errors"
    );
}

#[test]
fn sim_fault_needs_a_fault_and_a_running_simulated_robot() {
    let path = config_with_prefix(&format!("eatrctl-fault-{}", std::process::id()));
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_eatrctl"))
            .arg("sim-fault")
            .args(args)
            .arg("--config")
            .arg(&path)
            .output()
            .unwrap()
    };
    let nothing = run(&[]);
    assert_eq!(nothing.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&nothing.stderr).contains("nothing to do"));
    let nobody = run(&["--dead", "left_knee", "--timeout-ms", "100"]);
    let stderr = String::from_utf8_lossy(&nobody.stderr).to_string();
    std::fs::remove_file(&path).unwrap();
    assert_eq!(nobody.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("sim/robot/faults"), "{stderr}");
}

/// A reader that went away is not a reason to panic: the task monitor's report of a bad config
/// to a standard error whose reading end is already closed still ends with its exit code 2
/// (with `eprintln!` it died with a panic, exit code 101).
#[test]
fn the_task_monitor_reports_into_a_closed_pipe_without_panicking() {
    let (reader, writer) = std::io::pipe().unwrap();
    // Closed before the monitor starts, so its first write meets EPIPE, every time.
    drop(reader);
    let status = Command::new(env!("CARGO_BIN_EXE_eatr-task-monitor"))
        .args(["--config", "/nonexistent/eatr.toml"])
        .stderr(writer)
        .status()
        .unwrap();
    assert_eq!(status.code(), Some(2));
}

/// `eatrctl status --json | head -0`: the report meets a closed pipe and the exit code still
/// says what the status is (3: nothing runs), as before the reader left.
#[test]
fn status_into_a_closed_pipe_keeps_its_exit_code() {
    let path = config_with_prefix(&format!("eatrctl-pipe-{}", std::process::id()));
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let status = Command::new(env!("CARGO_BIN_EXE_eatrctl"))
        .args(["status", "--json", "--config"])
        .arg(&path)
        .stdout(writer)
        .status()
        .unwrap();
    std::fs::remove_file(&path).unwrap();
    assert_eq!(status.code(), Some(3));
}
