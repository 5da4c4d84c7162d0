//! The policy on another host (`eatrd remote`, docs/remote.md): two whole systems with their
//! own shared-memory domains — the robot (`eatrd up --sim`, the remote role instead of the
//! policy) and the policy host (`eatrd up`: the remote role and the policy) — joined only by
//! Zenoh over TCP on loopback. The robot runs on the policy host's chunks; when the policy
//! host stops, the robot drains and holds; when it comes back, the robot runs again without
//! restarting anything.

use eatr_tests::certs::TestCa;
use eatr_tests::{wait_for, TestSystem};
use std::time::Duration;

/// A port nobody listens on now (bound and released: the tests of this binary run in one
/// process, and nothing else on a test machine takes ports at random).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// `text` with a `[remote]` table; a policy host also gets the frame-to-state skew a link
/// needs (docs/remote.md, "Timeouts").
fn with_remote(text: String, table: &str) -> String {
    let text = if table.contains("side = \"policy\"") {
        text.replacen("max_skew_ms = 100.0", "max_skew_ms = 150.0", 1)
    } else {
        text
    };
    format!("{text}\n[remote]\n{table}\n")
}

/// The names of a process's threads (`/proc/PID/task/*/comm`).
fn thread_names(pid: i64) -> Vec<String> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).expect("the process is alive");
    tasks
        .filter_map(|task| std::fs::read_to_string(task.ok()?.path().join("comm")).ok())
        .map(|name| name.trim().to_string())
        .collect()
}

fn role<'a>(status: &'a serde_json::Value, role: &str) -> &'a serde_json::Value {
    &status["roles"][role]
}

fn counter(status: &serde_json::Value, role_name: &str, name: &str) -> u64 {
    role(status, role_name)["counters"][name]
        .as_u64()
        .unwrap_or(0)
}

/// A policy host that dials the robot's `port` over TCP on loopback.
fn policy_host_on(tag: &str, port: u16) -> TestSystem {
    TestSystem::new(tag, |t| {
        with_remote(
            t,
            &format!("side = \"policy\"\nconnect = [\"tcp/127.0.0.1:{port}\"]"),
        )
    })
}

/// A robot listening on a free port and a policy host dialling it, both started; the port.
fn start_robot_and_policy_host(tag: &str) -> (TestSystem, TestSystem, u16) {
    let port = free_port();
    let mut robot = TestSystem::new(&format!("{tag}-robot"), |t| {
        with_remote(
            t,
            &format!("side = \"robot\"\nlisten = [\"tcp/127.0.0.1:{port}\"]"),
        )
    });
    let mut policy_host = policy_host_on(&format!("{tag}-policy"), port);
    robot.spawn_eatrd_logged(&["up", "--sim"]);
    policy_host.spawn_eatrd_logged(&["up"]);
    (robot, policy_host, port)
}

