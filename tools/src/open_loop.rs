//! `eatrctl model open-loop`: a weights file against recorded demonstrations, frame by frame.
//!
//! At every evaluated frame `t` of a LeRobot dataset the policy sees what the policy role
//! would have seen (the two views, the last K states, the episode's task as instruction) and
//! infers a chunk; the chunk's row `k` is compared with the action the demonstration sent at
//! `t + k` (past the episode's end its last action). Nothing acts on the prediction, so the
//! error is the network's fit to the demonstrations alone — set beside a closed-loop
//! episode (`eatrctl sim episode --policy model`), it tells fitting from drift.
//!
//! The baseline, computed on the same frames, holds the previous command for the whole chunk
//! (a network that learned nothing about motion does no better than that).

use std::path::Path;

use eatr_dataset::{decode_rgb8, Dataset};
use eatr_policy::net::{EatrPolicy, Image};
use eatr_policy::robot::StateHistory;
use eatr_rt_config::Config;
use serde::Serialize;

/// Rows of the chunk the report names on their own (1-based): the next command, one second
/// on, and the chunk's end.
const ROWS_SHOWN: [usize; 3] = [1, 10, 30];
/// A group moves in a demonstration chunk when one of its joints' targets travels more than
/// this within the chunk, rad: the frames where the prediction has to say where it goes.
const MOVING_RAD: f32 = 0.1;

/// Which frames to evaluate.
#[derive(Debug, Clone, Copy)]
pub struct Selection {
    /// Every `every`-th frame of each episode, from its first.
    pub every: usize,
    /// At most this many episodes, from the first.
    pub episodes: Option<usize>,
}

/// Mean absolute errors of one joint group, rad.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct GroupError {
    pub group: String,
    pub joints: usize,
    /// Over every row of every evaluated chunk.
    pub all_rows_rad: f64,
    /// At the rows of [`ROWS_SHOWN`], in order.
    pub rows_rad: Vec<f64>,
    /// Over every row of the chunks in which the demonstration moves this group.
    pub moving_rad: Option<f64>,
    /// Chunks in which the demonstration moves this group.
    pub moving_chunks: u64,
    /// The hold-the-previous-command baseline over every row.
    pub hold_all_rows_rad: f64,
    /// The baseline at the rows of [`ROWS_SHOWN`].
    pub hold_rows_rad: Vec<f64>,
    /// The baseline over the chunks in which the demonstration moves this group.
    pub hold_moving_rad: Option<f64>,
}

/// What `open-loop` prints with `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub weights: String,
    pub dataset: String,
    pub model: String,
    pub episodes: usize,
    pub frames: u64,
    pub every: usize,
    pub rows_shown: [usize; 3],
    pub groups: Vec<GroupError>,
}

/// Sums of absolute errors of one group.
#[derive(Default, Clone)]
struct Sums {
    all: f64,
    all_n: u64,
    rows: [f64; 3],
    hold_rows: [f64; 3],
    rows_n: u64,
    moving: f64,
    moving_n: u64,
    moving_chunks: u64,
    hold_all: f64,
    hold_moving: f64,
}

/// The groups the report is split by: the robot's body groups, with the grippers (joints of
/// the arms on the `hand` actuator model) on their own.
fn report_groups(config: &Config) -> Vec<(String, Vec<usize>)> {
    let mut groups: Vec<(String, Vec<usize>)> = Vec::new();
    for (j, joint) in config.robot.joints.iter().enumerate() {
        // The grippers: the arms' joints on the small `hand` actuators (the head's are too).
        let name = if joint.actuator == "hand" && joint.group == "arms" {
            "grippers".to_string()
        } else {
            joint.group.clone()
        };
        match groups.iter_mut().find(|(g, _)| *g == name) {
            Some((_, members)) => members.push(j),
            None => groups.push((name, vec![j])),
        }
    }
    groups
}

/// Adds one chunk's errors: `predicted` and `demo` are `horizon x dof` row-major, `hold` the
/// baseline's one row.
fn add_chunk(
    sums: &mut [Sums],
    groups: &[(String, Vec<usize>)],
    predicted: &[f32],
    demo: &[f32],
    hold: &[f32],
    horizon: usize,
    dof: usize,
) {
    for ((_, joints), sum) in groups.iter().zip(sums.iter_mut()) {
        let moves = joints
            .iter()
            .any(|&j| (0..horizon).any(|k| (demo[k * dof + j] - demo[j]).abs() > MOVING_RAD));
        let (mut chunk, mut chunk_hold) = (0f64, 0f64);
        for k in 0..horizon {
            for &j in joints {
                let err = f64::from((predicted[k * dof + j] - demo[k * dof + j]).abs());
                let err_hold = f64::from((hold[j] - demo[k * dof + j]).abs());
                chunk += err;
                chunk_hold += err_hold;
                if let Some(r) = ROWS_SHOWN.iter().position(|&row| row == k + 1) {
                    sum.rows[r] += err;
                    sum.hold_rows[r] += err_hold;
                }
            }
        }
        let n = (horizon * joints.len()) as u64;
        sum.all += chunk;
        sum.hold_all += chunk_hold;
        sum.all_n += n;
        sum.rows_n += joints.len() as u64;
        if moves {
            sum.moving += chunk;
            sum.hold_moving += chunk_hold;
            sum.moving_n += n;
            sum.moving_chunks += 1;
        }
    }
}

