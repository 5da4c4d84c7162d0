//! Stereo capture from V4L2 devices (the `v4l` crate, memory-mapped streaming):
//!
//! - **side by side**: one UVC device whose frames hold both views next to each other (e.g.
//!   640x240 or 1280x480), split at the middle;
//! - **dual**: two devices, their frames paired by driver timestamp within a tolerance.
//!
//! YUYV is converted and MJPEG decoded to RGB, both cropped and resized to the configured view
//! size (see [`super::convert`]), straight into the caller's buffers — the loaned
//! shared-memory sample; YUYV needs no other buffer, MJPEG one decoded image. Frame health
//! (driver sequence gaps, duplicates, stale frames, pairing failures) is counted per device. A
//! device that disappears (cable pulled) is an error naming it; [`V4l2Stereo::reopen`] brings
//! it back without restarting the process.

use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use v4l::buffer::Type;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

use super::convert::{rgb_to_rgb, yuyv_to_rgb, ViewMap};
use super::frame_health::{pair_step, FrameHealth, PairStep};

/// How the two views reach the computer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Layout {
    SideBySide { device: PathBuf },
    Dual { left: PathBuf, right: PathBuf },
}

/// Pixel format asked of the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    Yuyv,
    Mjpeg,
}

impl PixelFormat {
    fn fourcc(self) -> FourCC {
        match self {
            PixelFormat::Yuyv => FourCC::new(b"YUYV"),
            PixelFormat::Mjpeg => FourCC::new(b"MJPG"),
        }
    }
}

/// What to open and how.
#[derive(Debug, Clone, PartialEq)]
pub struct V4l2Settings {
    pub layout: Layout,
    pub pixel_format: PixelFormat,
    /// Size asked of each device (the driver may pick the nearest it supports).
    pub capture_width_px: u32,
    pub capture_height_px: u32,
    pub fps: u32,
    pub buffers: u32,
    /// Output size of one view.
    pub view_width_px: u32,
    pub view_height_px: u32,
    pub sync_tolerance_ns: u64,
    /// A frame older than this when dequeued is stale (counted, still used).
    pub stale_after_ns: u64,
    /// Longest wait for a frame before the device counts as stalled.
    pub frame_timeout: Duration,
}

/// Why a pair could not be captured.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("cannot open {path}: {source} (is the camera plugged in, and is the user in group `video`?)")]
    Open {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{path}: no frame within {timeout:?}")]
    Timeout { path: PathBuf, timeout: Duration },
    #[error("{path} is gone: {source}")]
    Gone {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}: frame does not decode: {message}")]
    Decode { path: PathBuf, message: String },
}

/// One captured pair's stamps (driver timestamps, `CLOCK_MONOTONIC` ns) and sequence numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PairInfo {
    pub left_t_ns: u64,
    pub right_t_ns: u64,
    pub left_sequence: u32,
    pub right_sequence: u32,
    /// Pairing failures while waiting for this pair (dual layout).
    pub pairing_failures: u64,
}

/// Counters for health.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CaptureHealth {
    /// Per device (one for side by side).
    pub devices: Vec<FrameHealth>,
    pub pairing_failures: u64,
    pub decode_errors: u64,
    pub reopens: u64,
}

struct OpenDevice {
    path: PathBuf,
    // Declared before `device`: the stream unmaps its buffers before the device closes.
    stream: Stream<'static>,
    _device: Device,
    width_px: u32,
    height_px: u32,
    fourcc: FourCC,
}

