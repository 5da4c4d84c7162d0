//! `eatrctl dataset build --from RUN.mcap... --out DIR`: recordings of the running system
//! (`eatrctl record`, whatever drove the robot: the expert in simulation, teleoperation, a
//! policy) into a LeRobot v2.1 dataset, segmented by the task sequencer's `task/state`.
//!
//! A frame is one executor tick (its first sub-step's `executor/command`): the state is the
//! newest `proprio/state` at the tick, the action the command's targets (what was sent), the
//! views the newest stereo pair. An episode is one subtask of a task run under one
//! instruction, from the tick its instruction was accepted to the sequencer's switch to the
//! next subtask (or the end of the task): the paper's segmented demonstrations. A stretch
//! that is not a whole demonstration becomes no episode and is counted by why: it began
//! before the recording, the recording ended in it, the task restarted or an operator
//! overrode it, the executor left RUNNING/DRAINING (hold, safe, e-stop), ticks are missing,
//! or the state or the views went stale.
//!
//! The segmentation is [`Segmenter`], pure over the recording's messages; [`run`] streams
//! each file through it into the dataset writer, one episode in memory at a time.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use eatr_dataset::{DatasetWriter, Frame};
use eatr_recording::messages::{Command, CompressedImage, Proprio, StereoFrameInfo, Task};
use eatr_recording::{channel, Message, ReadError, Reader};
use eatr_rt_config::{Config, RobotConfig};

/// How fresh a frame's inputs must be, and how long an episode may grow.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// The newest state may be this old at a tick, ns.
    pub max_state_age_ns: u64,
    /// The newest stereo pair may be this old at a tick, ns.
    pub max_view_age_ns: u64,
    /// Frames an episode may have.
    pub max_frames: usize,
}

impl Limits {
    /// For a robot whose executor ticks every `tick_ns`: the state within two ticks, the
    /// views within three (the camera is thinned to the policy rate), an episode at most
    /// ten minutes long.
    pub fn for_tick(tick_ns: u64) -> Self {
        Limits {
            max_state_age_ns: 2 * tick_ns,
            max_view_age_ns: 3 * tick_ns,
            max_frames: (600_000_000_000 / tick_ns.max(1)) as usize,
        }
    }

    /// These limits with the ages given in `options` replacing the defaults.
    pub fn with_options(self, options: BuildOptions) -> Self {
        let ns = |ms: f64| (ms * 1e6).round() as u64;
        Limits {
            max_view_age_ns: options.max_view_age_ms.map_or(self.max_view_age_ns, ns),
            max_state_age_ns: options.max_state_age_ms.map_or(self.max_state_age_ns, ns),
            ..self
        }
    }
}

/// Freshness limits given on the command line, ms (`None` keeps [`Limits::for_tick`]'s),
/// and whether the views go into videos.
#[derive(Debug, Clone, Copy, Default)]
pub struct BuildOptions {
    pub max_view_age_ms: Option<f64>,
    pub max_state_age_ms: Option<f64>,
    pub video: bool,
}

/// Why a stretch of a recording became no episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Dropped {
    /// The subtask was under way when the recording began.
    BeganBefore,
    /// The recording ended before the subtask did.
    Unfinished,
    /// The task was restarted during the subtask.
    Restarted,
    /// An operator's instruction overrode the subtask's.
    Overridden,
    /// The executor left RUNNING/DRAINING (hold, safe, e-stop, starting) during it.
    Interrupted,
    /// Executor ticks are missing from the recording.
    Gap,
    /// No fresh proprioception at a tick.
    StaleState,
    /// No fresh stereo pair at a tick.
    StaleViews,
    /// Longer than [`Limits::max_frames`].
    TooLong,
}

impl Dropped {
    pub fn as_str(self) -> &'static str {
        match self {
            Dropped::BeganBefore => "began before the recording",
            Dropped::Unfinished => "unfinished at the end of the recording",
            Dropped::Restarted => "task restarted",
            Dropped::Overridden => "overridden by an operator's instruction",
            Dropped::Interrupted => "executor left RUNNING",
            Dropped::Gap => "executor ticks missing",
            Dropped::StaleState => "stale proprioception",
            Dropped::StaleViews => "stale views",
            Dropped::TooLong => "too long",
        }
    }
}

