//! A dataset written and read back is what was written: frames, tasks, spec, statistics.

mod common;

use common::*;
use eatr_dataset::{Dataset, DatasetError, DatasetSummary, EpisodeMeta};
use serde_json::Value;

fn json(path: &std::path::Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn two_episodes_read_back_equal() {
    let scratch = Scratch::new("round-trip");
    let (a, b) = write_two_episodes(&scratch);
    let dir = scratch.path();
    assert!(dir.join("data/chunk-000/episode_000000.parquet").is_file());
    assert!(dir.join("data/chunk-000/episode_000001.parquet").is_file());

    let dataset = Dataset::open(dir).unwrap();
    let red = "put the bottle in the red basket";
    let blue = "put the bottle in the blue basket";
    assert_eq!(
        dataset.summary(),
        DatasetSummary {
            episodes: 2,
            frames: 8,
            fps: 10.0,
            tasks: vec![red.into(), "search".into(), "grasp".into(), blue.into()],
        }
    );
    assert_eq!(dataset.spec(), &spec());
    assert_eq!(
        dataset.episodes(),
        [
            EpisodeMeta {
                episode_index: 0,
                length: 5,
                tasks: vec![red.into(), "search".into(), "grasp".into()],
            },
            EpisodeMeta {
                episode_index: 1,
                length: 3,
                tasks: vec![blue.into(), "search".into(), "grasp".into()],
            },
        ]
    );

    let first = dataset.read_episode(0, true).unwrap();
    assert_eq!(first.task, red);
    assert_eq!(first.frames, a);
    let second = dataset.read_episode(1, true).unwrap();
    assert_eq!(second.task, blue);
    assert_eq!(second.frames, b);
    assert_eq!(second.frames[2].subtask, None);

    let without = dataset.read_episode(1, false).unwrap();
    for (got, want) in without.frames.iter().zip(&b) {
        assert!(got.left_png.is_empty() && got.right_png.is_empty());
        assert_eq!(
            (&got.state, &got.action, got.timestamp_s, &got.subtask),
            (&want.state, &want.action, want.timestamp_s, &want.subtask)
        );
    }

    match dataset.read_episode(2, false) {
        Err(DatasetError::NoSuchEpisode { episodes: 2, .. }) => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn meta_files_hold_lerobots_totals_gr00ts_modality_and_the_statistics() {
    let scratch = Scratch::new("meta");
    let (a, b) = write_two_episodes(&scratch);
    let dir = scratch.path();

    let info = json(&dir.join("meta/info.json"));
    assert_eq!(info["codebase_version"], "v2.1");
    assert_eq!(info["fps"], 10);
    assert_eq!(info["total_episodes"], 2);
    assert_eq!(info["total_frames"], 8);
    assert_eq!(info["total_tasks"], 4);
    assert_eq!(info["total_chunks"], 1);
    assert_eq!(info["splits"]["train"], "0:2");
    assert_eq!(
        info["features"]["observation.state"]["shape"],
        serde_json::json!([37])
    );
    assert_eq!(
        info["features"]["observation.state"]["names"][36],
        "q36_rad"
    );
    assert_eq!(
        info["features"]["observation.images.left"]["shape"],
        serde_json::json!([6, 8, 3])
    );
    assert_eq!(info["features"]["annotation.subtask"]["dtype"], "int64");

    let modality = json(&dir.join("meta/modality.json"));
    assert_eq!(modality["state"]["body"]["end"], 37);
    assert_eq!(modality["action"]["body"]["end"], 33);
    assert_eq!(
        modality["video"]["left"]["original_key"],
        "observation.images.left"
    );
    assert_eq!(
        modality["annotation"]["subtask"]["original_key"],
        "annotation.subtask"
    );

    let tasks = std::fs::read_to_string(dir.join("meta/tasks.jsonl")).unwrap();
    assert_eq!(tasks.lines().count(), 4);
    assert!(tasks.starts_with(
        "{\"task_index\":0,\"task\":\"put the bottle in the red basket\"}\n{\"task_index\":1,\"task\":\"search\"}\n"
    ));

    // Statistics over all 8 frames, and per episode.
    let stats = json(&dir.join("meta/stats.json"));
    let all: Vec<_> = a.iter().chain(&b).collect();
    let state = &stats["observation.state"];
    assert_eq!(state["count"], serde_json::json!([8]));
    for d in [0, 17, 36] {
        let values: Vec<f64> = all.iter().map(|f| f64::from(f.state[d])).collect();
        let mean = values.iter().sum::<f64>() / 8.0;
        let min = values.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!((state["mean"][d].as_f64().unwrap() - mean).abs() < 1e-9);
        assert_eq!(state["min"][d].as_f64().unwrap(), min);
    }
    assert_eq!(stats["frame_index"]["max"], serde_json::json!([4.0]));
    assert_eq!(stats["index"]["max"], serde_json::json!([7.0]));
    // 6 of 8 frames have a subtask ("search" = 1, "grasp" = 2).
    assert_eq!(stats["annotation.subtask"]["count"], serde_json::json!([6]));
    assert_eq!(stats["annotation.subtask"]["min"], serde_json::json!([1.0]));
    let view = &stats["observation.images.left"];
    assert_eq!(view["count"], serde_json::json!([8]));
    for key in ["mean", "std", "min", "max"] {
        let channels = view[key].as_array().unwrap();
        assert_eq!(channels.len(), 3, "{key}");
        for c in channels {
            let v = c[0][0].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v), "{key} {v}");
        }
    }

    let per_episode = std::fs::read_to_string(dir.join("meta/episodes_stats.jsonl")).unwrap();
    let lines: Vec<Value> = per_episode
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[1]["episode_index"], 1);
    assert_eq!(
        lines[1]["stats"]["timestamp"]["count"],
        serde_json::json!([3])
    );
    assert_eq!(
        lines[1]["stats"]["episode_index"]["min"],
        serde_json::json!([1.0])
    );
}

/// Keeps one written dataset for a look by hand: `EATR_DATASET_KEEP=DIR cargo test ...`.
#[test]
fn keep_a_dataset_when_asked() {
    let Some(dir) = std::env::var_os("EATR_DATASET_KEEP") else {
        return;
    };
    let scratch = Scratch(std::path::PathBuf::from(dir));
    write_two_episodes(&scratch);
    std::mem::forget(scratch);
}

#[test]
fn without_finish_the_directory_is_not_a_dataset() {
    let scratch = Scratch::new("unfinished");
    let mut writer = eatr_dataset::DatasetWriter::create(scratch.path(), spec()).unwrap();
    writer.write_episode("task", &frames(0, 2)).unwrap();
    drop(writer);
    assert!(matches!(
        Dataset::open(scratch.path()),
        Err(DatasetError::NotADataset { .. })
    ));
}
