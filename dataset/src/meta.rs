//! The meta files' content: `info.json` (version, totals, features), `modality.json` (GR00T's
//! groups), `tasks.jsonl` and `episodes.jsonl`; written from what the writer knows, parsed and
//! range-checked for the reader.

use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::json::{Node, Ordered};
use crate::spec::{check_fps, check_text, key, limits, CHUNKS_SIZE, CODEBASE_VERSION};
use crate::{files, video, DatasetError, DatasetSpec, EpisodeMeta, ImageStorage};

/// What `info.json` says, checked.
#[derive(Debug, Clone)]
pub(crate) struct Info {
    pub fps: f64,
    pub robot_type: String,
    pub state_names: Vec<String>,
    pub action_names: Vec<String>,
    pub image_height_px: u32,
    pub image_width_px: u32,
    pub total_episodes: u64,
    pub total_frames: u64,
    pub total_tasks: u64,
    pub chunks_size: u64,
    pub images: ImageStorage,
}

/// `ceil(episodes / chunks_size)`: LeRobot counts the chunk directories in use.
pub(crate) fn chunks(episodes: u64, chunks_size: u64) -> u64 {
    episodes.div_ceil(chunks_size.max(1))
}

#[derive(Serialize)]
struct FeatureOut {
    dtype: &'static str,
    shape: Vec<u64>,
    names: Value,
    /// A video feature's codec, size and rate (LeRobot's `video.*` keys).
    #[serde(skip_serializing_if = "Option::is_none")]
    info: Option<Value>,
}

#[derive(Serialize)]
struct InfoOut {
    codebase_version: &'static str,
    robot_type: String,
    total_episodes: u64,
    total_frames: u64,
    total_tasks: u64,
    total_videos: u64,
    total_chunks: u64,
    chunks_size: u64,
    fps: Value,
    splits: Value,
    data_path: &'static str,
    video_path: Option<String>,
    features: Ordered<FeatureOut>,
}

/// `info.json` of a dataset of `spec` with these totals.
pub(crate) fn info_json(
    spec: &DatasetSpec,
    episodes: u64,
    frames: u64,
    tasks: u64,
) -> impl Serialize {
    let vector = |names: &[String]| FeatureOut {
        dtype: "float32",
        shape: vec![names.len() as u64],
        names: json!(names),
        info: None,
    };
    let videos = spec.images == ImageStorage::Video;
    let view = || FeatureOut {
        dtype: if videos { "video" } else { "image" },
        shape: vec![
            u64::from(spec.image_height_px),
            u64::from(spec.image_width_px),
            3,
        ],
        names: json!(["height", "width", "channel"]),
        info: videos.then(|| {
            json!({
                "video.height": spec.image_height_px,
                "video.width": spec.image_width_px,
                "video.codec": video::CODEC,
                "video.pix_fmt": video::PIX_FMT,
                "video.is_depth_map": false,
                "video.fps": spec.fps,
                "video.channels": 3,
                "has_audio": false,
            })
        }),
    };
    let one = |dtype| FeatureOut {
        dtype,
        shape: vec![1],
        names: Value::Null,
        info: None,
    };
    let mut features = vec![
        (key::STATE.to_string(), vector(&spec.state_names)),
        (key::ACTION.to_string(), vector(&spec.action_names)),
        (key::LEFT.to_string(), view()),
        (key::RIGHT.to_string(), view()),
        (key::TIMESTAMP.to_string(), one("float32")),
    ];
    for name in key::INTS {
        features.push((name.to_string(), one("int64")));
    }
    // LeRobot's fps is an integer; a whole rate is written as one.
    let fps = if spec.fps.fract() == 0.0 {
        json!(spec.fps as u64)
    } else {
        json!(spec.fps)
    };
    InfoOut {
        codebase_version: CODEBASE_VERSION,
        robot_type: spec.robot_type.clone(),
        total_episodes: episodes,
        total_frames: frames,
        total_tasks: tasks,
        total_videos: if videos { 2 * episodes } else { 0 },
        total_chunks: chunks(episodes, CHUNKS_SIZE),
        chunks_size: CHUNKS_SIZE,
        fps,
        splits: json!({"train": format!("0:{episodes}")}),
        data_path: files::DATA_PATH,
        video_path: videos.then(|| files::VIDEO_PATH.to_string()),
        features: Ordered(features),
    }
}

#[derive(Deserialize)]
struct FeatureIn {
    dtype: String,
    shape: Vec<u64>,
    #[serde(default)]
    names: Value,
}

