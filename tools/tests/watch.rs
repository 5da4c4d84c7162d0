//! `eatrctl watch` without a running system: argument errors, the headless refusal and the
//! plain snapshots (the live view itself is checked by hand against `eatrd up --sim`).

mod common;

use common::eatrctl;

/// The built-in config with a service and iceoryx2 prefix of its own, so no system is seen.
fn lonely_config(tag: &str) -> std::path::PathBuf {
    let pid = std::process::id();
    common::config_with_prefixes(
        &format!("watch-{tag}-{pid}"),
        Some(&format!("w{pid}{tag}_")),
    )
}

#[test]
fn an_unknown_joint_exits_2_and_names_valid_ones() {
    let out = eatrctl()
        .args(["watch", "--plain", "--frames", "1", "--joint", "knee"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("unknown joint \"knee\""), "{stderr}");
    assert!(stderr.contains("left_knee"), "{stderr}");
    assert!(out.stdout.is_empty());
}

#[test]
fn without_a_terminal_it_refuses_unless_plain() {
    // Test harness output is a pipe, not a terminal.
    let out = eatrctl().args(["watch", "--frames", "1"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("not a terminal"), "{stderr}");
    assert!(stderr.contains("--plain"), "{stderr}");
    let out = eatrctl()
        .args(["watch", "--plain", "--period-ms", "5"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "a period below 10 ms is refused"
    );
}

#[test]
fn plain_prints_one_snapshot_per_frame_of_a_stopped_system() {
    let config = lonely_config("plain");
    let out = eatrctl()
        .args(["watch", "--plain", "--frames", "3", "--period-ms", "20"])
        .args(["--joint", "right_knee", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    std::fs::remove_file(&config).unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}");
    assert_eq!(stdout.matches("== eatrctl watch  frame ").count(), 3);
    assert!(stdout.contains("== eatrctl watch  frame 3 "), "{stdout}");
    assert!(stdout.contains("eatr STOPPED"), "{stdout}");
    assert!(stdout.contains("note: no eatr process runs"), "{stdout}");
    assert!(stdout.contains("joint right_knee ["), "{stdout}");
}
