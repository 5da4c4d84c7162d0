//! `capture`: stereo pairs straight into loaned frame samples on `<prefix>/camera/stereo`:
//! rendered from the synthetic scene at `camera.rate_hz` (`sim`), grabbed from V4L2 devices
//! at their own rate (`v4l2`), or replayed from a recording or a PNG folder at their recorded
//! pace (`replay`).

use eatr_drivers::camera::v4l2::{
    CaptureError, CaptureHealth, Layout, PixelFormat, V4l2Settings, V4l2Stereo,
};
use eatr_drivers::camera::{HeadJoints, OccluderPlacement, RigPose, SimStereoScene};
use eatr_recording::{decode_png_rgb, read_png_folder};
use eatr_rt_config::CameraSource;
use eatr_rt_config::{V4l2Layout, V4l2PixelFormat};
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::services::StereoFrameTopic;
use eatr_shm_schema::RoleState;

use crate::replay::{open as open_recording, wait_until};
use crate::runtime::{report_latency, report_loop_timing, RoleContext, RoleError};
use crate::timing::{LatencyStats, PeriodicTimer};

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let camera = &ctx.config.camera;
    if camera.source == CameraSource::Replay {
        return run_replay(ctx);
    }
    if camera.source == CameraSource::V4l2 {
        return run_v4l2(ctx);
    }
    ctx.apply_rt();
    let mut scene = SimStereoScene::new(camera);
    let upright = scene.pose();
    let mut head = HeadMotion::new(&ctx)?;
    let placement = OccluderPlacement::configured(&camera.sim);
    let started_ns = monotonic_ns();
    let mut publisher = ctx.ipc.publisher::<StereoFrameTopic>()?;
    let mut health = ctx.health()?;
    let mut timer = PeriodicTimer::new(camera.rate_hz);
    let mut jitter = LatencyStats::default();
    let mut render_time = LatencyStats::default();
    let mut send_failures = 0u64;
    let (width, height) = (camera.width_px, camera.height_px);
    tracing::info!(
        width,
        height,
        rate_hz = camera.rate_hz,
        "capture: synthetic stereo scene"
    );

    while !ctx.stop.is_raised() {
        let wake = timer.wait();
        jitter.record_ns(wake.lateness_ns);
        health.loop_iteration();
        let capture_ns = monotonic_ns();
        // The evaluation conditions: the head's pose from proprio, a scheduled occluder.
        if let Some(head) = head.as_mut() {
            if let Some(joints) = head.joints() {
                scene.set_pose(RigPose::following(&upright, &joints));
            }
        }
        // Without a schedule the occluder stays as the scene was made (always or never).
        if camera.sim.occlusion.is_some() {
            let t_s = (capture_ns - started_ns) as f64 / 1e9;
            let active = camera.sim.occluder_at(t_s);
            if active != scene.occluded() {
                tracing::info!(
                    t_s,
                    "capture: occluder {}",
                    if active { "in" } else { "out" }
                );
            }
            scene.place_occluder(active.then_some(placement));
        }
        let sent = publisher.send_with(capture_ns, |frame| {
            frame
                .set_size(width, height)
                .expect("validated against the capacity");
            let (left, right) = frame.views_mut();
            scene.render(left, right);
            frame.left_t_ns = capture_ns;
            frame.right_t_ns = capture_ns;
            frame.dropped_frames = send_failures;
        });
        let done = monotonic_ns();
        match sent {
            Ok(_) => {
                health.output(done);
                render_time.record_ns(done - capture_ns);
            }
            Err(e) => {
                send_failures += 1;
                tracing::warn!("capture: {e}");
            }
        }
        timer.finished();
        let schedule = timer.schedule();
        health.maybe_publish(done, RoleState::Ok, |h| {
            report_loop_timing(h, schedule, &jitter);
            report_latency(h, &render_time);
            h.push_counter("frames_sent", publisher.next_seq() - 1);
            h.push_counter("send_failures", send_failures);
            h.push_counter("occluded", u64::from(scene.occluded()));
        });
    }
    health.publish_stopping();
    Ok(())
}

