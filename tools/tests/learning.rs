//! The loop record → dataset → train → run (issue 16), through `eatrctl` as a user runs it:
//! `eatrctl demo` writes a LeRobot v2.1 dataset of MuJoCo expert episodes (checked with
//! pyarrow and against the LeRobot meta layout), `eatrctl dataset info` summarises it,
//! `eatrctl train` lowers the flow-matching loss on it and writes weights the policy loads and
//! runs; a run stopped by SIGTERM resumes from its checkpoint to the same weights as an
//! uninterrupted run; bad datasets and weights are refused with what is wrong.

mod common;

use common::{eatrctl, init_tiny, run, temp_dir};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn path(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

fn losses(log: &Path) -> Vec<(u64, f64)> {
    std::fs::read_to_string(log)
        .unwrap()
        .lines()
        .map(|line| {
            let v: serde_json::Value = serde_json::from_str(line).unwrap();
            for key in ["step", "loss", "lr", "grad_norm", "steps_per_s"] {
                assert!(v.get(key).is_some(), "log line without {key}: {line}");
            }
            (v["step"].as_u64().unwrap(), v["loss"].as_f64().unwrap())
        })
        .collect()
}

fn tensors_equal(a: &Path, b: &Path) {
    let device = candle_core::Device::Cpu;
    let a = eatr_policy::net::WeightsFile::read(a, &device).unwrap();
    let b = eatr_policy::net::WeightsFile::read(b, &device).unwrap();
    let mut names: Vec<&String> = a.tensors.keys().collect();
    names.sort();
    assert_eq!(
        names,
        {
            let mut n: Vec<&String> = b.tensors.keys().collect();
            n.sort();
            n
        },
        "the same tensors"
    );
    for name in names {
        let x = a.tensors[name]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let y = b.tensors[name]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert!(x == y, "{name} differs");
    }
}

/// A small dataset of `state_dim`-D states and `action_dim`-D actions (8x6 views), written by
/// `eatr-dataset` as another robot's recorder would.
fn write_dataset(dir: &Path, state_dim: usize, action_dim: usize) {
    let png = {
        let mut bytes = Vec::new();
        let mut encoder = png::Encoder::new(&mut bytes, 8, 6);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().unwrap();
        writer.write_image_data(&[90u8; 8 * 6 * 3]).unwrap();
        writer.finish().unwrap();
        bytes
    };
    let spec = eatr_dataset::DatasetSpec {
        fps: 10.0,
        robot_type: "other".into(),
        state_names: (0..state_dim).map(|i| format!("s{i}")).collect(),
        action_names: (0..action_dim).map(|i| format!("a{i}")).collect(),
        image_height_px: 6,
        image_width_px: 8,
        state_groups: vec![("all".into(), 0, state_dim)],
        action_groups: vec![("all".into(), 0, action_dim)],
        images: eatr_dataset::ImageStorage::Png,
    };
    let mut writer = eatr_dataset::DatasetWriter::create(dir, spec).unwrap();
    let frames: Vec<eatr_dataset::Frame> = (0..4)
        .map(|t| eatr_dataset::Frame {
            state: vec![0.1 * t as f32; state_dim],
            action: vec![0.2 * t as f32; action_dim],
            timestamp_s: 0.1 * t as f32,
            left_png: png.clone(),
            right_png: png.clone(),
            subtask: None,
        })
        .collect();
    writer
        .write_episode("put it in the red basket", &frames)
        .unwrap();
    writer.finish().unwrap();
}

#[test]
fn demonstrations_train_a_policy_that_loads_and_runs() {
    let dir = temp_dir("learning");
    let d = &dir.0;
    let data = d.join("demo");
    if !eatr_sim::mujoco_available() {
        let out = eatrctl()
            .args([
                "demo",
                "--episodes",
                "2",
                "--seed",
                "1",
                "--out",
                path(&data),
            ])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1));
        eprintln!("built without MuJoCo: only the refusal is checked");
        return;
    }
    let said = run(eatrctl().args([
        "demo",
        "--episodes",
        "2",
        "--seed",
        "1",
        "--out",
        path(&data),
    ]));
    println!("{said}");

    // The contract: info --json, LeRobot v2.1 meta, parquet columns of widths 37 and 33.
    let info = run(eatrctl().args(["dataset", "info", path(&data), "--json"]));
    let info: serde_json::Value = serde_json::from_str(info.trim()).unwrap();
    // One episode per subtask of each run, under its instruction (the search of a clean
    // scene can be done before the first tick).
    let episodes = info["episodes"].as_u64().unwrap();
    assert!((8..=10).contains(&episodes), "{info}");
    assert_eq!(info["fps"], 10.0, "{info}");
    let frames = info["frames"].as_u64().unwrap();
    assert!(
        frames > 100,
        "two successful expert episodes are longer: {info}"
    );
    assert!(info["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .any(|t| t.as_str().unwrap() == "put the bottle in the blue basket"));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("meta/info.json")).unwrap())
            .unwrap();
    assert_eq!(meta["codebase_version"], "v2.1");
    for file in [
        "episodes.jsonl",
        "tasks.jsonl",
        "stats.json",
        "modality.json",
    ] {
        assert!(data.join("meta").join(file).is_file(), "meta/{file}");
    }
    let script = format!(
        r#"
import json, sys
import pyarrow.parquet as pq
t = pq.read_table({file:?})
cols = set(t.column_names)
need = {{"observation.state", "action", "observation.images.left", "observation.images.right",
        "timestamp", "frame_index", "episode_index", "index", "task_index"}}
assert need <= cols, cols
s = t.column("observation.state").to_pylist()
a = t.column("action").to_pylist()
assert len(s[0]) == 37 and len(a[0]) == 33, (len(s[0]), len(a[0]))
img = t.column("observation.images.left").to_pylist()[0]
assert img["bytes"][:8] == b"\x89PNG\r\n\x1a\n", img["bytes"][:8]
fi = t.column("frame_index").to_pylist()
assert fi == list(range(len(fi))), fi[:5]
print(len(fi))
"#,
        file = path(&data.join("data/chunk-000/episode_000000.parquet"))
    );
    let rows = run(Command::new("python3")
        .env("PYTHONPATH", eatr_rt_config::cache::python_tools_dir())
        .args(["-c", &script]));
    assert!(rows.trim().parse::<u64>().unwrap() > 10, "{rows}");

    // 100 steps lower the loss clearly, on a held-out episode too; the weights load and run.
    // One expert episode of seed 4 (a scene the training episodes do not show).
    let demo_of_seed_4 = |out: &Path, extra: &[&str]| {
        run(eatrctl()
            .args(["demo", "--episodes", "1", "--seed", "4", "--out", path(out)])
            .args(extra));
    };
    let held_out = d.join("held-out");
    demo_of_seed_4(&held_out, &[]);
    let weights = d.join("w.safetensors");
    let log = d.join("log.jsonl");
    let said = run(eatrctl().args([
        "train",
        "--val-dataset",
        path(&held_out),
        "--val-every",
        "25",
        "--dataset",
        path(&data),
        "--variant",
        "eatr",
        "--preset",
        "tiny",
        "--steps",
        "100",
        "--batch",
        "8",
        "--seed",
        "0",
        "--lr",
        "3e-3",
        "--log",
        path(&log),
        "--out",
        path(&weights),
    ]));
    println!("{said}");
    let curve = losses(&log);
    assert_eq!(curve.len(), 100);
    assert_eq!(curve.last().unwrap().0, 100);
    let first: f64 = curve[..10].iter().map(|c| c.1).sum::<f64>() / 10.0;
    let last: f64 = curve[90..].iter().map(|c| c.1).sum::<f64>() / 10.0;
    // Measured on two expert episodes: 1.49 -> 1.19 (the first steps mostly learn the
    // noise part of the target); an untrained or broken step stays near the first value.
    assert!(last < 0.9 * first, "loss {first:.4} -> {last:.4}");
    println!("loss over the first 10 steps {first:.4}, the last 10 {last:.4}");
    let val: Vec<(u64, f64)> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .filter_map(|line| {
            let json: serde_json::Value = serde_json::from_str(line).unwrap();
            let val = json["val_loss"].as_f64()?;
            // Beside each held-out loss, the same batches with other samples' views.
            let swapped = json["val_loss_views_swapped"].as_f64();
            assert!(swapped.is_some_and(f64::is_finite), "{line}");
            Some((json["step"].as_u64()?, val))
        })
        .collect();
    let steps: Vec<u64> = val.iter().map(|v| v.0).collect();
    assert_eq!(steps, [25, 50, 75, 100], "{val:?}");
    assert!(val.iter().all(|v| v.1.is_finite()), "{val:?}");
    // Measured: 1.51, 1.41, 1.33, 1.30. (Seed 4's expert grasps with the hand the two
    // training episodes use: an episode with the other hand moves joints the training set
    // never moved, scaled by a floored std, and its held-out loss is in the hundreds.)
    assert!(val[3].1 < val[0].1, "held-out loss does not fall: {val:?}");
    assert!(
        said.contains("(held out ") && said.contains("with each sample's views swapped"),
        "{said}"
    );
    println!("held-out loss {val:?}");
    let bench = run(eatrctl().args([
        "model",
        "bench",
        "--preset",
        "tiny",
        "--weights",
        path(&weights),
        "--steps",
        "2",
        "--warmup",
        "0",
        "--json",
    ]));
    assert!(bench.contains("p50"), "{bench}");
    let info = run(eatrctl().args(["model", "info", path(&weights)]));
    assert!(
        info.contains("eatr.train"),
        "the weights say how they were made: {info}"
    );
    // ... and drive the robot in the world: a short lockstep episode of the trained network.
    let episode = run(eatrctl().args([
        "sim",
        "episode",
        "--policy",
        "model",
        "--weights",
        path(&weights),
        "--seed",
        "0",
        "--timeout-s",
        "1",
        "--json",
    ]));
    let json: serde_json::Value =
        serde_json::from_str(episode.lines().next().unwrap()).expect("the episode's JSON");
    assert_eq!(json["policy"], "eatr-tiny", "{json}");
    assert!(json["chunks_accepted"].as_u64().unwrap() > 0, "{json}");

    // Open loop on the held-out episode: the trained chunks are closer to what the expert
    // sent than the untrained network's, every 10th frame evaluated.
    let untrained = d.join("untrained.safetensors");
    init_tiny("eatr", Some(0), &untrained);
    let open_loop = |w: &Path| -> serde_json::Value {
        let said = run(eatrctl().args([
            "model",
            "open-loop",
            "--weights",
            path(w),
            "--dataset",
            path(&held_out),
            "--every",
            "10",
            "--json",
        ]));
        serde_json::from_str(said.trim()).expect("open-loop JSON")
    };
    let (trained, untrained) = (open_loop(&weights), open_loop(&untrained));
    assert_eq!(
        trained["frames"].as_u64(),
        Some(evaluated_frames(&held_out, 10)),
        "{trained}"
    );
    let all = |r: &serde_json::Value| {
        let groups = r["groups"].as_array().unwrap();
        let names: Vec<&str> = groups.iter().filter_map(|g| g["group"].as_str()).collect();
        assert!(
            names.contains(&"grippers") && names.contains(&"arms"),
            "{r}"
        );
        let all = groups.iter().find(|g| g["group"] == "all").unwrap();
        (
            all["all_rows_rad"].as_f64().unwrap(),
            all["hold_all_rows_rad"].as_f64().unwrap(),
        )
    };
    let ((trained_rad, hold_rad), (untrained_rad, hold_again)) = (all(&trained), all(&untrained));
    println!("open loop, mean |chunk - demonstration|: trained {trained_rad:.4} rad, untrained {untrained_rad:.4}, hold {hold_rad:.4}");
    assert_eq!(
        hold_rad, hold_again,
        "the baseline depends only on the data"
    );
    assert!(trained_rad < untrained_rad, "{trained} {untrained}");

    // The same held-out scene with its views as videos (`--video`, ffmpeg): the network sees
    // nearly the same images, so its open-loop error is nearly the same.
    let videos = d.join("held-out-video");
    demo_of_seed_4(&videos, &["--video"]);
    assert!(videos
        .join("videos/chunk-000/observation.images.left/episode_000000.mp4")
        .is_file());
    let said = run(eatrctl().args([
        "model",
        "open-loop",
        "--weights",
        path(&weights),
        "--dataset",
        path(&videos),
        "--every",
        "10",
        "--json",
    ]));
    let from_videos: serde_json::Value = serde_json::from_str(said.trim()).unwrap();
    assert_eq!(from_videos["frames"], trained["frames"]);
    let (video_rad, _) = all(&from_videos);
    println!("open loop on the videos of the same scene: {video_rad:.4} rad");
    assert!(
        (video_rad - trained_rad).abs() < 0.1 * trained_rad,
        "{video_rad} against {trained_rad} from the PNG views"
    );
}

/// Frames open loop evaluates with `--every every`: each episode's frames 0, every, 2 every,
/// ... (from `meta/episodes.jsonl`).
fn evaluated_frames(dir: &Path, every: u64) -> u64 {
    std::fs::read_to_string(dir.join("meta/episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|line| {
            let episode: serde_json::Value = serde_json::from_str(line).unwrap();
            episode["length"].as_u64().unwrap().div_ceil(every)
        })
        .sum()
}

#[test]
fn a_stopped_run_resumes_to_the_weights_of_an_uninterrupted_one() {
    let dir = temp_dir("resume");
    let d = &dir.0;
    if !eatr_sim::mujoco_available() {
        eprintln!("built without MuJoCo: no demonstrations to train on");
        return;
    }
    let data = d.join("demo");
    run(eatrctl().args([
        "demo",
        "--episodes",
        "1",
        "--seed",
        "3",
        "--out",
        path(&data),
    ]));
    let train = |out: &Path, extra: &[&str]| {
        let mut cmd = eatrctl();
        cmd.args([
            "train",
            "--dataset",
            path(&data),
            "--preset",
            "tiny",
            "--steps",
            "24",
            "--batch",
            "4",
            "--seed",
            "2",
            "--checkpoint-every",
            "5",
            "--out",
            path(out),
        ])
        .args(extra);
        cmd
    };
    // The uninterrupted run fills a feature cache; the stopped and resumed runs read their
    // tokens from it: the same weights bit for bit say the cached tokens are the encoder's.
    let cache = d.join("features");
    let straight = d.join("straight.safetensors");
    let first = run(&mut train(&straight, &["--feature-cache", path(&cache)]));
    assert!(
        first.contains("training features: 0 episodes from")
            && first.contains("4 encoded and written, 0 cached files replaced"),
        "{first}"
    );

    // Stopped once its log shows step 8 (a checkpoint at step 5 exists by then).
    let stopped = d.join("stopped.safetensors");
    let log = d.join("stopped.jsonl");
    let mut child = train(
        &stopped,
        &["--log", path(&log), "--feature-cache", path(&cache)],
    )
    .stdout(Stdio::null())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(600);
    loop {
        let steps = std::fs::read_to_string(&log)
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if steps >= 8 {
            break;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it was stopped"
        );
        assert!(std::time::Instant::now() < deadline, "no progress in 600 s");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(!stopped.exists(), "a stopped run writes no final weights");
    let ckpt = stderr
        .split("--resume ")
        .nth(1)
        .and_then(|rest| rest.split(')').next())
        .map(PathBuf::from)
        .unwrap_or_else(|| panic!("no checkpoint named: {stderr}"));
    assert!(ckpt.is_file(), "{}", ckpt.display());
    // Other settings are refused; the same ones continue the run.
    let refused = train(&stopped, &["--resume", path(&ckpt), "--lr", "5e-4"])
        .output()
        .unwrap();
    assert_eq!(refused.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&refused.stderr).contains("give the same to resume it"));
    // One cached episode file cut short: refused, encoded again and replaced.
    let episode_file = std::fs::read_dir(&cache)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path()
        .join("episode_000000.bin");
    let bytes = std::fs::read(&episode_file).unwrap();
    std::fs::write(&episode_file, &bytes[..bytes.len() / 2]).unwrap();
    let resumed = run(&mut train(
        &stopped,
        &[
            "--resume",
            path(&ckpt),
            "--log",
            path(&log),
            "--feature-cache",
            path(&cache),
        ],
    ));
    assert!(
        resumed.contains("training features: 3 episodes from")
            && resumed.contains("1 encoded and written, 1 cached files replaced")
            && resumed.contains("not used, encoded again"),
        "{resumed}"
    );
    assert_eq!(
        std::fs::read(&episode_file).unwrap(),
        bytes,
        "replaced whole"
    );
    let curve = losses(&log);
    assert_eq!(curve.last().unwrap().0, 24, "the log goes on to the end");
    tensors_equal(&straight, &stopped);
}

#[test]
fn bad_datasets_and_weights_are_refused_with_what_is_wrong() {
    let dir = temp_dir("train-bad");
    let d = &dir.0;
    let out = d.join("w.safetensors");
    let refuse = |args: &[&str], says: &str| {
        let result = eatrctl().args(args).output().unwrap();
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert_eq!(result.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(
            stderr.contains(says),
            "{args:?}: expected {says:?} in: {stderr}"
        );
        assert!(!out.exists(), "{args:?} wrote weights");
    };
    // Not a dataset at all.
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    refuse(
        &[
            "train",
            "--dataset",
            path(&empty),
            "--steps",
            "2",
            "--out",
            path(&out),
        ],
        "info.json",
    );
    refuse(&["dataset", "info", path(&empty)], "info.json");
    // A dataset of another robot: 36-D states.
    let narrow = d.join("narrow");
    write_dataset(&narrow, 36, 33);
    refuse(
        &[
            "train",
            "--dataset",
            path(&narrow),
            "--steps",
            "2",
            "--out",
            path(&out),
        ],
        "state width 36, this robot's 37",
    );
    let short = d.join("short");
    write_dataset(&short, 37, 32);
    refuse(
        &[
            "train",
            "--dataset",
            path(&short),
            "--steps",
            "2",
            "--out",
            path(&out),
        ],
        "action width 32, this robot's 33",
    );
    let renamed = d.join("renamed");
    write_dataset(&renamed, 37, 33);
    refuse(
        &[
            "train",
            "--dataset",
            path(&renamed),
            "--steps",
            "2",
            "--out",
            path(&out),
        ],
        "state entry 0 is \"s0\", this robot's is \"left_hip_pitch\"",
    );
    // --init of another variant.
    let mono = d.join("mono.safetensors");
    init_tiny("mono", None, &mono);
    if eatr_sim::mujoco_available() {
        let data = d.join("demo");
        run(eatrctl().args([
            "demo",
            "--episodes",
            "1",
            "--seed",
            "5",
            "--out",
            path(&data),
        ]));
        refuse(
            &[
                "train",
                "--dataset",
                path(&data),
                "--variant",
                "eatr",
                "--steps",
                "2",
                "--init",
                path(&mono),
                "--out",
                path(&out),
            ],
            "holds a mono tiny network; this run trains eatr tiny",
        );
        // A held-out set of other states.
        refuse(
            &[
                "train",
                "--dataset",
                path(&data),
                "--steps",
                "2",
                "--val-dataset",
                path(&renamed),
                "--out",
                path(&out),
            ],
            "--val-dataset",
        );
        // A pretrained backbone at a stride its encoder has no features for, or without
        // its encoders.
        refuse(
            &[
                "train",
                "--dataset",
                path(&data),
                "--steps",
                "2",
                "--backbone",
                "pretrained",
                "--stride",
                "8",
                "--out",
                path(&out),
            ],
            "--stride 8 is not 16 or 32",
        );
        let nowhere = d.join("no-encoders");
        refuse(
            &[
                "train",
                "--dataset",
                path(&data),
                "--steps",
                "2",
                "--backbone",
                "pretrained",
                "--encoders",
                path(&nowhere),
                "--out",
                path(&out),
            ],
            "efficientnet-lite0.safetensors is missing: run `tools/fetch-encoders.sh",
        );
        // A NaN written into an episode file by another tool.
        let script = format!(
            r#"
import pyarrow as pa, pyarrow.parquet as pq
f = {file:?}
t = pq.read_table(f)
s = t.column("observation.state").to_pylist()
s[3][7] = float("nan")
i = t.column_names.index("observation.state")
t = t.set_column(i, t.schema.field(i), pa.array(s, type=t.schema.field(i).type))
pq.write_table(t, f)
"#,
            file = path(&data.join("data/chunk-000/episode_000000.parquet"))
        );
        run(Command::new("python3")
            .env("PYTHONPATH", eatr_rt_config::cache::python_tools_dir())
            .args(["-c", &script]));
        refuse(
            &[
                "train",
                "--dataset",
                path(&data),
                "--steps",
                "2",
                "--out",
                path(&out),
            ],
            "observation.state",
        );
        // More frames' tokens than the memory budget allows.
        let data2 = d.join("demo2");
        run(eatrctl().args([
            "demo",
            "--episodes",
            "1",
            "--seed",
            "6",
            "--out",
            path(&data2),
        ]));
        refuse(
            &[
                "train",
                "--dataset",
                path(&data2),
                "--steps",
                "2",
                "--max-feature-gib",
                "0.001",
                "--out",
                path(&out),
            ],
            "over the limit of",
        );
    }
}
