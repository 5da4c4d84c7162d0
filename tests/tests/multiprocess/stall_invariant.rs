//! Stalls and restarts in a running simulated system (`eatrd up --sim`), checked on the CAN
//! buses: the executor stopped (SIGSTOP) for 0.2, 1 and 3 s, the policy stopped, the bridge
//! stopped, the executor killed and restarted by the supervisor. After each, every pair of
//! consecutive stiff command frames an actuator receives steps at most one command period of
//! its velocity limit, the first stiff frame after a damping hold is that close to the joint's
//! measured position (both from the bus, not from the executor's own numbers), and the
//! bridge's command guard never had to clamp.

use std::time::{Duration, Instant};

use eatr_rt_config::Config;
use eatr_tests::bus_tap::{BusTap, TapReport};
use eatr_tests::{wait_for, TestSystem};
use serde_json::Value;

fn pid(json: &Value, role: &str) -> i32 {
    json["roles"][role]["pid"]
        .as_i64()
        .unwrap_or_else(|| panic!("no pid of {role}: {json}")) as i32
}

fn signal(pid: i32, sig: i32) {
    // SAFETY: signalling a process of this test's system.
    assert_eq!(unsafe { libc::kill(pid, sig) }, 0, "kill({pid}, {sig})");
}

fn counter(json: &Value, role: &str, name: &str) -> u64 {
    json["roles"][role]["counters"][name].as_u64().unwrap_or(0)
}

/// Waits until the executor runs (its pid other than `not_pid`) and has accepted a chunk
/// since, with every role alive.
fn running(sys: &TestSystem, not_pid: i32, what: &str) -> Value {
    wait_for(Duration::from_secs(30), || {
        let (_, json) = sys.status();
        let executor = json["roles"]["executor"]["pid"].as_i64()? as i32;
        (executor != not_pid && json["roles"]["executor"]["mode"] == "running").then_some(json)
    })
    .unwrap_or_else(|| {
        panic!(
            "{what}: not RUNNING again: {:?}\n{}",
            sys.status(),
            sys.log_tail(40)
        )
    })
}

/// Stops `role` for `stopped` and lets it go on.
fn stall(sys: &TestSystem, role: &str, stopped: Duration) {
    let json = sys.status().1;
    let target = pid(&json, role);
    signal(target, libc::SIGSTOP);
    std::thread::sleep(stopped); // the stall itself is what is tested: a duration, not a sync
    signal(target, libc::SIGCONT);
}

/// What changed in the tap's report over one step of the scenario.
fn delta(before: &TapReport, after: &TapReport) -> (u64, u64) {
    (
        after.first_after_damping - before.first_after_damping,
        after.changed_targets - before.changed_targets,
    )
}