/// `camera.sim.head_motion`: the newest measured head and waist angles.
struct HeadMotion {
    states: eatr_shm_schema::ipc::Subscriber<eatr_shm_schema::ProprioState>,
    /// Indices of `HEAD_MOTION_JOINTS` in the state.
    indices: [usize; 4],
    last: Option<HeadJoints>,
}

impl HeadMotion {
    fn new(ctx: &RoleContext) -> Result<Option<Self>, RoleError> {
        if !ctx.config.camera.sim.head_motion {
            return Ok(None);
        }
        let joints = &ctx.config.robot.joints;
        let mut indices = [0; 4];
        for (slot, name) in indices.iter_mut().zip(eatr_rt_config::HEAD_MOTION_JOINTS) {
            // Validated: every name is a joint.
            *slot = joints.iter().position(|j| j.name == name).ok_or_else(|| {
                RoleError::Setup(format!("camera.sim.head_motion: no joint {name:?}"))
            })?;
        }
        let states = ctx
            .ipc
            .subscriber::<eatr_shm_schema::services::ProprioStateTopic>()?;
        Ok(Some(Self {
            states,
            indices,
            last: None,
        }))
    }

    /// The newest angles; the last known ones while a joint is invalid or no state came.
    fn joints(&mut self) -> Option<HeadJoints> {
        let indices = self.indices;
        if let Ok(Some(joints)) = self.states.with_latest(|s| {
            indices.iter().all(|&i| s.joint_valid(i)).then(|| {
                let q = |k: usize| f64::from(s.q_rad[indices[k]]);
                HeadJoints {
                    head_yaw_rad: q(0),
                    head_pitch_rad: q(1),
                    waist_yaw_rad: q(2),
                    waist_pitch_rad: q(3),
                }
            })
        }) {
            if joints.is_some() {
                self.last = joints;
            }
        }
        self.last
    }
}

