//! `eatrctl record`: writes a running system's streams to an MCAP file (see `eatr-recording`
//! for what each channel holds).
//!
//! Two threads: one drains every subscriber every 2 ms and copies what arrived into a bounded
//! queue; the other encodes (PNG, JSON) and writes. Neither can slow a role down: iceoryx2
//! publishers never wait for subscribers (each of ours drops its oldest sample when full), so
//! a recorder that falls behind loses samples — counted per channel as `missed` (sequence
//! gaps) and `dropped` (queue full) — while the executor runs on.
//!
//! The file is written as `<out>.partial`, its chunk closed and synced every second, and moved
//! to `--out` when the recording ends: a recorder killed mid-write leaves the `.partial`,
//! readable up to its last second, and `--recover` makes it a finished recording.
//!
//! Exit codes: 0 written (or recovered); 1 written, but samples were missed or dropped; 2 bad
//! arguments, config, output file or an unrecoverable file; 3 no eatr process runs.

use crossbeam::channel::{bounded, Receiver, TrySendError};
use eatr_recording::messages::StereoFrameInfo;
use eatr_recording::{channel, Writer};
use eatr_rt_config::Config;
use eatr_shm_schema::ipc::{list_nodes, monotonic_ns, Ipc, IpcOptions};
use eatr_shm_schema::services::{
    ActionChunkTopic, ExecutorStateTopic, JointCommandTopic, ProprioStateTopic, StereoFrameTopic,
    TaskInstructionTopic, TaskStateTopic,
};
use eatr_shm_schema::{
    ActionChunk, ExecutorState, JointCommand, ProprioState, TaskInstruction, TaskState, ZeroValid,
};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Streams `--topics` can name.
pub const TOPICS: [&str; 7] = [
    "camera",
    "proprio",
    "chunks",
    "commands",
    "modes",
    "instructions",
    "task",
];

#[derive(clap::Args, Debug)]
pub struct RecordArgs {
    /// Output file (replaced when the recording ends; written as F.mcap.partial until then).
    #[arg(long, value_name = "F.mcap", required_unless_present = "recover")]
    out: Option<PathBuf>,
    /// Make a recording cut short (a killed recorder's F.mcap.partial) a finished one: F.mcap,
    /// with every message up to its last synced second. Records nothing.
    #[arg(long, value_name = "F.mcap.partial", conflicts_with_all = ["out", "duration", "topics"])]
    pub recover: Option<PathBuf>,
    /// Stop after this many seconds (default: at Ctrl-C / SIGTERM).
    #[arg(long, value_name = "S", value_parser = eatr_tools::args::duration_s)]
    duration: Option<f64>,
    /// Streams to record, comma-separated: camera, proprio, chunks, commands, modes,
    /// instructions, task (default: all).
    #[arg(long, value_delimiter = ',', value_name = "TOPIC,...")]
    topics: Vec<String>,
    /// Stereo pairs per second kept (PNG encoding costs a few ms per view); 0 keeps every
    /// frame. The default is the policy rate: what the network sees.
    #[arg(long, default_value_t = 10.0, value_name = "HZ", value_parser = eatr_tools::args::rate_hz)]
    camera_rate_hz: f64,
}

enum Item {
    Frame {
        info: StereoFrameInfo,
        left: Vec<u8>,
        right: Vec<u8>,
    },
    Proprio(Box<ProprioState>),
    Chunk(Box<ActionChunk>),
    Command(Box<JointCommand>),
    Executor(Box<ExecutorState>),
    Instruction(Box<TaskInstruction>),
    Task(Box<TaskState>),
}

impl Item {
    fn channel(&self) -> &'static str {
        match self {
            Item::Frame { .. } => channel::CAMERA_INFO,
            Item::Proprio(_) => channel::PROPRIO,
            Item::Chunk(_) => channel::CHUNK,
            Item::Command(_) => channel::COMMAND,
            Item::Executor(_) => channel::EXECUTOR,
            Item::Instruction(_) => channel::INSTRUCTION,
            Item::Task(_) => channel::TASK,
        }
    }
}

/// Counts sequence gaps of one stream.
#[derive(Default)]
struct Gaps {
    last_seq: Option<u64>,
    missed: u64,
}

impl Gaps {
    fn saw(&mut self, seq: u64) {
        if let Some(last) = self.last_seq {
            // A restarted publisher starts again at 1: not a gap.
            if seq > last + 1 {
                self.missed += seq - last - 1;
            }
        }
        self.last_seq = Some(seq);
    }
}

/// `eatrctl record --recover F`: needs no config and no running system.
pub fn recover(input: &std::path::Path) -> u8 {
    match eatr_recording::recover(input) {
        Ok(recovery) => {
            match &recovery.cut {
                Some(cut) => eatr_tools::say!(
                    "recovered {} messages of {} (cut after {} bytes: {}) -> {}",
                    recovery.messages,
                    input.display(),
                    cut.file_bytes,
                    cut.reason,
                    recovery.output.display()
                ),
                None => eatr_tools::say!(
                    "{} is a finished recording ({} messages): nothing to recover",
                    input.display(),
                    recovery.messages
                ),
            }
            0
        }
        Err(e) => {
            eatr_tools::esay!("eatrctl record --recover: {e}");
            2
        }
    }
}