#[test]
fn stalls_and_restarts_keep_every_command_within_the_limits_on_the_bus() {
    // Slow joints (3 rad/s: 0.3 rad per command) and a fast reach (1 rad over 4 s, up to
    // 0.16 rad per tick), so that a stale target is several allowances away from the pose.
    let mut sys = TestSystem::new("stalls", |t| {
        let mut t = t
            .replacen(
                "restart_backoff_max_ms = 5000.0",
                "restart_backoff_max_ms = 200.0",
                1,
            )
            .replacen("reach_period_s = 8.0", "reach_period_s = 4.0", 1)
            .replacen("reach_amplitude_rad = 0.5", "reach_amplitude_rad = 1.0", 1);
        for limit in ["4.0", "6.0", "8.0", "10.0", "12.0"] {
            t = t.replace(&format!("vel_rad_s = {limit}"), "vel_rad_s = 3.0");
        }
        t
    });
    let mut config = Config::load(Some(&sys.config_path)).expect("test config");
    config.use_simulation(); // what `up --sim` does: the tap listens where the bridge talks
    sys.spawn_eatrd_logged(&["up", "--sim"]);
    let json = running(&sys, 0, "start-up");
    let executor_pid = pid(&json, "executor");
    let tap = BusTap::start(&config, &sys.options);
    // Motion on the bus before anything is stopped.
    wait_for(Duration::from_secs(10), || {
        (tap.report().changed_targets > 100).then_some(())
    })
    .expect("the tap sees the robot move");

    let mut steps: Vec<String> = Vec::new();
    let mut record = |what: &str, before: &TapReport, tap: &BusTap| {
        let (first, changed) = delta(before, &tap.report());
        steps.push(format!(
            "{what}: {first} first-after-damping frames, {changed} target changes"
        ));
        first
    };

    // The executor stopped: shorter than the bridge's command timeout (300 ms), the robot
    // stays stiff at the last target; longer, the bridge damps it.
    let mut firsts = Vec::new();
    for stopped_ms in [200u64, 1000, 3000] {
        let before = tap.report();
        let t0 = Instant::now();
        stall(&sys, "executor", Duration::from_millis(stopped_ms));
        running(&sys, 0, &format!("executor stopped {stopped_ms} ms"));
        // A few ticks of the ramp back onto the trajectory on the bus.
        let settled = tap.report().changed_targets + 50;
        wait_for(Duration::from_secs(10), || {
            (tap.report().changed_targets > settled).then_some(())
        });
        firsts.push(record(
            &format!(
                "executor stopped {stopped_ms} ms ({} ms to RUNNING)",
                t0.elapsed().as_millis()
            ),
            &before,
            &tap,
        ));
    }

    let after_stalls = sys.status().1;
    let reanchors = counter(&after_stalls, "executor", "gap_reanchors");
    let bridge_holds = counter(&after_stalls, "executor", "bridge_holds");

    // The policy stopped: the executor drains and holds, then follows the new chunks.
    let before = tap.report();
    stall(&sys, "policy", Duration::from_millis(2500));
    running(&sys, 0, "policy stopped");
    record("policy stopped 2.5 s", &before, &tap);

    // The bridge stopped: no state, no frames; the executor goes SAFE and re-anchors when
    // the bridge is back.
    let before = tap.report();
    stall(&sys, "proprio", Duration::from_millis(1000));
    running(&sys, 0, "bridge stopped");
    let settled = tap.report().changed_targets + 50;
    wait_for(Duration::from_secs(10), || {
        (tap.report().changed_targets > settled).then_some(())
    });
    let bridge_first = record("bridge stopped 1 s", &before, &tap);

    // The executor killed: the supervisor starts a new one, which starts from the pose.
    let before = tap.report();
    signal(executor_pid, libc::SIGKILL);
    running(&sys, executor_pid, "executor killed");
    let settled = tap.report().changed_targets + 50;
    wait_for(Duration::from_secs(10), || {
        (tap.report().changed_targets > settled).then_some(())
    });
    let restart_first = record("executor killed and restarted", &before, &tap);

    let (_, status) = sys.status();
    let guard_clamps = counter(&status, "proprio", "guard_clamps");
    let report = tap.finish();
    println!("stall invariant: {}", steps.join("; "));
    println!(
        "stall invariant: {} command frames ({} stiff, {} target changes), {} replies; largest \
         step {:.3} of the allowance; first frames after damping {} (farthest {:.4} rad from \
         the measured pose); executor re-anchors after gaps {reanchors}, bridge holds seen \
         {bridge_holds}; bridge guard clamps {guard_clamps}; violations {}",
        report.command_frames,
        report.stiff_frames,
        report.changed_targets,
        report.reply_frames,
        report.max_step_ratio,
        report.first_after_damping,
        report.first_after_damping_max_rad,
        report.violations.len()
    );
    assert!(
        report.violations.is_empty(),
        "{} violations, first: {:#?}",
        report.violations.len(),
        &report.violations[..report.violations.len().min(8)]
    );
    assert_eq!(
        guard_clamps, 0,
        "the bridge's guard clamped executor commands"
    );
    let dof = config.robot.dof() as u64;
    assert!(
        firsts[1] >= dof && firsts[2] >= dof,
        "the bridge damped in the 1 and 3 s stalls: {firsts:?}"
    );
    assert!(
        bridge_first >= dof && restart_first >= dof,
        "SAFE and a new executor start from the pose"
    );
    assert!(
        reanchors >= 3,
        "every executor stall ends in a re-anchor: {reanchors}"
    );
    assert!(
        bridge_holds >= 2,
        "the 1 and 3 s stalls ended in the bridge's hold: {bridge_holds}"
    );
    assert!(report.max_step_ratio > 0.0);
}