#[derive(Deserialize)]
struct InfoIn {
    #[serde(default)]
    robot_type: Option<String>,
    total_episodes: u64,
    total_frames: u64,
    total_tasks: u64,
    #[serde(default)]
    total_videos: u64,
    total_chunks: u64,
    chunks_size: u64,
    fps: f64,
    data_path: String,
    #[serde(default)]
    video_path: Option<String>,
    features: Ordered<FeatureIn>,
}

fn json_error(path: &Path, line: Option<usize>, reason: impl std::fmt::Display) -> DatasetError {
    DatasetError::Json {
        path: path.to_path_buf(),
        line,
        reason: reason.to_string(),
    }
}

/// Parses and checks `info.json`.
pub(crate) fn parse_info(path: &Path, text: &str) -> Result<Info, DatasetError> {
    let value: Value = serde_json::from_str(text).map_err(|e| json_error(path, None, e))?;
    let bad = |reason: String| DatasetError::meta(path, reason);
    match value.get("codebase_version") {
        Some(Value::String(v)) if v == CODEBASE_VERSION => {}
        Some(v) => {
            return Err(bad(format!(
                "codebase_version is {v}, this reader reads \"{CODEBASE_VERSION}\" only (convert \
                 the dataset with LeRobot's converter, or rewrite it with eatr-dataset)"
            )))
        }
        None => {
            return Err(bad(format!(
                "no codebase_version: expected \"{CODEBASE_VERSION}\""
            )))
        }
    }
    let info: InfoIn = serde_json::from_value(value).map_err(|e| json_error(path, None, e))?;
    check_fps(info.fps).map_err(bad)?;
    if info.total_episodes > limits::MAX_EPISODES {
        return Err(bad(format!(
            "total_episodes is {}, at most {} are supported",
            info.total_episodes,
            limits::MAX_EPISODES
        )));
    }
    if info.total_frames
        > info
            .total_episodes
            .saturating_mul(limits::MAX_EPISODE_LENGTH)
    {
        return Err(bad(format!(
            "total_frames is {}, more than {} episodes of at most {} frames can hold",
            info.total_frames,
            info.total_episodes,
            limits::MAX_EPISODE_LENGTH
        )));
    }
    if info.total_tasks > limits::MAX_TASKS {
        return Err(bad(format!(
            "total_tasks is {}, at most {} are supported",
            info.total_tasks,
            limits::MAX_TASKS
        )));
    }
    if info.chunks_size == 0 || info.chunks_size > limits::MAX_CHUNKS_SIZE {
        return Err(bad(format!(
            "chunks_size is {}, expected 1..={}",
            info.chunks_size,
            limits::MAX_CHUNKS_SIZE
        )));
    }
    let want_chunks = chunks(info.total_episodes, info.chunks_size);
    if info.total_chunks != want_chunks {
        return Err(bad(format!(
            "total_chunks is {}, but {} episodes in chunks of {} take {want_chunks}",
            info.total_chunks, info.total_episodes, info.chunks_size
        )));
    }
    if info.data_path != files::DATA_PATH {
        return Err(bad(format!(
            "data_path is {:?}, this reader reads the LeRobot v2.1 layout {:?} only",
            info.data_path,
            files::DATA_PATH
        )));
    }
    let robot_type = info.robot_type.unwrap_or_default();
    if robot_type.len() > limits::MAX_TEXT_BYTES {
        return Err(bad(format!(
            "robot_type is {} bytes long, at most {}",
            robot_type.len(),
            limits::MAX_TEXT_BYTES
        )));
    }
    let feature = |name: &str, dtype: &str| -> Result<&FeatureIn, DatasetError> {
        let f = info.features.get(name).ok_or_else(|| {
            bad(format!(
                "features has no `{name}`: it is not this dataset kind"
            ))
        })?;
        if f.dtype != dtype {
            return Err(bad(format!(
                "feature `{name}` has dtype {:?}, expected {dtype:?}",
                f.dtype
            )));
        }
        Ok(f)
    };
    let vector_names = |name: &str| -> Result<Vec<String>, DatasetError> {
        let f = feature(name, "float32")?;
        let [width] = f.shape[..] else {
            return Err(bad(format!(
                "feature `{name}` has shape {:?}, expected one dimension",
                f.shape
            )));
        };
        if width == 0 || width > limits::MAX_VECTOR_WIDTH as u64 {
            return Err(bad(format!(
                "feature `{name}` has {width} dimensions, expected 1..={}",
                limits::MAX_VECTOR_WIDTH
            )));
        }
        let names: Vec<String> = serde_json::from_value(f.names.clone()).map_err(|_| {
            bad(format!(
                "feature `{name}` names are not a list of strings (one per dimension)"
            ))
        })?;
        if names.len() as u64 != width {
            return Err(bad(format!(
                "feature `{name}` has shape [{width}] but {} names",
                names.len()
            )));
        }
        Ok(names)
    };
    let state_names = vector_names(key::STATE)?;
    let action_names = vector_names(key::ACTION)?;
    // Both views images, or both videos.
    let images = match info.features.get(key::LEFT).map(|f| f.dtype.as_str()) {
        Some("video") => ImageStorage::Video,
        _ => ImageStorage::Png,
    };
    let (view_dtype, want_videos) = match images {
        ImageStorage::Png => ("image", 0),
        ImageStorage::Video => ("video", info.total_episodes.saturating_mul(2)),
    };
    if info.total_videos != want_videos {
        return Err(bad(format!(
            "total_videos is {}, but {} episodes with {view_dtype} views have {want_videos}",
            info.total_videos, info.total_episodes
        )));
    }
    if images == ImageStorage::Video && info.video_path.as_deref() != Some(files::VIDEO_PATH) {
        return Err(bad(format!(
            "video_path is {:?}, this reader reads the LeRobot v2.1 layout {:?} only",
            info.video_path,
            files::VIDEO_PATH
        )));
    }
    let mut sizes = Vec::new();
    for name in [key::LEFT, key::RIGHT] {
        let f = feature(name, view_dtype)?;
        let [h, w, 3] = f.shape[..] else {
            return Err(bad(format!(
                "feature `{name}` has shape {:?}, expected [height, width, 3]",
                f.shape
            )));
        };
        let side = 1..=u64::from(limits::MAX_IMAGE_SIDE_PX);
        if !side.contains(&h) || !side.contains(&w) {
            return Err(bad(format!(
                "feature `{name}` is {w}x{h} px, each side must be 1..={}",
                limits::MAX_IMAGE_SIDE_PX
            )));
        }
        sizes.push((h as u32, w as u32));
    }
    if sizes[0] != sizes[1] {
        return Err(bad(format!(
            "the views differ in size ({:?} and {:?} as height, width); both must be the same",
            sizes[0], sizes[1]
        )));
    }
    if images == ImageStorage::Video {
        video::check_size(sizes[0].1, sizes[0].0).map_err(bad)?;
    }
    for (name, dtype) in std::iter::once((key::TIMESTAMP, "float32"))
        .chain(key::INTS.iter().map(|&name| (name, "int64")))
    {
        let f = feature(name, dtype)?;
        if f.shape != [1] {
            return Err(bad(format!(
                "feature `{name}` has shape {:?}, expected [1]",
                f.shape
            )));
        }
    }
    Ok(Info {
        fps: info.fps,
        robot_type,
        state_names,
        action_names,
        image_height_px: sizes[0].0,
        image_width_px: sizes[0].1,
        total_episodes: info.total_episodes,
        total_frames: info.total_frames,
        total_tasks: info.total_tasks,
        chunks_size: info.chunks_size,
        images,
    })
}

