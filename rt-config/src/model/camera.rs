//! `[camera]`, `[camera.v4l2]` and `[camera.replay]`: where stereo frames come from and their
//! geometry. The synthetic scene, `[camera.sim]`, has its own file.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use super::SimSceneConfig;
use crate::validate::{Problems, MAX_VIEW_HEIGHT_PX, MAX_VIEW_WIDTH_PX};

/// Where stereo frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraSource {
    /// The synthetic stereo scene of `eatr-drivers` (`--sim` selects it).
    Sim,
    /// A V4L2 stereo device.
    V4l2,
    /// Recorded frames.
    Replay,
}

/// The head-mounted stereo camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    #[serde(default = "default_camera_source")]
    pub source: CameraSource,
    /// Width of one view, in pixels.
    #[serde(default = "default_width")]
    pub width_px: u32,
    /// Height of one view, in pixels.
    #[serde(default = "default_height")]
    pub height_px: u32,
    #[serde(default = "default_camera_rate")]
    pub rate_hz: f64,
    /// Distance between the two optical centres, in m.
    #[serde(default = "default_baseline")]
    pub baseline_m: f64,
    /// Horizontal field of view of one view, in degrees.
    #[serde(default = "default_hfov")]
    pub hfov_deg: f64,
    #[serde(default)]
    pub sim: SimSceneConfig,
    #[serde(default)]
    pub replay: CameraReplayConfig,
    #[serde(default)]
    pub v4l2: V4l2Config,
}

/// `camera.source = "v4l2"`: UVC / V4L2 devices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct V4l2Config {
    /// `side_by_side`: one device whose frames hold both views (left half primary);
    /// `dual`: two devices paired by driver timestamp.
    #[serde(default)]
    pub layout: V4l2Layout,
    /// The side-by-side device, or the primary (left) one in `dual`.
    #[serde(default = "default_v4l2_device")]
    pub device: PathBuf,
    /// The auxiliary (right) device in `dual`.
    #[serde(default)]
    pub right_device: Option<PathBuf>,
    /// `yuyv` or `mjpeg` (decoded to RGB).
    #[serde(default)]
    pub pixel_format: V4l2PixelFormat,
    /// Frame size asked of each device, in pixels (side by side: both views, e.g. 640x240 or
    /// 1280x480); the driver may choose the nearest size it has. Views are cropped to the
    /// configured aspect ratio at their centre and resized to `camera.width_px` x `height_px`.
    #[serde(default = "default_v4l2_width")]
    pub capture_width_px: u32,
    #[serde(default = "default_v4l2_height")]
    pub capture_height_px: u32,
    /// Driver buffers (memory-mapped).
    #[serde(default = "default_v4l2_buffers")]
    pub buffers: u32,
    /// Largest driver-timestamp difference of a `dual` pair, in ms.
    #[serde(default = "default_sync_tolerance_ms")]
    pub sync_tolerance_ms: f64,
    /// A device silent this long counts as gone and is reopened, in ms.
    #[serde(default = "default_frame_timeout_ms")]
    pub frame_timeout_ms: u64,
    /// How often a gone device is tried again, in ms.
    #[serde(default = "default_reopen_ms")]
    pub reopen_ms: u64,
}

impl Default for V4l2Config {
    fn default() -> Self {
        Self {
            layout: V4l2Layout::default(),
            device: default_v4l2_device(),
            right_device: None,
            pixel_format: V4l2PixelFormat::default(),
            capture_width_px: default_v4l2_width(),
            capture_height_px: default_v4l2_height(),
            buffers: default_v4l2_buffers(),
            sync_tolerance_ms: default_sync_tolerance_ms(),
            frame_timeout_ms: default_frame_timeout_ms(),
            reopen_ms: default_reopen_ms(),
        }
    }
}

/// How the views reach the computer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum V4l2Layout {
    #[default]
    SideBySide,
    Dual,
}

/// Pixel format asked of the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum V4l2PixelFormat {
    #[default]
    Yuyv,
    Mjpeg,
}

fn default_v4l2_device() -> PathBuf {
    PathBuf::from("/dev/video0")
}
fn default_v4l2_width() -> u32 {
    640
}
fn default_v4l2_height() -> u32 {
    240
}
fn default_v4l2_buffers() -> u32 {
    4
}
fn default_sync_tolerance_ms() -> f64 {
    5.0
}
fn default_frame_timeout_ms() -> u64 {
    1000
}
fn default_reopen_ms() -> u64 {
    500
}

