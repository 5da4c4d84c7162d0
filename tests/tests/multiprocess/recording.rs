//! Recording and replay: `eatrctl record` of a 30 s simulated run read back by the MCAP
//! project's Python reader; `eatrctl plot` of it; `eatrctl dataset build` of it (the subtasks
//! it holds whole become episodes); and the recording fed back through `eatrd up --replay`
//! into the network.

use eatr_tests::{wait_for, TestSystem};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn read_with_python_mcap(recording: &Path) -> Value {
    let dir = eatr_rt_config::cache::python_tools_dir();
    assert!(
        dir.join("mcap").is_dir(),
        "the Python `mcap` package is missing in {}: run tools/fetch-python-tools.sh",
        dir.display()
    );
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/tests/read_mcap.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(recording)
        .env("PYTHONPATH", &dir)
        .output()
        .expect("python3");
    assert!(out.status.success(), "{}", text(&out));
    serde_json::from_slice(&out.stdout).expect("JSON from read_mcap.py")
}

fn task_file() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/tasks/bottle-to-basket.toml")
}

#[test]
fn a_recorded_30_s_run_reads_back_with_the_mcap_python_reader_plots_and_replays() {
    // The dataset built from the recording leaves out a subtask during which the executor
    // left RUNNING. A policy stalled past the 350 ms chunk deadline by the machine (a shared
    // CI host) drains the executor, and a simulated robot stalled past the 50 ms proprio
    // timeout sends it to SAFE; that is timing, not what this test is about: the deadline here
    // is 2 s, well inside a 3 s chunk, and the proprio timeout 1 s (a CI run lost the
    // `grasp` stretch to an "executor left RUNNING" with 50 ms).
    let mut sys = TestSystem::alone("record", |t| {
        t.replacen("chunk_deadline_ms = 350.0", "chunk_deadline_ms = 2000.0", 1)
            .replacen(
                "proprio_timeout_ms = 50.0",
                "proprio_timeout_ms = 1000.0",
                1,
            )
    });
    let task = task_file();
    sys.spawn_eatrd_logged(&["up", "--sim", "--task", task.to_str().unwrap()]);
    wait_for(Duration::from_secs(40), || {
        let (_, s) = sys.status();
        (s["roles"]["executor"]["mode"] == "running" && s["roles"]["task"]["detail"].is_string())
            .then_some(())
    })
    .unwrap_or_else(|| panic!("not running:\n{}", sys.log_tail(40)));
    let recording = sys.dir.join("run.mcap");
    let recorder = Command::new(eatr_tests::bin_path("eatrctl"))
        .args([
            "record",
            "--out",
            recording.to_str().unwrap(),
            "--duration",
            "30",
        ])
        .arg("--config")
        .arg(&sys.config_path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn eatrctl record");
    // While it records, the operator finishes two subtasks: `search` (under way before the
    // recording began) and `approach` (whole in the recording: the dataset's episode).
    let tick = || sys.status().1["roles"]["executor"]["tick"].as_u64();
    let partial = eatr_recording::partial_path(&recording);
    let started = wait_for(Duration::from_secs(10), || {
        partial.exists().then(tick).flatten()
    })
    .expect("the recorder never started writing");
    let after = |ticks: u64| {
        wait_for(Duration::from_secs(20), || {
            tick().filter(|t| *t >= started + ticks).map(|_| ())
        })
        .expect("the executor stopped ticking")
    };
    after(30);
    let out = sys.eatrctl(&["task", "done", "--subtask", "0"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    after(80);
    let out = sys.eatrctl(&["task", "done", "--subtask", "1"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    let out = recorder.wait_with_output().expect("eatrctl record");
    let report = text(&out);
    // 1 = some samples were missed (the table says which); the counts below still hold.
    assert!(matches!(out.status.code(), Some(0 | 1)), "{report}");
    println!("{report}");

    let read = read_with_python_mcap(&recording);
    let count = |topic: &str| read["counts"][topic].as_u64().unwrap_or(0);
    // 30 s at the rates of the default config (camera thinned to the policy's 10 Hz).
    for (topic, at_least) in [
        ("/camera/left", 240),
        ("/camera/right", 240),
        ("/camera/stereo", 240),
        ("/proprio/state", 4800),
        ("/policy/chunk", 240),
        ("/executor/command", 270),
        ("/executor/state", 270),
        ("/task/state", 240),
        ("/task/instruction", 1),
    ] {
        assert!(
            count(topic) >= at_least,
            "{topic}: {} messages\n{read}",
            count(topic)
        );
        assert_eq!(read["channels"][topic]["message_encoding"], "json");
        assert_eq!(read["channels"][topic]["schema_encoding"], "jsonschema");
    }
    assert!(count("/camera/left") <= 310, "camera not thinned: {read}");
    let first = &read["first"];
    let left = &first["/camera/left"];
    assert_eq!(
        read["channels"]["/camera/left"]["schema"],
        "foxglove.CompressedImage"
    );
    assert_eq!(left["png_signature"], true, "{left}");
    assert_eq!(
        (left["width"].as_u64(), left["height"].as_u64()),
        (Some(320), Some(240))
    );
    assert_eq!(first["/proprio/state"]["q_rad_len"], 33);
    assert_eq!(first["/executor/command"]["q_target_rad_len"], 33);
    assert_eq!(first["/executor/state"]["mode"], "running");
    assert_eq!(first["/policy/chunk"]["targets_rad_row_len"], 33);
    assert_eq!(
        first["/task/instruction"]["text"],
        "look around for the bottle"
    );
    dataset_of_the_recording(&sys, &recording);
    assert_eq!(first["/task/state"]["task"], "bottle-to-basket");
    assert_eq!(first["/camera/stereo"]["width_px"], 320);
    // Wall-clock log times (2020s), not monotonic ones.
    assert!(left["log_time"].as_u64().unwrap() > 1_600_000_000_000_000_000);
    let names: Vec<String> =
        serde_json::from_str(read["metadata"]["eatr"]["joint_names"].as_str().unwrap()).unwrap();
    assert_eq!((names.len(), names[0].as_str()), (33, "left_hip_pitch"));

    // The plot names what it drew.
    let svg = sys.dir.join("elbow.svg");
    let out = sys.eatrctl(&[
        "plot",
        recording.to_str().unwrap(),
        "--joint",
        "right_elbow",
        "--out",
        svg.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    let drawn = std::fs::read_to_string(&svg).unwrap();
    assert!(
        drawn.contains("right_elbow: commanded vs measured"),
        "no title"
    );
    let out = sys
        .eatrctl(&[
            "plot",
            recording.to_str().unwrap(),
            "--joint",
            "tail",
            "--out",
        ])
        .status
        .code();
    assert_eq!(out, Some(2));
    sys.stop_all();

    // Replay into the network (tiny preset): every recorded pair is played, the policy infers
    // on them and the executor follows; at the end the camera is stale and it drains.
    let mut replay = TestSystem::new("replay", |t| {
        t.replacen(
            "kind = \"scripted\"          # the EATR-Stereo network",
            "kind = \"model\"           # the EATR-Stereo network",
            1,
        )
        .replacen("preset = \"cpu\"", "preset = \"tiny\"", 1)
        .replacen("noise_seed = 0", "noise_seed = 0\ncache_dir = \"cache\"", 1)
    });
    replay.spawn_eatrd_logged(&["up", "--replay", recording.to_str().unwrap()]);
    let frames = count("/camera/left");
    let running = wait_for(Duration::from_secs(30), || {
        let (_, s) = replay.status();
        (s["roles"]["executor"]["mode"] == "running").then_some(s)
    })
    .unwrap_or_else(|| panic!("replay never ran:\n{}", replay.log_tail(40)));
    assert!(
        running["roles"]["simrobot"].is_null(),
        "a replay has no robot"
    );
    let finished = wait_for(Duration::from_secs(60), || {
        let (_, s) = replay.status();
        s["roles"]["capture"]["detail"]
            .as_str()
            .is_some_and(|d| d.ends_with(": finished"))
            .then_some(s)
    })
    .unwrap_or_else(|| panic!("replay never finished:\n{}", replay.log_tail(40)));
    let capture = &finished["roles"]["capture"]["counters"];
    let played =
        capture["frames_sent"].as_u64().unwrap() + capture["frames_skipped_late"].as_u64().unwrap();
    assert_eq!(played, frames, "{finished}");
    assert_eq!(capture["decode_errors"], 0);
    let chunks = finished["roles"]["policy"]["chunks"].as_u64().unwrap_or(0);
    assert!(
        chunks * 2 >= frames,
        "{chunks} chunks from {frames} frames: {finished}"
    );
    let model = finished["roles"]["policy"]["detail"].as_str().unwrap_or("");
    assert!(model.starts_with("eatr-tiny"), "{finished}");
    wait_for(Duration::from_secs(10), || {
        let (_, s) = replay.status();
        (s["roles"]["executor"]["mode"] != "running").then_some(())
    })
    .expect("the executor keeps RUNNING on a finished replay");
}

/// `eatrctl dataset build` of the recording: the one subtask it holds whole (`approach`)
/// is the dataset's one episode, a frame per executor tick of it; the two others are left out
/// and counted (`search` began before the recording, `grasp` was under way at its end).
fn dataset_of_the_recording(sys: &TestSystem, recording: &Path) {
    let dataset = sys.dir.join("dataset");
    let out = sys.eatrctl(&[
        "dataset",
        "build",
        "--from",
        recording.to_str().unwrap(),
        "--out",
        dataset.to_str().unwrap(),
        // A camera that skipped frames on a loaded machine is not what this checks.
        "--max-view-age-ms",
        "2000",
        "--max-state-age-ms",
        "2000",
    ]);
    let report = text(&out);
    assert_eq!(out.status.code(), Some(0), "{report}");
    assert!(
        report.contains("1 episodes (approach 1)")
            && report.contains("1 began before the recording")
            && report.contains("1 unfinished at the end of the recording"),
        "{report}"
    );
    let out = sys.eatrctl(&["dataset", "info", dataset.to_str().unwrap(), "--json"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    let info: Value = serde_json::from_slice(&out.stdout).expect("dataset info JSON");
    assert_eq!(info["episodes"], 1, "{info}");
    assert_eq!(info["fps"], 10.0, "{info}");
    // `approach` ran from the first `done` (30 ticks in) to the second (80 ticks in); each
    // `done` lands when its `eatrctl` runs, which a loaded machine delays by up to a
    // couple of seconds.
    let frames = info["frames"].as_u64().unwrap();
    assert!((30..=70).contains(&frames), "{info}");
    let tasks: Vec<&str> = info["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert!(
        tasks.contains(&"reach toward the bottle, leaning in") && tasks.contains(&"approach"),
        "{info}"
    );
    // A recording that is not one is refused with its name.
    let bogus = sys.dir.join("bogus.mcap");
    std::fs::write(&bogus, b"not mcap").unwrap();
    let out = sys.eatrctl(&[
        "dataset",
        "build",
        "--from",
        bogus.to_str().unwrap(),
        "--out",
        sys.dir.join("bogus-dataset").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("bogus.mcap"), "{}", text(&out));
}

#[test]
fn a_recorder_killed_mid_write_leaves_a_partial_file_that_recovers() {
    let mut sys = TestSystem::new("record-kill", |t| t);
    sys.spawn_eatrd_logged(&["up", "--sim"]);
    wait_for(Duration::from_secs(40), || {
        let (_, s) = sys.status();
        (s["roles"]["executor"]["mode"] == "running").then_some(())
    })
    .unwrap_or_else(|| panic!("not running:\n{}", sys.log_tail(40)));
    let recording = sys.dir.join("killed.mcap");
    let partial = eatr_recording::partial_path(&recording);
    let mut recorder = Command::new(eatr_tests::bin_path("eatrctl"))
        .args(["record", "--out", recording.to_str().unwrap()])
        .arg("--config")
        .arg(&sys.config_path)
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("start eatrctl record");
    // More than the writer's 1 MiB buffer on the disk: at least one synced chunk.
    wait_for(Duration::from_secs(60), || {
        (std::fs::metadata(&partial).map_or(0, |m| m.len()) > 3 << 20).then_some(())
    })
    .unwrap_or_else(|| panic!("the recorder wrote nothing to {}", partial.display()));
    recorder.kill().expect("SIGKILL the recorder");
    recorder.wait().expect("reap the recorder");
    assert!(
        !recording.exists(),
        "a killed recorder leaves no file under the final name"
    );

    // The cut file reads up to its last chunk.
    let reader = eatr_recording::Reader::open(&partial).unwrap();
    let cut = reader.truncation().expect("cut short").messages;
    let counts = reader.counts().unwrap();
    assert!(
        counts.get("/proprio/state").copied().unwrap_or(0) > 0,
        "{counts:?}"
    );
    assert!(
        counts.get("/camera/left").copied().unwrap_or(0) > 0,
        "{counts:?}"
    );

    // --recover: a finished file under the final name, read by the independent reader.
    let out = sys.eatrctl(&["record", "--recover", partial.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    assert!(
        text(&out).contains(&format!("recovered {cut} messages")),
        "{}",
        text(&out)
    );
    assert!(recording.exists() && !partial.exists());
    let read = read_with_python_mcap(&recording);
    let total: u64 = read["counts"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(total, cut, "{read}");
    let names: Vec<String> =
        serde_json::from_str(read["metadata"]["eatr"]["joint_names"].as_str().unwrap()).unwrap();
    assert_eq!(names.len(), 33);
    // Recovering again: nothing to do; --recover with --out is refused by the parser.
    let out = sys.eatrctl(&["record", "--recover", recording.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    assert!(text(&out).contains("nothing to recover"), "{}", text(&out));
    let out = sys.eatrctl(&[
        "record",
        "--recover",
        recording.to_str().unwrap(),
        "--out",
        "/tmp/x.mcap",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    sys.stop_all();
}

/// A full disk, as the recorder meets it: writes past a size fail (`RLIMIT_FSIZE`, with
/// `SIGXFSZ` ignored, as a full filesystem's ENOSPC would). The recorder stops with the cause
/// and what to do, and what it synced before reads and recovers.
#[test]
fn a_full_disk_stops_the_recorder_and_keeps_what_it_synced() {
    use std::os::unix::process::CommandExt;
    let mut sys = TestSystem::new("record-full", |t| t);
    sys.spawn_eatrd_logged(&["up", "--sim"]);
    wait_for(Duration::from_secs(40), || {
        let (_, s) = sys.status();
        (s["roles"]["executor"]["mode"] == "running").then_some(())
    })
    .unwrap_or_else(|| panic!("not running:\n{}", sys.log_tail(40)));
    let recording = sys.dir.join("full.mcap");
    let partial = eatr_recording::partial_path(&recording);
    const LIMIT_BYTES: u64 = 6 << 20;
    let mut command = Command::new(eatr_tests::bin_path("eatrctl"));
    command
        .args(["record", "--out", recording.to_str().unwrap()])
        .arg("--config")
        .arg(&sys.config_path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    // SAFETY: between fork and exec only async-signal-safe calls (setrlimit, signal).
    unsafe {
        command.pre_exec(|| {
            let limit = libc::rlimit {
                rlim_cur: LIMIT_BYTES,
                rlim_max: LIMIT_BYTES,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            Ok(())
        });
    }
    let mut recorder = command.spawn().expect("start eatrctl record");
    let stopped = wait_for(Duration::from_secs(90), || {
        recorder.try_wait().ok().flatten()
    });
    if stopped.is_none() {
        let _ = recorder.kill();
    }
    let out = recorder.wait_with_output().expect("recorder output");
    let report = text(&out);
    assert!(
        stopped.is_some(),
        "the recorder went on without a disk: {report}"
    );
    assert_eq!(out.status.code(), Some(2), "{report}");
    assert!(report.contains("recording stopped"), "{report}");
    assert!(report.contains("--recover"), "{report}");
    assert!(!recording.exists());
    let size = std::fs::metadata(&partial)
        .expect("the .partial is kept")
        .len();
    assert!(size <= LIMIT_BYTES, "{size}");
    let reader = eatr_recording::Reader::open(&partial).unwrap();
    let cut = reader.truncation().expect("cut short").messages;
    assert!(cut > 0, "nothing synced before the disk filled");
    drop(reader);
    let recovery = eatr_recording::recover(&partial).unwrap();
    assert_eq!(recovery.messages, cut);
    assert!(recording.exists());
    sys.stop_all();
}

#[test]
fn record_refuses_bad_arguments_and_a_missing_system() {
    let sys = TestSystem::new("record-bad", |t| t);
    let out = sys.eatrctl(&["record", "--out", "/tmp/x.mcap", "--topics", "camera,lidar"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out).contains("unknown topic \"lidar\""),
        "{}",
        text(&out)
    );
    let out = sys.eatrctl(&["record", "--out", "/tmp/x.mcap", "--duration", "1"]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    let not_mcap = sys.dir.join("not.mcap");
    std::fs::write(&not_mcap, b"hello").unwrap();
    let out = sys.eatrctl(&[
        "plot",
        not_mcap.to_str().unwrap(),
        "--joint",
        "left_knee",
        "--out",
        "/tmp/x.svg",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out).contains("not a readable MCAP file"),
        "{}",
        text(&out)
    );
}