/// Publishes the stereo pairs of `camera.replay.file`, each when its recorded stamp is due
/// (see [`crate::replay`]), decoded straight into the loaned sample. A pair whose PNG does not
/// decode is counted and skipped. At the end (without `loop`) the role stays up and says so in
/// its health: the policy then refuses stale frames and the executor drains, as with a camera
/// that stopped.
fn run_replay(ctx: RoleContext) -> Result<(), RoleError> {
    let camera = &ctx.config.camera;
    let path = camera
        .replay
        .file
        .clone()
        .ok_or_else(|| RoleError::Setup("camera.replay.file is not set".into()))?;
    let (frames, schedule) = if path.is_dir() {
        // A folder of PNG pairs has its own clock: it plays from this role's anchor.
        let frames = read_png_folder(&path).map_err(|e| RoleError::Setup(e.to_string()))?;
        let first = frames.first().map_or(0, |f| f.info.t_ns);
        let last = frames.last().map_or(0, |f| f.info.t_ns);
        let schedule = eatr_recording::replay::ReplaySchedule::new(
            first,
            last,
            crate::replay::anchor_ns()?,
            camera.replay.looping,
        );
        (frames, schedule)
    } else {
        let (reader, schedule) = open_recording(&path, camera.replay.looping)?;
        let frames = reader
            .frames()
            .map_err(|e| RoleError::Setup(e.to_string()))?;
        (frames, schedule)
    };
    let fast = camera.replay.pacing == eatr_rt_config::ReplayPacing::Fast;
    let (width, height) = (camera.width_px, camera.height_px);
    if let Some(f) = frames
        .iter()
        .find(|f| (f.info.width_px, f.info.height_px) != (width, height))
    {
        return Err(RoleError::Setup(format!(
            "{}: frame {} is {}x{} per view, the config's camera is {width}x{height}",
            path.display(),
            f.info.seq,
            f.info.width_px,
            f.info.height_px
        )));
    }
    ctx.apply_rt();
    let mut player = schedule.player(frames.iter().map(|f| f.info.t_ns).collect());
    let mut publisher = ctx.ipc.publisher::<StereoFrameTopic>()?;
    let mut health = ctx.health()?;
    let mut counters = ReplayCounters {
        name: path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
        ..ReplayCounters::default()
    };
    tracing::info!(
        file = %path.display(),
        frames = frames.len(),
        looping = camera.replay.looping,
        "capture: replaying a recording"
    );
    let mut finished = false;
    let mut fast_index = 0usize;
    while !ctx.stop.is_raised() {
        let next = if finished {
            None
        } else if fast {
            // As fast as possible: every pair in order, stamped when it is sent.
            fast_next(&mut fast_index, frames.len(), camera.replay.looping)
                .map(|i| (i, monotonic_ns()))
        } else {
            player.next(monotonic_ns())
        };
        let due = match next {
            Some((_, due)) => due,
            None => {
                if !finished {
                    finished = true;
                    tracing::info!(
                        frames_sent = publisher.next_seq() - 1,
                        skipped = player.skipped(),
                        "capture: replay finished"
                    );
                }
                monotonic_ns() + 200_000_000
            }
        };
        if !wait_until(due, &ctx.stop, |now| {
            health.loop_iteration();
            counters.publish(
                &mut health,
                now,
                finished,
                publisher.next_seq() - 1,
                &player,
            );
        }) {
            break;
        }
        let Some((index, due)) = next else {
            continue;
        };
        let recorded = &frames[index];
        let start = monotonic_ns();
        // The recorded pair's stamps keep their offsets to the frame's own stamp.
        let shift = |t: u64| due + t.saturating_sub(recorded.info.t_ns);
        let sent = publisher.send_if(due, |frame| {
            frame
                .set_size(width, height)
                .expect("validated against the capacity");
            let (left, right) = frame.views_mut();
            decode_png_rgb(&recorded.left_png, width, height, left)?;
            decode_png_rgb(&recorded.right_png, width, height, right)?;
            frame.left_t_ns = shift(recorded.info.left_t_ns);
            frame.right_t_ns = shift(recorded.info.right_t_ns);
            frame.dropped_frames = recorded.info.dropped_frames;
            Ok::<(), eatr_recording::ImageError>(())
        });
        let done = monotonic_ns();
        match sent {
            Ok(Ok(_)) => {
                health.output(done);
                counters.decode_time.record_ns(done - start);
            }
            Ok(Err(e)) => {
                counters.decode_errors += 1;
                tracing::warn!(
                    "capture: {}: frame {}: {e}",
                    path.display(),
                    recorded.info.seq
                );
            }
            Err(e) => {
                counters.send_failures += 1;
                tracing::warn!("capture: {e}");
            }
        }
        health.loop_iteration();
        counters.publish(
            &mut health,
            done,
            finished,
            publisher.next_seq() - 1,
            &player,
        );
    }
    health.publish_stopping();
    Ok(())
}

/// The next index of an as-fast-as-possible replay of `len` pairs.
fn fast_next(index: &mut usize, len: usize, looping: bool) -> Option<usize> {
    if *index >= len {
        if !looping || len == 0 {
            return None;
        }
        *index = 0;
    }
    *index += 1;
    Some(*index - 1)
}

#[derive(Default)]
struct ReplayCounters {
    name: String,
    decode_time: LatencyStats,
    decode_errors: u64,
    send_failures: u64,
}

