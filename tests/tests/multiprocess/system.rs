//! The whole system in simulation, as a user runs it: `eatrd up --sim`, `eatrctl status`,
//! SIGINT, and bad configs.

use eatr_tests::{process_exists, wait_for, TestSystem};
use serde_json::Value;
use std::time::Duration;

const REQUIRED: [&str; 4] = ["capture", "proprio", "policy", "executor"];

fn wait_running(sys: &TestSystem) -> Value {
    wait_for(Duration::from_secs(30), || {
        let (code, json) = sys.status();
        let chunks = json["roles"]["executor"]["counters"]["chunks_accepted"].as_u64();
        (code == 0 && json["state"] == "running" && chunks.unwrap_or(0) > 0).then_some(json)
    })
    .unwrap_or_else(|| panic!("the system did not reach running: {:?}", sys.status()))
}

fn assert_nothing_left(sys: &TestSystem) {
    assert_eq!(sys.alive_nodes(), Vec::<String>::new(), "live nodes left");
    assert_eq!(
        sys.shm_entries(),
        Vec::<String>::new(),
        "/dev/shm entries left"
    );
    assert_eq!(
        sys.root_files(),
        Vec::<std::path::PathBuf>::new(),
        "iceoryx2 files left"
    );
}

#[test]
fn up_runs_every_role_and_status_reports_every_field() {
    let mut sys = TestSystem::new("up", |t| t);
    sys.spawn_eatrd(&["up", "--sim", "--duration", "12"]);
    let json = wait_running(&sys);

    for role in REQUIRED {
        let r = &json["roles"][role];
        assert_eq!(r["alive"], true, "{role}: {r}");
        assert!(r["pid"].as_u64().is_some(), "{role}.pid: {r}");
        assert!(
            r["rate_hz"].as_f64().is_some_and(|v| v > 0.0),
            "{role}.rate_hz: {r}"
        );
        assert!(
            r["last_sample_age_ms"].as_f64().is_some(),
            "{role}.last_sample_age_ms: {r}"
        );
    }
    let executor = &json["roles"]["executor"];
    for key in ["tick", "epoch", "overruns", "deadline_misses"] {
        assert!(
            executor[key].as_u64().is_some(),
            "executor.{key}: {executor}"
        );
    }
    assert!(executor["jitter_us_p99"].as_f64().is_some(), "{executor}");
    assert_eq!(executor["mode"], "running");
    let policy = &json["roles"]["policy"];
    assert!(policy["chunks"].as_u64().is_some_and(|c| c > 0), "{policy}");
    assert!(policy["latency_ms_p50"].as_f64().is_some(), "{policy}");
    assert!(policy["latency_ms_p99"].as_f64().is_some(), "{policy}");

    // Chunks keep being consumed, and the executor's tick advances.
    let first = executor["counters"]["chunks_accepted"].as_u64().unwrap();
    let first_tick = executor["tick"].as_u64().unwrap();
    let later = wait_for(Duration::from_secs(10), || {
        let (_, json) = sys.status();
        let e = &json["roles"]["executor"];
        let chunks = e["counters"]["chunks_accepted"].as_u64()?;
        let tick = e["tick"].as_u64()?;
        (chunks > first + 3 && tick > first_tick + 3).then_some(())
    });
    assert!(later.is_some(), "chunks stopped being consumed");

    // The human view shows the same roles.
    let table = String::from_utf8(sys.eatrctl(&["status"]).stdout).unwrap();
    for role in REQUIRED {
        assert!(table.contains(role), "{table}");
    }
    assert!(table.contains("mode=running"), "{table}");

    // After --duration, up stops everything and exits 0.
    let mut up = sys.take_child();
    let status = wait_for(Duration::from_secs(40), || up.try_wait().unwrap())
        .expect("up did not stop after its duration");
    assert!(status.success(), "up exited with {status}");
    assert_nothing_left(&sys);
    let (code, json) = sys.status();
    assert_eq!((code, json["state"].as_str()), (3, Some("stopped")));
}

#[test]
fn sigint_stops_every_role_and_leaves_no_shared_memory() {
    let mut sys = TestSystem::new("sigint", |t| t);
    sys.spawn_eatrd(&["up", "--sim"]);
    let json = wait_running(&sys);
    let pids: Vec<i32> = json["roles"]
        .as_object()
        .unwrap()
        .values()
        .map(|r| r["pid"].as_i64().unwrap() as i32)
        .collect();
    assert!(pids.len() >= 4);

    let mut up = sys.take_child();
    // SAFETY: signalling our own child.
    unsafe { libc::kill(up.id() as i32, libc::SIGINT) };
    let status = wait_for(Duration::from_secs(20), || up.try_wait().unwrap())
        .expect("up did not stop on SIGINT");
    assert!(status.success(), "up exited with {status}");
    for pid in pids {
        assert!(!process_exists(pid), "role process {pid} is still there");
    }
    assert_nothing_left(&sys);
}

#[test]
fn a_bad_config_gives_an_error_naming_the_field_and_starts_nothing() {
    type Case = (&'static str, fn(String) -> String, &'static str);
    let cases: [Case; 4] = [
        (
            "malformed",
            |t| t.replacen("[executor]", "[executor", 1),
            "eatr.toml:",
        ),
        (
            "unknown",
            |t| t.replacen("commit_ticks = 1", "commit_tick = 1", 1),
            "executor.commit_tick",
        ),
        (
            "nan",
            |t| t.replacen("vel_rad_s = 12.0", "vel_rad_s = nan", 1),
            "robot.joints[0].limits.vel_rad_s: must be finite and > 0, got NaN",
        ),
        (
            "negative",
            |t| t.replacen("effort_nm = 54.0", "effort_nm = -5.0", 1),
            "robot.joints[0].limits.effort_nm: must be finite and > 0, got -5",
        ),
    ];
    for (tag, edit, expected) in cases {
        // An edit that no longer matches the config would start a healthy system.
        let builtin = eatr_rt_config::BUILTIN_CONFIG.to_string();
        assert_ne!(
            edit(builtin.clone()),
            builtin,
            "{tag}: the edit changes nothing"
        );
        let mut sys = TestSystem::new(tag, edit);
        let child = sys.take_child_of(&["up", "--sim"]);
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{tag}: {stderr}");
        assert!(
            stderr.contains(expected),
            "{tag}: expected {expected:?} in {stderr}"
        );
        assert_nothing_left(&sys);
    }

    let mut sys = TestSystem::new("missing", |t| t);
    std::fs::remove_file(&sys.config_path).unwrap();
    let out = sys
        .take_child_of(&["up", "--sim"])
        .wait_with_output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("cannot read config file") && stderr.contains("eatr.toml"),
        "{stderr}"
    );
    assert_nothing_left(&sys);
}
