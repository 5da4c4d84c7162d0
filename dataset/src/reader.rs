//! Reading a dataset: the meta files checked against each other on open, one episode at a
//! time after that, every value checked.

use std::collections::HashSet;
use std::fs;
use std::path::{Path, PathBuf};

use crate::meta;
use crate::parquet_io;
use crate::spec::{key, limits};
use crate::{
    files, image, video, DatasetError, DatasetSpec, DatasetSummary, EpisodeData, EpisodeMeta,
    Frame, ImageStorage,
};

/// `info.json` and `modality.json` are small; the JSON Lines files grow with the dataset.
const MAX_SMALL_META_BYTES: u64 = 16 << 20;

/// An opened LeRobot v2.1 dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    dir: PathBuf,
    spec: DatasetSpec,
    episodes: Vec<EpisodeMeta>,
    tasks: Vec<String>,
    chunks_size: u64,
    /// The global `index` of each episode's first frame.
    first_index: Vec<u64>,
    frames: u64,
}

impl Dataset {
    /// Opens and validates meta (codebase_version v2.1, features present with the expected
    /// dtypes/shapes, totals consistent with episodes.jsonl, every episode file present).
    pub fn open(dir: &Path) -> Result<Self, DatasetError> {
        let is_dir = fs::metadata(dir)
            .map_err(|e| DatasetError::io(dir, e))?
            .is_dir();
        let info_path = dir.join(files::INFO);
        if !is_dir || !info_path.exists() {
            return Err(DatasetError::NotADataset {
                dir: dir.to_path_buf(),
            });
        }
        let info = meta::parse_info(
            &info_path,
            &files::read_text(&info_path, MAX_SMALL_META_BYTES)?,
        )?;

        let modality_path = dir.join(files::MODALITY);
        let (state_groups, action_groups) = meta::parse_modality(
            &modality_path,
            &files::read_text(&modality_path, MAX_SMALL_META_BYTES)?,
        )?;
        let spec = DatasetSpec {
            fps: info.fps,
            robot_type: info.robot_type.clone(),
            state_names: info.state_names.clone(),
            action_names: info.action_names.clone(),
            image_height_px: info.image_height_px,
            image_width_px: info.image_width_px,
            state_groups,
            action_groups,
            images: info.images,
        };
        spec.check().map_err(|reason| {
            DatasetError::meta(
                &modality_path,
                format!("with meta/info.json, it does not make a dataset spec: {reason}"),
            )
        })?;

        let tasks_path = dir.join(files::TASKS);
        let tasks = meta::parse_tasks(
            &tasks_path,
            &files::read_text(&tasks_path, limits::MAX_META_FILE_BYTES)?,
            info.total_tasks,
        )?;
        if tasks.len() as u64 != info.total_tasks {
            return Err(DatasetError::meta(
                &tasks_path,
                format!(
                    "{} tasks, but meta/info.json's total_tasks is {}",
                    tasks.len(),
                    info.total_tasks
                ),
            ));
        }

        let episodes_path = dir.join(files::EPISODES);
        let episodes = meta::parse_episodes(
            &episodes_path,
            &files::read_text(&episodes_path, limits::MAX_META_FILE_BYTES)?,
            info.total_episodes,
        )?;
        if episodes.len() as u64 != info.total_episodes {
            return Err(DatasetError::meta(
                &episodes_path,
                format!(
                    "{} episodes, but meta/info.json's total_episodes is {}",
                    episodes.len(),
                    info.total_episodes
                ),
            ));
        }
        let mut first_index = Vec::with_capacity(episodes.len());
        let mut frames: u64 = 0;
        for e in &episodes {
            first_index.push(frames);
            frames += e.length;
        }
        if frames != info.total_frames {
            return Err(DatasetError::meta(
                &episodes_path,
                format!(
                    "the episodes' lengths add up to {frames} frames, but meta/info.json's \
                     total_frames is {}",
                    info.total_frames
                ),
            ));
        }
        let known: HashSet<&str> = tasks.iter().map(String::as_str).collect();
        for e in &episodes {
            if let Some(task) = e.tasks.iter().find(|t| !known.contains(t.as_str())) {
                return Err(DatasetError::meta(
                    &episodes_path,
                    format!(
                        "episode {} lists task {task:?}, which meta/tasks.jsonl does not have",
                        e.episode_index
                    ),
                ));
            }
            // Its data file, and its two videos when the views are videos.
            let mut needed = vec![(
                files::episode_file(info.chunks_size, e.episode_index),
                "data file".to_string(),
            )];
            if spec.images == ImageStorage::Video {
                for view in [key::LEFT, key::RIGHT] {
                    needed.push((
                        files::video_file(info.chunks_size, e.episode_index, view),
                        format!("video of `{view}`"),
                    ));
                }
            }
            for (file, what) in needed {
                let file = dir.join(file);
                if !file.is_file() {
                    return Err(DatasetError::meta(
                        &file,
                        format!(
                            "episode {}'s {what} is missing: the dataset is incomplete (copy it \
                             whole, or write it again)",
                            e.episode_index
                        ),
                    ));
                }
            }
        }
        Ok(Dataset {
            dir: dir.to_path_buf(),
            spec,
            episodes,
            tasks,
            chunks_size: info.chunks_size,
            first_index,
            frames,
        })
    }

