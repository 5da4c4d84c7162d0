//! What a dataset holds: its spec (rate, names, image size, GR00T groups), frames, episodes,
//! and the limits every number read from a file is checked against.

use std::collections::HashSet;

/// The shape of a dataset: rate, robot, the names of every state and action dimension, the
/// size of both camera views and the GR00T modality groups.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    /// Frames per second, in (0, 1000].
    pub fps: f64,
    pub robot_type: String,
    /// One name per `observation.state` dimension.
    pub state_names: Vec<String>,
    /// One name per `action` dimension.
    pub action_names: Vec<String>,
    pub image_height_px: u32,
    pub image_width_px: u32,
    /// GR00T modality groups: (name, start, end) into the state and the action vectors.
    pub state_groups: Vec<(String, usize, usize)>,
    pub action_groups: Vec<(String, usize, usize)>,
    /// How the two views are stored.
    pub images: ImageStorage,
}

/// Where a dataset keeps its two views.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ImageStorage {
    /// PNG in each frame's Parquet row (LeRobot `image` features).
    #[default]
    Png,
    /// One H.264 mp4 per view and episode under `videos/` (LeRobot `video` features, what
    /// GR00T's loader reads; [`crate::video`]). Read back, each frame is handed over as PNG
    /// like an image dataset's, so every reader takes both kinds.
    Video,
}

/// One time step of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub state: Vec<f32>,
    pub action: Vec<f32>,
    pub timestamp_s: f32,
    /// PNG bytes of the two views (RGB8, image_width_px x image_height_px); of a video
    /// dataset, its decoded frame as PNG.
    pub left_png: Vec<u8>,
    pub right_png: Vec<u8>,
    /// The subtask this frame belongs to, by name (e.g. "search"), or None.
    pub subtask: Option<String>,
}

/// One line of `meta/episodes.jsonl`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    pub episode_index: u64,
    pub length: u64,
    /// The episode's instruction first, then the subtask names its frames use.
    pub tasks: Vec<String>,
}

/// One episode read back.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeData {
    /// The instruction: the `meta/tasks.jsonl` entry of the episode's `task_index`.
    pub task: String,
    pub frames: Vec<Frame>,
}

/// What a finished (or opened) dataset holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DatasetSummary {
    pub episodes: u64,
    pub frames: u64,
    pub fps: f64,
    /// `meta/tasks.jsonl` in order: instructions and subtask names.
    pub tasks: Vec<String>,
}

/// Bounds on every number a dataset may hold; a file outside them is refused before anything
/// is allocated for it.
pub mod limits {
    /// Frames per second: (0, MAX_FPS].
    pub const MAX_FPS: f64 = 1000.0;
    /// Dimensions of `observation.state` and of `action`.
    pub const MAX_VECTOR_WIDTH: usize = 4096;
    /// Height and width of a view.
    pub const MAX_IMAGE_SIDE_PX: u32 = 4096;
    /// Frames in one episode.
    pub const MAX_EPISODE_LENGTH: u64 = 100_000_000;
    /// Episodes in a dataset.
    pub const MAX_EPISODES: u64 = 10_000_000;
    /// Entries of `meta/tasks.jsonl`.
    pub const MAX_TASKS: u64 = 1_000_000;
    /// Bytes of one task string (an instruction or a subtask name), and of one name.
    pub const MAX_TEXT_BYTES: usize = 65_536;
    /// Bytes of one meta file.
    pub const MAX_META_FILE_BYTES: u64 = 1 << 30;
    /// Episodes per chunk directory (`chunks_size`).
    pub const MAX_CHUNKS_SIZE: u64 = 1_000_000;
}

/// Column and feature keys, as LeRobot and GR00T name them.
pub(crate) mod key {
    pub const STATE: &str = "observation.state";
    pub const ACTION: &str = "action";
    pub const LEFT: &str = "observation.images.left";
    pub const RIGHT: &str = "observation.images.right";
    pub const TIMESTAMP: &str = "timestamp";
    pub const FRAME_INDEX: &str = "frame_index";
    pub const EPISODE_INDEX: &str = "episode_index";
    pub const INDEX: &str = "index";
    pub const TASK_INDEX: &str = "task_index";
    pub const SUBTASK: &str = "annotation.subtask";
    /// The int64 columns, in file order.
    pub const INTS: [&str; 5] = [FRAME_INDEX, EPISODE_INDEX, INDEX, TASK_INDEX, SUBTASK];
}

/// The version this crate writes and reads.
pub const CODEBASE_VERSION: &str = "v2.1";
/// Episodes per `data/chunk-NNN` directory.
pub const CHUNKS_SIZE: u64 = 1000;

/// `Err(reason)` unless fps is in (0, MAX_FPS].
pub(crate) fn check_fps(fps: f64) -> Result<(), String> {
    if fps.is_finite() && fps > 0.0 && fps <= limits::MAX_FPS {
        Ok(())
    } else {
        Err(format!(
            "fps is {fps}, expected a finite rate in (0, {}]",
            limits::MAX_FPS
        ))
    }
}