fn open_device(path: &Path, s: &V4l2Settings, width: u32) -> Result<OpenDevice, CaptureError> {
    let open_err = |source| CaptureError::Open {
        path: path.to_path_buf(),
        source,
    };
    let device = Device::with_path(path).map_err(open_err)?;
    let mut format = device.format().map_err(open_err)?;
    format.width = width;
    format.height = s.capture_height_px;
    format.fourcc = s.pixel_format.fourcc();
    let format = device.set_format(&format).map_err(open_err)?;
    if format.fourcc != s.pixel_format.fourcc() {
        return Err(CaptureError::Format {
            path: path.to_path_buf(),
            message: format!(
                "the device does not deliver {} (it offers {}); set camera.v4l2.pixel_format to what `v4l2-ctl --list-formats` shows",
                s.pixel_format.fourcc(),
                format.fourcc
            ),
        });
    }
    // Best effort: a driver that keeps its own rate is not an error.
    let _ = device.set_params(&v4l::video::capture::Parameters::with_fps(s.fps));
    let mut stream =
        Stream::with_buffers(&device, Type::VideoCapture, s.buffers).map_err(open_err)?;
    stream.set_timeout(s.frame_timeout);
    Ok(OpenDevice {
        path: path.to_path_buf(),
        stream,
        _device: device,
        width_px: format.width,
        height_px: format.height,
        fourcc: format.fourcc,
    })
}

fn timestamp_ns(meta: &v4l::buffer::Metadata) -> u64 {
    let d: Duration = meta.timestamp.into();
    d.as_nanos() as u64
}

/// A V4L2 stereo source.
pub struct V4l2Stereo {
    settings: V4l2Settings,
    devices: Vec<OpenDevice>,
    maps: (ViewMap, ViewMap),
    health: CaptureHealth,
    /// The decoded image of an MJPEG frame.
    jpeg_rgb: Vec<u8>,
}

impl V4l2Stereo {
    /// Opens the device(s) of `settings` and negotiates the format.
    pub fn open(settings: V4l2Settings) -> Result<Self, CaptureError> {
        let devices = Self::open_all(&settings)?;
        let maps = Self::maps(&settings, &devices);
        let health = CaptureHealth {
            devices: vec![FrameHealth::default(); devices.len()],
            ..CaptureHealth::default()
        };
        Ok(Self {
            settings,
            devices,
            maps,
            health,
            jpeg_rgb: Vec::new(),
        })
    }

    fn open_all(s: &V4l2Settings) -> Result<Vec<OpenDevice>, CaptureError> {
        Ok(match &s.layout {
            Layout::SideBySide { device } => vec![open_device(device, s, s.capture_width_px)?],
            Layout::Dual { left, right } => vec![
                open_device(left, s, s.capture_width_px)?,
                open_device(right, s, s.capture_width_px)?,
            ],
        })
    }

    fn maps(s: &V4l2Settings, devices: &[OpenDevice]) -> (ViewMap, ViewMap) {
        let (vw, vh) = (s.view_width_px, s.view_height_px);
        match devices {
            [d] => {
                let half = d.width_px / 2;
                (
                    ViewMap::new(d.width_px, d.height_px, 0, half, vw, vh),
                    ViewMap::new(d.width_px, d.height_px, half, half, vw, vh),
                )
            }
            [l, r, ..] => (
                ViewMap::new(l.width_px, l.height_px, 0, l.width_px, vw, vh),
                ViewMap::new(r.width_px, r.height_px, 0, r.width_px, vw, vh),
            ),
            [] => unreachable!("open_all opens at least one device"),
        }
    }

    /// Closes and opens the device(s) again (after a cable pull); the sequence numbering of a
    /// reopened device starts over and is not counted as a gap.
    pub fn reopen(&mut self) -> Result<(), CaptureError> {
        self.devices.clear();
        let devices = Self::open_all(&self.settings)?;
        self.maps = Self::maps(&self.settings, &devices);
        self.devices = devices;
        for h in &mut self.health.devices {
            h.restart();
        }
        self.health.reopens += 1;
        Ok(())
    }

    /// The negotiated size of each device, e.g. `[(640, 480)]`.
    pub fn device_sizes(&self) -> Vec<(u32, u32)> {
        self.devices
            .iter()
            .map(|d| (d.width_px, d.height_px))
            .collect()
    }

    pub fn health(&self) -> &CaptureHealth {
        &self.health
    }

