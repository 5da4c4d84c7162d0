//! `eatrd up` as a supervisor: a role killed with SIGKILL is reaped, its dead node removed and
//! the role restarted; a role out of restarts, or with restart policy `never`, stops the system.

use eatr_tests::{wait_for, TestSystem};
use serde_json::Value;
use std::time::Duration;

fn running(sys: &TestSystem) -> Value {
    wait_for(Duration::from_secs(30), || {
        let (_, json) = sys.status();
        (json["roles"]["executor"]["mode"] == "running"
            && json["roles"]["policy"]["alive"] == true
            && json["roles"]["supervisor"]["alive"] == true)
            .then_some(json)
    })
    .unwrap_or_else(|| panic!("the system did not reach running: {:?}", sys.status()))
}

fn pid(json: &Value, role: &str) -> i32 {
    json["roles"][role]["pid"]
        .as_i64()
        .unwrap_or_else(|| panic!("{role} has no pid: {json}")) as i32
}

fn kill9(pid: i32) {
    // SAFETY: signalling a process this test's system started.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
}

/// Whether `pid` is a live process: gone or a zombie (dead, waiting for a reaper that a
/// container's init may never be) is not.
fn process_live(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the command name's closing parenthesis.
        Ok(stat) => stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| !rest.trim_start().starts_with(['Z', 'X'])),
        Err(_) => false,
    }
}

#[test]
fn every_role_ends_when_its_supervisor_is_killed() {
    let mut sys = TestSystem::new("orphans", |t| t);
    sys.spawn_eatrd(&["up", "--sim"]);
    let json = running(&sys);
    let roles: Vec<(String, i32)> = json["roles"]
        .as_object()
        .expect("roles")
        .iter()
        .filter(|(name, _)| *name != "supervisor")
        .filter_map(|(name, r)| Some((name.clone(), r["pid"].as_i64()? as i32)))
        .collect();
    assert!(roles.len() >= 4, "{roles:?}");
    let mut up = sys.take_child();
    up.kill().expect("SIGKILL eatrd up");
    up.wait().expect("reap eatrd up");
    // The kernel's death signal, then each role's own stop path: no role is left running.
    let left = wait_for(Duration::from_secs(20), || {
        roles
            .iter()
            .all(|(_, pid)| !process_live(*pid))
            .then_some(())
    });
    let still: Vec<&(String, i32)> = roles.iter().filter(|(_, p)| process_live(*p)).collect();
    assert!(left.is_some(), "roles outlived their supervisor: {still:?}");
}

#[test]
fn a_new_up_cleans_what_a_killed_one_left_and_refuses_to_start_beside_a_live_one() {
    let mut sys = TestSystem::new("second-up", |t| t);
    sys.spawn_eatrd(&["up", "--sim"]);
    let json = running(&sys);
    // Everything killed at once (a power loss, `kill -9` of the lot): nobody cleans up. The
    // supervisor is stopped first so that it restarts nothing.
    let mut up = sys.take_child();
    // SAFETY: signalling processes this test's system started.
    assert_eq!(unsafe { libc::kill(up.id() as i32, libc::SIGSTOP) }, 0);
    for (name, role) in json["roles"].as_object().expect("roles") {
        if name != "supervisor" {
            if let Some(pid) = role["pid"].as_i64() {
                kill9(pid as i32);
            }
        }
    }
    up.kill().expect("SIGKILL eatrd up");
    up.wait().expect("reap eatrd up");
    wait_for(Duration::from_secs(20), || {
        sys.alive_nodes().is_empty().then_some(())
    })
    .unwrap_or_else(|| panic!("processes left: {:?}", sys.alive_nodes()));
    let supervisor_node = format!("{}.supervisor", sys.options.service_prefix);
    let dead = |sys: &TestSystem| -> Vec<String> {
        eatr_shm_schema::ipc::list_nodes(&sys.options)
            .expect("list nodes")
            .into_iter()
            .filter(|n| !n.alive)
            .map(|n| n.name)
            .collect()
    };
    assert!(
        dead(&sys).contains(&supervisor_node),
        "the killed supervisor left its node: {:?}",
        dead(&sys)
    );
    // With no live role, status says stopped, not running.
    assert_eq!(sys.status().0, 3);

    // A new `up` removes the dead system's leftovers before it starts anything.
    sys.spawn_eatrd_logged(&["up", "--sim"]);
    running(&sys);
    assert!(
        sys.log_tail(400)
            .contains("up: removed what a dead system left"),
        "{}",
        sys.log_tail(60)
    );
    assert!(dead(&sys).is_empty(), "dead nodes left: {:?}", dead(&sys));

    // A second `up` beside the live one is refused and starts nothing.
    let before = sys.alive_nodes();
    let mut second = sys.take_child_of(&["up", "--sim"]);
    let refused = wait_for(Duration::from_secs(60), || second.try_wait().ok().flatten());
    if refused.is_none() {
        let _ = second.kill();
    }
    let out = second.wait_with_output().expect("second eatrd up");
    let text =
        String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(3), "{text}");
    assert!(text.contains("already runs with service prefix"), "{text}");
    assert!(text.contains(&format!("{supervisor_node} (pid ")), "{text}");
    let mut after = sys.alive_nodes();
    after.sort();
    let mut before = before;
    before.sort();
    assert_eq!(after, before, "the refused up changed the live system");
    assert_eq!(running(&sys)["roles"]["supervisor"]["alive"], true);
    sys.stop_all();
}