/// One subtask of a task run: a LeRobot episode.
#[derive(Debug, Clone)]
pub struct Segment {
    /// The instruction in force: the episode's task.
    pub instruction: String,
    pub subtask: String,
    pub frames: Vec<Frame>,
}

/// Which stretch a tick belongs to: the sequencer's switch count and subtask, and the
/// instruction in force.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Key {
    switches: u64,
    subtask: u32,
    instruction: String,
}

struct Open {
    key: Key,
    subtask_name: String,
    start_ns: u64,
    last_tick: u64,
    frames: Vec<Frame>,
}

/// A stereo pair being assembled: the recorder writes its info, then the left, then the
/// right view.
#[derive(Default)]
struct PendingPair {
    info: Option<StereoFrameInfo>,
    left: Option<Vec<u8>>,
}

/// The segmentation of one recording, message by message.
pub struct Segmenter {
    robot: RobotConfig,
    limits: Limits,
    /// The stamp of the recording's first executor command: a subtask accepted before it
    /// began before the recording.
    first_ns: Option<u64>,
    /// The newest state vector and its stamp.
    state: Option<(u64, Vec<f32>)>,
    pair: PendingPair,
    /// The newest complete stereo pair (PNG) and its stamp.
    views: Option<(u64, Vec<u8>, Vec<u8>)>,
    task: Option<Task>,
    /// The newest instruction and its stamp.
    instruction: Option<(u64, String)>,
    open: Option<Open>,
    /// The stretch that was dropped: no episode opens again until the key changes.
    spoiled: Option<Key>,
    /// Stretches dropped, by why.
    pub dropped: BTreeMap<Dropped, u64>,
    /// Views that came without their info or partner (not used).
    pub unpaired_views: u64,
    /// Views whose base64 or size is wrong (not used).
    pub bad_views: u64,
}

impl Segmenter {
    pub fn new(robot: &RobotConfig, limits: Limits) -> Self {
        Segmenter {
            robot: robot.clone(),
            limits,
            first_ns: None,
            state: None,
            pair: PendingPair::default(),
            views: None,
            task: None,
            instruction: None,
            open: None,
            spoiled: None,
            dropped: BTreeMap::new(),
            unpaired_views: 0,
            bad_views: 0,
        }
    }

    /// Takes the next message of the recording (file order); a finished episode goes to
    /// `emit`, whose error ends the build.
    pub fn on_message(
        &mut self,
        message: Message,
        emit: &mut impl FnMut(Segment) -> Result<(), String>,
    ) -> Result<(), String> {
        // The executor's commands are periodic: the first one recorded is when the recording
        // began (an instruction or task state may be one the recorder was handed as it
        // started, published long before).
        if let (Message::Command(c), None) = (&message, self.first_ns) {
            self.first_ns = Some(c.t_ns);
        }
        match message {
            Message::Proprio(p) => self.on_proprio(&p),
            Message::CameraInfo(info) => {
                if self.pair.info.is_some() {
                    self.unpaired_views += 1;
                }
                self.pair = PendingPair {
                    info: Some(info),
                    left: None,
                };
            }
            Message::CameraLeft(image) => match (&self.pair.info, &self.pair.left) {
                (Some(_), None) => match image.bytes() {
                    Ok(png) => self.pair.left = Some(png),
                    Err(_) => {
                        self.bad_views += 1;
                        self.pair = PendingPair::default();
                    }
                },
                _ => {
                    self.unpaired_views += 1;
                    self.pair = PendingPair::default();
                }
            },
            Message::CameraRight(image) => self.on_right(&image),
            Message::Instruction(i) => self.instruction = Some((i.t_ns, i.text)),
            Message::Task(task) => {
                self.task = Some(task);
                self.check_open(emit)?;
            }
            Message::Command(c) if c.sub_tick == 0 => self.on_tick(&c, emit)?,
            _ => {}
        }
        Ok(())
    }

    /// The end of the recording: an episode still open is unfinished.
    pub fn finish(&mut self) {
        if self.open.take().is_some() {
            *self.dropped.entry(Dropped::Unfinished).or_default() += 1;
        }
    }

    fn on_proprio(&mut self, p: &Proprio) {
        let dof = self.robot.dof();
        if p.q_rad.len() < dof {
            return;
        }
        let mut state = vec![0f32; self.robot.state_dim()];
        eatr_policy::robot::state_vector(
            &self.robot,
            &p.q_rad[..dof],
            p.base_quat_wxyz,
            &mut state,
        );
        self.state = Some((p.t_ns, state));
    }