impl ReplayCounters {
    fn publish(
        &self,
        health: &mut crate::runtime::HealthReporter,
        now_ns: u64,
        finished: bool,
        frames_sent: u64,
        player: &eatr_recording::replay::Player,
    ) {
        let state = if finished {
            RoleState::Degraded
        } else {
            RoleState::Ok
        };
        health.maybe_publish(now_ns, state, |h| {
            let end = if finished { ": finished" } else { "" };
            h.set_detail(&format!("replay {}{end}", self.name));
            report_latency(h, &self.decode_time);
            h.push_counter("frames_sent", frames_sent);
            h.push_counter("frames_skipped_late", player.skipped());
            h.push_counter("decode_errors", self.decode_errors);
            h.push_counter("send_failures", self.send_failures);
            h.push_counter("laps", player.laps());
        });
    }
}

/// How long capture reports `degraded` after it lost a frame (dropped, stale, unpaired).
const LOSS_DEGRADED_NS: u64 = 2_000_000_000;

/// The capture settings of `camera.v4l2`.
fn v4l2_settings(camera: &eatr_rt_config::CameraConfig) -> V4l2Settings {
    let v = &camera.v4l2;
    V4l2Settings {
        layout: match v.layout {
            V4l2Layout::SideBySide => Layout::SideBySide {
                device: v.device.clone(),
            },
            V4l2Layout::Dual => Layout::Dual {
                left: v.device.clone(),
                right: v.right_device.clone().unwrap_or_default(),
            },
        },
        pixel_format: match v.pixel_format {
            V4l2PixelFormat::Yuyv => PixelFormat::Yuyv,
            V4l2PixelFormat::Mjpeg => PixelFormat::Mjpeg,
        },
        capture_width_px: v.capture_width_px,
        capture_height_px: v.capture_height_px,
        fps: camera.rate_hz.round().max(1.0) as u32,
        buffers: v.buffers,
        view_width_px: camera.width_px,
        view_height_px: camera.height_px,
        sync_tolerance_ns: (v.sync_tolerance_ms * 1e6) as u64,
        // Older than two frame periods when dequeued.
        stale_after_ns: (2e9 / camera.rate_hz) as u64,
        frame_timeout: std::time::Duration::from_millis(v.frame_timeout_ms),
    }
}

