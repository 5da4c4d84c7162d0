//! The views as mp4 (LeRobot `video` features, what GR00T's loader reads): one H.264 file in
//! yuv420p per view and episode under `videos/`, frame `i` at `i / fps`, encoded and decoded by
//! Debian's `ffmpeg` in a child process.
//!
//! The encoder is fed one frame at a time, so an episode's views never sit in memory whole;
//! the decoder reads exactly the frames the episode has and refuses a file that holds more or
//! fewer (it never reads past `frames x width x height x 3` bytes).

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

use crate::DatasetError;

/// What `info.json` says of each video.
pub const CODEC: &str = "h264";
pub const PIX_FMT: &str = "yuv420p";
/// Every second frame a key frame (LeRobot's choice: seeking to a timestamp stays cheap).
const GOP_FRAMES: &str = "2";
/// x264's constant quality; 18 is visually lossless for these renders.
const CRF: &str = "18";
/// The program, `$EATR_FFMPEG` if set.
fn ffmpeg() -> PathBuf {
    std::env::var_os("EATR_FFMPEG").map_or_else(|| PathBuf::from("ffmpeg"), PathBuf::from)
}

fn spawn_error(path: &Path, e: &std::io::Error) -> DatasetError {
    let reason = if e.kind() == std::io::ErrorKind::NotFound {
        "ffmpeg is not installed: video datasets are encoded and decoded with it \
         (`apt-get install ffmpeg`, or set EATR_FFMPEG to its path)"
            .to_string()
    } else {
        format!("ffmpeg does not start ({e})")
    };
    DatasetError::Video {
        path: path.to_path_buf(),
        reason,
    }
}

/// Whether a view of this size can be an H.264 yuv420p video (both sides even).
pub fn check_size(width_px: u32, height_px: u32) -> Result<(), String> {
    if !width_px.is_multiple_of(2) || !height_px.is_multiple_of(2) {
        return Err(format!(
            "views of {width_px}x{height_px} px cannot be stored as yuv420p video: both sides \
             must be even (store them as images instead)"
        ));
    }
    Ok(())
}

/// One view of one episode being encoded: into a hidden temporary file beside `path`, which
/// [`finish`](Encoder::finish) renames to `path`. Dropped unfinished, the child is killed
/// and the temporary file removed.
pub struct Encoder {
    path: PathBuf,
    tmp: PathBuf,
    child: Option<Child>,
    stdin: Option<ChildStdin>,
    frame_bytes: usize,
}

impl Encoder {
    pub fn start(
        path: &Path,
        width_px: u32,
        height_px: u32,
        fps: f64,
    ) -> Result<Self, DatasetError> {
        check_size(width_px, height_px).map_err(|reason| DatasetError::Video {
            path: path.to_path_buf(),
            reason,
        })?;
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|e| DatasetError::io(parent, e))?;
        }
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        // ffmpeg picks the container from the name: keep `.mp4` last.
        let tmp = path.with_file_name(format!(".tmp.{name}"));
        let mut child = Command::new(ffmpeg())
            .args(["-hide_banner", "-loglevel", "error", "-nostdin", "-y"])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args(["-s", &format!("{width_px}x{height_px}")])
            .args(["-r", &format!("{fps}")])
            .args(["-i", "pipe:0"])
            .args(["-c:v", "libx264", "-preset", "veryfast", "-crf", CRF])
            .args(["-g", GOP_FRAMES, "-pix_fmt", PIX_FMT])
            .args(["-movflags", "+faststart"])
            .arg(&tmp)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| spawn_error(path, &e))?;
        let stdin = child.stdin.take();
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            child: Some(child),
            stdin,
            frame_bytes: width_px as usize * height_px as usize * 3,
        })
    }

    fn failed(&mut self, reason: String) -> DatasetError {
        // What ffmpeg said is the better reason, when it said something.
        let said = self.stop();
        DatasetError::Video {
            path: self.path.clone(),
            reason: if said.is_empty() {
                reason
            } else {
                format!("{reason}: ffmpeg: {said}")
            },
        }
    }

    /// Kills the child (if still running) and returns the end of what it wrote to stderr.
    fn stop(&mut self) -> String {
        self.stdin.take();
        let mut said = String::new();
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            if let Some(mut err) = child.stderr.take() {
                let _ = err.by_ref().take(4096).read_to_string(&mut said);
            }
            let _ = child.wait();
        }
        let _ = std::fs::remove_file(&self.tmp);
        said.trim().to_string()
    }

    /// One frame, RGB8 row-major of the size given at the start.
    pub fn push(&mut self, rgb: &[u8]) -> Result<(), DatasetError> {
        if rgb.len() != self.frame_bytes {
            let reason = format!(
                "a frame of {} bytes, the video's frames have {}",
                rgb.len(),
                self.frame_bytes
            );
            return Err(self.failed(reason));
        }
        let written = match self.stdin.as_mut() {
            Some(stdin) => stdin.write_all(rgb),
            None => return Err(self.failed("the encoder has stopped".into())),
        };
        written.map_err(|e| self.failed(format!("writing a frame to ffmpeg failed ({e})")))
    }

    /// Ends the stream, waits for ffmpeg and renames the file into place.
    pub fn finish(mut self) -> Result<(), DatasetError> {
        self.stdin.take();
        let Some(child) = self.child.take() else {
            return Err(self.failed("the encoder has stopped".into()));
        };
        let out = child
            .wait_with_output()
            .map_err(|e| self.failed(format!("waiting for ffmpeg failed ({e})")))?;
        if !out.status.success() {
            let said = String::from_utf8_lossy(&out.stderr).trim().to_string();
            let _ = std::fs::remove_file(&self.tmp);
            return Err(DatasetError::Video {
                path: self.path.clone(),
                reason: format!("ffmpeg failed ({}): {said}", out.status),
            });
        }
        std::fs::rename(&self.tmp, &self.path).map_err(|e| DatasetError::io(&self.path, e))
    }
}