#[test]
fn a_remote_policy_drives_the_robot_and_a_lost_link_holds_and_resumes() {
    let (robot, mut policy_host, port) = start_robot_and_policy_host("remote");

    // The robot runs on chunks computed on the other host, its clock measured.
    let running = wait_for(Duration::from_secs(60), || {
        let (_, status) = robot.status();
        let executor = role(&status, "executor");
        (executor["mode"] == "running"
            && counter(&status, "executor", "chunks_accepted") >= 10
            && counter(&status, "remote", "peer_up") == 1)
            .then_some(status)
    })
    .unwrap_or_else(|| {
        panic!(
            "the robot never ran on the remote policy:\nrobot: {}\npolicy host: {}",
            robot.log_tail(30),
            policy_host.log_tail(30)
        )
    });
    assert!(role(&running, "policy").is_null() || role(&running, "policy")["alive"] == false);
    let (_, host) = policy_host.status();
    assert_eq!(
        role(&host, "policy")["alive"],
        true,
        "the policy runs on the policy host"
    );
    assert!(counter(&host, "policy", "chunks") >= 10);
    // Both ends on one clock here: the estimated offset is within the round trip.
    let offset_us = role(&running, "remote")["counters"]["clock_offset_us"]
        .as_i64()
        .unwrap();
    let rtt_us = counter(&running, "remote", "rtt_min_us") as i64;
    assert!(
        offset_us.abs() <= rtt_us.max(1000),
        "offset {offset_us} µs with a {rtt_us} µs round trip on one clock"
    );
    assert!(
        counter(&host, "remote", "bytes_received_per_s") > 10_000,
        "views arrive"
    );
    let executor_pid = role(&running, "executor")["pid"].clone();
    let remote_pid = role(&running, "remote")["pid"].clone();
    // Zenoh's runtimes on one thread (its TLS link races between an `rx` and a `tx` thread,
    // eclipse-zenoh/zenoh#2557): both hosts' remote roles have no thread of either.
    for (side, status) in [("robot", &running), ("policy host", &host)] {
        let pid = role(status, "remote")["pid"].as_i64().expect("remote pid");
        let threads = thread_names(pid);
        assert!(
            threads.iter().any(|name| name.starts_with("app-"))
                && !threads
                    .iter()
                    .any(|name| name.starts_with("rx-") || name.starts_with("tx-")),
            "the {side}'s remote role runs Zenoh on threads {threads:?}"
        );
    }

    // The policy host goes away: no chunk comes, the robot drains its buffer and holds.
    policy_host.stop_all();
    let held = wait_for(Duration::from_secs(20), || {
        let (_, status) = robot.status();
        let mode = role(&status, "executor")["mode"]
            .as_str()
            .map(str::to_owned);
        (matches!(mode.as_deref(), Some("hold"))
            && counter(&status, "remote", "link_losses") >= 1
            && counter(&status, "remote", "peer_up") == 0)
            .then_some(status)
    });
    assert!(
        held.is_some(),
        "no hold after the link was lost:\n{}",
        robot.log_tail(30)
    );

    // It comes back: the same robot processes run on its chunks again.
    let mut policy_host = policy_host_on("remote-policy2", port);
    policy_host.spawn_eatrd_logged(&["up"]);
    let resumed = wait_for(Duration::from_secs(60), || {
        let (_, status) = robot.status();
        (role(&status, "executor")["mode"] == "running"
            && counter(&status, "remote", "reconnects") >= 1)
            .then_some(status)
    })
    .unwrap_or_else(|| {
        panic!(
            "the robot did not resume:\nrobot: {}\npolicy host: {}",
            robot.log_tail(30),
            policy_host.log_tail(30)
        )
    });
    assert_eq!(role(&resumed, "executor")["pid"], executor_pid);
    assert_eq!(role(&resumed, "remote")["pid"], remote_pid);
    assert_eq!(counter(&resumed, "supervisor", "restarts.remote"), 0);
    assert_eq!(counter(&resumed, "remote", "decode_errors"), 0);
}

/// The robot's remote role dies (SIGKILL) and the supervisor restarts it: its streams start
/// again from seq 1 in a new Zenoh session, whose first messages go out before the policy
/// host has subscribed to it again, so the policy host never sees a 1 — it must still take
/// the new writer's messages (not refuse them as older than the dead one's) and the robot run
/// on its chunks again.
#[test]
fn a_restarted_robot_remote_role_is_followed_again() {
    let (robot, policy_host, _) = start_robot_and_policy_host("remote-restart");
    let running = wait_for(Duration::from_secs(60), || {
        let (_, status) = robot.status();
        (role(&status, "executor")["mode"] == "running"
            && counter(&status, "executor", "chunks_accepted") >= 10)
            .then_some(status)
    })
    .unwrap_or_else(|| panic!("the robot never ran:\n{}", robot.log_tail(30)));
    let remote_pid = role(&running, "remote")["pid"]
        .as_i64()
        .expect("remote pid") as i32;
    // SAFETY: a signal to the robot's remote role, a child of the system this test started.
    assert_eq!(unsafe { libc::kill(remote_pid, libc::SIGKILL) }, 0);
    let accepted_at_kill = counter(&running, "executor", "chunks_accepted");
    // The buffer's 3 s pass while the role restarts; what matters is that chunks come again.
    let resumed = wait_for(Duration::from_secs(30), || {
        let (_, status) = robot.status();
        (counter(&status, "supervisor", "restarts.remote") == 1
            && role(&status, "executor")["mode"] == "running"
            && counter(&status, "executor", "chunks_accepted") >= accepted_at_kill + 20)
            .then_some(status)
    })
    .unwrap_or_else(|| {
        let (_, host) = policy_host.status();
        panic!(
            "the robot did not run again after its remote role restarted (policy host's remote: {}):\nrobot: {}\npolicy host: {}",
            role(&host, "remote")["counters"],
            robot.log_tail(30),
            policy_host.log_tail(30)
        )
    });
    assert_ne!(
        role(&resumed, "remote")["pid"].as_i64(),
        Some(remote_pid as i64)
    );
    let (_, host) = policy_host.status();
    assert!(
        counter(&host, "remote", "peer_restarts") >= 1,
        "the policy host saw the robot's writer restart: {}",
        role(&host, "remote")["counters"]
    );
}