#[test]
fn a_role_alive_but_silent_is_killed_and_restarted() {
    let mut sys = TestSystem::new("silent", |t| {
        t.replacen("silent_timeout_s = 10.0", "silent_timeout_s = 2.0", 1)
    });
    sys.spawn_eatrd_logged(&["up", "--sim"]);
    let old = pid(&running(&sys), "capture");
    // Stopped, the process lives on but its loop publishes nothing.
    // SAFETY: signalling a process this test's system started.
    assert_eq!(unsafe { libc::kill(old, libc::SIGSTOP) }, 0);
    let back = wait_for(Duration::from_secs(30), || {
        let (_, json) = sys.status();
        let new = json["roles"]["capture"]["pid"].as_i64()? as i32;
        (new != old && json["roles"]["capture"]["alive"] == true).then_some(json)
    })
    .unwrap_or_else(|| panic!("the silent capture was not replaced:\n{}", sys.log_tail(40)));
    assert!(!process_live(old), "the silent process was killed");
    assert_eq!(
        back["roles"]["supervisor"]["counters"]["restarts.capture"], 1,
        "{}",
        back["roles"]["supervisor"]
    );
    assert!(
        sys.log_tail(200)
            .contains("alive but sent no health sample"),
        "{}",
        sys.log_tail(40)
    );
    sys.stop_all();
}