/// Runs the comparison; `progress(frames_done, frames_total)`.
pub fn open_loop(
    config: &Config,
    weights: &Path,
    dataset_dir: &Path,
    encoders_dir: &Path,
    selection: Selection,
    mut progress: impl FnMut(u64, u64),
) -> Result<Report, (u8, String)> {
    let bad = |e: String| (2u8, e);
    let mut policy = EatrPolicy::load(weights, config.policy.model.noise_seed, encoders_dir)
        .map_err(|e| bad(format!("{}: {e}", weights.display())))?;
    let dataset = Dataset::open(dataset_dir).map_err(|e| bad(e.to_string()))?;
    let net = policy.config().clone();
    let spec = dataset.spec().clone();
    let dof = config.robot.dof();
    // The dataset is of this robot (rate, state and action columns), as `train` checks it;
    // then the network must take this robot's state and act on its joints.
    let robot_spec = crate::demo::dataset_spec(config).map_err(bad)?;
    crate::train::check_layout(dataset_dir, &dataset, &robot_spec)?;
    let state_dim = config.robot.state_dim();
    if net.state_dim != state_dim || net.action_dim != dof {
        return Err(bad(format!(
            "{}: the network takes {}-D states and {}-D actions, this robot has {state_dim} and \
             {dof}",
            weights.display(),
            net.state_dim,
            net.action_dim
        )));
    }
    let episodes: Vec<_> = dataset
        .episodes()
        .iter()
        .take(selection.episodes.unwrap_or(usize::MAX))
        .cloned()
        .collect();
    let every = selection.every.max(1);
    let total: u64 = episodes
        .iter()
        .map(|e| e.length.div_ceil(every as u64))
        .sum();
    let groups = report_groups(config);
    let mut sums = vec![Sums::default(); groups.len()];
    let (horizon, (w, h)) = (
        net.horizon,
        (spec.image_width_px as usize, spec.image_height_px as usize),
    );
    let mut predicted = vec![0f32; horizon * dof];
    let mut demo = vec![0f32; horizon * dof];
    let mut frames_done = 0u64;
    for meta in &episodes {
        let episode = dataset
            .read_episode(meta.episode_index, true)
            .map_err(|e| bad(e.to_string()))?;
        policy
            .set_instruction(&episode.task)
            .map_err(|e| (1, e.to_string()))?;
        let mut history = StateHistory::new(net.history);
        let last = episode.frames.len().saturating_sub(1);
        for (t, frame) in episode.frames.iter().enumerate() {
            history.push(frame.state.clone());
            if t % every != 0 {
                continue;
            }
            let at = |view: &str| format!("episode {} frame {t} {view} view", meta.episode_index);
            let left = decode_rgb8(&frame.left_png, w as u32, h as u32)
                .map_err(|e| bad(format!("{}: {e}", at("left"))))?;
            let right = decode_rgb8(&frame.right_png, w as u32, h as u32)
                .map_err(|e| bad(format!("{}: {e}", at("right"))))?;
            let primary = Image::new(w, h, &left).ok_or_else(|| bad(at("left")))?;
            let auxiliary = Image::new(w, h, &right).ok_or_else(|| bad(at("right")))?;
            policy
                .infer(&primary, &auxiliary, history.states(), &mut predicted)
                .map_err(|e| (1, format!("{}: {e}", at("both"))))?;
            for k in 0..horizon {
                let row = &episode.frames[(t + k).min(last)].action;
                demo[k * dof..(k + 1) * dof].copy_from_slice(&row[..dof]);
            }
            let hold = &episode.frames[t.saturating_sub(1)].action[..dof];
            add_chunk(&mut sums, &groups, &predicted, &demo, hold, horizon, dof);
            frames_done += 1;
            progress(frames_done, total);
        }
    }
    if frames_done == 0 {
        return Err((
            1,
            format!("{}: no frames to evaluate", dataset_dir.display()),
        ));
    }
    let mean = |sum: f64, n: u64| if n == 0 { 0.0 } else { sum / n as f64 };
    let mut report_groups: Vec<GroupError> = groups
        .iter()
        .zip(&sums)
        .map(|((name, joints), s)| GroupError {
            group: name.clone(),
            joints: joints.len(),
            all_rows_rad: mean(s.all, s.all_n),
            rows_rad: s.rows.iter().map(|r| mean(*r, s.rows_n)).collect(),
            moving_rad: (s.moving_n > 0).then(|| mean(s.moving, s.moving_n)),
            moving_chunks: s.moving_chunks,
            hold_all_rows_rad: mean(s.hold_all, s.all_n),
            hold_rows_rad: s.hold_rows.iter().map(|r| mean(*r, s.rows_n)).collect(),
            hold_moving_rad: (s.moving_n > 0).then(|| mean(s.hold_moving, s.moving_n)),
        })
        .collect();
    // Every joint together.
    let total_n: u64 = sums.iter().map(|s| s.all_n).sum();
    let rows_n: u64 = sums.iter().map(|s| s.rows_n).sum();
    let rows_rad = (0..ROWS_SHOWN.len())
        .map(|r| mean(sums.iter().map(|s| s.rows[r]).sum(), rows_n))
        .collect();
    let hold_rows_rad = (0..ROWS_SHOWN.len())
        .map(|r| mean(sums.iter().map(|s| s.hold_rows[r]).sum(), rows_n))
        .collect();
    report_groups.push(GroupError {
        group: "all".into(),
        joints: dof,
        all_rows_rad: mean(sums.iter().map(|s| s.all).sum(), total_n),
        rows_rad,
        moving_rad: None,
        moving_chunks: 0,
        hold_all_rows_rad: mean(sums.iter().map(|s| s.hold_all).sum(), total_n),
        hold_rows_rad,
        hold_moving_rad: None,
    });
    Ok(Report {
        weights: weights.display().to_string(),
        dataset: dataset_dir.display().to_string(),
        model: policy.model_id().to_string(),
        episodes: episodes.len(),
        frames: frames_done,
        every,
        rows_shown: ROWS_SHOWN,
        groups: report_groups,
    })
}

