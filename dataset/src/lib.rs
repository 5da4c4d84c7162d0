//! LeRobot v2.1 datasets, the format NVIDIA GR00T fine-tuning reads: written episode by
//! episode and read back, with every file checked on the way in. Pure file I/O.
//!
//! ```text
//! DIR/
//!   meta/info.json             version "v2.1", fps, totals, features (dtypes, shapes, names)
//!   meta/episodes.jsonl        {"episode_index", "tasks", "length"} per episode
//!   meta/tasks.jsonl           {"task_index", "task"}: instructions and subtask names
//!   meta/stats.json            per feature mean, std, min, max, count over all frames
//!   meta/episodes_stats.jsonl  the same per episode
//!   meta/modality.json         GR00T: state/action groups, the views, the annotations
//!   data/chunk-000/episode_000000.parquet   one file per episode, 1000 per chunk
//! ```
//!
//! Each Parquet row is one frame: `observation.state` and `action` (list<float32>), the two
//! views `observation.images.left`/`right` (struct<bytes: binary, path: string>, HF `datasets`'
//! image encoding, PNG bytes), `timestamp` (float32), `frame_index`, `episode_index`, `index`
//! (global across the dataset), `task_index` (the episode's instruction in `tasks.jsonl`) and
//! `annotation.subtask` (the frame's subtask in `tasks.jsonl`, null where it has none), all int64.
//!
//! Write a dataset, then read it back:
//!
//! ```
//! use eatr_dataset::{Dataset, DatasetSpec, DatasetWriter, Frame, ImageStorage};
//!
//! // A 2x1 RGB view.
//! let mut png = Vec::new();
//! let mut encoder = png::Encoder::new(&mut png, 2, 1);
//! encoder.set_color(png::ColorType::Rgb);
//! encoder.write_header().unwrap().write_image_data(&[255, 0, 0, 0, 0, 255]).unwrap();
//!
//! let dir = std::env::temp_dir().join(format!("eatr-dataset-doc-{}", std::process::id()));
//! let spec = DatasetSpec {
//!     fps: 10.0,
//!     robot_type: "eatr".into(),
//!     state_names: vec!["hip_rad".into(), "knee_rad".into()],
//!     action_names: vec!["hip_rad".into(), "knee_rad".into()],
//!     image_height_px: 1,
//!     image_width_px: 2,
//!     state_groups: vec![("leg".into(), 0, 2)],
//!     action_groups: vec![("leg".into(), 0, 2)],
//!     images: ImageStorage::Png,
//! };
//! let mut writer = DatasetWriter::create(&dir, spec).unwrap();
//! let frames: Vec<Frame> = (0..3)
//!     .map(|i| Frame {
//!         state: vec![0.1 * i as f32, 0.2],
//!         action: vec![0.1 * i as f32 + 0.05, 0.2],
//!         timestamp_s: i as f32 / 10.0,
//!         left_png: png.clone(),
//!         right_png: png.clone(),
//!         subtask: Some(if i < 2 { "reach" } else { "grasp" }.to_string()),
//!     })
//!     .collect();
//! assert_eq!(writer.write_episode("pick up the bottle", &frames).unwrap(), 0);
//! let summary = writer.finish().unwrap();
//! assert_eq!(summary.tasks, ["pick up the bottle", "reach", "grasp"]);
//!
//! let dataset = Dataset::open(&dir).unwrap();
//! assert_eq!(dataset.summary(), summary);
//! let episode = dataset.read_episode(0, true).unwrap();
//! assert_eq!(episode.task, "pick up the bottle");
//! assert_eq!(episode.frames, frames);
//! # std::fs::remove_dir_all(&dir).unwrap();
//! ```
//!
//! Limits on every number read from a file are in [`limits`]; a file outside them, malformed
//! JSON, a truncated or foreign Parquet file are each a [`DatasetError`] naming the file (and
//! row and column) and what is wrong.

mod error;
mod files;
mod image;
mod json;
mod meta;
mod parquet_io;
mod reader;
mod spec;
mod stats;
pub mod video;
mod writer;

pub use error::DatasetError;
pub use image::decode_rgb8;
pub use reader::Dataset;
pub use spec::{
    limits, DatasetSpec, DatasetSummary, EpisodeData, EpisodeMeta, Frame, ImageStorage,
    CHUNKS_SIZE, CODEBASE_VERSION,
};
pub use stats::IMAGE_PIXEL_STRIDE;
pub use writer::DatasetWriter;