/// Shared memory that cannot grow, as on a full `/dev/shm`: segments past 1 MiB cannot be
/// sized (`RLIMIT_FSIZE`, `SIGXFSZ` ignored, inherited by every role). The first role that
/// needs a large one (the simulated robot's CAN transport) fails at its start, named with the
/// service it could not create, and the supervisor stops everything: no process left, no
/// segment leaked.
#[test]
fn shared_memory_that_cannot_grow_stops_the_start_cleanly() {
    use std::os::unix::process::CommandExt;
    let sys = TestSystem::new("shm-full", |t| t);
    let log = std::fs::File::create(sys.dir.join("eatrd.log")).expect("log file");
    let mut command = std::process::Command::new(eatr_tests::bin_path("eatrd"));
    command
        .args(["up", "--sim"])
        .arg("--config")
        .arg(&sys.config_path)
        .stdout(log.try_clone().expect("log file"))
        .stderr(log);
    // SAFETY: between fork and exec only async-signal-safe calls (setrlimit, signal).
    unsafe {
        command.pre_exec(|| {
            let limit = libc::rlimit {
                rlim_cur: 1 << 20,
                rlim_max: 1 << 20,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            Ok(())
        });
    }
    let mut up = command.spawn().expect("start eatrd up");
    let exited = wait_for(Duration::from_secs(60), || up.try_wait().ok().flatten());
    if exited.is_none() {
        let _ = up.kill();
        let _ = up.wait();
    }
    let log = sys.log_tail(60);
    let status = exited.unwrap_or_else(|| panic!("eatrd up did not stop:\n{log}"));
    assert_eq!(status.code(), Some(1), "{log}");
    assert!(
        log.contains("exited during start-up") && log.contains("cannot connect to service"),
        "the failing role and service are named:\n{log}"
    );
    assert!(sys.alive_nodes().is_empty(), "{:?}", sys.alive_nodes());
    assert_eq!(sys.shm_entries(), Vec::<String>::new(), "leaked segments");
    assert_eq!(
        sys.root_files(),
        Vec::<std::path::PathBuf>::new(),
        "leaked files"
    );
}

#[test]
fn a_killed_role_is_restarted_and_the_system_recovers() {
    let mut sys = TestSystem::new("restart", |t| t);
    sys.spawn_eatrd(&["up", "--sim"]);
    let first = running(&sys);
    for role in ["executor", "proprio", "policy"] {
        let old = pid(&running(&sys), role);
        kill9(old);
        let back = wait_for(Duration::from_secs(30), || {
            let (_, json) = sys.status();
            let new = json["roles"][role]["pid"].as_i64()? as i32;
            (new != old
                && json["roles"][role]["alive"] == true
                && json["roles"]["executor"]["mode"] == "running")
                .then_some(json)
        })
        .unwrap_or_else(|| panic!("{role} was not restarted: {:?}", sys.status()));
        assert_eq!(
            back["roles"]["supervisor"]["counters"][format!("restarts.{role}")],
            1,
            "{}",
            back["roles"]["supervisor"]
        );
    }
    // Exactly one node per role: the dead ones were removed before each restart.
    let nodes = sys.alive_nodes();
    for role in ["executor", "proprio", "policy"] {
        let name = format!("{}.{role}", sys.options.service_prefix);
        assert_eq!(nodes.iter().filter(|n| **n == name).count(), 1, "{nodes:?}");
    }
    assert_eq!(pid(&first, "capture"), pid(&running(&sys), "capture"));
}

#[test]
fn a_role_out_of_restarts_or_with_policy_never_stops_the_system() {
    type Edit = fn(String) -> String;
    let cases: [(&str, Edit, usize, &str); 2] = [
        (
            "budget",
            |t| t.replacen("max_restarts = 5", "max_restarts = 1", 1),
            2,
            "after 1 restarts within 60 s; giving up",
        ),
        (
            "never",
            |t| t.replacen("policy = \"on-failure\"", "policy = \"never\"", 1),
            1,
            "restart policy is never",
        ),
    ];
    for (tag, edit, kills, expected) in cases {
        let builtin = eatr_rt_config::BUILTIN_CONFIG.to_string();
        assert_ne!(
            edit(builtin.clone()),
            builtin,
            "{tag}: the edit changes nothing"
        );
        let mut sys = TestSystem::new(tag, edit);
        let mut up = sys.take_child_of(&["up", "--sim"]);
        let mut old = 0;
        for _ in 0..kills {
            let json = wait_for(Duration::from_secs(30), || {
                let (_, json) = sys.status();
                let now = json["roles"]["policy"]["pid"].as_i64()? as i32;
                (now != old && json["roles"]["policy"]["alive"] == true).then_some(json)
            })
            .unwrap_or_else(|| panic!("{tag}: policy not running: {:?}", sys.status()));
            old = pid(&json, "policy");
            kill9(old);
        }
        let status = wait_for(Duration::from_secs(30), || up.try_wait().ok().flatten())
            .unwrap_or_else(|| panic!("{tag}: eatrd up did not stop"));
        let out = up.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(status.code(), Some(1), "{tag}: {stderr}");
        assert!(
            stderr.contains(expected),
            "{tag}: expected {expected:?} in {stderr}"
        );
        assert!(
            sys.shm_entries().is_empty(),
            "{tag}: {:?}",
            sys.shm_entries()
        );
    }
}
