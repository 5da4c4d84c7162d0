//! `eatrctl demo`: expert demonstrations of the MuJoCo task, recorded in lockstep straight
//! into a LeRobot v2.1 dataset (issue 16). Each frame is one executor tick: the policy's
//! state vector at the tick, the executor's command of the tick (what was sent) as the
//! action, both views rendered from the world at the tick, and the subtask in progress.
//!
//! By default a run follows the task as the sequencer gives it in the running system, one
//! instruction per subtask, and each subtask's stretch is written as its own episode under
//! its instruction: the paper's segmented demonstrations, what `eatrctl dataset build`
//! writes from recordings of the system. With `--instruction TEXT` a run is one episode
//! under that one instruction.
//!
//! A dataset's `fps` is `executor.rate_hz`, and a sample's action row k is the command at tick
//! t + k: that is the policy's chunk only when the policy runs at the executor's rate, so a
//! config where `policy.rate_hz` differs is refused.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::Args;
use eatr_dataset::{DatasetSpec, DatasetWriter, Frame, ImageStorage};
use eatr_recording::encode_png_rgb;
use eatr_rt_config::Config;
use eatr_sim::cli::{DemoFrame, DemoRecorder};
use eatr_sim::episode::Condition;
use eatr_sim::SimError;

#[derive(Args)]
pub struct DemoArgs {
    /// Successful expert runs to record (each is one dataset episode per subtask, or one
    /// episode with --instruction).
    #[arg(long, value_parser = eatr_tools::args::episodes)]
    episodes: usize,
    /// Seed of the first episode; each attempt takes the next seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    world: crate::sim::WorldOpts,
    /// Keep the expert's failed episodes too (by default a failure is counted and skipped:
    /// it would teach the failure).
    #[arg(long)]
    keep_failures: bool,
    /// Give up after this many attempts in all (default: 2 x --episodes + 10).
    #[arg(long, value_parser = eatr_tools::args::episodes)]
    max_attempts: Option<usize>,
    /// The `place` instruction of each run, in turn: the task file's (`task`, the default),
    /// the basket on a side (`side`: left, right), of a colour (`colour`: red, blue), or side
    /// and colour in turn (`both`) — what `sim eval --instructions` asks of a network. Not with
    /// --instruction or --place-instruction.
    #[arg(
        long,
        default_value = "task",
        value_name = "task|side|colour|both",
        conflicts_with_all = ["instruction", "place_instruction"]
    )]
    place_instructions: String,
    /// Every K-th run (the K-th, 2K-th, ...) in the occluded condition, the others in
    /// --condition: runs in which the bottle is hidden in the primary view and only the
    /// auxiliary view shows it, what recovery under occlusion asks of a network (0, the
    /// default: none).
    #[arg(long, default_value_t = 0, value_name = "K", value_parser = eatr_tools::args::every_runs)]
    occluded_every: usize,
    /// The dataset directory (must not exist, or be empty).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Store the views as mp4 videos (LeRobot `video` features, what GR00T's loader reads;
    /// encoded with ffmpeg) instead of PNG images in the Parquet files.
    #[arg(long)]
    video: bool,
}