#[derive(Deserialize)]
struct Range {
    start: u64,
    end: u64,
}

/// GR00T's `modality.json` for `spec`.
pub(crate) fn modality_json(spec: &DatasetSpec) -> Node {
    let groups = |groups: &[(String, usize, usize)]| {
        Node::object(groups.iter().map(|(name, start, end)| {
            (
                name.clone(),
                Node::object([
                    ("start", Node::from(json!(start))),
                    ("end", Node::from(json!(end))),
                ]),
            )
        }))
    };
    let original = |key: &str| Node::from(json!({ "original_key": key }));
    Node::object([
        ("state", groups(&spec.state_groups)),
        ("action", groups(&spec.action_groups)),
        (
            "video",
            Node::object([
                ("left", original(key::LEFT)),
                ("right", original(key::RIGHT)),
            ]),
        ),
        (
            "annotation",
            Node::object([
                ("human.task_description", original(key::TASK_INDEX)),
                ("subtask", original(key::SUBTASK)),
            ]),
        ),
    ])
}

#[derive(Deserialize)]
struct ModalityIn {
    state: Ordered<Range>,
    action: Ordered<Range>,
}

/// The (state, action) groups of `modality.json`, in file order; ranges are checked by the
/// caller against the widths (with [`DatasetSpec`]'s own check).
pub(crate) type Groups = Vec<(String, usize, usize)>;

