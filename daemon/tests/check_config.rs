//! `eatrd check-config`: prints every problem with its field path and exits non-zero.

use std::process::Command;

fn check(text: Option<&str>) -> (i32, String, String) {
    check_with(text, &["--sim"])
}

/// `eatrd check-config ARGS [FILE]`.
fn check_with(text: Option<&str>, args: &[&str]) -> (i32, String, String) {
    let mut command = Command::new(env!("CARGO_BIN_EXE_eatrd"));
    command.arg("check-config").args(args);
    let dir =
        std::env::temp_dir().join(format!("eatrd-check-{}-{}", std::process::id(), rand_id()));
    std::fs::create_dir_all(&dir).unwrap();
    if let Some(text) = text {
        let path = dir.join("robot.toml");
        std::fs::write(&path, text).unwrap();
        command.arg(&path);
    }
    let out = command.output().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn rand_id() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

#[test]
fn the_builtin_config_is_ok() {
    let (code, stdout, stderr) = check(None);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains("ok (33 joints, 37-D state, 4 buses)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("bus can0: 12 joints, estimated load 60.0%"),
        "{stdout}"
    );
    assert!(stdout.contains("bus can3: 5 joints + IMU"), "{stdout}");
}

/// What the roles would open is checked as `eatrd up` runs it: the built-in config asks for
/// a V4L2 camera and SocketCAN interfaces this machine does not have, a task file that does
/// not parse is named, so none of it is accepted to fail later.
#[test]
fn what_a_role_would_open_is_checked_before_anything_starts() {
    let (code, _, stderr) = check_with(None, &[]);
    if !std::path::Path::new("/dev/video0").exists()
        && !std::path::Path::new("/sys/class/net/can0").exists()
    {
        assert_eq!(code, 1, "{stderr}");
        assert!(stderr.contains("problem(s) before start"), "{stderr}");
        assert!(
            stderr.contains("camera.v4l2.device: /dev/video0 does not exist"),
            "{stderr}"
        );
        assert!(
            stderr.contains("proprio.buses[0].interface: no network interface \"can0\""),
            "{stderr}"
        );
    }
    let task = std::env::temp_dir().join(format!("eatrd-check-task-{}.toml", std::process::id()));
    std::fs::write(&task, "name = 3\n").unwrap();
    let text = format!(
        "{}\n[task]\nfile = {:?}\n",
        eatr_rt_config_text(),
        task.display().to_string()
    );
    let (code, _, stderr) = check(Some(&text));
    std::fs::remove_file(&task).unwrap();
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("task.file: "), "{stderr}");
}

#[test]
fn every_problem_is_listed_with_its_path() {
    let text = eatr_rt_config_text()
        .replacen("vel_rad_s = 12.0", "vel_rad_s = -1.0", 1)
        .replacen("rate_hz = 10.0", "rate_hz = 0.0", 1);
    let (code, _, stderr) = check(Some(&text));
    assert_eq!(code, 1);
    assert!(stderr.contains("2 problem(s)"), "{stderr}");
    assert!(
        stderr.contains("robot.joints[0].limits.vel_rad_s: must be finite and > 0, got -1"),
        "{stderr}"
    );
    assert!(
        stderr.contains("policy.rate_hz: must be in 0.01..=100000 Hz, got 0"),
        "{stderr}"
    );
}

#[test]
fn unknown_fields_and_malformed_toml_are_errors() {
    let (code, _, stderr) = check(Some(&eatr_rt_config_text().replacen(
        "[camera]",
        "[camera]\nfps = 3",
        1,
    )));
    assert_eq!(code, 1);
    assert!(
        stderr.contains("camera.fps") && stderr.contains("unknown field"),
        "{stderr}"
    );
    let (code, _, stderr) = check(Some("robot = ["));
    assert_eq!(code, 1);
    assert!(stderr.contains("robot.toml:1:"), "{stderr}");
}

#[test]
fn a_missing_file_is_an_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_eatrd"))
        .args(["check-config", "/nonexistent/robot.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("cannot read config file /nonexistent/robot.toml"),
        "{stderr}"
    );
}

fn eatr_rt_config_text() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/humanoid-33dof.toml"
    ))
    .unwrap()
}

/// `--weights` stands in for `policy.model.weights`: the shipped trained network passes, a
/// file that is no weights file is named as the field it overrides.
#[test]
fn weights_given_on_the_command_line_are_checked_as_the_policy_would_load_them() {
    let shipped = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../models/eatr-tiny-bottle-to-basket.safetensors"
    );
    let (code, stdout, stderr) =
        check_with(None, &["--sim", "--policy", "model", "--weights", shipped]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("ok (33 joints"), "{stdout}");
    let not_weights = concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml");
    let (code, _, stderr) = check_with(
        None,
        &["--sim", "--policy", "model", "--weights", not_weights],
    );
    assert_eq!(code, 1, "{stderr}");
    assert!(
        stderr.contains("policy.model.weights") && stderr.contains("Cargo.toml"),
        "{stderr}"
    );
}