    fn on_right(&mut self, image: &CompressedImage) {
        let pair = std::mem::take(&mut self.pair);
        let (Some(info), Some(left)) = (pair.info, pair.left) else {
            self.unpaired_views += 1;
            return;
        };
        match image.bytes() {
            Ok(right) => self.views = Some((info.t_ns, left, right)),
            Err(_) => self.bad_views += 1,
        }
    }

    /// The key of a tick now, if the task is running a subtask under a known instruction.
    /// An instruction newer than the subtask's acceptance belongs to a switch whose task
    /// state has not reached the file yet (or to an operator's override, which the task state
    /// then shows): its ticks belong to no stretch.
    fn key(&self) -> Option<Key> {
        let task = self.task.as_ref()?;
        (task.phase == "running").then_some(())?;
        let (stamp, text) = self.instruction.as_ref()?;
        (*stamp <= task.subtask_started_ns).then_some(())?;
        Some(Key {
            switches: task.switches,
            subtask: task.subtask,
            instruction: text.clone(),
        })
    }

    fn drop_open(&mut self, why: Dropped) {
        if let Some(open) = self.open.take() {
            *self.dropped.entry(why).or_default() += 1;
            self.spoiled = Some(open.key);
        }
    }

    /// Whether the sequencer has moved on from the open episode, and how.
    fn check_open(
        &mut self,
        emit: &mut impl FnMut(Segment) -> Result<(), String>,
    ) -> Result<(), String> {
        let (Some(open), Some(task)) = (&self.open, &self.task) else {
            return Ok(());
        };
        if task.switches == open.key.switches {
            if task.phase == "overridden" {
                self.drop_open(Dropped::Overridden);
            }
            return Ok(());
        }
        // A switch: to the next subtask (done or skipped) or the end completes the
        // episode; anything else is a restart.
        let next = task.subtask == open.key.subtask + 1 || task.phase == "finished";
        if task.switches == open.key.switches + 1 && next {
            let open = self.open.take().expect("checked above");
            return emit(Segment {
                instruction: open.key.instruction,
                subtask: open.subtask_name,
                frames: open.frames,
            });
        }
        self.drop_open(Dropped::Restarted);
        Ok(())
    }

    fn on_tick(
        &mut self,
        command: &Command,
        emit: &mut impl FnMut(Segment) -> Result<(), String>,
    ) -> Result<(), String> {
        self.check_open(emit)?;
        let key = self.key();
        if let (Some(open), Some(key)) = (&self.open, &key) {
            if open.key != *key {
                // A new instruction before the sequencer's switch reached the file: the tick
                // belongs to neither stretch (an operator's override shows as `overridden`).
                return Ok(());
            }
        }
        let Some(key) = key else {
            return Ok(());
        };
        if self.spoiled.as_ref() == Some(&key) {
            return Ok(());
        }
        let following = command.mode == "running" || command.mode == "draining";
        if !following {
            if self.open.is_some() {
                self.drop_open(Dropped::Interrupted);
            }
            return Ok(());
        }
        let t_ns = command.t_ns;
        // Within `max_age` of the tick, either side (the recorder's file order is arrival
        // order, not stamp order).
        let fresh = |stamp: u64, max_age: u64| stamp.abs_diff(t_ns) <= max_age;
        let state = match &self.state {
            Some((stamp, state)) if fresh(*stamp, self.limits.max_state_age_ns) => state.clone(),
            _ => return self.spoil(key, Dropped::StaleState),
        };
        let (left_png, right_png) = match &self.views {
            Some((stamp, left, right)) if fresh(*stamp, self.limits.max_view_age_ns) => {
                (left.clone(), right.clone())
            }
            _ => return self.spoil(key, Dropped::StaleViews),
        };
        if self.open.is_none() {
            let started_ns = self.task.as_ref().map_or(0, |t| t.subtask_started_ns);
            if started_ns < self.first_ns.unwrap_or(0) {
                return self.spoil(key, Dropped::BeganBefore);
            }
            let subtask_name = self
                .task
                .as_ref()
                .map_or_else(String::new, |t| t.subtask_name.clone());
            self.open = Some(Open {
                key: key.clone(),
                subtask_name,
                start_ns: t_ns,
                last_tick: command.tick.wrapping_sub(1),
                frames: Vec::new(),
            });
        }
        let open = self.open.as_mut().expect("opened above");
        if command.tick != open.last_tick.wrapping_add(1) {
            return self.spoil(key, Dropped::Gap);
        }
        if open.frames.len() >= self.limits.max_frames {
            return self.spoil(key, Dropped::TooLong);
        }
        if command.q_target_rad.len() != self.robot.dof() {
            return Err(format!(
                "executor tick {}: a command of {} joints, the robot has {}",
                command.tick,
                command.q_target_rad.len(),
                self.robot.dof()
            ));
        }
        open.last_tick = command.tick;
        open.frames.push(Frame {
            state,
            action: command.q_target_rad.clone(),
            timestamp_s: (t_ns.saturating_sub(open.start_ns)) as f32 * 1e-9,
            left_png,
            right_png,
            subtask: Some(open.subtask_name.clone()),
        });
        Ok(())
    }