impl Drop for Encoder {
    fn drop(&mut self) {
        if self.child.is_some() {
            self.stop();
        }
    }
}

/// Decodes the video at `path` into exactly `frames` RGB8 frames of `width_px x height_px`.
pub fn decode(
    path: &Path,
    width_px: u32,
    height_px: u32,
    frames: usize,
) -> Result<Vec<Vec<u8>>, DatasetError> {
    let bad = |reason: String| DatasetError::Video {
        path: path.to_path_buf(),
        reason,
    };
    if !path.is_file() {
        return Err(bad(
            "missing: the dataset's info.json says its views are videos".into(),
        ));
    }
    let mut child = Command::new(ffmpeg())
        .args(["-hide_banner", "-loglevel", "error", "-nostdin"])
        .arg("-i")
        .arg(path)
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24"])
        .args(["-s", &format!("{width_px}x{height_px}")])
        .args(["-vsync", "passthrough", "pipe:1"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| spawn_error(path, &e))?;
    let frame_bytes = width_px as usize * height_px as usize * 3;
    let mut out = Vec::with_capacity(frames);
    let mut stdout = child.stdout.take().expect("stdout was piped");
    let mut failure = None;
    for i in 0..frames {
        let mut frame = vec![0u8; frame_bytes];
        if let Err(e) = stdout.read_exact(&mut frame) {
            failure = Some(if e.kind() == std::io::ErrorKind::UnexpectedEof {
                format!("it holds {i} frames, the episode {frames}")
            } else {
                format!("reading ffmpeg's output failed ({e})")
            });
            break;
        }
        out.push(frame);
    }
    if failure.is_none() {
        // One byte more is a frame more than the episode has.
        let mut extra = [0u8; 1];
        if matches!(stdout.read(&mut extra), Ok(1)) {
            failure = Some(format!("it holds more than the episode's {frames} frames"));
        }
    }
    drop(stdout);
    if failure.is_some() {
        let _ = child.kill();
    }
    let mut said = String::new();
    if let Some(mut err) = child.stderr.take() {
        let _ = err.by_ref().take(4096).read_to_string(&mut said);
    }
    let status = child
        .wait()
        .map_err(|e| bad(format!("waiting for ffmpeg failed ({e})")))?;
    let said = said.trim();
    match failure {
        Some(reason) if said.is_empty() => Err(bad(reason)),
        Some(reason) => Err(bad(format!("{reason}: ffmpeg: {said}"))),
        None if !status.success() => Err(bad(format!("ffmpeg failed ({status}): {said}"))),
        None => Ok(out),
    }
}