    pub fn summary(&self) -> DatasetSummary {
        DatasetSummary {
            episodes: self.episodes.len() as u64,
            frames: self.frames,
            fps: self.spec.fps,
            tasks: self.tasks.clone(),
        }
    }

    /// Reconstructed from info.json + modality.json.
    pub fn spec(&self) -> &DatasetSpec {
        &self.spec
    }

    pub fn episodes(&self) -> &[EpisodeMeta] {
        &self.episodes
    }

    /// Reads one episode; images only if `with_images` (else left_png/right_png empty).
    /// Validates: row count == length, frame_index 0..length consecutive, episode_index column
    /// == the episode, index continuing the dataset's count, widths, finite values, task_index
    /// in range (and the same in every row), subtask in range, views PNG of the spec's size.
    pub fn read_episode(
        &self,
        episode_index: u64,
        with_images: bool,
    ) -> Result<EpisodeData, DatasetError> {
        let Some(meta) = self.episodes.get(episode_index as usize) else {
            return Err(DatasetError::NoSuchEpisode {
                dir: self.dir.clone(),
                episode_index,
                episodes: self.episodes.len() as u64,
            });
        };
        let path = self
            .dir
            .join(files::episode_file(self.chunks_size, episode_index));
        let rows = meta.length as usize;
        let spec = &self.spec;
        let videos = spec.images == ImageStorage::Video;
        let mut columns = parquet_io::read_episode(
            &path,
            rows,
            spec.state_names.len(),
            spec.action_names.len(),
            with_images && !videos,
        )?;
        if with_images && videos {
            // Decoded, then handed over as PNG like an image dataset's views.
            let (w, h) = (spec.image_width_px, spec.image_height_px);
            for (view, out) in [
                (key::LEFT, &mut columns.left),
                (key::RIGHT, &mut columns.right),
            ] {
                let file = self
                    .dir
                    .join(files::video_file(self.chunks_size, episode_index, view));
                *out = video::decode(&file, w, h, rows)?
                    .iter()
                    .map(|rgb| image::encode_png_rgb8(rgb, w, h))
                    .collect::<Result<_, _>>()
                    .map_err(|reason| DatasetError::Video {
                        path: file.clone(),
                        reason,
                    })?;
            }
        }
        let bad = |row: usize, column: &str, reason: String| DatasetError::Column {
            path: path.clone(),
            row,
            column: column.to_string(),
            reason,
        };
        let task_of = |row: usize, column: &str, value: i64| -> Result<usize, DatasetError> {
            usize::try_from(value)
                .ok()
                .filter(|&i| i < self.tasks.len())
                .ok_or_else(|| {
                    bad(
                        row,
                        column,
                        format!(
                            "{value} is not a task: meta/tasks.jsonl has 0..{}",
                            self.tasks.len()
                        ),
                    )
                })
        };
        let [frame_index, episode_column, index, task_index] = &columns.ints;
        let first_index = self.first_index[episode_index as usize];
        let task = task_of(0, key::TASK_INDEX, task_index[0])?;
        for row in 0..rows {
            let expect = [
                (
                    key::FRAME_INDEX,
                    frame_index[row],
                    row as u64,
                    "frames are numbered 0.. in order",
                ),
                (
                    key::EPISODE_INDEX,
                    episode_column[row],
                    episode_index,
                    "the file's episode",
                ),
                (
                    key::INDEX,
                    index[row],
                    first_index + row as u64,
                    "the dataset's frames are numbered 0.. across episodes",
                ),
            ];
            for (column, got, want, why) in expect {
                if u64::try_from(got).ok() != Some(want) {
                    return Err(bad(row, column, format!("{got}, expected {want} ({why})")));
                }
            }
            if task_of(row, key::TASK_INDEX, task_index[row])? != task {
                return Err(bad(
                    row,
                    key::TASK_INDEX,
                    format!(
                        "{}, but the episode's first frame has {task}: one instruction per episode",
                        task_index[row]
                    ),
                ));
            }
            for (column, values, names) in [
                (key::STATE, &columns.state[row], &spec.state_names),
                (key::ACTION, &columns.action[row], &spec.action_names),
            ] {
                if let Some(d) = values.iter().position(|v| !v.is_finite()) {
                    return Err(bad(
                        row,
                        column,
                        format!("value {d} (`{}`) is {}, not finite", names[d], values[d]),
                    ));
                }
            }
            if !columns.timestamp[row].is_finite() {
                return Err(bad(
                    row,
                    key::TIMESTAMP,
                    format!("{}, not finite", columns.timestamp[row]),
                ));
            }
            if let Some(s) = columns.subtask[row] {
                task_of(row, key::SUBTASK, s)?;
            }
            if with_images {
                for (column, png) in [
                    (key::LEFT, &columns.left[row]),
                    (key::RIGHT, &columns.right[row]),
                ] {
                    image::check_png(png, spec.image_width_px, spec.image_height_px)
                        .map_err(|reason| bad(row, column, reason))?;
                }
            }
        }

        let mut left = columns.left.into_iter();
        let mut right = columns.right.into_iter();
        let frames = columns
            .state
            .into_iter()
            .zip(columns.action)
            .zip(columns.timestamp)
            .zip(columns.subtask)
            .map(|(((state, action), timestamp_s), subtask)| Frame {
                state,
                action,
                timestamp_s,
                left_png: left.next().unwrap_or_default(),
                right_png: right.next().unwrap_or_default(),
                subtask: subtask.map(|s| self.tasks[s as usize].clone()),
            })
            .collect();
        Ok(EpisodeData {
            task: self.tasks[task].clone(),
            frames,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::tests::encode;
    use crate::parquet_io::IntColumns;
    use crate::DatasetWriter;

    fn spec() -> DatasetSpec {
        DatasetSpec {
            fps: 10.0,
            robot_type: "r".into(),
            state_names: vec!["a".into(), "b".into()],
            action_names: vec!["c".into()],
            image_height_px: 2,
            image_width_px: 3,
            state_groups: vec![("s".into(), 0, 2)],
            action_groups: vec![("c".into(), 0, 1)],
            images: ImageStorage::Png,
        }
    }

    fn frames(n: usize) -> Vec<Frame> {
        (0..n)
            .map(|i| Frame {
                state: vec![i as f32, 1.0],
                action: vec![0.5],
                timestamp_s: i as f32 * 0.1,
                left_png: encode(3, 2, png::ColorType::Rgb, i as u8),
                right_png: encode(3, 2, png::ColorType::Rgb, 9),
                subtask: Some("sub".into()),
            })
            .collect()
    }

    fn ints(n: usize) -> IntColumns {
        IntColumns {
            frame_index: (0..n as i64).collect(),
            episode_index: vec![0; n],
            index: (0..n as i64).collect(),
            task_index: vec![0; n],
            subtask: vec![Some(1); n],
        }
    }

    /// A one-episode dataset whose episode file is then replaced by `frames`/`ints` written
    /// without the writer's checks; the error of reading it back.
    fn read_forged(name: &str, frames: &[Frame], ints: &IntColumns) -> String {
        let dir =
            std::env::temp_dir().join(format!("eatr-dataset-unit-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let mut writer = DatasetWriter::create(&dir, spec()).unwrap();
        writer.write_episode("task", &self::frames(3)).unwrap();
        writer.finish().unwrap();
        let path = dir.join(files::episode_file(1000, 0));
        let mut file = fs::File::create(&path).unwrap();
        parquet_io::write_episode(&mut file, frames, ints, 2, 1, true).unwrap();
        drop(file);
        let err = Dataset::open(&dir)
            .unwrap()
            .read_episode(0, true)
            .unwrap_err()
            .to_string();
        fs::remove_dir_all(&dir).unwrap();
        err
    }

    #[test]
    fn values_the_writer_would_refuse_are_named_by_file_row_and_column() {
        let mut f = frames(3);
        f[2].state[1] = f32::NAN;
        let err = read_forged("nan", &f, &ints(3));
        assert!(
            err.contains("episode_000000.parquet, row 2, column `observation.state`")
                && err.contains("value 1 (`b`) is NaN"),
            "{err}"
        );

        let mut f = frames(3);
        f[1].timestamp_s = f32::INFINITY;
        let err = read_forged("inf", &f, &ints(3));
        assert!(err.contains("row 1, column `timestamp`: inf"), "{err}");

        let mut i = ints(3);
        i.subtask[2] = Some(7);
        let err = read_forged("subtask", &frames(3), &i);
        assert!(
            err.contains("row 2, column `annotation.subtask`: 7 is not a task"),
            "{err}"
        );

        let mut i = ints(3);
        i.task_index[1] = 1;
        let err = read_forged("task", &frames(3), &i);
        assert!(
            err.contains("row 1, column `task_index`") && err.contains("one instruction"),
            "{err}"
        );

        let mut i = ints(3);
        i.task_index = vec![-1; 3];
        let err = read_forged("negative-task", &frames(3), &i);
        assert!(
            err.contains("row 0, column `task_index`: -1 is not a task"),
            "{err}"
        );

        let mut i = ints(3);
        i.frame_index = vec![0, 2, 1];
        let err = read_forged("order", &frames(3), &i);
        assert!(
            err.contains("row 1, column `frame_index`: 2, expected 1"),
            "{err}"
        );

        let mut i = ints(3);
        i.index = vec![5, 6, 7];
        let err = read_forged("index", &frames(3), &i);
        assert!(
            err.contains("row 0, column `index`: 5, expected 0"),
            "{err}"
        );

        let mut f = frames(3);
        f[0].right_png = encode(2, 3, png::ColorType::Rgb, 0);
        let err = read_forged("png", &f, &ints(3));
        assert!(
            err.contains("row 0, column `observation.images.right`") && err.contains("2x3"),
            "{err}"
        );
    }
}