/// `Err(reason)` unless `text` is a usable task string or name.
pub(crate) fn check_text(what: &str, text: &str) -> Result<(), String> {
    if text.is_empty() {
        return Err(format!("{what} is empty"));
    }
    if text.len() > limits::MAX_TEXT_BYTES {
        return Err(format!(
            "{what} is {} bytes long, at most {} are allowed",
            text.len(),
            limits::MAX_TEXT_BYTES
        ));
    }
    Ok(())
}

impl DatasetSpec {
    /// `Err(reason)` naming the first thing wrong with the spec.
    pub(crate) fn check(&self) -> Result<(), String> {
        check_fps(self.fps)?;
        if self.robot_type.len() > limits::MAX_TEXT_BYTES {
            return Err(format!(
                "robot_type is {} bytes long, at most {} are allowed",
                self.robot_type.len(),
                limits::MAX_TEXT_BYTES
            ));
        }
        check_names("state_names", &self.state_names)?;
        check_names("action_names", &self.action_names)?;
        for (what, side) in [
            ("image_height_px", self.image_height_px),
            ("image_width_px", self.image_width_px),
        ] {
            if side == 0 || side > limits::MAX_IMAGE_SIDE_PX {
                return Err(format!(
                    "{what} is {side}, expected 1..={}",
                    limits::MAX_IMAGE_SIDE_PX
                ));
            }
        }
        if self.images == ImageStorage::Video {
            crate::video::check_size(self.image_width_px, self.image_height_px)?;
        }
        check_groups("state_groups", &self.state_groups, self.state_names.len())?;
        check_groups(
            "action_groups",
            &self.action_groups,
            self.action_names.len(),
        )?;
        Ok(())
    }
}

fn check_names(what: &str, names: &[String]) -> Result<(), String> {
    if names.is_empty() {
        return Err(format!("{what} is empty: name every dimension"));
    }
    if names.len() > limits::MAX_VECTOR_WIDTH {
        return Err(format!(
            "{what} has {} names, at most {} dimensions are allowed",
            names.len(),
            limits::MAX_VECTOR_WIDTH
        ));
    }
    let mut seen = HashSet::new();
    for (i, name) in names.iter().enumerate() {
        check_text(&format!("{what}[{i}]"), name)?;
        if !seen.insert(name.as_str()) {
            return Err(format!("{what}[{i}] `{name}` is named twice"));
        }
    }
    Ok(())
}

fn check_groups(what: &str, groups: &[(String, usize, usize)], width: usize) -> Result<(), String> {
    if groups.is_empty() {
        return Err(format!(
            "{what} is empty: GR00T needs at least one modality group, e.g. (\"body\", 0, {width})"
        ));
    }
    let mut seen = HashSet::new();
    for (name, start, end) in groups {
        check_text(&format!("{what} name"), name)?;
        if !seen.insert(name.as_str()) {
            return Err(format!("{what} has `{name}` twice"));
        }
        if start >= end || *end > width {
            return Err(format!(
                "{what} `{name}` is {start}..{end}, expected start < end <= {width} (the number of names)"
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> DatasetSpec {
        DatasetSpec {
            fps: 10.0,
            robot_type: "r".into(),
            state_names: vec!["a".into(), "b".into()],
            action_names: vec!["a".into()],
            image_height_px: 6,
            image_width_px: 8,
            state_groups: vec![("s".into(), 0, 2)],
            action_groups: vec![("a".into(), 0, 1)],
            images: ImageStorage::Png,
        }
    }

    #[test]
    fn a_good_spec_passes_and_each_fault_is_named() {
        assert_eq!(spec().check(), Ok(()));
        type Break = Box<dyn Fn(&mut DatasetSpec)>;
        let cases: Vec<(Break, &str)> = vec![
            (Box::new(|s| s.fps = 0.0), "fps is 0"),
            (Box::new(|s| s.fps = f64::NAN), "fps is NaN"),
            (Box::new(|s| s.fps = 1000.5), "fps is 1000.5"),
            (Box::new(|s| s.state_names.clear()), "state_names is empty"),
            (
                Box::new(|s| s.action_names[0].clear()),
                "action_names[0] is empty",
            ),
            (Box::new(|s| s.state_names[1] = "a".into()), "named twice"),
            (Box::new(|s| s.image_width_px = 0), "image_width_px is 0"),
            (
                Box::new(|s| s.image_height_px = 5000),
                "image_height_px is 5000",
            ),
            (Box::new(|s| s.state_groups[0].2 = 3), "`s` is 0..3"),
            (Box::new(|s| s.action_groups[0].1 = 1), "`a` is 1..1"),
            (
                Box::new(|s| s.action_groups.clear()),
                "action_groups is empty",
            ),
        ];
        for (break_it, expect) in cases {
            let mut s = spec();
            break_it(&mut s);
            let err = s.check().unwrap_err();
            assert!(err.contains(expect), "{err:?} lacks {expect:?}");
        }
    }
}