/// The report as a table.
pub fn table(report: &Report) -> String {
    let mut out = format!(
        "open-loop: {} ({}) on {}: {} frames of {} episodes (every {}); mean |chunk - \
         demonstration|, rad; `hold` repeats the previous command\n",
        report.weights, report.model, report.dataset, report.frames, report.episodes, report.every
    );
    out += &format!(
        "{:<7} {:>6} | {:>15} {:>15} {:>15} {:>15} | {:>15} {:>6}\n",
        "",
        "",
        format!("row {}", report.rows_shown[0]),
        format!("row {}", report.rows_shown[1]),
        format!("row {}", report.rows_shown[2]),
        "all rows",
        "while moving",
        ""
    );
    out += &format!(
        "{:<7} {:>6} | {:>15} {:>15} {:>15} {:>15} | {:>15} {:>6}\n",
        "group",
        "joints",
        "net / hold",
        "net / hold",
        "net / hold",
        "net / hold",
        "net / hold",
        "chunks"
    );
    let pair = |net: f64, hold: f64| format!("{net:.4} / {hold:.4}");
    for g in &report.groups {
        let moving = match (g.moving_rad, g.hold_moving_rad) {
            (Some(net), Some(hold)) => pair(net, hold),
            _ => "-".to_string(),
        };
        out += &format!(
            "{:<7} {:>6} | {:>15} {:>15} {:>15} {:>15} | {:>15} {:>6}\n",
            g.group,
            g.joints,
            pair(g.rows_rad[0], g.hold_rows_rad[0]),
            pair(g.rows_rad[1], g.hold_rows_rad[1]),
            pair(g.rows_rad[2], g.hold_rows_rad[2]),
            pair(g.all_rows_rad, g.hold_all_rows_rad),
            moving,
            g.moving_chunks
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grippers_are_their_own_group_and_every_joint_is_in_one() {
        let config = Config::load(None).unwrap();
        let groups = report_groups(&config);
        let grippers = groups.iter().find(|(g, _)| g == "grippers").unwrap();
        assert_eq!(grippers.1.len(), 2);
        let mut all: Vec<usize> = groups.iter().flat_map(|(_, j)| j.clone()).collect();
        all.sort_unstable();
        assert_eq!(all, (0..config.robot.dof()).collect::<Vec<_>>());
    }

    #[test]
    fn errors_count_every_row_and_a_move_only_where_the_demonstration_moves() {
        // Two joints in two groups, three rows: joint 0 moves 0.5 rad, joint 1 stands.
        let groups = vec![("a".to_string(), vec![0]), ("b".to_string(), vec![1])];
        let demo = [0.0, 1.0, 0.25, 1.0, 0.5, 1.0];
        let predicted = [0.0, 1.0, 0.0, 1.0, 0.0, 1.1];
        let hold = [0.0, 1.0];
        let mut sums = vec![Sums::default(); 2];
        add_chunk(&mut sums, &groups, &predicted, &demo, &hold, 3, 2);
        let a = &sums[0];
        assert!((a.all - 0.75).abs() < 1e-6 && (a.hold_all - 0.75).abs() < 1e-6);
        assert_eq!((a.moving_chunks, a.all_n, a.rows_n), (1, 3, 1));
        let b = &sums[1];
        assert!((b.all - 0.1).abs() < 1e-6 && b.hold_all.abs() < 1e-9);
        assert_eq!(b.moving_chunks, 0);
    }
}
