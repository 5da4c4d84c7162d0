//! Fault injection in a running simulated system (`eatrd up --sim`), with a monitor that reads
//! every executor command and every executor state the whole time:
//!
//! - SIGKILL each role in turn during motion (`EATR_FAULT_KILLS` times each, default 20):
//!   the supervisor restarts it and the system returns to RUNNING;
//! - SIGSTOP the policy for a while: the executor drains its buffer and holds; SIGCONT: back
//!   to RUNNING;
//! - SIGSTOP the executor: the CAN bridge damps every joint after `command_timeout_ms`;
//! - always: no command outside the joint limits, no step between consecutive commands of one
//!   executor above the velocity limit, and no shared-memory entry leaked.
//!
//! Counts and recovery times are printed (`--nocapture`); recovery times are not asserted
//! against a bound (CI machines are noisy) — BENCHMARKS.md records them.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use eatr_rt_config::Config;
use eatr_shm_schema::ipc::Ipc;
use eatr_shm_schema::services::{ExecutorStateTopic, JointCommandTopic};
use eatr_shm_schema::Mode;
use eatr_tests::{wait_for, TestSystem};
use serde_json::Value;

#[derive(Default)]
struct Monitor {
    commands: u64,
    position_commands: u64,
    limit_violations: Vec<String>,
    step_violations: Vec<String>,
    modes_seen: Vec<Mode>,
}