#[test]
fn check_config_refuses_a_link_the_timeouts_cannot_take() {
    let sys = TestSystem::new("remote-config", |t| {
        with_remote(
            t,
            "side = \"policy\"\nconnect = [\"tcp/192.168.1.20:7447\"]\nlink_delay_ms = 80.0",
        )
    });
    let out = std::process::Command::new(eatr_tests::bin_path("eatrd"))
        .arg("check-config")
        .arg(&sys.config_path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("policy.state_timeout_ms: is 50 ms, less than the 100 ms"),
        "{stderr}"
    );
    assert!(
        stderr.contains("remote.connect[0]: leaves this machine unauthenticated"),
        "{stderr}"
    );
}

#[test]
fn over_tls_only_a_peer_the_robots_ca_signed_gets_in() {
    let port = free_port();
    let certs = std::env::temp_dir().join(format!("eatr-remote-tls-{}", std::process::id()));
    std::fs::create_dir_all(&certs).unwrap();
    let ca = TestCa::new(&certs, "eatr-test-ca");
    let robot_tls = ca.issue(&certs, "robot", "127.0.0.1");
    let host_tls = ca.issue(&certs, "policy-host", "127.0.0.1");
    let intruder_ca = TestCa::new(&certs, "someone-else");
    let intruder_tls = intruder_ca.issue(&certs, "intruder", "127.0.0.1");
    let endpoint = format!("tls/127.0.0.1:{port}");

    let mut robot = TestSystem::new("remote-tls-robot", |t| {
        with_remote(
            t,
            &format!("side = \"robot\"\nlisten = [\"{endpoint}\"]\n{robot_tls}"),
        )
    });
    let mut intruder = TestSystem::new("remote-tls-intruder", |t| {
        with_remote(
            t,
            &format!("side = \"policy\"\nconnect = [\"{endpoint}\"]\n{intruder_tls}"),
        )
    });
    let mut policy_host = TestSystem::new("remote-tls-policy", |t| {
        with_remote(
            t,
            &format!("side = \"policy\"\nconnect = [\"{endpoint}\"]\n{host_tls}"),
        )
    });
    robot.spawn_eatrd_logged(&["up", "--sim"]);
    intruder.spawn_eatrd_logged(&["up"]);
    policy_host.spawn_eatrd_logged(&["up"]);

    let running = wait_for(Duration::from_secs(60), || {
        let (_, status) = robot.status();
        (role(&status, "executor")["mode"] == "running"
            && counter(&status, "executor", "chunks_accepted") >= 10)
            .then_some(status)
    });
    assert!(
        running.is_some(),
        "no run over TLS:\nrobot: {}\npolicy host: {}",
        robot.log_tail(30),
        policy_host.log_tail(30)
    );
    // The intruder, dialling the same listener all along, never got an answer.
    let (_, intruder_status) = intruder.status();
    assert_eq!(counter(&intruder_status, "remote", "pongs_received"), 0);
    assert_eq!(counter(&intruder_status, "remote", "peer_up"), 0);
    assert_eq!(counter(&intruder_status, "policy", "chunks"), 0);
    // And the robot counted it away, every time it tried.
    let (_, robot_status) = robot.status();
    assert!(
        counter(&robot_status, "remote", "peers_refused") >= 1,
        "{}",
        robot.log_tail(30)
    );
    assert!(
        robot
            .log_tail(200)
            .contains("refused a peer's TLS handshake"),
        "{}",
        robot.log_tail(30)
    );
    let _ = std::fs::remove_dir_all(&certs);
}