/// The LeRobot layout of this robot: state and action names, GR00T's modality groups.
pub fn dataset_spec(config: &Config) -> Result<DatasetSpec, String> {
    let robot = &config.robot;
    if (config.executor.rate_hz - config.policy.rate_hz).abs() > 1e-9 {
        return Err(format!(
            "executor.rate_hz = {} but policy.rate_hz = {}: a dataset's frames are executor \
             ticks and a sample's actions the next ticks' commands, which is the policy's \
             chunk only when both run at one rate; set them equal",
            config.executor.rate_hz, config.policy.rate_hz
        ));
    }
    let mut state_names = vec![String::new(); robot.state_dim()];
    for joint in &robot.joints {
        state_names[joint.state_index] = joint.name.clone();
    }
    for (index, axis) in robot.pose.state_index_wxyz.iter().zip(["w", "x", "y", "z"]) {
        state_names[*index] = format!("base_quat_{axis}");
    }
    let action_names = robot.joints.iter().map(|j| j.name.clone()).collect();
    let contiguous = |name: &str, indices: &[usize]| -> Result<(String, usize, usize), String> {
        let (first, last) = match (indices.first(), indices.last()) {
            (Some(f), Some(l)) => (*f, *l),
            _ => return Err(format!("body group {name:?} has no entries")),
        };
        if last + 1 - first != indices.len() {
            return Err(format!(
                "body group {name:?} is not one contiguous slice ({indices:?}): GR00T's \
                 meta/modality.json needs each group's entries side by side"
            ));
        }
        Ok((name.to_string(), first, last + 1))
    };
    let mut state_groups = Vec::new();
    let mut action_groups = Vec::new();
    for group in robot.body_groups() {
        state_groups.push(contiguous(&group.name, &group.state_indices)?);
        let joints: Vec<usize> = robot
            .joints
            .iter()
            .enumerate()
            .filter(|(_, j)| j.group == group.name)
            .map(|(k, _)| k)
            .collect();
        if !joints.is_empty() {
            action_groups.push(contiguous(&group.name, &joints)?);
        }
    }
    Ok(DatasetSpec {
        fps: config.executor.rate_hz,
        robot_type: format!("eatr-{}dof", robot.dof()),
        state_names,
        action_names,
        image_height_px: config.camera.height_px,
        image_width_px: config.camera.width_px,
        state_groups,
        action_groups,
        images: ImageStorage::Png,
    })
}

/// The dataset frame of one recorded tick; its timestamp is set when the run is cut into
/// episodes.
fn frame(config: &Config, tick: &DemoFrame<'_>) -> Result<Frame, String> {
    let q: Vec<f32> = tick.q_rad.iter().map(|&q| q as f32).collect();
    let quat = tick.base_quat_wxyz.map(|v| v as f32);
    let mut state = vec![0f32; config.robot.state_dim()];
    eatr_policy::robot::state_vector(&config.robot, &q, quat, &mut state);
    Ok(Frame {
        state,
        action: tick.q_target_rad.iter().map(|&q| q as f32).collect(),
        timestamp_s: 0.0,
        left_png: encode_png_rgb(tick.left_rgb, tick.width_px, tick.height_px)
            .map_err(|e| e.to_string())?,
        right_png: encode_png_rgb(tick.right_rgb, tick.width_px, tick.height_px)
            .map_err(|e| e.to_string())?,
        subtask: tick.subtask.map(str::to_string),
    })
}

/// A run's frames cut into episodes, one per stretch under one instruction, each with its
/// timestamps from its first frame (rounded to the µs: the ticks lie on a ms grid).
fn episodes_of(frames: Vec<(String, f64, Frame)>) -> Vec<(String, Vec<Frame>)> {
    let mut episodes: Vec<(String, f64, Vec<Frame>)> = Vec::new();
    for (instruction, t_s, mut frame) in frames {
        match episodes.last_mut() {
            Some((current, t0_s, stretch)) if *current == instruction => {
                frame.timestamp_s = (((t_s - *t0_s) * 1e6).round() * 1e-6) as f32;
                stretch.push(frame);
            }
            _ => {
                frame.timestamp_s = 0.0;
                episodes.push((instruction, t_s, vec![frame]));
            }
        }
    }
    episodes
        .into_iter()
        .map(|(instruction, _, stretch)| (instruction, stretch))
        .collect()
}

/// The condition of attempt `attempt` (from 0): every `occluded_every`-th occluded.
fn condition_of_run(base: Condition, occluded_every: usize, attempt: usize) -> Condition {
    if occluded_every > 0 && (attempt + 1).is_multiple_of(occluded_every) {
        Condition::Occluded
    } else {
        base
    }
}

pub fn run(config: &Config, args: &DemoArgs) -> ExitCode {
    match record(config, args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, message)) => {
            eatr_tools::esay!("eatrctl demo: {message}");
            ExitCode::from(code)
        }
    }
}