pub(crate) fn parse_modality(path: &Path, text: &str) -> Result<(Groups, Groups), DatasetError> {
    let modality: ModalityIn = serde_json::from_str(text).map_err(|e| json_error(path, None, e))?;
    let convert = |groups: Ordered<Range>, what: &str| -> Result<Groups, DatasetError> {
        groups
            .0
            .into_iter()
            .map(|(name, r)| {
                let bound = limits::MAX_VECTOR_WIDTH as u64;
                if r.start > bound || r.end > bound {
                    return Err(DatasetError::meta(
                        path,
                        format!(
                            "{what} group `{name}` is {}..{}, beyond any vector's {bound} dimensions",
                            r.start, r.end
                        ),
                    ));
                }
                Ok((name, r.start as usize, r.end as usize))
            })
            .collect()
    };
    Ok((
        convert(modality.state, "state")?,
        convert(modality.action, "action")?,
    ))
}

#[derive(Serialize, Deserialize)]
struct TaskLine {
    task_index: u64,
    task: String,
}

#[derive(Serialize, Deserialize)]
struct EpisodeLine {
    episode_index: u64,
    tasks: Vec<String>,
    length: u64,
}

/// One JSON document per line.
pub(crate) fn jsonl<T: Serialize>(lines: impl IntoIterator<Item = T>) -> String {
    let mut out = String::new();
    for line in lines {
        // Plain data always serializes.
        out.push_str(&serde_json::to_string(&line).unwrap_or_default());
        out.push('\n');
    }
    out
}

pub(crate) fn tasks_jsonl(tasks: &[String]) -> String {
    jsonl(tasks.iter().enumerate().map(|(i, task)| TaskLine {
        task_index: i as u64,
        task: task.clone(),
    }))
}

pub(crate) fn episodes_jsonl(episodes: &[EpisodeMeta]) -> String {
    jsonl(episodes.iter().map(|e| EpisodeLine {
        episode_index: e.episode_index,
        tasks: e.tasks.clone(),
        length: e.length,
    }))
}

/// The non-blank lines of a JSON Lines file, each with its 1-based line number, at most `max`.
fn lines<'a, T: Deserialize<'a>>(
    path: &Path,
    text: &'a str,
    max: u64,
) -> Result<Vec<(usize, T)>, DatasetError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        if out.len() as u64 >= max {
            return Err(DatasetError::meta(
                path,
                format!("more than {max} entries, more than info.json's total allows"),
            ));
        }
        let parsed = serde_json::from_str(line).map_err(|e| json_error(path, Some(i + 1), e))?;
        out.push((i + 1, parsed));
    }
    Ok(out)
}

/// `tasks.jsonl` as its task strings, checked to be numbered 0.. in order; at most `max`.
pub(crate) fn parse_tasks(path: &Path, text: &str, max: u64) -> Result<Vec<String>, DatasetError> {
    lines::<TaskLine>(path, text, max)?
        .into_iter()
        .enumerate()
        .map(|(k, (line, t))| {
            let bad = |reason: String| json_error(path, Some(line), reason);
            if t.task_index != k as u64 {
                return Err(bad(format!(
                    "task_index is {}, expected {k} (tasks are numbered 0.. in order)",
                    t.task_index
                )));
            }
            check_text("the task", &t.task).map_err(bad)?;
            Ok(t.task)
        })
        .collect()
}

