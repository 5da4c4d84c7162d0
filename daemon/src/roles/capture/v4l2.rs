//! V4L2 devices as a stereo source, at their own pace (the driver's frame rate paces the
//! loop). A device that fails (cable pulled, driver removed) makes the role report `failed`
//! with the reason, log it once, and try again every `reopen_ms`; the other roles go on (the
//! policy refuses stale frames, the executor drains), and capture resumes when the device
//! returns.

use eatr_drivers::camera::v4l2::{
    CaptureError, CaptureHealth as DeviceCounts, Layout, PixelFormat, V4l2Settings, V4l2Stereo,
};
use eatr_drivers::camera::FrameHealth;
use eatr_rt_config::{CameraConfig, V4l2Layout, V4l2PixelFormat};
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::RoleState;
use std::time::Duration;

use super::{PairError, PairStamps, StereoSource};
use crate::runtime::{Pace, StopFlag};
use crate::timing::sleep_until_ns;
use eatr_shm_schema::health::{CaptureHealth, CaptureSourceKind};

/// How long capture reports `degraded` after it lost a frame (dropped, stale, unpaired).
const LOSS_DEGRADED_NS: u64 = 2_000_000_000;

/// How long one wait for a closed device lasts before health is reported again.
const CLOSED_WAIT: Duration = Duration::from_millis(50);

pub struct V4l2Source {
    settings: V4l2Settings,
    reopen_ms: u64,
    device: Option<V4l2Stereo>,
    /// Why there is no device (empty while capturing).
    problem: String,
    next_open_ns: u64,
    lost_at_ns: Option<u64>,
    outages: u64,
    last_counts: DeviceCounts,
    /// When frames were last lost (dropped, stale, unpaired): degraded for a while after.
    last_loss_ns: u64,
}

impl V4l2Source {
    pub fn new(camera: &CameraConfig) -> Self {
        Self {
            settings: settings(camera),
            reopen_ms: camera.v4l2.reopen_ms,
            device: None,
            problem: String::new(),
            next_open_ns: 0,
            lost_at_ns: None,
            outages: 0,
            last_counts: DeviceCounts::default(),
            last_loss_ns: 0,
        }
    }

    fn try_open(&mut self, now: u64) {
        match V4l2Stereo::open(self.settings.clone()) {
            Ok(opened) => {
                match self.lost_at_ns.take() {
                    Some(t) => tracing::info!(
                        sizes = ?opened.device_sizes(),
                        "capture: camera back after {:.1} s",
                        (now - t) as f64 / 1e9
                    ),
                    None => tracing::info!(
                        layout = ?self.settings.layout,
                        sizes = ?opened.device_sizes(),
                        "capture: V4L2 camera open"
                    ),
                }
                self.problem.clear();
                self.device = Some(opened);
            }
            Err(e) => {
                let text = e.to_string();
                if text != self.problem {
                    tracing::warn!("capture: {text}; trying again every {} ms", self.reopen_ms);
                    self.problem = text;
                }
                self.lost_at_ns.get_or_insert(now);
                self.next_open_ns = now + self.reopen_ms * 1_000_000;
            }
        }
    }
}

impl StereoSource for V4l2Source {
    fn pace(&self) -> Pace {
        Pace::Driven {
            max_wait: CLOSED_WAIT,
        }
    }

    fn wait(&mut self, until_ns: u64, _stop: &StopFlag) -> bool {
        if self.device.is_none() {
            let now = monotonic_ns();
            if now >= self.next_open_ns {
                self.try_open(now);
            }
            if self.device.is_none() {
                sleep_until_ns(until_ns.min(now + CLOSED_WAIT.as_nanos() as u64));
                return false;
            }
        }
        // Open: the capture itself blocks on the driver until its next frame.
        true
    }

    fn ready(&self) -> bool {
        self.device.is_some()
    }

    fn capture(
        &mut self,
        _now_ns: u64,
        left: &mut [u8],
        right: &mut [u8],
    ) -> Result<PairStamps, PairError> {
        let device = self.device.as_mut().expect("ready");
        let captured = device.capture(left, right, monotonic_ns);
        let counts = device.health().clone();
        let lost = |c: &DeviceCounts| {
            c.devices.iter().map(|d| d.dropped + d.stale).sum::<u64>() + c.pairing_failures
        };
        let done = monotonic_ns();
        if lost(&counts) > lost(&self.last_counts) {
            self.last_loss_ns = done;
        }
        self.last_counts = counts;
        match captured {
            Ok(info) => {
                let t_ns = info.left_t_ns.max(info.right_t_ns);
                Ok(PairStamps {
                    t_ns,
                    left_t_ns: info.left_t_ns,
                    right_t_ns: info.right_t_ns,
                    dropped_frames: self.last_counts.devices.iter().map(|d| d.dropped).sum(),
                    // Driver timestamp (end of exposure) to published sample.
                    latency_from_ns: t_ns,
                })
            }
            Err(e @ CaptureError::Decode { .. }) => Err(PairError::Skipped(e.to_string())),
            Err(e) => {
                self.outages += 1;
                tracing::error!(
                    "capture: {e}; the other roles go on; reopening every {} ms",
                    self.reopen_ms
                );
                self.problem = e.to_string();
                self.lost_at_ns = Some(done);
                self.device = None;
                self.next_open_ns = done + self.reopen_ms * 1_000_000;
                Err(PairError::Lost(self.problem.clone()))
            }
        }
    }

    fn report(&self, now_ns: u64, h: &mut CaptureHealth) -> RoleState {
        h.common.set_detail(if self.problem.is_empty() {
            "v4l2"
        } else {
            &self.problem
        });
        let counts = &self.last_counts;
        let sum = |f: fn(&FrameHealth) -> u64| -> u64 { counts.devices.iter().map(f).sum() };
        h.counters.source = CaptureSourceKind::V4l2 as u64;
        h.counters.frames_dropped = sum(|d| d.dropped);
        h.counters.frames_duplicate = sum(|d| d.duplicates);
        h.counters.frames_stale = sum(|d| d.stale);
        h.counters.pairing_failures = counts.pairing_failures;
        h.counters.decode_errors = counts.decode_errors;
        h.counters.outages = self.outages;
        if !self.problem.is_empty() {
            RoleState::Failed
        } else if self.last_loss_ns > 0
            && now_ns.saturating_sub(self.last_loss_ns) < LOSS_DEGRADED_NS
        {
            RoleState::Degraded
        } else {
            RoleState::Ok
        }
    }

    fn latency_kind(&self) -> &'static str {
        "exposure to publish"
    }
}

/// The capture settings of `camera.v4l2`.
fn settings(camera: &CameraConfig) -> V4l2Settings {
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
        frame_timeout: Duration::from_millis(v.frame_timeout_ms),
    }
}
