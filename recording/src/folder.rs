//! A folder of PNG stereo pairs, the other replay source: `timestamps.csv` names each pair and
//! its capture time, one line per pair:
//!
//! ```text
//! # t_ns,left,right          (comment lines and this header are optional)
//! 1000000000,000000_left.png,000000_right.png
//! 1033333333,000001_left.png,000001_right.png
//! ```
//!
//! `t_ns` is any nanosecond clock (only differences matter); file names are relative to the
//! folder. Both views of a pair must be 8-bit RGB PNGs of the same size.

use std::path::{Path, PathBuf};

use crate::messages::StereoFrameInfo;
use crate::{ReadError, RecordedFrame};

/// Name of the index file of a PNG folder.
pub const TIMESTAMPS_FILE: &str = "timestamps.csv";

/// Size of a PNG from its header, or `None` when it is not a PNG.
fn png_size(data: &[u8]) -> Option<(u32, u32)> {
    if data.len() < 24 || &data[..8] != b"\x89PNG\r\n\x1a\n" {
        return None;
    }
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    Some((be(&data[16..20]), be(&data[20..24])))
}

/// Reads every pair `dir/timestamps.csv` lists (PNG bytes, not decoded).
pub fn read_png_folder(dir: &Path) -> Result<Vec<RecordedFrame>, ReadError> {
    let index = dir.join(TIMESTAMPS_FILE);
    let text = std::fs::read_to_string(&index).map_err(|source| ReadError::Io {
        path: index.clone(),
        source,
    })?;
    let bad = |line: usize, message: String| ReadError::Folder {
        path: index.clone(),
        line,
        message,
    };
    let read = |name: &str, line: usize| -> Result<Vec<u8>, ReadError> {
        let path: PathBuf = dir.join(name);
        std::fs::read(&path).map_err(|e| bad(line, format!("cannot read {}: {e}", path.display())))
    };
    let mut frames: Vec<RecordedFrame> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let raw = raw.trim();
        if raw.is_empty() || raw.starts_with('#') || raw.starts_with("t_ns") {
            continue;
        }
        let fields: Vec<&str> = raw.split(',').map(str::trim).collect();
        let [t, left, right] = fields[..] else {
            return Err(bad(
                line,
                format!("expected `t_ns,left,right`, got {raw:?}"),
            ));
        };
        let t_ns: u64 = t
            .parse()
            .map_err(|_| bad(line, format!("t_ns {t:?} is not a whole number of ns")))?;
        if let Some(previous) = frames.last() {
            if t_ns <= previous.info.t_ns {
                return Err(bad(line, format!("t_ns {t_ns} does not increase")));
            }
        }
        let (left_png, right_png) = (read(left, line)?, read(right, line)?);
        let size = png_size(&left_png).ok_or_else(|| bad(line, format!("{left} is not a PNG")))?;
        if png_size(&right_png) != Some(size) {
            return Err(bad(
                line,
                format!(
                    "{right} is not a PNG of the left view's size {}x{}",
                    size.0, size.1
                ),
            ));
        }
        frames.push(RecordedFrame {
            info: StereoFrameInfo {
                t_ns,
                seq: frames.len() as u64 + 1,
                width_px: size.0,
                height_px: size.1,
                left_t_ns: t_ns,
                right_t_ns: t_ns,
                dropped_frames: 0,
            },
            left_png,
            right_png,
        });
    }
    if frames.is_empty() {
        return Err(bad(0, "lists no pairs".into()));
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encode_png_rgb;

    #[test]
    fn a_folder_reads_in_order_and_bad_lines_are_named() {
        let dir = std::env::temp_dir().join(format!("eatr-pngs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let png = encode_png_rgb(&[7u8; 4 * 2 * 3], 4, 2).unwrap();
        for name in ["a_l.png", "a_r.png", "b_l.png", "b_r.png"] {
            std::fs::write(dir.join(name), &png).unwrap();
        }
        std::fs::write(
            dir.join(TIMESTAMPS_FILE),
            "t_ns,left,right\n# two pairs\n100,a_l.png,a_r.png\n200,b_l.png,b_r.png\n",
        )
        .unwrap();
        let frames = read_png_folder(&dir).unwrap();
        assert_eq!(frames.len(), 2);
        assert_eq!((frames[1].info.t_ns, frames[1].info.width_px), (200, 4));
        std::fs::write(
            dir.join(TIMESTAMPS_FILE),
            "100,a_l.png,a_r.png\n50,b_l.png,b_r.png\n",
        )
        .unwrap();
        let err = read_png_folder(&dir).unwrap_err().to_string();
        assert!(
            err.contains("timestamps.csv:2: ") && err.contains("does not increase"),
            "{err}"
        );
        std::fs::write(dir.join(TIMESTAMPS_FILE), "100,a_l.png,missing.png\n").unwrap();
        let err = read_png_folder(&dir).unwrap_err().to_string();
        assert!(err.contains("missing.png"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
