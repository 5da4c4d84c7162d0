//! What the writer refuses and the reader rejects, each with a message that names the place.

mod common;

use std::fs;

use common::*;
use eatr_dataset::{Dataset, DatasetError, DatasetWriter, Frame};
use serde_json::Value;

fn writer(scratch: &Scratch) -> DatasetWriter {
    DatasetWriter::create(scratch.path(), spec()).unwrap()
}

#[test]
fn the_writer_refuses_bad_episodes_and_stays_as_it_was() {
    let scratch = Scratch::new("refuse-episodes");
    let mut w = writer(&scratch);

    let err = w.write_episode("task", &[]).unwrap_err();
    assert!(
        matches!(err, DatasetError::InvalidEpisode { episode: 0, .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("no frames"), "{err}");
    assert!(w.write_episode("", &frames(0, 2)).is_err());

    let refused = |break_it: &dyn Fn(&mut Frame), frame: usize| {
        let mut f = frames(0, 4);
        break_it(&mut f[frame]);
        f
    };
    let cases: Vec<(Vec<Frame>, usize, &str, &str)> = vec![
        (
            refused(
                &|f| {
                    f.state.pop();
                },
                2,
            ),
            2,
            "observation.state",
            "36 numbers, expected 37",
        ),
        (
            refused(&|f| f.action.push(0.0), 0),
            0,
            "action",
            "34 numbers, expected 33",
        ),
        (
            refused(&|f| f.action[5] = f32::NAN, 3),
            3,
            "action",
            "value 5 (`q5_target_rad`) is NaN",
        ),
        (
            refused(&|f| f.state[0] = f32::INFINITY, 1),
            1,
            "observation.state",
            "is inf",
        ),
        (
            refused(&|f| f.timestamp_s = f32::NEG_INFINITY, 1),
            1,
            "timestamp",
            "-inf",
        ),
        (
            refused(&|f| f.left_png = png_rgb(HEIGHT_PX, WIDTH_PX, 0), 2),
            2,
            "observation.images.left",
            "6x8",
        ),
        (
            refused(&|f| f.right_png.truncate(f.right_png.len() / 2), 0),
            0,
            "observation.images.right",
            "PNG",
        ),
        (
            refused(&|f| f.right_png = b"JFIF".to_vec(), 1),
            1,
            "observation.images.right",
            "not a readable PNG",
        ),
        (
            refused(&|f| f.subtask = Some(String::new()), 1),
            1,
            "annotation.subtask",
            "empty",
        ),
    ];
    for (frames, frame, column, reason) in cases {
        let err = w.write_episode("task", &frames).unwrap_err();
        let text = err.to_string();
        match &err {
            DatasetError::InvalidFrame {
                episode: 0,
                frame: f,
                column: c,
                ..
            } if *f == frame && c == column => {}
            other => panic!("expected frame {frame} column {column}, got {other:?}"),
        }
        assert!(
            text.contains(&format!("episode 0, frame {frame}, column `{column}`"))
                && text.contains(reason),
            "{text:?} lacks {reason:?}"
        );
    }
    assert!(!scratch
        .path()
        .join("data/chunk-000/episode_000000.parquet")
        .exists());

    // None of that left a trace: the next good episode is episode 0 of a one-task dataset.
    assert_eq!(w.write_episode("task", &frames(0, 2)).unwrap(), 0);
    let summary = w.finish().unwrap();
    assert_eq!((summary.episodes, summary.frames), (1, 2));
    assert_eq!(summary.tasks, ["task", "search"]);
    Dataset::open(scratch.path()).unwrap();
}

#[test]
fn the_writer_refuses_a_used_directory_and_a_bad_spec() {
    let scratch = Scratch::new("used");
    fs::create_dir_all(scratch.path()).unwrap();
    fs::write(scratch.path().join("notes.txt"), "mine").unwrap();
    let err = DatasetWriter::create(scratch.path(), spec()).unwrap_err();
    assert!(matches!(err, DatasetError::NotEmpty { .. }), "{err:?}");
    assert!(err.to_string().contains("pick a new directory"), "{err}");
    let file = scratch.path().join("notes.txt");
    assert!(matches!(
        DatasetWriter::create(&file, spec()),
        Err(DatasetError::NotEmpty { .. })
    ));
    // An empty directory is fine.
    let empty = Scratch::new("empty");
    fs::create_dir_all(empty.path()).unwrap();
    DatasetWriter::create(empty.path(), spec()).unwrap();

    let fresh = Scratch::new("bad-spec");
    let mut bad = spec();
    bad.fps = -1.0;
    let err = DatasetWriter::create(fresh.path(), bad).unwrap_err();
    assert!(matches!(err, DatasetError::InvalidSpec { .. }), "{err:?}");
    let mut bad = spec();
    bad.action_groups.push(("gripper".into(), 30, 34));
    let err = DatasetWriter::create(fresh.path(), bad)
        .unwrap_err()
        .to_string();
    assert!(err.contains("`gripper` is 30..34"), "{err}");
    assert!(!fresh.path().exists(), "a refused spec creates nothing");
}

fn edit_json(path: &std::path::Path, edit: impl FnOnce(&mut Value)) {
    let mut value: Value = serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap();
    edit(&mut value);
    fs::write(path, value.to_string()).unwrap();
}

fn open_err(scratch: &Scratch) -> String {
    Dataset::open(scratch.path()).unwrap_err().to_string()
}

#[test]
fn open_rejects_what_is_not_a_consistent_v2_1_dataset() {
    let empty = Scratch::new("no-info");
    fs::create_dir_all(empty.path()).unwrap();
    let err = Dataset::open(empty.path()).unwrap_err();
    assert!(matches!(err, DatasetError::NotADataset { .. }), "{err:?}");
    assert!(
        err.to_string().contains("meta/info.json is missing"),
        "{err}"
    );
    assert!(Dataset::open(&empty.path().join("nowhere")).is_err());

    let fresh = || {
        let scratch = Scratch::new("meta-faults");
        write_two_episodes(&scratch);
        scratch
    };
    let info = |s: &Scratch| s.path().join("meta/info.json");

    let s = fresh();
    edit_json(&info(&s), |v| v["codebase_version"] = "v2.0".into());
    assert!(open_err(&s).contains("codebase_version is \"v2.0\""));

    let s = fresh();
    edit_json(&info(&s), |v| v["total_frames"] = 9.into());
    let err = open_err(&s);
    assert!(
        err.contains("add up to 8 frames") && err.contains("total_frames is 9"),
        "{err}"
    );

    let s = fresh();
    edit_json(&info(&s), |v| v["total_episodes"] = 3.into());
    let err = open_err(&s);
    assert!(
        err.contains("2 episodes") && err.contains("total_episodes is 3"),
        "{err}"
    );

    let s = fresh();
    edit_json(&info(&s), |v| v["total_episodes"] = 1.into());
    let err = open_err(&s);
    assert!(
        err.contains("episodes.jsonl") && err.contains("more than 1 entries"),
        "{err}"
    );

    let s = fresh();
    edit_json(&info(&s), |v| v["total_tasks"] = 5.into());
    assert!(open_err(&s).contains("total_tasks is 5"));

    let s = fresh();
    edit_json(&info(&s), |v| {
        v["features"]["observation.state"]["dtype"] = "float64".into()
    });
    assert!(open_err(&s).contains("`observation.state` has dtype \"float64\""));

    let s = fresh();
    fs::write(info(&s), "{\"codebase_version\": \"v2.1\", ").unwrap();
    assert!(open_err(&s).contains("info.json"));

    let s = fresh();
    let episodes = s.path().join("meta/episodes.jsonl");
    let text = fs::read_to_string(&episodes).unwrap();
    fs::write(&episodes, text.replace("\"length\":3", "\"length\":\"3\"")).unwrap();
    let err = open_err(&s);
    assert!(err.contains("episodes.jsonl line 2"), "{err}");

    let s = fresh();
    fs::remove_file(s.path().join("data/chunk-000/episode_000001.parquet")).unwrap();
    let err = open_err(&s);
    assert!(
        err.contains("episode_000001.parquet") && err.contains("missing"),
        "{err}"
    );

    let s = fresh();
    edit_json(&s.path().join("meta/modality.json"), |v| {
        v["state"]["body"]["end"] = 38.into()
    });
    let err = open_err(&s);
    assert!(
        err.contains("modality.json") && err.contains("`body` is 14..38"),
        "{err}"
    );
}

#[test]
fn read_episode_rejects_a_damaged_or_foreign_episode_file() {
    let fresh = || {
        let scratch = Scratch::new("parquet-faults");
        write_two_episodes(&scratch);
        scratch
    };
    let file = |s: &Scratch, e: u32| {
        s.path()
            .join(format!("data/chunk-000/episode_00000{e}.parquet"))
    };

    // Truncated: cut in half, cut to the footer's length field only, emptied.
    for keep in [0.5, 0.99, 0.0] {
        let s = fresh();
        let bytes = fs::read(file(&s, 1)).unwrap();
        let cut = ((bytes.len() as f64 * keep) as usize).min(bytes.len() - 1);
        fs::write(file(&s, 1), &bytes[..cut]).unwrap();
        let dataset = Dataset::open(s.path()).unwrap();
        let err = dataset.read_episode(1, true).unwrap_err();
        assert!(matches!(err, DatasetError::Parquet { .. }), "{err:?}");
        assert!(err.to_string().contains("episode_000001.parquet"), "{err}");
        dataset.read_episode(0, true).unwrap();
    }

    // Fewer frames in episodes.jsonl than rows in the file.
    let s = fresh();
    let episodes = s.path().join("meta/episodes.jsonl");
    let text = fs::read_to_string(&episodes).unwrap();
    fs::write(&episodes, text.replace("\"length\":5", "\"length\":4")).unwrap();
    edit_json(&s.path().join("meta/info.json"), |v| {
        v["total_frames"] = 7.into()
    });
    let err = Dataset::open(s.path())
        .unwrap()
        .read_episode(0, false)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("has 5 rows") && err.contains("4 frames"),
        "{err}"
    );

    // Episode 0's file in episode 1's place.
    let s = fresh();
    fs::copy(file(&s, 0), file(&s, 1)).unwrap();
    let text = fs::read_to_string(episodes_path(&s)).unwrap();
    fs::write(
        episodes_path(&s),
        text.replace("\"length\":3", "\"length\":5"),
    )
    .unwrap();
    edit_json(&s.path().join("meta/info.json"), |v| {
        v["total_frames"] = 10.into()
    });
    let err = Dataset::open(s.path())
        .unwrap()
        .read_episode(1, false)
        .unwrap_err();
    match &err {
        DatasetError::Column { row: 0, column, .. } if column == "episode_index" => {}
        other => panic!("{other:?}"),
    }
    assert!(err.to_string().contains("0, expected 1"), "{err}");

    // A file of the wrong shape (a state of 37 read as a dataset of 36 names).
    let s = fresh();
    edit_json(&s.path().join("meta/info.json"), |v| {
        let names = v["features"]["observation.state"]["names"]
            .as_array_mut()
            .unwrap();
        names.pop();
        v["features"]["observation.state"]["shape"] = serde_json::json!([36]);
    });
    edit_json(&s.path().join("meta/modality.json"), |v| {
        v["state"]["body"]["end"] = 36.into()
    });
    let err = Dataset::open(s.path())
        .unwrap()
        .read_episode(0, false)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("row 0, column `observation.state`")
            && err.contains("37 numbers, expected 36"),
        "{err}"
    );
}

fn episodes_path(s: &Scratch) -> std::path::PathBuf {
    s.path().join("meta/episodes.jsonl")
}