/// `episodes.jsonl`, checked to be numbered 0.. in order with lengths in range; at most `max`.
pub(crate) fn parse_episodes(
    path: &Path,
    text: &str,
    max: u64,
) -> Result<Vec<EpisodeMeta>, DatasetError> {
    lines::<EpisodeLine>(path, text, max)?
        .into_iter()
        .enumerate()
        .map(|(k, (line, e))| {
            let bad = |reason: String| json_error(path, Some(line), reason);
            if e.episode_index != k as u64 {
                return Err(bad(format!(
                    "episode_index is {}, expected {k} (episodes are numbered 0.. in order)",
                    e.episode_index
                )));
            }
            if e.length == 0 || e.length > limits::MAX_EPISODE_LENGTH {
                return Err(bad(format!(
                    "length is {}, expected 1..={}",
                    e.length,
                    limits::MAX_EPISODE_LENGTH
                )));
            }
            if e.tasks.is_empty() {
                return Err(bad(
                    "tasks is empty: an episode has at least its instruction".into(),
                ));
            }
            for task in &e.tasks {
                check_text("a task", task).map_err(bad)?;
            }
            Ok(EpisodeMeta {
                episode_index: e.episode_index,
                length: e.length,
                tasks: e.tasks,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> DatasetSpec {
        DatasetSpec {
            fps: 10.0,
            robot_type: "eatr".into(),
            state_names: vec!["a".into(), "b".into()],
            action_names: vec!["c".into()],
            image_height_px: 6,
            image_width_px: 8,
            state_groups: vec![("z_last".into(), 1, 2), ("a_first".into(), 0, 1)],
            action_groups: vec![("c".into(), 0, 1)],
            images: ImageStorage::Png,
        }
    }

    #[test]
    fn info_written_is_info_read() {
        let path = Path::new("meta/info.json");
        let text = serde_json::to_string(&info_json(&spec(), 3, 30, 4)).unwrap();
        assert!(text.contains(r#""fps":10,"#), "{text}");
        let info = parse_info(path, &text).unwrap();
        assert_eq!(info.fps, 10.0);
        assert_eq!(info.state_names, ["a", "b"]);
        assert_eq!((info.image_height_px, info.image_width_px), (6, 8));
        assert_eq!(
            (info.total_episodes, info.total_frames, info.total_tasks),
            (3, 30, 4)
        );
        assert_eq!(info.chunks_size, 1000);
    }

    #[test]
    fn out_of_range_numbers_in_info_are_named() {
        let path = Path::new("meta/info.json");
        let good = serde_json::to_value(info_json(&spec(), 3, 30, 4)).unwrap();
        let cases: Vec<(&str, Value, &str)> = vec![
            ("fps", json!(0), "fps is 0"),
            ("fps", json!(5000), "fps is 5000"),
            ("total_episodes", json!(u64::MAX), "total_episodes is"),
            ("total_frames", json!(1u64 << 60), "total_frames is"),
            ("total_chunks", json!(7), "total_chunks is 7"),
            ("chunks_size", json!(0), "chunks_size is 0"),
            ("total_videos", json!(2), "total_videos is 2"),
            ("data_path", json!("../../etc/{x}"), "data_path is"),
            (
                "codebase_version",
                json!("v3.0"),
                "codebase_version is \"v3.0\"",
            ),
        ];
        for (field, value, expect) in cases {
            let mut info = good.clone();
            info[field] = value;
            let err = parse_info(path, &info.to_string()).unwrap_err().to_string();
            assert!(err.contains(expect), "{field}: {err}");
        }
        let mut info = good.clone();
        info["features"]["observation.images.right"]["shape"] = json!([6, 9000, 3]);
        let err = parse_info(path, &info.to_string()).unwrap_err().to_string();
        assert!(err.contains("9000x6"), "{err}");
        let mut info = good.clone();
        info["features"]["action"]["names"] = json!(["c", "d"]);
        let err = parse_info(path, &info.to_string()).unwrap_err().to_string();
        assert!(err.contains("shape [1] but 2 names"), "{err}");
        let mut info = good;
        info["features"]["frame_index"]["dtype"] = json!("float64");
        let err = parse_info(path, &info.to_string()).unwrap_err().to_string();
        assert!(err.contains("`frame_index` has dtype \"float64\""), "{err}");
    }

    #[test]
    fn modality_keeps_the_group_order_and_jsonl_is_numbered() {
        let path = Path::new("meta/modality.json");
        let text = serde_json::to_string(&modality_json(&spec())).unwrap();
        let (state, action) = parse_modality(path, &text).unwrap();
        assert_eq!(state, spec().state_groups);
        assert_eq!(action, spec().action_groups);
        let tasks = vec!["pick".to_string(), "search".to_string()];
        let path = Path::new("meta/tasks.jsonl");
        assert_eq!(parse_tasks(path, &tasks_jsonl(&tasks), 2).unwrap(), tasks);
        assert!(parse_tasks(path, &tasks_jsonl(&tasks), 1).is_err());
        let swapped = "{\"task_index\":1,\"task\":\"a\"}\n";
        let err = parse_tasks(path, swapped, 5).unwrap_err().to_string();
        assert!(
            err.contains("line 1") && err.contains("expected 0"),
            "{err}"
        );
        let path = Path::new("meta/episodes.jsonl");
        let long = "{\"episode_index\":0,\"tasks\":[\"a\"],\"length\":1000000000}\n";
        let err = parse_episodes(path, long, 5).unwrap_err().to_string();
        assert!(err.contains("length is 1000000000"), "{err}");
    }
}
