//! Operator control of a running system: `eatrctl estop`, `resume`, `reset`, `instruct`.

use eatr_shm_schema::ipc::Ipc;
use eatr_shm_schema::services::{JointCommandTopic, TaskInstructionTopic};
use eatr_shm_schema::Mode;
use eatr_tests::{wait_for, TestSystem};
use std::time::Duration;

fn mode_of(sys: &TestSystem) -> Option<String> {
    let (_, json) = sys.status();
    json["roles"]["executor"]["mode"]
        .as_str()
        .map(str::to_string)
}

#[test]
fn estop_damps_within_a_tick_and_resume_returns_to_running() {
    let mut sys = TestSystem::new("control", |t| t);
    let ipc = Ipc::with_node_name(
        &sys.options,
        &format!("{}.test", sys.options.service_prefix),
    )
    .unwrap();
    let mut commands = ipc.subscriber::<JointCommandTopic>().unwrap();
    let mut instructions = ipc.subscriber::<TaskInstructionTopic>().unwrap();
    sys.spawn_eatrd(&["up", "--sim"]);
    wait_for(Duration::from_secs(30), || {
        (mode_of(&sys).as_deref() == Some("running")).then_some(())
    })
    .expect("running");

    let out = sys.eatrctl(&["estop"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{stdout} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("estop: done") && stdout.contains("mode estop"),
        "{stdout}"
    );
    // The very next command after the acknowledgement is a damping command.
    let _ = commands.for_each(|_| {});
    let next = wait_for(Duration::from_secs(2), || commands.latest().unwrap()).expect("a command");
    assert_eq!(Mode::try_from(next.mode), Ok(Mode::Estop));
    assert!(next.kp_nm_per_rad[..33].iter().all(|&kp| kp == 0.0));
    assert_eq!(mode_of(&sys).as_deref(), Some("estop"));

    // Reset is refused in ESTOP; resume re-anchors and the policy's next chunks run again.
    let out = sys.eatrctl(&["reset"]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let out = sys.eatrctl(&["resume"]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    wait_for(Duration::from_secs(10), || {
        (mode_of(&sys).as_deref() == Some("running")).then_some(())
    })
    .expect("running again after resume");

    let out = sys.eatrctl(&["instruct", "put the bottle in the blue basket"]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let instruction =
        wait_for(Duration::from_secs(2), || instructions.latest().unwrap()).expect("instruction");
    assert_eq!(
        instruction.text(),
        Some("put the bottle in the blue basket")
    );
    assert_eq!(instruction.id, 1);
    wait_for(Duration::from_secs(10), || {
        (mode_of(&sys).as_deref() == Some("running")).then_some(())
    })
    .expect("running in the instruction's epoch");
}

#[test]
fn control_without_an_executor_says_so() {
    let sys = TestSystem::new("control-none", |t| t);
    let out = sys.eatrctl(&["estop", "--timeout-ms", "200"]);
    assert_eq!(out.status.code(), Some(3));
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        stderr.contains("nothing serves")
            && stderr.contains("/control")
            && stderr.contains("executor"),
        "{stderr}"
    );
}