    /// Drops the stretch of `key` (open or not) for `why`.
    fn spoil(&mut self, key: Key, why: Dropped) -> Result<(), String> {
        if self.open.is_some() {
            self.drop_open(why);
        } else {
            *self.dropped.entry(why).or_default() += 1;
            self.spoiled = Some(key);
        }
        Ok(())
    }
}

/// The channels a build reads.
const TOPICS: [&str; 7] = [
    channel::PROPRIO,
    channel::CAMERA_INFO,
    channel::CAMERA_LEFT,
    channel::CAMERA_RIGHT,
    channel::INSTRUCTION,
    channel::TASK,
    channel::COMMAND,
];

/// `eatrctl dataset build`.
pub fn run(
    config: &Config,
    from: &[PathBuf],
    out: &std::path::Path,
    options: BuildOptions,
) -> ExitCode {
    match build(config, from, out, options) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, message)) => {
            eatr_tools::esay!("eatrctl dataset build: {message}");
            ExitCode::from(code)
        }
    }
}

fn build(
    config: &Config,
    from: &[PathBuf],
    out: &std::path::Path,
    options: BuildOptions,
) -> Result<(), (u8, String)> {
    let bad = |e: String| (2u8, e);
    let mut spec = crate::demo::dataset_spec(config).map_err(bad)?;
    if options.video {
        spec.images = eatr_dataset::ImageStorage::Video;
    }
    let names = config.robot.joint_names();
    // Every file is opened and checked before anything is written, then read again in
    // turn: one recording in memory at a time (a reader holds its whole file).
    for path in from {
        let reader = Reader::open(path).map_err(|e| bad(e.to_string()))?;
        if reader.joint_names() != names.as_slice() {
            return Err(bad(format!(
                "{}: recorded joints {:?} are not the config's robot ({} joints from {:?}): \
                 build with the config of the robot that was recorded",
                path.display(),
                reader.joint_names().first(),
                names.len(),
                names.first()
            )));
        }
        if let Some(cut) = reader.truncation() {
            eatr_tools::esay!(
                "eatrctl dataset build: {}: cut short after {} messages ({}); using what is there \
                 (`eatrctl record --recover` rewrites it whole)",
                path.display(),
                cut.messages,
                cut.reason
            );
        }
    }
    let mut writer = DatasetWriter::create(out, spec).map_err(|e| bad(e.to_string()))?;
    let tick_ns = (1e9 / config.executor.rate_hz).round() as u64;
    let (w, h) = (config.camera.width_px, config.camera.height_px);
    let mut frames_total = 0u64;
    let mut dropped: BTreeMap<Dropped, u64> = BTreeMap::new();
    let mut episodes = 0u64;
    let mut per_subtask: BTreeMap<String, u64> = BTreeMap::new();
    for recording in from {
        let reader = Reader::open(recording).map_err(|e| bad(e.to_string()))?;
        let path = recording.display().to_string();
        let mut segmenter = Segmenter::new(
            &config.robot,
            Limits::for_tick(tick_ns).with_options(options),
        );
        // What stopped the pass, with its exit code (the reader's own errors are bad input).
        let mut failure: Option<(u8, String)> = None;
        let mut write_failed = false;
        let mut emit = |segment: Segment| -> Result<(), String> {
            frames_total += segment.frames.len() as u64;
            episodes += 1;
            *per_subtask.entry(segment.subtask.clone()).or_default() += 1;
            writer
                .write_episode(&segment.instruction, &segment.frames)
                .map(|_| ())
                .map_err(|e| {
                    write_failed = true;
                    e.to_string()
                })
        };
        let stop = || ReadError::Mcap {
            path: reader.path().to_path_buf(),
            message: "stopped".into(),
        };
        let result = reader.visit(&TOPICS, |recorded| {
            if let Message::CameraInfo(info) = &recorded.message {
                if (info.width_px, info.height_px) != (w, h) {
                    failure = Some((
                        2,
                        format!(
                            "{path}: views of {}x{} px, the config's camera is {w}x{h}",
                            info.width_px, info.height_px
                        ),
                    ));
                    return Err(stop());
                }
            }
            segmenter
                .on_message(recorded.message, &mut emit)
                .map_err(|message| {
                    failure = Some((2, format!("{path}: {message}")));
                    stop()
                })
        });
        if let Some((code, message)) = failure {
            return Err((if write_failed { 1 } else { code }, message));
        }
        result.map_err(|e| bad(e.to_string()))?;
        segmenter.finish();
        for (why, n) in &segmenter.dropped {
            *dropped.entry(*why).or_default() += n;
        }
        if segmenter.unpaired_views + segmenter.bad_views > 0 {
            eatr_tools::esay!(
                "eatrctl dataset build: {path}: {} unpaired and {} unreadable views left out",
                segmenter.unpaired_views,
                segmenter.bad_views
            );
        }
    }
    let dropped_text: Vec<String> = dropped
        .iter()
        .map(|(why, n)| format!("{n} {}", why.as_str()))
        .collect();
    let dropped_text = if dropped_text.is_empty() {
        "none".to_string()
    } else {
        dropped_text.join(", ")
    };
    if episodes == 0 {
        return Err((
            1,
            format!(
                "no whole subtask in the recordings (stretches left out: {dropped_text}): {} \
                 has no meta files; record from before a subtask starts until after it ends",
                out.display()
            ),
        ));
    }
    let summary = writer.finish().map_err(|e| (1, e.to_string()))?;
    let per_subtask: Vec<String> = per_subtask
        .iter()
        .map(|(name, n)| format!("{name} {n}"))
        .collect();
    eatr_tools::say!(
        "{}: {} episodes ({}), {} frames at {} fps from {} recording(s); stretches left out: {}",
        out.display(),
        summary.episodes,
        per_subtask.join(", "),
        frames_total,
        summary.fps,
        from.len(),
        dropped_text
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use eatr_recording::messages::Instruction;

    const TICK_NS: u64 = 100_000_000;

    /// Builds a recording message by message, the way the running system writes one: per
    /// tick a state, a stereo pair, then the executor's command.
    struct Run {
        robot: RobotConfig,
        segmenter: Segmenter,
        segments: Vec<Segment>,
        tick: u64,
    }

    impl Run {
        fn new() -> Self {
            let config = Config::load(None).unwrap();
            Run {
                segmenter: Segmenter::new(&config.robot, Limits::for_tick(TICK_NS)),
                robot: config.robot,
                segments: Vec::new(),
                tick: 100,
            }
        }

        fn t_ns(&self) -> u64 {
            self.tick * TICK_NS
        }

        fn send(&mut self, message: Message) {
            let segments = &mut self.segments;
            self.segmenter
                .on_message(message, &mut |s| {
                    segments.push(s);
                    Ok(())
                })
                .unwrap();
        }

        fn instruct(&mut self, text: &str) {
            self.instruct_earlier(text, 0);
        }

        /// An instruction published `ticks_ago` ticks before now (one the recorder was
        /// handed as it started).
        fn instruct_earlier(&mut self, text: &str, ticks_ago: u64) {
            self.send(Message::Instruction(Instruction {
                t_ns: self.t_ns() - ticks_ago * TICK_NS,
                seq: 0,
                epoch: 1,
                id: 1,
                text: text.into(),
            }));
        }

        /// The sequencer at `subtask` after `switches` switches, its instruction accepted
        /// `started_ticks_ago` ticks before now.
        fn task(&mut self, subtask: u32, switches: u64, phase: &str, started_ticks_ago: u64) {
            let names = ["search", "approach", "grasp", "place", "return"];
            self.send(Message::Task(Task {
                t_ns: self.t_ns(),
                seq: 0,
                task: "bottle-to-basket".into(),
                subtask,
                subtask_count: 5,
                subtask_name: names.get(subtask as usize).unwrap_or(&"?").to_string(),
                phase: phase.into(),
                epoch: 1,
                subtask_started_ns: self.t_ns() - started_ticks_ago * TICK_NS,
                switches,
            }));
        }

        fn views(&mut self) {
            let t_ns = self.t_ns();
            self.send(Message::CameraInfo(StereoFrameInfo {
                t_ns,
                seq: self.tick,
                width_px: 320,
                height_px: 240,
                left_t_ns: t_ns,
                right_t_ns: t_ns,
                dropped_frames: 0,
            }));
            let png = format!("png {}", self.tick);
            self.send(Message::CameraLeft(CompressedImage::png(
                0,
                "l",
                png.as_bytes(),
            )));
            self.send(Message::CameraRight(CompressedImage::png(
                0,
                "r",
                png.as_bytes(),
            )));
        }

        fn state(&mut self) {
            let dof = self.robot.dof();
            self.send(Message::Proprio(Proprio {
                t_ns: self.t_ns(),
                seq: self.tick,
                valid_mask: u64::MAX,
                q_rad: vec![self.tick as f32 * 1e-3; dof],
                dq_rad_s: vec![0.0; dof],
                tau_nm: vec![0.0; dof],
                joint_age_us: vec![0; dof],
                base_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
                imu_age_us: 0,
                imu_valid: 1,
                held_mask: 0,
                hold_since_ns: 0,
            }));
        }

        fn command(&mut self, mode: &str) {
            let dof = self.robot.dof();
            self.send(Message::Command(Command {
                t_ns: self.t_ns(),
                seq: self.tick,
                tick: self.tick,
                sub_tick: 0,
                epoch: 1,
                mode: mode.into(),
                q_target_rad: vec![self.tick as f32; dof],
                dq_ff_rad_s: vec![0.0; dof],
                kp_nm_per_rad: vec![0.0; dof],
                kd_nm_s_per_rad: vec![0.0; dof],
            }));
        }

        /// `n` whole ticks: state, views, command.
        fn ticks(&mut self, n: u64, mode: &str) {
            for _ in 0..n {
                self.tick += 1;
                self.state();
                self.views();
                self.command(mode);
            }
        }

        fn dropped(&self) -> Vec<(Dropped, u64)> {
            self.segmenter
                .dropped
                .iter()
                .map(|(k, v)| (*k, *v))
                .collect()
        }
    }

    #[test]
    fn a_whole_subtask_becomes_one_episode_of_its_ticks() {
        let mut run = Run::new();
        run.ticks(1, "starting");
        run.instruct("look around for the bottle");
        run.task(0, 0, "running", 0);
        run.ticks(5, "running");
        // The sequencer's switch: the new instruction may come first.
        run.instruct("reach toward the bottle");
        run.ticks(1, "running");
        run.task(1, 1, "pending", 0);
        run.ticks(2, "running");
        assert_eq!(run.segments.len(), 1, "{:?}", run.dropped());
        let segment = &run.segments[0];
        assert_eq!(segment.instruction, "look around for the bottle");
        assert_eq!(segment.subtask, "search");
        assert_eq!(segment.frames.len(), 5);
        for (k, frame) in segment.frames.iter().enumerate() {
            let tick = 102 + k as u64;
            // The action is the command of the tick, the state the proprio of the tick.
            assert!(frame.action.iter().all(|&a| a == tick as f32));
            let joint = &run.robot.joints[0];
            assert_eq!(frame.state[joint.state_index], tick as f32 * 1e-3);
            assert_eq!(frame.left_png, format!("png {tick}").as_bytes());
            assert!((frame.timestamp_s - k as f32 * 0.1).abs() < 1e-6);
            assert_eq!(frame.subtask.as_deref(), Some("search"));
        }
        assert!(run.dropped().is_empty());
        // The next subtask, running once its instruction is accepted, ends with the task.
        run.task(1, 1, "running", 1);
        run.ticks(3, "draining");
        run.task(5, 2, "finished", 0);
        assert_eq!(run.segments.len(), 2);
        assert_eq!(run.segments[1].instruction, "reach toward the bottle");
        assert_eq!(run.segments[1].frames.len(), 3);
    }

    #[test]
    fn stretches_that_are_no_whole_demonstration_are_counted_by_why() {
        let mut run = Run::new();
        run.ticks(1, "running");
        // Under way when the recording began.
        run.instruct_earlier("look", 51);
        run.task(0, 0, "running", 50);
        run.ticks(3, "running");
        // The next instruction before the sequencer's switch reaches the file: that tick is
        // no new stretch (it is not counted a second time).
        run.instruct("reach");
        run.ticks(1, "running");
        run.task(1, 1, "running", 0);
        run.instruct("reach");
        // Interrupted by a hold: the rest of the subtask is no episode either.
        run.ticks(2, "running");
        run.ticks(1, "hold");
        run.ticks(2, "running");
        run.task(2, 2, "running", 0);
        run.instruct("grasp");
        // A tick lost.
        run.ticks(2, "running");
        run.tick += 1;
        run.ticks(2, "running");
        run.task(3, 3, "running", 0);
        run.instruct("place");
        // Stale views: four ticks without a pair.
        run.ticks(2, "running");
        for _ in 0..4 {
            run.tick += 1;
            run.state();
            run.command("running");
        }
        run.task(0, 4, "running", 0);
        run.instruct("look");
        // Restarted.
        run.ticks(2, "running");
        run.task(0, 5, "running", 0);
        run.ticks(2, "running");
        // The recording ends in a subtask.
        run.segmenter.finish();
        assert!(run.segments.is_empty(), "{}", run.segments.len());
        assert_eq!(
            run.dropped(),
            [
                (Dropped::BeganBefore, 1),
                (Dropped::Unfinished, 1),
                (Dropped::Restarted, 1),
                (Dropped::Interrupted, 1),
                (Dropped::Gap, 1),
                (Dropped::StaleViews, 1),
            ]
        );
    }

    #[test]
    fn ages_given_replace_only_their_own_default() {
        let default = Limits::for_tick(TICK_NS);
        let views = default.with_options(BuildOptions {
            max_view_age_ms: Some(2000.0),
            max_state_age_ms: None,
            video: false,
        });
        assert_eq!(views.max_view_age_ns, 2_000_000_000);
        assert_eq!(views.max_state_age_ns, default.max_state_age_ns);
        assert_eq!(views.max_frames, default.max_frames);
        assert_eq!(default.with_options(BuildOptions::default()), default);
    }

    #[test]
    fn an_operator_override_and_stale_state_drop_the_stretch() {
        let mut run = Run::new();
        run.ticks(1, "running");
        run.instruct("look");
        run.task(0, 0, "running", 0);
        run.ticks(2, "running");
        run.instruct("wave");
        run.task(0, 0, "overridden", 0);
        run.ticks(2, "running");
        run.task(1, 1, "running", 0);
        run.instruct("reach");
        // Three ticks without proprioception.
        run.ticks(1, "running");
        for _ in 0..3 {
            run.tick += 1;
            run.views();
            run.command("running");
        }
        run.segmenter.finish();
        assert!(run.segments.is_empty());
        assert_eq!(
            run.dropped(),
            [(Dropped::Overridden, 1), (Dropped::StaleState, 1)]
        );
    }

    #[test]
    fn a_command_of_another_robot_is_an_error() {
        let mut run = Run::new();
        run.ticks(1, "running");
        run.instruct("look");
        run.task(0, 0, "running", 0);
        run.tick += 1;
        run.state();
        run.views();
        let segments = &mut run.segments;
        let err = run
            .segmenter
            .on_message(
                Message::Command(Command {
                    t_ns: run.tick * TICK_NS,
                    seq: 0,
                    tick: run.tick,
                    sub_tick: 0,
                    epoch: 1,
                    mode: "running".into(),
                    q_target_rad: vec![0.0; 7],
                    dq_ff_rad_s: vec![],
                    kp_nm_per_rad: vec![],
                    kd_nm_s_per_rad: vec![],
                }),
                &mut |s| {
                    segments.push(s);
                    Ok(())
                },
            )
            .unwrap_err();
        assert!(err.contains("7 joints"), "{err}");
    }
}