    /// Waits for the next stereo pair and writes both views (RGB8, the configured size) into
    /// `left_out` and `right_out`; `now_ns` reads the clock (for staleness).
    pub fn capture(
        &mut self,
        left_out: &mut [u8],
        right_out: &mut [u8],
        now_ns: impl Fn() -> u64,
    ) -> Result<PairInfo, CaptureError> {
        let s = &self.settings;
        let (stale_after, tolerance, timeout) =
            (s.stale_after_ns, s.sync_tolerance_ns, s.frame_timeout);
        let (left_map, right_map) = (&self.maps.0, &self.maps.1);
        let health = &mut self.health;
        let jpeg = &mut self.jpeg_rgb;
        match self.devices.as_mut_slice() {
            [dev] => {
                let (data, meta) = next_frame(&mut dev.stream, &dev.path, timeout)?;
                let t = timestamp_ns(&meta);
                health.devices[0].observe(meta.sequence, t, now_ns(), stale_after);
                let image = Image {
                    data,
                    used: meta.bytesused as usize,
                    width: dev.width_px,
                    height: dev.height_px,
                    fourcc: dev.fourcc,
                    path: &dev.path,
                };
                image
                    .convert(left_map, left_out, jpeg)
                    .and_then(|()| image.convert(right_map, right_out, jpeg))
                    .inspect_err(|_| health.decode_errors += 1)?;
                Ok(PairInfo {
                    left_t_ns: t,
                    right_t_ns: t,
                    left_sequence: meta.sequence,
                    right_sequence: meta.sequence,
                    pairing_failures: 0,
                })
            }
            [left, right, ..] => {
                let (mut ld, mut lm) = next_frame(&mut left.stream, &left.path, timeout)?;
                let (mut rd, mut rm) = next_frame(&mut right.stream, &right.path, timeout)?;
                let mut failures = 0;
                loop {
                    match pair_step(timestamp_ns(&lm), timestamp_ns(&rm), tolerance) {
                        PairStep::Pair => break,
                        PairStep::AdvanceLeft => {
                            failures += 1;
                            (ld, lm) = next_frame(&mut left.stream, &left.path, timeout)?;
                        }
                        PairStep::AdvanceRight => {
                            failures += 1;
                            (rd, rm) = next_frame(&mut right.stream, &right.path, timeout)?;
                        }
                    }
                }
                health.pairing_failures += failures;
                let now = now_ns();
                let (tl, tr) = (timestamp_ns(&lm), timestamp_ns(&rm));
                // A stale pair is counted and still used: it is the newest there is.
                health.devices[0].observe(lm.sequence, tl, now, stale_after);
                health.devices[1].observe(rm.sequence, tr, now, stale_after);
                let left_image = Image {
                    data: ld,
                    used: lm.bytesused as usize,
                    width: left.width_px,
                    height: left.height_px,
                    fourcc: left.fourcc,
                    path: &left.path,
                };
                let right_image = Image {
                    data: rd,
                    used: rm.bytesused as usize,
                    width: right.width_px,
                    height: right.height_px,
                    fourcc: right.fourcc,
                    path: &right.path,
                };
                left_image
                    .convert(left_map, left_out, jpeg)
                    .and_then(|()| right_image.convert(right_map, right_out, jpeg))
                    .inspect_err(|_| health.decode_errors += 1)?;
                Ok(PairInfo {
                    left_t_ns: tl,
                    right_t_ns: tr,
                    left_sequence: lm.sequence,
                    right_sequence: rm.sequence,
                    pairing_failures: failures,
                })
            }
            [] => unreachable!("open_all opens at least one device"),
        }
    }
}

/// The next frame of `stream`: its bytes (valid until the stream's next call) and metadata.
fn next_frame<'s>(
    stream: &'s mut Stream<'static>,
    path: &Path,
    timeout: Duration,
) -> Result<(&'s [u8], v4l::buffer::Metadata), CaptureError> {
    match stream.next() {
        Ok((data, meta)) => Ok((data, *meta)),
        Err(e) if e.kind() == io::ErrorKind::TimedOut => Err(CaptureError::Timeout {
            path: path.to_path_buf(),
            timeout,
        }),
        Err(source) => Err(CaptureError::Gone {
            path: path.to_path_buf(),
            source,
        }),
    }
}

