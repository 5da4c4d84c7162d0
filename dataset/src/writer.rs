//! Writing a dataset: one Parquet file per episode as it comes, the meta files at the end.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use serde_json::json;

use crate::json::Node;
use crate::meta;
use crate::parquet_io::{self, IntColumns};
use crate::spec::{check_text, key, limits, CHUNKS_SIZE};
use crate::stats::{FeatureStats, FrameInts};
use crate::video::Encoder;
use crate::{
    files, image, DatasetError, DatasetSpec, DatasetSummary, EpisodeMeta, Frame, ImageStorage,
};

/// Writes a LeRobot v2.1 dataset into a new directory. Episodes are written as they are
/// handed over; [`finish`](DatasetWriter::finish) writes the meta files that make the
/// directory a dataset.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    spec: DatasetSpec,
    /// `tasks.jsonl` so far, and each task's index.
    tasks: Vec<String>,
    task_index: HashMap<String, u64>,
    episodes: Vec<EpisodeMeta>,
    /// One `episodes_stats.jsonl` line per episode.
    episode_stats: Vec<Node>,
    stats: FeatureStats,
    frames: u64,
}

impl DatasetWriter {
    /// Creates DIR (must not exist, or be an empty directory); refuses a spec with fps <= 0 or
    /// non-finite, empty names, widths mismatching names, groups out of range.
    pub fn create(dir: &Path, spec: DatasetSpec) -> Result<Self, DatasetError> {
        spec.check().map_err(|reason| DatasetError::InvalidSpec {
            dir: dir.to_path_buf(),
            reason,
        })?;
        match fs::read_dir(dir) {
            Ok(mut entries) => {
                if entries.next().is_some() {
                    return Err(DatasetError::NotEmpty {
                        dir: dir.to_path_buf(),
                    });
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
            }
            Err(_) if dir.exists() => {
                return Err(DatasetError::NotEmpty {
                    dir: dir.to_path_buf(),
                })
            }
            Err(e) => return Err(DatasetError::io(dir, e)),
        }
        Ok(DatasetWriter {
            dir: dir.to_path_buf(),
            stats: FeatureStats::new(&spec),
            spec,
            tasks: Vec::new(),
            task_index: HashMap::new(),
            episodes: Vec::new(),
            episode_stats: Vec::new(),
            frames: 0,
        })
    }

    /// Writes one episode's parquet file now (frames in order; frame_index 0.., index continues
    /// the dataset's count); returns its episode_index. Refuses an empty episode, a frame with
    /// wrong state/action width, a NaN/inf value (naming episode, frame and column), PNG bytes
    /// that do not decode to the spec's size. A refused episode leaves the writer as it was.
    pub fn write_episode(&mut self, task: &str, frames: &[Frame]) -> Result<u64, DatasetError> {
        let episode = self.episodes.len() as u64;
        let refuse = |reason: String| DatasetError::InvalidEpisode { episode, reason };
        if episode >= limits::MAX_EPISODES {
            return Err(refuse(format!(
                "the dataset already has {} episodes, the most it may have",
                limits::MAX_EPISODES
            )));
        }
        check_text("the task (instruction)", task).map_err(refuse)?;
        if frames.is_empty() {
            return Err(refuse(
                "the episode has no frames; leave it out instead".to_string(),
            ));
        }
        if frames.len() as u64 > limits::MAX_EPISODE_LENGTH {
            return Err(refuse(format!(
                "the episode has {} frames, at most {} are allowed; split it",
                frames.len(),
                limits::MAX_EPISODE_LENGTH
            )));
        }

        // Tasks this episode adds (committed only once its file is written).
        let mut new_tasks: Vec<String> = Vec::new();
        let mut index_of = |text: &str| -> u64 {
            if let Some(&i) = self.task_index.get(text) {
                return i;
            }
            let k = match new_tasks.iter().position(|t| t == text) {
                Some(k) => k,
                None => {
                    new_tasks.push(text.to_string());
                    new_tasks.len() - 1
                }
            };
            (self.tasks.len() + k) as u64
        };
        let task_index = index_of(task);
        let mut episode_tasks = vec![task.to_string()];
        let mut ints = IntColumns {
            frame_index: Vec::with_capacity(frames.len()),
            episode_index: vec![episode as i64; frames.len()],
            index: Vec::with_capacity(frames.len()),
            task_index: vec![task_index as i64; frames.len()],
            subtask: Vec::with_capacity(frames.len()),
        };
        let mut stats = FeatureStats::new(&self.spec);
        // A video dataset's views go to one encoder per view as the frames are checked
        // (dropped on a refusal: the child is killed, its temporary file removed).
        let mut encoders = match self.spec.images {
            ImageStorage::Png => None,
            ImageStorage::Video => {
                let (w, h, fps) = (
                    self.spec.image_width_px,
                    self.spec.image_height_px,
                    self.spec.fps,
                );
                let start = |view: &str| {
                    Encoder::start(
                        &self.dir.join(files::video_file(CHUNKS_SIZE, episode, view)),
                        w,
                        h,
                        fps,
                    )
                };
                Some([start(key::LEFT)?, start(key::RIGHT)?])
            }
        };
        for (i, frame) in frames.iter().enumerate() {
            let bad = |column: &str, reason: String| DatasetError::InvalidFrame {
                episode,
                frame: i,
                column: column.to_string(),
                reason,
            };
            for (column, values, names) in [
                (key::STATE, &frame.state, &self.spec.state_names),
                (key::ACTION, &frame.action, &self.spec.action_names),
            ] {
                if values.len() != names.len() {
                    return Err(bad(
                        column,
                        format!(
                            "{} numbers, expected {} (one per name in the spec)",
                            values.len(),
                            names.len()
                        ),
                    ));
                }
                if let Some(d) = values.iter().position(|v| !v.is_finite()) {
                    return Err(bad(
                        column,
                        format!(
                            "value {d} (`{}`) is {}; every value must be finite",
                            names[d], values[d]
                        ),
                    ));
                }
            }
            if !frame.timestamp_s.is_finite() {
                return Err(bad(
                    key::TIMESTAMP,
                    format!("timestamp_s is {}; it must be finite", frame.timestamp_s),
                ));
            }
            let (w, h) = (self.spec.image_width_px, self.spec.image_height_px);
            let left = image::decode_rgb8(&frame.left_png, w, h).map_err(|r| bad(key::LEFT, r))?;
            let right =
                image::decode_rgb8(&frame.right_png, w, h).map_err(|r| bad(key::RIGHT, r))?;
            let subtask = match &frame.subtask {
                Some(name) => {
                    check_text("the subtask", name).map_err(|r| bad(key::SUBTASK, r))?;
                    if !episode_tasks.contains(name) {
                        episode_tasks.push(name.clone());
                    }
                    Some(index_of(name) as i64)
                }
                None => None,
            };
            let frame_ints = FrameInts {
                frame_index: i as i64,
                episode_index: episode as i64,
                index: (self.frames + i as u64) as i64,
                task_index: task_index as i64,
                subtask,
            };
            stats.push(frame, &left, &right, &frame_ints);
            if let Some([left_video, right_video]) = encoders.as_mut() {
                left_video.push(&left)?;
                right_video.push(&right)?;
            }
            ints.frame_index.push(frame_ints.frame_index);
            ints.index.push(frame_ints.index);
            ints.subtask.push(subtask);
        }
        if self.tasks.len() + new_tasks.len() > limits::MAX_TASKS as usize {
            return Err(refuse(format!(
                "the dataset would have more than {} tasks",
                limits::MAX_TASKS
            )));
        }

        let path = self.dir.join(files::episode_file(CHUNKS_SIZE, episode));
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent).map_err(|e| DatasetError::io(parent, e))?;
        }
        if let Some([left_video, right_video]) = encoders {
            left_video.finish()?;
            right_video.finish()?;
        }
        let (sw, aw) = (self.spec.state_names.len(), self.spec.action_names.len());
        let with_images = self.spec.images == ImageStorage::Png;
        files::write_atomic_with(&path, |file| {
            parquet_io::write_episode(file, frames, &ints, sw, aw, with_images).map_err(|e| {
                DatasetError::ParquetWrite {
                    path: path.clone(),
                    reason: e.to_string(),
                }
            })
        })?;