/// Captures from V4L2 devices at their own pace (the driver's frame rate paces the loop).
/// A device that fails (cable pulled, driver removed) makes the role report `failed` with the
/// reason, log it once, and try again every `reopen_ms`; the other roles go on (the policy
/// refuses stale frames, the executor drains), and capture resumes when the device returns.
fn run_v4l2(ctx: RoleContext) -> Result<(), RoleError> {
    let camera = &ctx.config.camera;
    let settings = v4l2_settings(camera);
    let reopen_ns = camera.v4l2.reopen_ms * 1_000_000;
    ctx.apply_rt();
    let mut publisher = ctx.ipc.publisher::<StereoFrameTopic>()?;
    let mut health = ctx.health()?;
    let mut source: Option<V4l2Stereo> = None;
    let mut problem = String::new();
    let mut next_open_ns = 0u64;
    let mut lost_at_ns: Option<u64> = None;
    let (mut outages, mut send_failures) = (0u64, 0u64);
    let mut latency = LatencyStats::default();
    let (width, height) = (camera.width_px, camera.height_px);
    let mut last_counts = CaptureHealth::default();
    // When frames were last lost (dropped, stale, unpaired): degraded for a while after.
    let mut last_loss_ns = 0u64;
    while !ctx.stop.is_raised() {
        health.loop_iteration();
        let now = monotonic_ns();
        if source.is_none() {
            if now >= next_open_ns {
                match V4l2Stereo::open(settings.clone()) {
                    Ok(opened) => {
                        match lost_at_ns.take() {
                            Some(t) => tracing::info!(
                                sizes = ?opened.device_sizes(),
                                "capture: camera back after {:.1} s",
                                (now - t) as f64 / 1e9
                            ),
                            None => tracing::info!(
                                layout = ?settings.layout,
                                sizes = ?opened.device_sizes(),
                                "capture: V4L2 camera open"
                            ),
                        }
                        problem.clear();
                        source = Some(opened);
                    }
                    Err(e) => {
                        let text = e.to_string();
                        if text != problem {
                            tracing::warn!(
                                "capture: {text}; trying again every {} ms",
                                camera.v4l2.reopen_ms
                            );
                            problem = text;
                        }
                        lost_at_ns.get_or_insert(now);
                        next_open_ns = now + reopen_ns;
                    }
                }
            }
            if source.is_none() {
                publish_v4l2_health(
                    &mut health,
                    now,
                    &problem,
                    &last_counts,
                    &latency,
                    (outages, send_failures, last_loss_ns),
                );
                crate::timing::sleep_until_ns(now + 50_000_000);
                continue;
            }
        }
        let src = source.as_mut().expect("opened above");
        let mut captured_ns = 0u64;
        let sent = publisher.send_if(now, |frame| {
            frame
                .set_size(width, height)
                .expect("validated against the capacity");
            let (left, right) = frame.views_mut();
            let info = src.capture(left, right, monotonic_ns)?;
            frame.header.t_ns = info.left_t_ns.max(info.right_t_ns);
            frame.left_t_ns = info.left_t_ns;
            frame.right_t_ns = info.right_t_ns;
            frame.dropped_frames = src.health().devices.iter().map(|d| d.dropped).sum();
            captured_ns = frame.header.t_ns;
            Ok::<(), CaptureError>(())
        });
        let done = monotonic_ns();
        let counts = src.health();
        let lost = |c: &CaptureHealth| {
            c.devices.iter().map(|d| d.dropped + d.stale).sum::<u64>() + c.pairing_failures
        };
        if lost(counts) > lost(&last_counts) {
            last_loss_ns = done;
        }
        last_counts = counts.clone();
        match sent {
            Ok(Ok(_)) => {
                health.output(done);
                // Driver timestamp (end of exposure) to published sample.
                latency.record_ns(done.saturating_sub(captured_ns));
            }
            Ok(Err(e @ CaptureError::Decode { .. })) => {
                tracing::warn!("capture: {e}");
            }
            Ok(Err(e)) => {
                outages += 1;
                tracing::error!(
                    "capture: {e}; the other roles go on; reopening every {} ms",
                    camera.v4l2.reopen_ms
                );
                problem = e.to_string();
                lost_at_ns = Some(done);
                source = None;
                next_open_ns = done + reopen_ns;
            }
            Err(e) => {
                send_failures += 1;
                tracing::warn!("capture: {e}");
            }
        }
        publish_v4l2_health(
            &mut health,
            done,
            &problem,
            &last_counts,
            &latency,
            (outages, send_failures, last_loss_ns),
        );
    }
    health.publish_stopping();
    Ok(())
}

fn publish_v4l2_health(
    health: &mut crate::runtime::HealthReporter,
    now_ns: u64,
    problem: &str,
    counts: &CaptureHealth,
    latency: &LatencyStats,
    (outages, send_failures, last_loss_ns): (u64, u64, u64),
) {
    let state = if !problem.is_empty() {
        RoleState::Failed
    } else if last_loss_ns > 0 && now_ns.saturating_sub(last_loss_ns) < LOSS_DEGRADED_NS {
        RoleState::Degraded
    } else {
        RoleState::Ok
    };
    health.maybe_publish(now_ns, state, |h| {
        h.set_detail(if problem.is_empty() { "v4l2" } else { problem });
        report_latency(h, latency);
        let sum = |f: fn(&eatr_drivers::camera::FrameHealth) -> u64| -> u64 {
            counts.devices.iter().map(f).sum()
        };
        h.push_counter("frames_dropped", sum(|d| d.dropped));
        h.push_counter("frames_duplicate", sum(|d| d.duplicates));
        h.push_counter("frames_stale", sum(|d| d.stale));
        h.push_counter("pairing_failures", counts.pairing_failures);
        h.push_counter("decode_errors", counts.decode_errors);
        h.push_counter("outages", outages);
        h.push_counter("send_failures", send_failures);
    });
}