/// One captured image and what is needed to convert it.
struct Image<'a> {
    data: &'a [u8],
    used: usize,
    width: u32,
    height: u32,
    fourcc: FourCC,
    path: &'a Path,
}

impl<'a> Image<'a> {
    fn convert(
        &self,
        map: &ViewMap,
        out: &mut [u8],
        jpeg: &mut Vec<u8>,
    ) -> Result<(), CaptureError> {
        convert(
            self.data,
            self.used,
            self.width,
            self.height,
            self.fourcc,
            map,
            out,
            jpeg,
            self.path,
        )
    }
}

/// Converts one captured image (`used` bytes of `data`) into a view.
#[allow(clippy::too_many_arguments)]
fn convert(
    data: &[u8],
    used: usize,
    width: u32,
    height: u32,
    fourcc: FourCC,
    map: &ViewMap,
    out: &mut [u8],
    jpeg_rgb: &mut Vec<u8>,
    path: &Path,
) -> Result<(), CaptureError> {
    let data = &data[..used.min(data.len())];
    if fourcc == PixelFormat::Yuyv.fourcc() {
        let need = (width * height * 2) as usize;
        if data.len() < need {
            return Err(CaptureError::Decode {
                path: path.to_path_buf(),
                message: format!("YUYV frame of {} bytes, {need} expected", data.len()),
            });
        }
        yuyv_to_rgb(data, width, map, out);
        return Ok(());
    }
    decode_jpeg(data, width, height, jpeg_rgb).map_err(|message| CaptureError::Decode {
        path: path.to_path_buf(),
        message,
    })?;
    rgb_to_rgb(jpeg_rgb, width, map, out);
    Ok(())
}

/// Decodes a JPEG of `width` x `height` into `rgb` (resized as needed, reused across frames).
pub fn decode_jpeg(data: &[u8], width: u32, height: u32, rgb: &mut Vec<u8>) -> Result<(), String> {
    use zune_core::bytestream::ZCursor;
    use zune_core::colorspace::ColorSpace;
    use zune_core::options::DecoderOptions;
    let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(data), options);
    decoder.decode_headers().map_err(|e| format!("{e:?}"))?;
    let info = decoder.info().ok_or("no JPEG header")?;
    if (u32::from(info.width), u32::from(info.height)) != (width, height) {
        return Err(format!(
            "JPEG is {}x{}, the device said {width}x{height}",
            info.width, info.height
        ));
    }
    rgb.resize((width * height * 3) as usize, 0);
    decoder.decode_into(rgb).map_err(|e| format!("{e:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_mjpeg_frame_decodes_to_rgb_and_a_wrong_size_is_named() {
        // Left half red, right half blue, as a side-by-side camera would send it.
        let (w, h) = (32u32, 16u32);
        let rgb: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                if i % w < w / 2 {
                    [250, 10, 10]
                } else {
                    [10, 10, 250]
                }
            })
            .collect();
        let mut jpeg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpeg, 95)
            .encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        let mut decoded = Vec::new();
        decode_jpeg(&jpeg, w, h, &mut decoded).unwrap();
        let (left_map, right_map) = (
            ViewMap::new(w, h, 0, 16, 8, 6),
            ViewMap::new(w, h, 16, 16, 8, 6),
        );
        let (mut left, mut right) = (vec![0u8; 8 * 6 * 3], vec![0u8; 8 * 6 * 3]);
        rgb_to_rgb(&decoded, w, &left_map, &mut left);
        rgb_to_rgb(&decoded, w, &right_map, &mut right);
        assert!(
            left.chunks_exact(3).all(|p| p[0] > 200 && p[2] < 60),
            "{left:?}"
        );
        assert!(
            right.chunks_exact(3).all(|p| p[2] > 200 && p[0] < 60),
            "{right:?}"
        );
        let err = decode_jpeg(&jpeg, 64, 16, &mut decoded).unwrap_err();
        assert!(err.contains("JPEG is 32x16"), "{err}");
        assert!(decode_jpeg(b"not a jpeg", w, h, &mut decoded).is_err());
    }
}
