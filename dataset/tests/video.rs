//! A dataset whose views are videos (`ImageStorage::Video`, LeRobot `video` features): the
//! meta files say so, the Parquet files hold no images, the views read back close to what
//! was written (H.264 is lossy), and a missing or mismatched video is refused with its name.
//! The encoder and decoder on their own too. Needs `ffmpeg` (tests/hil/setup.sh installs it;
//! an integration test, so the aarch64 unit-test run under qemu-user does not need it).

mod common;

use common::*;
use eatr_dataset::video::{decode, Encoder};
use eatr_dataset::{decode_rgb8, Dataset, DatasetWriter, Frame, ImageStorage};
use parquet::file::reader::{FileReader, SerializedFileReader};
use serde_json::Value;

const W: u32 = 32;
const H: u32 = 24;

/// A smooth gradient that moves with `k` (what a video codec keeps well), as PNG.
fn view(k: u32, shift: u32) -> (Vec<u8>, Vec<u8>) {
    let rgb: Vec<u8> = (0..W * H)
        .flat_map(|p| {
            let (x, y) = (p % W, p / W);
            [
                (x * 5 + k * 4 + shift) as u8,
                (y * 8 + shift) as u8,
                (96 + k * 3) as u8,
            ]
        })
        .collect();
    let mut png = Vec::new();
    let mut encoder = png::Encoder::new(&mut png, W, H);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder
        .write_header()
        .unwrap()
        .write_image_data(&rgb)
        .unwrap();
    (png, rgb)
}

/// An episode's frames (PNG views) and, per frame, the RGB of its left and right view.
type Episode = (Vec<Frame>, Vec<[Vec<u8>; 2]>);

fn video_frames(episode: u32, n: usize) -> Episode {
    let mut rgb = Vec::new();
    let frames = frames(episode, n)
        .into_iter()
        .enumerate()
        .map(|(i, mut frame)| {
            let k = episode * 10 + i as u32;
            let (left, left_rgb) = view(k, 0);
            let (right, right_rgb) = view(k, 20);
            frame.left_png = left;
            frame.right_png = right;
            rgb.push([left_rgb, right_rgb]);
            frame
        })
        .collect();
    (frames, rgb)
}

fn write(scratch: &Scratch) -> [Episode; 2] {
    let mut spec = spec();
    (spec.image_width_px, spec.image_height_px) = (W, H);
    spec.images = ImageStorage::Video;
    let mut writer = DatasetWriter::create(scratch.path(), spec).unwrap();
    let episodes = [video_frames(0, 6), video_frames(1, 4)];
    for (frames, _) in &episodes {
        writer.write_episode("put the bottle away", frames).unwrap();
    }
    writer.finish().unwrap();
    episodes
}

fn mean_error(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(x.abs_diff(*y)))
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn video_views_are_named_in_the_meta_files_and_read_back_close() {
    let scratch = Scratch::new("video");
    let episodes = write(&scratch);
    let dir = scratch.path();
    let info: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("meta/info.json")).unwrap())
            .unwrap();
    assert_eq!(info["total_videos"], 4, "{info}");
    assert_eq!(
        info["video_path"],
        "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
    );
    for view in ["observation.images.left", "observation.images.right"] {
        let feature = &info["features"][view];
        assert_eq!(feature["dtype"], "video", "{feature}");
        assert_eq!(feature["shape"], serde_json::json!([H, W, 3]));
        assert_eq!(feature["info"]["video.codec"], "h264");
        assert_eq!(feature["info"]["video.fps"], 10.0);
        for episode in 0..2 {
            let file = dir.join(format!("videos/chunk-000/{view}/episode_{episode:06}.mp4"));
            assert!(file.is_file(), "{}", file.display());
        }
    }
    // The Parquet files hold no image columns: the views are in the videos.
    let parquet = std::fs::File::open(dir.join("data/chunk-000/episode_000000.parquet")).unwrap();
    let reader = SerializedFileReader::new(parquet).unwrap();
    let schema = reader.metadata().file_metadata().schema_descr();
    let columns: Vec<String> = (0..schema.num_columns())
        .map(|i| schema.column(i).path().string())
        .collect();
    assert!(
        columns.iter().all(|c| !c.starts_with("observation.images")),
        "{columns:?}"
    );
    assert!(columns.iter().any(|c| c.starts_with("observation.state")));

    let dataset = Dataset::open(dir).unwrap();
    assert_eq!(dataset.spec().images, ImageStorage::Video);
    for (index, (frames, rgb)) in episodes.iter().enumerate() {
        let read = dataset.read_episode(index as u64, true).unwrap();
        assert_eq!(read.frames.len(), frames.len());
        for (i, (got, want)) in read.frames.iter().zip(frames).enumerate() {
            assert_eq!(
                (&got.state, &got.action, got.timestamp_s, &got.subtask),
                (&want.state, &want.action, want.timestamp_s, &want.subtask)
            );
            for (png, original) in [(&got.left_png, &rgb[i][0]), (&got.right_png, &rgb[i][1])] {
                let decoded = decode_rgb8(png, W, H).unwrap();
                let error = mean_error(&decoded, original);
                assert!(error < 3.0, "episode {index} frame {i}: mean error {error}");
            }
        }
        // The left and right videos are not swapped.
        let left = decode_rgb8(&read.frames[0].left_png, W, H).unwrap();
        assert!(mean_error(&left, &rgb[0][0]) < mean_error(&left, &rgb[0][1]));
    }
    let without = dataset.read_episode(1, false).unwrap();
    assert!(without.frames.iter().all(|f| f.left_png.is_empty()));
}

