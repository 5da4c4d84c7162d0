//! What the integration tests share: a spec shaped like eatr's (37 state, 33 action
//! dimensions, 8x6 views), synthetic frames with real PNGs, and scratch directories.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use eatr_dataset::{DatasetSpec, Frame};

pub const STATE_WIDTH: usize = 37;
pub const ACTION_WIDTH: usize = 33;
pub const WIDTH_PX: u32 = 8;
pub const HEIGHT_PX: u32 = 6;

pub fn spec() -> DatasetSpec {
    DatasetSpec {
        fps: 10.0,
        robot_type: "eatr_humanoid".into(),
        state_names: (0..STATE_WIDTH).map(|i| format!("q{i}_rad")).collect(),
        action_names: (0..ACTION_WIDTH)
            .map(|i| format!("q{i}_target_rad"))
            .collect(),
        image_height_px: HEIGHT_PX,
        image_width_px: WIDTH_PX,
        state_groups: vec![
            ("left_arm".into(), 0, 7),
            ("right_arm".into(), 7, 14),
            ("body".into(), 14, STATE_WIDTH),
        ],
        action_groups: vec![
            ("left_arm".into(), 0, 7),
            ("right_arm".into(), 7, 14),
            ("body".into(), 14, ACTION_WIDTH),
        ],
        images: eatr_dataset::ImageStorage::Png,
    }
}

/// An 8-bit RGB PNG of `width` x `height` whose pixels depend on `seed`.
pub fn png_rgb(width: u32, height: u32, seed: u32) -> Vec<u8> {
    let data: Vec<u8> = (0..width * height * 3)
        .map(|i| (i.wrapping_mul(37).wrapping_add(seed.wrapping_mul(101)) % 256) as u8)
        .collect();
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder
        .write_header()
        .unwrap()
        .write_image_data(&data)
        .unwrap();
    out
}

/// `n` frames of episode `episode`; subtasks "search" then "grasp", the last frame none.
pub fn frames(episode: u32, n: usize) -> Vec<Frame> {
    (0..n)
        .map(|i| {
            let t = (episode * 1000 + i as u32) as f32;
            Frame {
                state: (0..STATE_WIDTH)
                    .map(|d| (t * 0.01 + d as f32).sin())
                    .collect(),
                action: (0..ACTION_WIDTH)
                    .map(|d| (t * 0.02 - d as f32).cos())
                    .collect(),
                timestamp_s: i as f32 * 0.1,
                left_png: png_rgb(WIDTH_PX, HEIGHT_PX, episode * 100 + i as u32),
                right_png: png_rgb(WIDTH_PX, HEIGHT_PX, episode * 100 + i as u32 + 50),
                subtask: match i {
                    _ if i + 1 == n => None,
                    _ if i < n / 2 => Some("search".to_string()),
                    _ => Some("grasp".to_string()),
                },
            }
        })
        .collect()
}

/// A fresh path under the system's temporary directory, removed (with what is in it) on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Self {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let path = std::env::temp_dir().join(format!(
            "eatr-dataset-test-{}-{name}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&path);
        Scratch(path)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A finished two-episode dataset (5 and 3 frames) under `scratch`.
pub fn write_two_episodes(scratch: &Scratch) -> (Vec<Frame>, Vec<Frame>) {
    let mut writer = eatr_dataset::DatasetWriter::create(scratch.path(), spec()).unwrap();
    let (a, b) = (frames(0, 5), frames(1, 3));
    assert_eq!(
        writer
            .write_episode("put the bottle in the red basket", &a)
            .unwrap(),
        0
    );
    assert_eq!(
        writer
            .write_episode("put the bottle in the blue basket", &b)
            .unwrap(),
        1
    );
    writer.finish().unwrap();
    (a, b)
}
