//! The stereo pair on the wire: encoding and decoding one 320x240 pair (the default views) as
//! raw, PNG and JPEG, against the raw copy as the baseline; the message sizes are printed.
//! The pair is a MuJoCo render of the task scene (docs/occlusion-*.png).
//!
//! `cargo bench -p eatr-remote --bench wire`

use criterion::{criterion_group, criterion_main, Criterion};
use eatr_remote::clock::ClockMap;
use eatr_remote::views::ViewCodec;
use eatr_remote::wire;
use eatr_shm_schema::{SampleHeader, StereoFrame, ZeroValid};
use std::hint::black_box;

fn view(path: &str) -> (u32, u32, Vec<u8>) {
    let file = std::fs::File::open(format!("{}/../{path}", env!("CARGO_MANIFEST_DIR"))).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap();
    let mut rgb = vec![0u8; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut rgb).unwrap();
    rgb.truncate(info.buffer_size());
    (info.width, info.height, rgb)
}

fn pair() -> Box<StereoFrame> {
    let (w, h, left) = view("docs/occlusion-primary.png");
    let (_, _, right) = view("docs/occlusion-auxiliary.png");
    let mut frame = StereoFrame::zeroed_box();
    frame.header = SampleHeader::new(1, 1_000_000);
    frame.set_size(w, h).unwrap();
    let (l, r) = frame.views_mut();
    l.copy_from_slice(&left);
    r.copy_from_slice(&right);
    frame
}

fn stereo(c: &mut Criterion) {
    let frame = pair();
    let mut group = c.benchmark_group("stereo pair 320x240");
    for codec in [
        ViewCodec::Raw,
        ViewCodec::Png,
        ViewCodec::Jpeg { quality: 85 },
        ViewCodec::Jpeg { quality: 60 },
    ] {
        let mut bytes = Vec::new();
        wire::encode_stereo(&frame, codec, 1, &mut bytes).unwrap();
        println!("{codec}: {} bytes a pair", bytes.len());
        group.bench_function(format!("encode {codec}"), |b| {
            b.iter(|| wire::encode_stereo(black_box(&frame), codec, 1, &mut bytes).unwrap())
        });
        let mut into = StereoFrame::zeroed_box();
        group.bench_function(format!("decode {codec}"), |b| {
            b.iter(|| {
                wire::decode_stereo(black_box(&bytes), &ClockMap::SAME_CLOCK, &mut into).unwrap()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, stereo);
criterion_main!(benches);