/// Reads every command and state until `stop`, checking the invariants.
fn monitor(
    sys_options: eatr_shm_schema::ipc::IpcOptions,
    config: Config,
    stop: Arc<AtomicBool>,
    out: Arc<Mutex<Monitor>>,
) {
    let ipc = Ipc::with_node_name(
        &sys_options,
        &format!("{}.monitor", sys_options.service_prefix),
    )
    .expect("monitor node");
    let mut commands = ipc.subscriber::<JointCommandTopic>().expect("commands");
    let mut states = ipc.subscriber::<ExecutorStateTopic>().expect("states");
    let dof = config.robot.dof();
    let dt_s = 1.0 / config.executor.command_rate_hz;
    let mut previous: Option<(u64, [f32; 64])> = None;
    while !stop.load(Ordering::Relaxed) {
        let _ = commands.for_each(|cmd| {
            let mut m = out.lock().unwrap();
            m.commands += 1;
            let positioned = (0..dof).any(|j| cmd.kp_nm_per_rad[j] > 0.0);
            if positioned {
                m.position_commands += 1;
                for (j, joint) in config.robot.joints.iter().enumerate() {
                    let q = f64::from(cmd.q_target_rad[j]);
                    if !(joint.limits.pos_min_rad - 1e-6..=joint.limits.pos_max_rad + 1e-6)
                        .contains(&q)
                    {
                        m.limit_violations
                            .push(format!("{}: {q} at tick {}", joint.name, cmd.tick));
                    }
                }
            }
            // Steps only between consecutive commands of one executor process (its publisher
            // numbers its samples 1, 2, 3, ...); a restarted executor re-anchors.
            if let Some((seq, q_prev)) = previous {
                if cmd.header.seq == seq + 1 && positioned {
                    for (j, joint) in config.robot.joints.iter().enumerate() {
                        let step = f64::from((cmd.q_target_rad[j] - q_prev[j]).abs());
                        let allowed = joint.limits.vel_rad_s * dt_s * 1.001 + 1e-5;
                        if step > allowed {
                            m.step_violations.push(format!(
                                "{}: step {step:.5} > {allowed:.5} rad at tick {}",
                                joint.name, cmd.tick
                            ));
                        }
                    }
                }
            }
            previous = positioned.then_some((cmd.header.seq, cmd.q_target_rad));
            if !positioned {
                previous = None;
            }
        });
        let _ = states.for_each(|s| {
            if let Ok(mode) = Mode::try_from(s.mode) {
                let mut m = out.lock().unwrap();
                if m.modes_seen.last() != Some(&mode) {
                    m.modes_seen.push(mode);
                }
            }
        });
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Entries of the system in /dev/shm by kind (`data`, `connection`, ...): a restarted port
/// gets new ids, so names change, but a leak shows as a growing count.
fn shm_census(sys: &TestSystem) -> std::collections::BTreeMap<String, usize> {
    let mut census = std::collections::BTreeMap::new();
    for entry in sys.shm_entries() {
        let kind = entry.rsplit('.').next().unwrap_or("").to_string();
        *census.entry(kind).or_insert(0) += 1;
    }
    census
}

struct MonitorGuard {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl MonitorGuard {
    fn finish(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Drop for MonitorGuard {
    fn drop(&mut self) {
        self.finish();
    }
}

fn pid(json: &Value, role: &str) -> Option<i32> {
    json["roles"][role]["pid"].as_i64().map(|p| p as i32)
}

fn signal(pid: i32, sig: i32) {
    // SAFETY: signalling a process of this test's system.
    assert_eq!(unsafe { libc::kill(pid, sig) }, 0, "kill({pid}, {sig})");
}

fn running_with(sys: &TestSystem, role: &str, not_pid: i32, timeout: Duration) -> Option<Value> {
    wait_for(timeout, || {
        let (_, json) = sys.status();
        let now = pid(&json, role)?;
        (now != not_pid
            && json["roles"][role]["alive"] == true
            && json["roles"]["executor"]["mode"] == "running")
            .then_some(json)
    })
}

#[test]
fn kill_and_stop_roles_during_motion_without_breaking_a_limit() {
    let kills: usize = std::env::var("EATR_FAULT_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);
    // A budget for 20 kills of every role, and a constant 200 ms backoff so that the time to
    // RUNNING measures the restart itself; SAFE recovers from every killed bridge (no latch).
    let mut sys = TestSystem::new("faults", |t| {
        t.replacen("max_restarts = 5", "max_restarts = 1000", 1)
            .replacen(
                "safe_recovery_window_s = 60.0",
                "safe_recovery_window_s = 0.001",
                1,
            )
            .replacen(
                "restart_backoff_max_ms = 5000.0",
                "restart_backoff_max_ms = 200.0",
                1,
            )
    });
    let config = Config::load(Some(&sys.config_path)).expect("test config");
    sys.spawn_eatrd_logged(&["up", "--sim"]);
    let mut json = running_with(&sys, "executor", 0, Duration::from_secs(30))
        .unwrap_or_else(|| panic!("not running: {:?}", sys.status()));
    let stop = Arc::new(AtomicBool::new(false));
    let found = Arc::new(Mutex::new(Monitor::default()));
    let watcher = {
        let (options, config, stop, found) = (
            sys.options.clone(),
            config.clone(),
            Arc::clone(&stop),
            Arc::clone(&found),
        );
        std::thread::spawn(move || monitor(options, config, stop, found))
    };
    // Stops and joins the monitor however this test ends, so its node is gone before the
    // system's cleanup runs (a failing assertion must not leak shared memory).
    let mut watcher = MonitorGuard {
        stop: Arc::clone(&stop),
        thread: Some(watcher),
    };
    wait_for(Duration::from_secs(10), || {
        (found.lock().unwrap().commands > 0).then_some(())
    })
    .expect("the monitor sees commands");
    // Counted after the first round of kills (every role has been restarted once, so every
    // port exists in its steady state) and again at the end: a leak grows with the kills.
    let mut shm_before = None;

    // SIGKILL each role in turn, `kills` rounds.
    let roles = ["capture", "proprio", "policy", "executor"];
    let mut recovery_ms: Vec<(String, u128)> = Vec::new();
    for round in 0..kills {
        for role in roles {
            let old = pid(&json, role).expect("pid");
            let t0 = Instant::now();
            signal(old, libc::SIGKILL);
            json = running_with(&sys, role, old, Duration::from_secs(30)).unwrap_or_else(|| {
                panic!(
                    "round {round}: {role} did not recover: {:?}\nlog:\n{}",
                    sys.status(),
                    sys.log_tail(60)
                )
            });
            recovery_ms.push((role.to_string(), t0.elapsed().as_millis()));
        }
        if round == 0 {
            shm_before = Some(shm_census(&sys));
        }
    }
    let shm_before = shm_before.unwrap_or_default();

    // Policy frozen: the executor drains its buffer, then holds; thawed: running again.
    let policy = pid(&json, "policy").expect("policy pid");
    found.lock().unwrap().modes_seen.clear();
    signal(policy, libc::SIGSTOP);
    let held = wait_for(Duration::from_secs(20), || {
        let m = found.lock().unwrap();
        m.modes_seen
            .contains(&Mode::Hold)
            .then_some(m.modes_seen.clone())
    });
    signal(policy, libc::SIGCONT);
    let thawed = running_with(&sys, "policy", 0, Duration::from_secs(20));

    // Executor frozen: the bridge's damping hold after its command timeout.
    let json_now = sys.status().1;
    let executor = pid(&json_now, "executor").expect("executor pid");
    let holds_before = json_now["roles"]["proprio"]["counters"]["hold_cycles"]
        .as_u64()
        .unwrap_or(0);
    signal(executor, libc::SIGSTOP);
    let damped = wait_for(Duration::from_secs(10), || {
        let (_, j) = sys.status();
        let holds = j["roles"]["proprio"]["counters"]["hold_cycles"].as_u64()?;
        // 100 cycles: half a second of damping at 200 Hz.
        (holds >= holds_before + 100).then_some(holds)
    });
    signal(executor, libc::SIGCONT);
    let after_thaw = running_with(&sys, "executor", 0, Duration::from_secs(20));

    // Counted while the monitor still runs, as the first census was: its own subscriber's
    // connection must be in both or in neither (stopping it first made this count flap).
    let shm_after = shm_census(&sys);
    watcher.finish();
    let m = found.lock().unwrap();

    let mut by_role: Vec<String> = Vec::new();
    for role in roles {
        let mut times: Vec<u128> = recovery_ms
            .iter()
            .filter(|(r, _)| r == role)
            .map(|(_, t)| *t)
            .collect();
        times.sort();
        if !times.is_empty() {
            by_role.push(format!(
                "{role}: {} kills, recovery to RUNNING p50 {} ms, max {} ms",
                times.len(),
                times[times.len() / 2],
                times[times.len() - 1]
            ));
        }
    }
    println!("fault injection: {}", by_role.join("; "));
    println!(
        "fault injection: {} commands checked ({} position-controlled), {} limit violations, {} step violations; modes while the policy was stopped: {:?}; /dev/shm entries by kind before {shm_before:?}, after {shm_after:?}",
        m.commands,
        m.position_commands,
        m.limit_violations.len(),
        m.step_violations.len(),
        held
    );

    assert_eq!(recovery_ms.len(), kills * roles.len());
    assert!(m.position_commands > 0, "the monitor saw no motion");
    assert!(
        m.limit_violations.is_empty(),
        "{:?}",
        &m.limit_violations[..m.limit_violations.len().min(5)]
    );
    assert!(
        m.step_violations.is_empty(),
        "{:?}",
        &m.step_violations[..m.step_violations.len().min(5)]
    );
    let held = held.expect("the executor never reached HOLD while the policy was stopped");
    let draining = held.iter().position(|&x| x == Mode::Draining);
    let hold = held.iter().position(|&x| x == Mode::Hold);
    assert!(
        draining.is_some() && draining < hold,
        "policy loss must go DRAINING then HOLD: {held:?}"
    );
    assert!(thawed.is_some(), "not RUNNING after the policy resumed");
    assert!(
        damped.is_some(),
        "the bridge did not damp while the executor was stopped"
    );
    assert!(
        after_thaw.is_some(),
        "not RUNNING after the executor resumed"
    );
    // A leak grows with the kills: an entry left per kill would be one more per round after
    // the first (19 with the default 20 rounds). Either census may count a connection of
    // the role restarted last, which iceoryx2 removes lazily (runs have seen 38 -> 37 and
    // 37 -> 38 connections), so one entry either way is not a leak. Nothing may be left once
    // `up` stops (below).
    let grown: Vec<String> = shm_after
        .iter()
        .filter(|(kind, &n)| n > shm_before.get(*kind).copied().unwrap_or(0) + 1)
        .map(|(kind, n)| {
            format!(
                "{kind}: {} -> {n}",
                shm_before.get(kind).copied().unwrap_or(0)
            )
        })
        .collect();
    assert!(
        grown.is_empty(),
        "shared-memory entries leaked: {grown:?} (before {shm_before:?}, after {shm_after:?})"
    );

    // And once `up` stops, nothing of the system is left.
    drop(m);
    let mut up = sys.take_child();
    signal(up.id() as i32, libc::SIGTERM);
    let status = up.wait().unwrap();
    assert!(status.success(), "eatrd up: {status:?}");
    assert_eq!(
        sys.shm_entries(),
        Vec::<String>::new(),
        "left after eatrd up stopped"
    );
}