fn record(config: &Config, args: &DemoArgs) -> Result<(), (u8, String)> {
    let bad = |e: String| (2u8, e);
    let mut episode = args
        .world
        .episode("expert", args.seed)
        .map_err(|e| bad(e.to_string()))?;
    let place_cycle: eatr_sim::eval::InstructionChoice = args
        .place_instructions
        .parse()
        .map_err(|e: SimError| bad(e.to_string()))?;
    let base_condition = episode.condition;
    let mut spec = dataset_spec(config).map_err(bad)?;
    if args.video {
        spec.images = ImageStorage::Video;
    }
    eatr_sim::cli::check_episode(config, &episode).map_err(|e| bad(e.to_string()))?;
    if episode.instruction.is_none() {
        eatr_sim::Instructions::of_task(config).map_err(|e| bad(e.to_string()))?;
    }
    let mut writer = DatasetWriter::create(&args.out, spec).map_err(|e| bad(e.to_string()))?;
    let sim_failed = |e: SimError| match e {
        SimError::BadInput { .. } | SimError::Config { .. } => (2u8, e.to_string()),
        _ => (1u8, e.to_string()),
    };
    let mut recorder = DemoRecorder::new(config).map_err(sim_failed)?;
    let max_attempts = args.max_attempts.unwrap_or(2 * args.episodes + 10);
    let progress = indicatif::ProgressBar::new(args.episodes as u64);
    progress.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} demo [{elapsed_precise}] {bar:30} {pos}/{len} runs, {msg} (ETA {eta})",
        )
        .expect("a valid template"),
    );
    let wall = Instant::now();
    let (mut kept, mut failed, mut attempts, mut frames_total) = (0usize, 0usize, 0usize, 0u64);
    let mut occluded_kept = 0usize;
    while kept < args.episodes {
        if attempts >= max_attempts {
            progress.abandon();
            return Err((
                1,
                format!(
                    "only {kept} of {} episodes succeeded in {attempts} attempts (seeds {}..{}): \
                     the dataset in {} is incomplete (no meta files); try other seeds or \
                     --keep-failures",
                    args.episodes,
                    args.seed,
                    episode.seed,
                    args.out.display()
                ),
            ));
        }
        if let Some(text) = place_cycle.place_instruction(attempts) {
            episode.place_instruction = Some(text.to_string());
        }
        episode.condition = condition_of_run(base_condition, args.occluded_every, attempts);
        let mut frames = Vec::new();
        let mut frame_error = None;
        let result = recorder.record(config, &episode, |tick| match frame(config, tick) {
            Ok(f) => {
                frames.push((tick.instruction.to_string(), tick.t_s, f));
                Ok(())
            }
            Err(e) => {
                frame_error = Some(e.clone());
                Err(SimError::State(e))
            }
        });
        if let Some(e) = frame_error {
            return Err((1, format!("seed {}: {e}", episode.seed)));
        }
        let result = result.map_err(sim_failed)?;
        attempts += 1;
        let success = result["success"].as_bool().unwrap_or(false);
        if success || args.keep_failures {
            frames_total += frames.len() as u64;
            for (instruction, stretch) in episodes_of(frames) {
                writer
                    .write_episode(&instruction, &stretch)
                    .map_err(|e| (1, e.to_string()))?;
            }
            kept += 1;
            occluded_kept += usize::from(episode.condition == Condition::Occluded);
            progress.inc(1);
        } else {
            failed += 1;
        }
        progress.set_message(format!(
            "{frames_total} frames, {failed} expert failures skipped"
        ));
        episode.seed += 1;
    }
    progress.finish_and_clear();
    let summary = writer.finish().map_err(|e| (1, e.to_string()))?;
    eatr_tools::say!(
        "{}: {} episodes of {kept} runs ({occluded_kept} occluded), {} frames at {} fps ({} expert failures skipped, seeds {}..{}), {:.1} s",
        args.out.display(),
        summary.episodes,
        summary.frames,
        summary.fps,
        failed,
        args.seed,
        episode.seed,
        wall.elapsed().as_secs_f64()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kth_run_is_occluded() {
        let conditions: Vec<Condition> = (0..6)
            .map(|a| condition_of_run(Condition::Clean, 3, a))
            .collect();
        assert_eq!(
            conditions,
            [
                Condition::Clean,
                Condition::Clean,
                Condition::Occluded,
                Condition::Clean,
                Condition::Clean,
                Condition::Occluded
            ]
        );
        assert!(
            (0..10).all(|a| condition_of_run(Condition::HeadMotion, 0, a) == Condition::HeadMotion)
        );
    }
}
