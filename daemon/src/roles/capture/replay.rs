//! A recording (`eatrctl record`) or a folder of PNG pairs as a stereo source: each pair
//! when its recorded stamp is due (see [`crate::replay`]), or as fast as possible with
//! `camera.replay.pacing = "fast"`, decoded straight into the loaned sample. A pair whose PNG
//! does not decode is counted and skipped. At the end (without `loop`) the role stays up and
//! says so in its health: the policy then refuses stale frames and the executor drains, as
//! with a camera that stopped.

use eatr_recording::replay::{Player, ReplaySchedule};
use eatr_recording::{decode_png_rgb, read_png_folder, RecordedFrame};
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::RoleState;
use std::path::PathBuf;
use std::time::Duration;

use super::{PairError, PairStamps, StereoSource};
use crate::replay::{open as open_recording, wait_until};
use crate::runtime::{Pace, RoleContext, RoleError, StopFlag};
use eatr_shm_schema::health::{CaptureHealth, CaptureSourceKind};

/// How long the finished replay sleeps between health samples.
const FINISHED_WAIT_NS: u64 = 200_000_000;

pub struct ReplaySource {
    path: PathBuf,
    name: String,
    frames: Vec<RecordedFrame>,
    player: Player,
    fast: bool,
    looping: bool,
    fast_index: usize,
    /// The pair due now and when, between [`StereoSource::wait`] and the capture.
    due: Option<(usize, u64)>,
    finished: bool,
    decode_errors: u64,
    frames_sent: u64,
}

impl ReplaySource {
    pub fn open(ctx: &RoleContext) -> Result<Self, RoleError> {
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
            let schedule = ReplaySchedule::new(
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
        tracing::info!(
            file = %path.display(),
            frames = frames.len(),
            looping = camera.replay.looping,
            "capture: replaying a recording"
        );
        Ok(Self {
            name: path
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
            player: schedule.player(frames.iter().map(|f| f.info.t_ns).collect()),
            frames,
            path,
            fast: camera.replay.pacing == eatr_rt_config::ReplayPacing::Fast,
            looping: camera.replay.looping,
            fast_index: 0,
            due: None,
            finished: false,
            decode_errors: 0,
            frames_sent: 0,
        })
    }

    /// The next pair and when it is due; `None` at the end.
    fn next(&mut self) -> Option<(usize, u64)> {
        if self.fast {
            // As fast as possible: every pair in order, stamped when it is sent.
            fast_next(&mut self.fast_index, self.frames.len(), self.looping)
                .map(|i| (i, monotonic_ns()))
        } else {
            self.player.next(monotonic_ns())
        }
    }
}

impl StereoSource for ReplaySource {
    fn pace(&self) -> Pace {
        // Health and the watchdog go on at least every 50 ms while a pair is not due.
        Pace::Driven {
            max_wait: Duration::from_millis(50),
        }
    }

    fn wait(&mut self, until_ns: u64, stop: &StopFlag) -> bool {
        if self.due.is_none() && !self.finished {
            self.due = self.next();
            if self.due.is_none() {
                self.finished = true;
                tracing::info!(
                    frames_sent = self.frames_sent,
                    skipped = self.player.skipped(),
                    "capture: replay finished"
                );
            }
        }
        let Some((_, due)) = self.due else {
            let _ = wait_until(
                (monotonic_ns() + FINISHED_WAIT_NS).min(until_ns),
                stop,
                |_| {},
            );
            return false;
        };
        // Not due within this cycle's wait: the loop reports health and comes back.
        wait_until(due.min(until_ns), stop, |_| {}) && monotonic_ns() >= due
    }

    fn ready(&self) -> bool {
        self.due.is_some()
    }

    fn capture(
        &mut self,
        _now_ns: u64,
        left: &mut [u8],
        right: &mut [u8],
    ) -> Result<PairStamps, PairError> {
        let (index, due) = self.due.take().expect("ready");
        let start = monotonic_ns();
        let recorded = &self.frames[index];
        let (width, height) = (recorded.info.width_px, recorded.info.height_px);
        let decoded = decode_png_rgb(&recorded.left_png, width, height, left)
            .and_then(|()| decode_png_rgb(&recorded.right_png, width, height, right));
        if let Err(e) = decoded {
            self.decode_errors += 1;
            return Err(PairError::Skipped(format!(
                "{}: frame {}: {e}",
                self.path.display(),
                recorded.info.seq
            )));
        }
        self.frames_sent += 1;
        // The recorded pair's stamps keep their offsets to the frame's own stamp.
        let shift = |t: u64| due + t.saturating_sub(recorded.info.t_ns);
        Ok(PairStamps {
            t_ns: due,
            left_t_ns: shift(recorded.info.left_t_ns),
            right_t_ns: shift(recorded.info.right_t_ns),
            dropped_frames: recorded.info.dropped_frames,
            latency_from_ns: start,
        })
    }

    fn report(&self, _now_ns: u64, h: &mut CaptureHealth) -> RoleState {
        let end = if self.finished { ": finished" } else { "" };
        h.common.set_detail(&format!("replay {}{end}", self.name));
        h.counters.source = CaptureSourceKind::Replay as u64;
        h.counters.frames_skipped_late = self.player.skipped();
        h.counters.decode_errors = self.decode_errors;
        h.counters.laps = self.player.laps();
        if self.finished {
            RoleState::Degraded
        } else {
            RoleState::Ok
        }
    }

    fn latency_kind(&self) -> &'static str {
        "decode"
    }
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

#[cfg(test)]
mod tests {
    use super::fast_next;

    #[test]
    fn a_fast_replay_plays_every_pair_in_order_and_loops_when_asked() {
        let mut index = 0;
        let once: Vec<_> = std::iter::from_fn(|| fast_next(&mut index, 3, false)).collect();
        assert_eq!(once, vec![0, 1, 2]);
        let mut index = 0;
        let looped: Vec<_> = (0..7)
            .filter_map(|_| fast_next(&mut index, 3, true))
            .collect();
        assert_eq!(looped, vec![0, 1, 2, 0, 1, 2, 0]);
        let mut index = 0;
        assert_eq!(fast_next(&mut index, 0, true), None, "nothing to loop");
    }
}