pub fn run(config: &Config, args: &RecordArgs) -> u8 {
    let Some(out) = args.out.as_ref() else {
        return recover(args.recover.as_deref().expect("clap: --out or --recover"));
    };
    let topics: Vec<String> = if args.topics.is_empty() {
        TOPICS.iter().map(|t| t.to_string()).collect()
    } else {
        args.topics.clone()
    };
    if let Some(bad) = topics.iter().find(|t| !TOPICS.contains(&t.as_str())) {
        eatr_tools::esay!(
            "eatrctl record: unknown topic {bad:?}; choose from {}",
            TOPICS.join(", ")
        );
        return 2;
    }
    let options = IpcOptions::new(&config.ipc.service_prefix, &config.ipc.iceoryx2_prefix);
    let prefix = &config.ipc.service_prefix;
    match list_nodes(&options) {
        Ok(nodes)
            if nodes
                .iter()
                .any(|n| n.alive && n.name.starts_with(&format!("{prefix}."))) => {}
        Ok(_) => {
            eatr_tools::esay!("eatrctl record: no eatr process runs with service prefix {prefix:?}; start one with `eatrd up --sim`");
            return 3;
        }
        Err(e) => {
            eatr_tools::esay!("eatrctl record: {e}");
            return 2;
        }
    }
    let joint_names: Vec<String> = config.robot.joints.iter().map(|j| j.name.clone()).collect();
    let writer = match Writer::create(out, &joint_names) {
        Ok(w) => w,
        Err(e) => {
            eatr_tools::esay!("eatrctl record: {e}");
            return 2;
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        if let Err(e) = signal_hook::flag::register(signal, Arc::clone(&stop)) {
            eatr_tools::esay!("eatrctl record: cannot handle signals: {e}");
            return 2;
        }
    }
    // About 2 s of everything at the default rates; frames are the large items.
    let (sender, receiver) = bounded::<Item>(1024);
    let writing = std::thread::spawn(move || write_all(writer, receiver));
    let started_ns = monotonic_ns();
    let deadline_ns = args
        .duration
        .map(|d| started_ns + (d * 1e9) as u64)
        .unwrap_or(u64::MAX);
    let polled = poll(
        &options,
        prefix,
        &topics,
        args.camera_rate_hz,
        &stop,
        deadline_ns,
        |item| match sender.try_send(item) {
            Ok(()) => None,
            Err(TrySendError::Full(item)) => Some(item.channel()),
            // The writer stopped (a write failed: a full disk, a removed directory): there is
            // nothing more to record into; its error is reported below.
            Err(TrySendError::Disconnected(item)) => {
                stop.store(true, Ordering::Relaxed);
                Some(item.channel())
            }
        },
    );
    drop(sender);
    let written = writing.join().expect("writer thread");
    let elapsed_s = (monotonic_ns() - started_ns) as f64 / 1e9;
    let (gaps, dropped) = match polled {
        Ok(p) => p,
        Err(e) => {
            eatr_tools::esay!("eatrctl record: {e}");
            return 2;
        }
    };
    let counts = match written {
        Ok(c) => c,
        Err(e) => {
            let partial = eatr_recording::partial_path(out);
            eatr_tools::esay!(
                "eatrctl record: {e}; recording stopped. {} holds what was synced before \
                 (up to the last second): free space, then `eatrctl record --recover {}`",
                partial.display(),
                partial.display()
            );
            return 2;
        }
    };
    let size = std::fs::metadata(out).map_or(0, |m| m.len());
    eatr_tools::say!(
        "recorded {:.1} s to {} ({:.1} MB)",
        elapsed_s,
        out.display(),
        size as f64 / 1e6
    );
    eatr_tools::say!(
        "{:<20} {:>9} {:>8} {:>8}",
        "CHANNEL",
        "MESSAGES",
        "MISSED",
        "DROPPED"
    );
    let mut lost = 0;
    for (channel, count) in &counts {
        let missed = gaps.get(channel).copied().unwrap_or(0);
        let dropped = dropped.get(channel).copied().unwrap_or(0);
        lost += missed + dropped;
        eatr_tools::say!("{channel:<20} {count:>9} {missed:>8} {dropped:>8}");
    }
    u8::from(lost > 0)
}

type PollOutcome = (BTreeMap<&'static str, u64>, BTreeMap<&'static str, u64>);

/// Drains the subscribers of `topics` every 2 ms into `push` until `stop` or the deadline;
/// returns the sequence gaps and the items `push` could not queue, per channel.
fn poll(
    options: &IpcOptions,
    prefix: &str,
    topics: &[String],
    camera_rate_hz: f64,
    stop: &AtomicBool,
    deadline_ns: u64,
    mut push: impl FnMut(Item) -> Option<&'static str>,
) -> Result<PollOutcome, String> {
    let ipc = Ipc::observer(
        options,
        &format!("{prefix}.recorder-{}", std::process::id()),
    )
    .map_err(|e| e.to_string())?;
    let wants = |t: &str| topics.iter().any(|x| x == t);
    let err = |e: eatr_shm_schema::ipc::ConnectError| e.to_string();
    let mut frames = wants("camera")
        .then(|| ipc.subscriber::<StereoFrameTopic>())
        .transpose()
        .map_err(err)?;
    let mut proprio = wants("proprio")
        .then(|| ipc.subscriber::<ProprioStateTopic>())
        .transpose()
        .map_err(err)?;
    let mut chunks = wants("chunks")
        .then(|| ipc.subscriber::<ActionChunkTopic>())
        .transpose()
        .map_err(err)?;
    let mut commands = wants("commands")
        .then(|| ipc.subscriber::<JointCommandTopic>())
        .transpose()
        .map_err(err)?;
    let mut modes = wants("modes")
        .then(|| ipc.subscriber::<ExecutorStateTopic>())
        .transpose()
        .map_err(err)?;
    let mut instructions = wants("instructions")
        .then(|| ipc.subscriber::<TaskInstructionTopic>())
        .transpose()
        .map_err(err)?;
    let mut task = wants("task")
        .then(|| ipc.subscriber::<TaskStateTopic>())
        .transpose()
        .map_err(err)?;
    let frame_period_ns = if camera_rate_hz > 0.0 {
        (1e9 / camera_rate_hz) as u64
    } else {
        0
    };
    let mut last_frame_ns = 0u64;
    let mut gaps: BTreeMap<&'static str, Gaps> = BTreeMap::new();
    let mut dropped: BTreeMap<&'static str, u64> = BTreeMap::new();
    let mut receive_errors = 0u64;
    // `seq` None: not counted for gaps (frames are thinned on purpose).
    let mut queue = |item: Item, seq: Option<u64>| {
        if let Some(seq) = seq {
            gaps.entry(item.channel()).or_default().saw(seq);
        }
        if let Some(channel) = push(item) {
            *dropped.entry(channel).or_insert(0) += 1;
        }
    };
    while !stop.load(Ordering::Relaxed) && monotonic_ns() < deadline_ns {
        let mut results = Vec::new();
        if let Some(sub) = frames.as_mut() {
            // Frames: only the newest counts (the camera's QoS keeps one), thinned to the rate.
            let frame = sub.with_latest(|f| {
                let due = frame_period_ns == 0
                    || f.header.t_ns >= last_frame_ns.saturating_add(frame_period_ns / 10 * 9);
                due.then(|| {
                    last_frame_ns = f.header.t_ns;
                    Item::Frame {
                        info: StereoFrameInfo::from_payload(f),
                        left: f.left().to_vec(),
                        right: f.right().to_vec(),
                    }
                })
            });
            match frame {
                Ok(Some(Some(item))) => queue(item, None),
                Ok(_) => {}
                Err(e) => results.push(Err(e)),
            }
        }
        macro_rules! drain {
            ($sub:expr, $wrap:expr) => {
                if let Some(sub) = $sub.as_mut() {
                    results.push(sub.for_each(|p| {
                        queue($wrap(p.boxed_copy()), Some(p.header.seq));
                    }));
                }
            };
        }
        drain!(proprio, Item::Proprio);
        drain!(chunks, Item::Chunk);
        drain!(commands, Item::Command);
        drain!(modes, Item::Executor);
        drain!(instructions, Item::Instruction);
        drain!(task, Item::Task);
        receive_errors += results.iter().filter(|r| r.is_err()).count() as u64;
        std::thread::sleep(Duration::from_millis(2));
    }
    if receive_errors > 0 {
        eatr_tools::esay!("eatrctl record: {receive_errors} receive errors");
    }
    Ok((
        gaps.into_iter().map(|(k, g)| (k, g.missed)).collect(),
        dropped,
    ))
}

/// Writes queued items until the queue closes.
fn write_all(
    mut writer: Writer,
    receiver: Receiver<Item>,
) -> Result<BTreeMap<&'static str, u32>, eatr_recording::WriteError> {
    for item in receiver {
        match item {
            Item::Frame { info, left, right } => writer.frame_views(&info, &left, &right)?,
            Item::Proprio(p) => writer.proprio(&p)?,
            Item::Chunk(c) => writer.chunk(&c)?,
            Item::Command(c) => writer.command(&c)?,
            Item::Executor(e) => writer.executor(&e)?,
            Item::Instruction(i) => writer.instruction(&i)?,
            Item::Task(t) => writer.task(&t)?,
        }
    }
    writer.finish()
}
