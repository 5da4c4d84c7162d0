//! Cost of turning one captured frame into eatr's two 320x240 RGB views (what the capture
//! role does per frame on V4L2, minus the driver's dequeue):
//! - `camera/yuyv_640x240_side_by_side`: YUYV → RGB, split, no resize (1:1);
//! - `camera/mjpeg_1280x480_side_by_side`: JPEG decode (zune-jpeg) of the whole frame, then
//!   split and halve;
//! - `camera/baseline_copy_two_views`: `copy_from_slice` of two RGB views of the same size,
//!   the floor of any path that fills the sample.
//!
//! `cargo bench -p eatr-drivers --bench camera`

use criterion::{criterion_group, criterion_main, Criterion};
use eatr_drivers::camera::convert::{rgb_to_rgb, yuyv_to_rgb, ViewMap};
use eatr_drivers::camera::v4l2::decode_jpeg;
use std::hint::black_box;

const VIEW: usize = 320 * 240 * 3;

/// A test image with structure (gradients and a checker), so JPEG has work to do.
fn rgb_image(w: u32, h: u32) -> Vec<u8> {
    let mut out = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            let checker = if (x / 16 + y / 16) % 2 == 0 { 40 } else { 0 };
            out.extend_from_slice(&[
                (x * 255 / w) as u8,
                (y * 255 / h) as u8,
                (128 + checker) as u8,
            ]);
        }
    }
    out
}

fn convert(c: &mut Criterion) {
    let (w, h) = (640u32, 240u32);
    let yuyv: Vec<u8> = (0..w * h * 2).map(|i| (i % 251) as u8).collect();
    let left_map = ViewMap::new(w, h, 0, w / 2, 320, 240);
    let right_map = ViewMap::new(w, h, w / 2, w / 2, 320, 240);
    let (mut left, mut right) = (vec![0u8; VIEW], vec![0u8; VIEW]);
    c.bench_function("camera/yuyv_640x240_side_by_side", |b| {
        b.iter(|| {
            yuyv_to_rgb(black_box(&yuyv), w, &left_map, &mut left);
            yuyv_to_rgb(black_box(&yuyv), w, &right_map, &mut right);
        })
    });

    let (jw, jh) = (1280u32, 480u32);
    let mut jpeg = Vec::new();
    jpeg_encoder::Encoder::new(&mut jpeg, 85)
        .encode(
            &rgb_image(jw, jh),
            jw as u16,
            jh as u16,
            jpeg_encoder::ColorType::Rgb,
        )
        .expect("encode");
    let left_map = ViewMap::new(jw, jh, 0, jw / 2, 320, 240);
    let right_map = ViewMap::new(jw, jh, jw / 2, jw / 2, 320, 240);
    let mut decoded = Vec::new();
    c.bench_function("camera/mjpeg_1280x480_side_by_side", |b| {
        b.iter(|| {
            decode_jpeg(black_box(&jpeg), jw, jh, &mut decoded).expect("decode");
            rgb_to_rgb(&decoded, jw, &left_map, &mut left);
            rgb_to_rgb(&decoded, jw, &right_map, &mut right);
        })
    });

    let src = rgb_image(320, 480);
    c.bench_function("camera/baseline_copy_two_views", |b| {
        b.iter(|| {
            left.copy_from_slice(black_box(&src[..VIEW]));
            right.copy_from_slice(black_box(&src[VIEW..]));
        })
    });
}

criterion_group!(benches, convert);
criterion_main!(benches);