        for task in new_tasks {
            self.task_index
                .insert(task.clone(), self.tasks.len() as u64);
            self.tasks.push(task);
        }
        self.episodes.push(EpisodeMeta {
            episode_index: episode,
            length: frames.len() as u64,
            tasks: episode_tasks,
        });
        self.episode_stats.push(Node::object([
            ("episode_index", Node::from(json!(episode))),
            ("stats", stats.to_json()),
        ]));
        self.stats.merge(&stats);
        self.frames += frames.len() as u64;
        Ok(episode)
    }

    /// Writes the meta files (each through a temporary file and a rename; `info.json` last).
    /// Without this the directory is not a dataset (info.json absent).
    pub fn finish(self) -> Result<DatasetSummary, DatasetError> {
        let meta_dir = self.dir.join(files::META_DIR);
        fs::create_dir_all(&meta_dir).map_err(|e| DatasetError::io(&meta_dir, e))?;
        let write =
            |name: &str, text: String| files::write_atomic(&self.dir.join(name), text.as_bytes());
        write(files::TASKS, meta::tasks_jsonl(&self.tasks))?;
        write(files::EPISODES, meta::episodes_jsonl(&self.episodes))?;
        write(files::STATS, pretty(&self.stats.to_json()))?;
        write(files::EPISODES_STATS, meta::jsonl(&self.episode_stats))?;
        write(files::MODALITY, pretty(&meta::modality_json(&self.spec)))?;
        let episodes = self.episodes.len() as u64;
        let info = meta::info_json(&self.spec, episodes, self.frames, self.tasks.len() as u64);
        write(files::INFO, pretty(&info))?;
        Ok(DatasetSummary {
            episodes,
            frames: self.frames,
            fps: self.spec.fps,
            tasks: self.tasks,
        })
    }
}

/// Indented JSON with a final newline (LeRobot's meta files are indented by 4).
fn pretty(value: &impl serde::Serialize) -> String {
    let mut out = Vec::new();
    let formatter = serde_json::ser::PrettyFormatter::with_indent(b"    ");
    let mut serializer = serde_json::Serializer::with_formatter(&mut out, formatter);
    // Plain data always serializes.
    let _ = value.serialize(&mut serializer);
    let mut text = String::from_utf8(out).unwrap_or_default();
    text.push('\n');
    text
}
