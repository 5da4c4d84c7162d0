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