/// `camera.source = "replay"`: frames from a recording (`eatrctl record`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct CameraReplayConfig {
    /// The MCAP recording, or a folder of PNG pairs with a `timestamps.csv` (see
    /// `eatr_recording::read_png_folder`); relative paths are relative to the config file.
    /// `--replay FILE` sets it.
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// Start over at the end instead of stopping (the role then reports `replay finished`).
    #[serde(default, rename = "loop")]
    pub looping: bool,
    /// `realtime`: each pair at its recorded time; `fast`: as fast as the role can decode,
    /// stamped when sent (a capture-side check; the policy sees no real pace).
    #[serde(default)]
    pub pacing: ReplayPacing,
}

/// How fast a recording replays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReplayPacing {
    #[default]
    Realtime,
    Fast,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            source: default_camera_source(),
            width_px: default_width(),
            height_px: default_height(),
            rate_hz: default_camera_rate(),
            baseline_m: default_baseline(),
            hfov_deg: default_hfov(),
            sim: SimSceneConfig::default(),
            replay: CameraReplayConfig::default(),
            v4l2: V4l2Config::default(),
        }
    }
}

fn default_camera_source() -> CameraSource {
    CameraSource::V4l2
}
fn default_width() -> u32 {
    320
}
fn default_height() -> u32 {
    240
}
fn default_camera_rate() -> f64 {
    30.0
}
fn default_baseline() -> f64 {
    0.06
}
fn default_hfov() -> f64 {
    90.0
}

impl CameraConfig {
    /// Problems of `[camera]` and its sub-tables.
    pub(crate) fn validate(&self, p: &mut Problems) {
        let camera = self;
        if camera.source == CameraSource::V4l2 {
            camera.v4l2.validate(p);
        }
        // The occlusion's problems have always come before the camera's own: keep the order.
        if let Some(occlusion) = &camera.sim.occlusion {
            occlusion.validate(p);
        }
        if camera.source == CameraSource::Replay && camera.replay.file.is_none() {
            p.push(
            "camera.replay.file",
            "camera.source = \"replay\" needs a recording: set camera.replay.file or run with --replay FILE".to_string(),
        );
        }
        if camera.width_px == 0 || camera.width_px > MAX_VIEW_WIDTH_PX {
            p.push(
                "camera.width_px",
                format!(
                    "must be in 1..={MAX_VIEW_WIDTH_PX}, got {}",
                    camera.width_px
                ),
            );
        }
        if camera.height_px == 0 || camera.height_px > MAX_VIEW_HEIGHT_PX {
            p.push(
                "camera.height_px",
                format!(
                    "must be in 1..={MAX_VIEW_HEIGHT_PX}, got {}",
                    camera.height_px
                ),
            );
        }
        p.rate_hz("camera.rate_hz", camera.rate_hz);
        p.positive("camera.baseline_m", camera.baseline_m);
        if !(camera.hfov_deg.is_finite() && camera.hfov_deg > 1.0 && camera.hfov_deg < 179.0) {
            p.push(
                "camera.hfov_deg",
                format!("must be in (1, 179), got {}", camera.hfov_deg),
            );
        }
        camera.sim.validate(p);
    }
}

impl V4l2Config {
    /// Problems of `[camera.v4l2]`; only checked when it is the source.
    pub(crate) fn validate(&self, p: &mut Problems) {
        let v = self;
        if v.layout == V4l2Layout::Dual && v.right_device.is_none() {
            p.push(
                "camera.v4l2.right_device",
                "layout = \"dual\" needs the auxiliary (right) device, e.g. \"/dev/video2\""
                    .to_string(),
            );
        }
        if v.capture_width_px == 0 || v.capture_height_px == 0 {
            p.push(
                "camera.v4l2.capture_width_px",
                "capture size must be > 0".to_string(),
            );
        }
        if v.buffers < 2 {
            p.push(
                "camera.v4l2.buffers",
                format!("must be >= 2, got {}", v.buffers),
            );
        }
        p.duration_ms("camera.v4l2.sync_tolerance_ms", v.sync_tolerance_ms);
        if v.frame_timeout_ms == 0 || v.reopen_ms == 0 {
            p.push(
                "camera.v4l2.frame_timeout_ms",
                "frame_timeout_ms and reopen_ms must be > 0".to_string(),
            );
        }
    }
}
