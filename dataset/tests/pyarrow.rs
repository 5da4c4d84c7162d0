//! pyarrow, the reader LeRobot and GR00T load Parquet with, reads the files with the columns
//! and types LeRobot v2.1 has; and a file pyarrow rewrites reads back here unchanged.
//! Needs `tools/fetch-python-tools.sh` (it installs pyarrow).

mod common;

use std::path::Path;
use std::process::Command;

use common::*;
use eatr_dataset::Dataset;
use serde_json::{json, Value};

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

#[test]
fn pyarrow_reads_the_columns_lerobot_has_and_its_rewrite_reads_back() {
    let python = eatr_rt_config::cache::python_tools_dir();
    assert!(
        python.join("pyarrow").is_dir(),
        "the Python `pyarrow` package is missing in {}: run tools/fetch-python-tools.sh",
        python.display()
    );
    let scratch = Scratch::new("pyarrow");
    let (a, b) = write_two_episodes(&scratch);
    let rewritten = Scratch::new("pyarrow-rewrite");
    copy_dir(scratch.path(), rewritten.path());

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_lerobot.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(scratch.path())
        .arg(rewritten.path())
        .env("PYTHONPATH", &python)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "read_lerobot.py failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let facts: Value = serde_json::from_slice(&out.stdout).expect("JSON from read_lerobot.py");

    assert_eq!(
        facts["columns"],
        json!([
            "observation.state",
            "action",
            "observation.images.left",
            "observation.images.right",
            "timestamp",
            "frame_index",
            "episode_index",
            "index",
            "task_index",
            "annotation.subtask"
        ])
    );
    let types = &facts["types"];
    assert_eq!(types["observation.state"], "list<element: float>");
    assert_eq!(types["action"], "list<element: float>");
    assert_eq!(
        types["observation.images.right"],
        "struct<bytes: binary, path: string>"
    );
    assert_eq!(types["timestamp"], "float");
    for int in [
        "frame_index",
        "episode_index",
        "index",
        "task_index",
        "annotation.subtask",
    ] {
        assert_eq!(types[int], "int64", "{int}");
    }
    assert_eq!(facts["rows"], 3);
    assert_eq!(facts["state_widths"], json!([37]));
    assert_eq!(facts["action_widths"], json!([33]));
    assert_eq!(facts["image_fields"], json!(["bytes", "path"]));
    assert_eq!(facts["image_paths"], json!([null, null, null]));
    assert_eq!(facts["png_magic"], true);
    // Episode 1 follows episode 0's 5 frames; its last frame has no subtask.
    assert_eq!(facts["index"], json!([5, 6, 7]));
    assert_eq!(facts["episode_index"], json!([1, 1, 1]));
    assert_eq!(facts["subtask"], json!([1, 2, null]));
    let timestamps: Vec<f64> = b.iter().map(|f| f64::from(f.timestamp_s)).collect();
    assert_eq!(facts["timestamp"], json!(timestamps));
    let hf = &facts["huggingface"]["info"]["features"];
    assert_eq!(
        hf["observation.state"],
        json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": 37, "_type": "Sequence"})
    );
    assert_eq!(hf["action"]["length"], 33);
    assert_eq!(hf["observation.images.left"], json!({"_type": "Image"}));
    assert_eq!(
        hf["annotation.subtask"],
        json!({"dtype": "int64", "_type": "Value"})
    );
    assert_eq!(
        facts["info"],
        json!({"codebase_version": "v2.1", "fps": 10, "total_frames": 8})
    );

    // pyarrow's own layout of episode 0 (dictionary pages, data page v2, 3 row groups).
    assert_eq!(facts["rewritten_row_groups"], 3);
    let dataset = Dataset::open(rewritten.path()).unwrap();
    assert_eq!(dataset.read_episode(0, true).unwrap().frames, a);
    assert_eq!(dataset.read_episode(1, true).unwrap().frames, b);
}