#[test]
fn a_missing_or_mismatched_video_is_refused_with_its_name() {
    let scratch = Scratch::new("video-bad");
    write(&scratch);
    let dir = scratch.path();
    let left = |episode: u32| {
        dir.join(format!(
            "videos/chunk-000/observation.images.left/episode_{episode:06}.mp4"
        ))
    };
    // Episode 1 (4 frames) gets episode 0's video (6 frames).
    std::fs::copy(left(0), left(1)).unwrap();
    let dataset = Dataset::open(dir).unwrap();
    let err = dataset.read_episode(1, true).unwrap_err().to_string();
    assert!(
        err.contains("episode_000001.mp4") && err.contains("more than the episode's 4 frames"),
        "{err}"
    );
    // Without the views it still reads.
    assert_eq!(dataset.read_episode(1, false).unwrap().frames.len(), 4);

    std::fs::remove_file(left(1)).unwrap();
    let err = Dataset::open(dir).unwrap_err().to_string();
    assert!(
        err.contains("episode_000001.mp4") && err.contains("missing"),
        "{err}"
    );
}

#[test]
fn odd_sized_views_cannot_be_videos() {
    let scratch = Scratch::new("video-odd");
    let mut spec = spec();
    (spec.image_width_px, spec.image_height_px) = (9, 6);
    spec.images = ImageStorage::Video;
    let err = DatasetWriter::create(scratch.path(), spec)
        .unwrap_err()
        .to_string();
    assert!(err.contains("must be even"), "{err}");
}

fn gradient(w: u32, h: u32, k: usize) -> Vec<u8> {
    // Smooth gradients that move with k: what a codec keeps well.
    (0..(w * h) as usize)
        .flat_map(|p| {
            let (x, y) = (p % w as usize, p / w as usize);
            [(x * 4 + k * 8) as u8, (y * 4) as u8, 128u8]
        })
        .collect()
}

#[test]
fn frames_encode_and_decode_back_close_and_counted() {
    let dir = std::env::temp_dir().join(format!("eatr-video-{}", std::process::id()));
    let path = dir.join("v.mp4");
    let (w, h) = (32, 16);
    let mut encoder = Encoder::start(&path, w, h, 10.0).unwrap();
    for k in 0..5 {
        encoder.push(&gradient(w, h, k)).unwrap();
    }
    encoder.finish().unwrap();
    let frames = decode(&path, w, h, 5).unwrap();
    assert_eq!(frames.len(), 5);
    for (k, got) in frames.iter().enumerate() {
        let want = gradient(w, h, k);
        let mean: f64 = got
            .iter()
            .zip(&want)
            .map(|(a, b)| f64::from(a.abs_diff(*b)))
            .sum::<f64>()
            / want.len() as f64;
        assert!(mean < 4.0, "frame {k}: mean error {mean}");
    }
    let fewer = decode(&path, w, h, 4).unwrap_err().to_string();
    assert!(
        fewer.contains("more than the episode's 4 frames"),
        "{fewer}"
    );
    let more = decode(&path, w, h, 6).unwrap_err().to_string();
    assert!(more.contains("holds 5 frames, the episode 6"), "{more}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_unfinished_encoder_leaves_nothing_and_odd_sizes_are_refused() {
    let dir = std::env::temp_dir().join(format!("eatr-video-drop-{}", std::process::id()));
    let path = dir.join("v.mp4");
    let mut encoder = Encoder::start(&path, 8, 8, 10.0).unwrap();
    encoder.push(&gradient(8, 8, 0)).unwrap();
    let short = encoder.push(&[0u8; 5]).unwrap_err().to_string();
    assert!(short.contains("a frame of 5 bytes"), "{short}");
    drop(encoder);
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
    let odd = Encoder::start(&path, 9, 8, 10.0).err().unwrap().to_string();
    assert!(odd.contains("must be even"), "{odd}");
    std::fs::remove_dir_all(&dir).unwrap();
}
