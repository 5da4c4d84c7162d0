//! The whole system in the MuJoCo task world, as `tools/run-sim.sh` runs it: `eatrd up --sim
//! --policy expert` (the default engine), the built-in bottle-to-basket sequencer, and
//! `eatr-task-monitor --sim-truth` switching the subtasks when the world's task truth says
//! each is done. Needs a build with MuJoCo (`--features eatr-sim/mujoco`, what
//! `tests/run-all.sh` builds); without it the test says so and checks that the default `--sim`
//! is refused with the fix instead.

use eatr_shm_schema::ipc::Ipc;
use eatr_sim::topics::{SimTaskTopic, SimWorldTopic};
use eatr_sim::BasketColour;
use eatr_tests::{bin_path, wait_for, TestSystem};
use std::process::{Command, Stdio};
use std::time::Duration;

/// The built-in config as `--sim` runs it: MuJoCo, the expert.
fn mujoco_world(text: String) -> String {
    text.replacen("engine = \"first-order\"", "engine = \"mujoco\"", 1)
        .replacen(
            "kind = \"scripted\"          # the EATR-Stereo network",
            "kind = \"expert\"          # the EATR-Stereo network",
            1,
        )
}

#[test]
fn the_expert_does_the_five_subtasks_in_the_running_mujoco_world() {
    let mut sys = TestSystem::alone("mjworld", mujoco_world);
    if !eatr_sim::mujoco_available() {
        // The default --sim is the MuJoCo world: a build without it refuses before starting.
        let out = sys
            .take_child_of(&["up", "--sim"])
            .wait_with_output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}");
        assert!(text.contains("simrobot.engine"), "{text}");
        eprintln!("built without MuJoCo: only the refusal is checked");
        return;
    }
    let ipc = Ipc::with_node_name(
        &sys.options,
        &format!("{}.test", sys.options.service_prefix),
    )
    .unwrap();
    sys.spawn_eatrd_logged(&["up", "--sim"]);
    let mut worlds = ipc.subscriber::<SimWorldTopic>().unwrap();
    let mut tasks = ipc.subscriber::<SimTaskTopic>().unwrap();
    let first = wait_for(Duration::from_secs(60), || worlds.latest().unwrap())
        .unwrap_or_else(|| panic!("no sim/state:\n{}", sys.log_tail(40)));
    assert_eq!(first.state.check(), Ok(()));
    assert_eq!(first.state.njoints, 33);
    let start_truth = wait_for(Duration::from_secs(10), || tasks.latest().unwrap())
        .expect("no sim/task")
        .truth()
        .unwrap();
    assert!(!start_truth.grasped && start_truth.placed_in.is_none());

    let monitor = Command::new(bin_path("eatr-task-monitor"))
        .args(["--config", sys.config_path.to_str().unwrap()])
        .args(["--sim-truth", "--timeout-s", "240"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start eatr-task-monitor");
    let out = monitor.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&out.stdout).into_owned();
    if out.status.code() != Some(0) {
        // The expert's phase and every role's counters say why; the log's tail says when.
        let table = String::from_utf8_lossy(&sys.eatrctl(&["status"]).stdout).into_owned();
        panic!(
            "the monitor did not see the task finished ({:?}):\n{said}{}\n{table}\n{}",
            out.status.code(),
            String::from_utf8_lossy(&out.stderr),
            sys.log_tail(60)
        );
    }
    for subtask in ["search", "approach", "grasp", "place", "return"] {
        assert!(
            said.contains(&format!("{subtask:?}: done")),
            "{subtask} not done:\n{said}"
        );
    }

    // The world agrees: the bottle rests in the blue basket (the task file's), arms home.
    let truth = tasks.latest().unwrap().expect("sim/task").truth().unwrap();
    assert_eq!(truth.placed_in, Some(BasketColour::Blue), "{truth:?}");
    assert!(truth.returned, "{truth:?}");
    let later = worlds.latest().unwrap().expect("sim/state");
    assert!(later.state.t_ns > first.state.t_ns);

    let (_, status) = sys.status();
    let roles = &status["roles"];
    assert!(
        roles["capture"]["counters"]["frames_sent"]
            .as_u64()
            .unwrap()
            > 0
    );
    assert!(roles["policy"]["counters"]["chunks"].as_u64().unwrap() > 0);
    assert_eq!(roles["executor"]["mode"], "running", "{status:#}");
    let table = String::from_utf8_lossy(&sys.eatrctl(&["status"]).stdout).into_owned();
    assert!(table.contains("mujoco seed=7"), "{table}");
    assert!(table.contains("expert phase="), "{table}");
    assert!(table.contains("5/5 finished"), "{table}");
}
