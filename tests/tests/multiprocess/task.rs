//! The task sequencer in a running system: driven through the five subtasks of the shipped
//! task file by the example monitor, and by an operator with `eatrctl task` and `instruct`.

use eatr_shm_schema::ipc::Ipc;
use eatr_shm_schema::services::TaskStateTopic;
use eatr_shm_schema::{TaskPhase, TaskState};
use eatr_tests::{bin_path, wait_for, TestSystem};
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn task_file() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/tasks/bottle-to-basket.toml")
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Starts the system with the sequencer and waits until the first subtask's instruction is in
/// force; returns a subscriber of `task/state` and its first running sample.
fn start(sys: &mut TestSystem) -> (Ipc, TaskState) {
    let ipc = Ipc::with_node_name(
        &sys.options,
        &format!("{}.test", sys.options.service_prefix),
    )
    .unwrap();
    let task = task_file();
    sys.spawn_eatrd_logged(&["up", "--sim", "--task", task.to_str().unwrap()]);
    let mut states = ipc.subscriber::<TaskStateTopic>().unwrap();
    let first = wait_for(Duration::from_secs(40), || {
        states
            .latest()
            .unwrap()
            .filter(|s| s.phase() == Ok(TaskPhase::Running))
    })
    .unwrap_or_else(|| panic!("the first subtask never ran:\n{}", sys.log_tail(40)));
    (ipc, first)
}

#[test]
fn the_example_monitor_drives_the_sequencer_through_five_subtasks_each_in_a_new_epoch() {
    let mut sys = TestSystem::new("task-monitor", |t| t);
    let (ipc, first) = start(&mut sys);
    assert_eq!((first.subtask, first.subtask_count), (0, 5));
    assert_eq!(first.task_name(), Some("bottle-to-basket"));
    let mut states = ipc.subscriber::<TaskStateTopic>().unwrap();

    let mut monitor = Command::new(bin_path("eatr-task-monitor"))
        .args(["--config", sys.config_path.to_str().unwrap()])
        .args(["--dwell-s", "1", "--timeout-s", "120"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start eatr-task-monitor");
    // Every (subtask, epoch) the sequencer ran, in order, until the monitor exits.
    let mut ran: Vec<(u32, u32, String)> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(150);
    while monitor.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "the monitor did not finish");
        if let Some(s) = states.latest().unwrap() {
            let key = (s.subtask, s.epoch);
            if s.phase() == Ok(TaskPhase::Running) && ran.last().map(|r| (r.0, r.1)) != Some(key) {
                ran.push((s.subtask, s.epoch, s.subtask_name().unwrap().to_string()));
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = monitor.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    let report = String::from_utf8_lossy(&out.stdout);
    assert_eq!(report.matches(": done — ").count(), 5, "{report}");
    assert!(report.contains("finished after 5 switches"), "{report}");

    let subtasks: Vec<u32> = ran.iter().map(|r| r.0).collect();
    assert_eq!(subtasks, [0, 1, 2, 3, 4], "{ran:?}");
    let names: Vec<&str> = ran.iter().map(|r| r.2.as_str()).collect();
    assert_eq!(names, ["search", "approach", "grasp", "place", "return"]);
    assert!(
        ran.windows(2).all(|w| w[1].1 > w[0].1),
        "each switch must start a new epoch: {ran:?}"
    );
    let last = wait_for(Duration::from_secs(5), || {
        states
            .latest()
            .unwrap()
            .filter(|s| s.phase() == Ok(TaskPhase::Finished))
    })
    .expect("finished state");
    assert_eq!((last.subtask, last.switches), (5, 5));
    // The executor took exactly one instruction per subtask.
    let (_, status) = sys.status();
    assert_eq!(
        status["roles"]["executor"]["counters"]["instruction_id"], 5,
        "{status}"
    );
}

#[test]
fn operators_skip_restart_and_override_and_late_signals_are_refused() {
    let mut sys = TestSystem::new("task-operator", |t| t);
    let (ipc, first) = start(&mut sys);
    let mut states = ipc.subscriber::<TaskStateTopic>().unwrap();
    let running = |states: &mut eatr_shm_schema::ipc::Subscriber<TaskState>, subtask: u32| {
        wait_for(Duration::from_secs(10), || {
            states
                .latest()
                .unwrap()
                .filter(|s| s.subtask == subtask && s.phase() == Ok(TaskPhase::Running))
        })
        .unwrap_or_else(|| panic!("subtask {subtask} never ran"))
    };

    let out = sys.eatrctl(&["task", "skip", "--note", "bottle already in view"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    assert!(
        text(&out).contains("now subtask 1 \"approach\""),
        "{}",
        text(&out)
    );
    let second = running(&mut states, 1);
    assert!(second.epoch > first.epoch);

    // A monitor's late verdict about subtask 0 must not complete subtask 1.
    let out = sys.eatrctl(&["task", "done", "--subtask", "0"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(
        text(&out).contains("subtask 0 is not current"),
        "{}",
        text(&out)
    );

    // An operator's own instruction: the sequencer steps aside, status says so.
    let out = sys.eatrctl(&["instruct", "wave at the camera"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    let overridden = wait_for(Duration::from_secs(5), || {
        states
            .latest()
            .unwrap()
            .filter(|s| s.phase() == Ok(TaskPhase::Overridden))
    })
    .expect("overridden");
    assert_eq!(overridden.subtask, 1);
    let (_, status) = sys.status();
    let detail = status["roles"]["task"]["detail"].as_str().unwrap_or("");
    assert!(detail.contains("1/5 approach overridden"), "{status}");

    // Done continues with the next subtask's instruction.
    let out = sys.eatrctl(&["task", "done", "--subtask", "1"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    let third = running(&mut states, 2);
    assert!(third.epoch > overridden.epoch);
    let out = sys.eatrctl(&["task", "restart"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    let again = running(&mut states, 0);
    assert!(again.epoch > third.epoch);
    assert_eq!(again.switches, 3);
    let out = sys.eatrctl(&["task", "status"]);
    assert!(
        text(&out).contains("subtask 0/5 \"search\", running"),
        "{}",
        text(&out)
    );
}

#[test]
fn without_a_sequencer_task_commands_say_so() {
    let sys = TestSystem::new("task-none", |t| t);
    let out = sys.eatrctl(&["task", "done", "--timeout-ms", "200"]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    assert!(text(&out).contains("eatrd up --task"), "{}", text(&out));
    // A bad task file is refused before anything starts, naming the field.
    let bad = sys.dir.join("bad-task.toml");
    std::fs::write(&bad, "name = \"t\"\n[[subtask]]\nname = \"a\"\n").unwrap();
    let out = Command::new(bin_path("eatrd"))
        .args([
            "up",
            "--sim",
            "--duration",
            "1",
            "--task",
            bad.to_str().unwrap(),
        ])
        .args(["--config", sys.config_path.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("instruction"), "{}", text(&out));
}
