//! How one RGB view travels: JPEG at a quality (the default: ~20x smaller than raw on the
//! simulated scene), lossless PNG where a test or a study needs the exact pixels, or raw.
//!
//! Decoding checks the image's own size against the size the message declares before it
//! touches a byte of pixels, and writes straight into the (loaned) view.
//!
//! ```
//! use eatr_remote::views::{decode_view, encode_view, ViewCodec};
//! let (w, h) = (16u32, 8u32);
//! let rgb = vec![128u8; (w * h * 3) as usize];
//! let mut jpeg = Vec::new();
//! encode_view(ViewCodec::Jpeg { quality: 80 }, &rgb, w, h, &mut jpeg).unwrap();
//! let mut back = vec![0u8; rgb.len()];
//! decode_view(ViewCodec::Jpeg { quality: 80 }, &jpeg, w, h, &mut back).unwrap();
//! assert!(back.iter().all(|&v| v.abs_diff(128) <= 2));
//! ```

use std::fmt;

/// The lowest and highest JPEG quality accepted.
pub const JPEG_QUALITY_RANGE: std::ops::RangeInclusive<u8> = 1..=100;

/// The encoding of the views of a stereo message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ViewCodec {
    /// The pixels as they are (3 bytes a pixel).
    Raw,
    /// PNG: exact pixels, ~1/3 of raw on the simulated scene.
    Png,
    /// JPEG at `quality` (1..=100), 4:2:0.
    Jpeg { quality: u8 },
}

impl ViewCodec {
    /// Its code on the wire.
    pub fn wire_code(&self) -> (u8, u8) {
        match *self {
            ViewCodec::Raw => (0, 0),
            ViewCodec::Png => (1, 0),
            ViewCodec::Jpeg { quality } => (2, quality),
        }
    }

    /// The codec of a wire code; `None` for an unknown one.
    pub fn from_wire(code: u8, quality: u8) -> Option<Self> {
        match code {
            0 => Some(ViewCodec::Raw),
            1 => Some(ViewCodec::Png),
            2 if JPEG_QUALITY_RANGE.contains(&quality) => Some(ViewCodec::Jpeg { quality }),
            _ => None,
        }
    }
}

impl fmt::Display for ViewCodec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ViewCodec::Raw => write!(f, "raw"),
            ViewCodec::Png => write!(f, "png"),
            ViewCodec::Jpeg { quality } => write!(f, "jpeg (quality {quality})"),
        }
    }
}

/// Why a view could not be encoded or decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ViewError {
    #[error("view of {got} bytes, expected {width}x{height}x3 = {expected}")]
    Length {
        got: usize,
        expected: usize,
        width: u32,
        height: u32,
    },
    #[error("{codec} image is {got}, the message says {width}x{height} RGB")]
    Shape {
        codec: &'static str,
        got: String,
        width: u32,
        height: u32,
    },
    #[error("{codec}: {message}")]
    Codec {
        codec: &'static str,
        message: String,
    },
}

fn check_len(len: usize, width: u32, height: u32) -> Result<(), ViewError> {
    let expected = width as usize * height as usize * 3;
    if len != expected {
        return Err(ViewError::Length {
            got: len,
            expected,
            width,
            height,
        });
    }
    Ok(())
}

/// Appends `rgb` (`width` x `height` x 3 bytes) to `out`, encoded with `codec`.
pub fn encode_view(
    codec: ViewCodec,
    rgb: &[u8],
    width: u32,
    height: u32,
    out: &mut Vec<u8>,
) -> Result<(), ViewError> {
    check_len(rgb.len(), width, height)?;
    match codec {
        ViewCodec::Raw => {
            out.extend_from_slice(rgb);
            Ok(())
        }
        ViewCodec::Png => {
            let png_error = |e: png::EncodingError| ViewError::Codec {
                codec: "PNG",
                message: e.to_string(),
            };
            let mut encoder = png::Encoder::new(out, width, height);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            encoder.set_compression(png::Compression::Fast);
            let mut writer = encoder.write_header().map_err(png_error)?;
            writer.write_image_data(rgb).map_err(png_error)
        }
        ViewCodec::Jpeg { quality } => {
            let (w, h) = match (u16::try_from(width), u16::try_from(height)) {
                (Ok(w), Ok(h)) => (w, h),
                _ => {
                    return Err(ViewError::Codec {
                        codec: "JPEG",
                        message: format!("{width}x{height} is larger than JPEG allows"),
                    })
                }
            };
            jpeg_encoder::Encoder::new(out, quality.clamp(1, 100))
                .encode(rgb, w, h, jpeg_encoder::ColorType::Rgb)
                .map_err(|e| ViewError::Codec {
                    codec: "JPEG",
                    message: e.to_string(),
                })
        }
    }
}

/// Decodes one view encoded with `codec` into `out`, which must be `width` x `height` x 3
/// bytes; an image of another size or format is refused before anything is decoded.
pub fn decode_view(
    codec: ViewCodec,
    data: &[u8],
    width: u32,
    height: u32,
    out: &mut [u8],
) -> Result<(), ViewError> {
    check_len(out.len(), width, height)?;
    match codec {
        ViewCodec::Raw => {
            check_len(data.len(), width, height)?;
            out.copy_from_slice(data);
            Ok(())
        }
        ViewCodec::Png => decode_png(data, width, height, out),
        ViewCodec::Jpeg { .. } => decode_jpeg(data, width, height, out),
    }
}

fn decode_png(data: &[u8], width: u32, height: u32, out: &mut [u8]) -> Result<(), ViewError> {
    let png_error = |e: png::DecodingError| ViewError::Codec {
        codec: "PNG",
        message: e.to_string(),
    };
    let mut decoder = png::Decoder::new(std::io::Cursor::new(data));
    // The declared size is checked below; the limit stops a crafted header's chunk sizes.
    decoder.set_limits(png::Limits {
        bytes: out.len() + (1 << 20),
    });
    let mut reader = decoder.read_info().map_err(png_error)?;
    let info = reader.info();
    let shape = (info.width, info.height, info.color_type, info.bit_depth);
    if shape != (width, height, png::ColorType::Rgb, png::BitDepth::Eight) {
        return Err(ViewError::Shape {
            codec: "PNG",
            got: format!(
                "{}x{} {:?} {:?}",
                info.width, info.height, info.color_type, info.bit_depth
            ),
            width,
            height,
        });
    }
    reader.next_frame(out).map_err(png_error).map(|_| ())
}

fn decode_jpeg(data: &[u8], width: u32, height: u32, out: &mut [u8]) -> Result<(), ViewError> {
    use zune_core::bytestream::ZCursor;
    use zune_core::colorspace::ColorSpace;
    use zune_core::options::DecoderOptions;
    let jpeg_error = |message: String| ViewError::Codec {
        codec: "JPEG",
        message,
    };
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        .set_max_width(width as usize)
        .set_max_height(height as usize);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(data), options);
    decoder
        .decode_headers()
        .map_err(|e| jpeg_error(format!("{e:?}")))?;
    let info = decoder
        .info()
        .ok_or_else(|| jpeg_error("no JPEG header".to_string()))?;
    if (u32::from(info.width), u32::from(info.height)) != (width, height) {
        return Err(ViewError::Shape {
            codec: "JPEG",
            got: format!("{}x{}", info.width, info.height),
            width,
            height,
        });
    }
    decoder
        .decode_into(out)
        .map_err(|e| jpeg_error(format!("{e:?}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A view with edges and gradients, as a camera sees a scene.
    fn scene(width: u32, height: u32) -> Vec<u8> {
        (0..width * height)
            .flat_map(|i| {
                let (x, y) = (i % width, i / width);
                let bright = if (x / 8 + y / 8) % 2 == 0 { 200 } else { 40 };
                [bright, (x * 255 / width) as u8, (y * 255 / height) as u8]
            })
            .collect()
    }

    #[test]
    fn each_codec_brings_the_view_back_and_jpeg_is_small() {
        let (w, h) = (64u32, 48u32);
        let rgb = scene(w, h);
        for codec in [
            ViewCodec::Raw,
            ViewCodec::Png,
            ViewCodec::Jpeg { quality: 90 },
        ] {
            let mut bytes = Vec::new();
            encode_view(codec, &rgb, w, h, &mut bytes).unwrap();
            let mut back = vec![0u8; rgb.len()];
            decode_view(codec, &bytes, w, h, &mut back).unwrap();
            let worst = rgb
                .iter()
                .zip(&back)
                .map(|(a, b)| a.abs_diff(*b))
                .max()
                .unwrap();
            let mean = rgb
                .iter()
                .zip(&back)
                .map(|(a, b)| f64::from(a.abs_diff(*b)))
                .sum::<f64>()
                / rgb.len() as f64;
            match codec {
                ViewCodec::Jpeg { .. } => {
                    assert!(mean < 6.0, "{codec}: mean error {mean}, worst {worst}");
                    assert!(
                        bytes.len() * 3 < rgb.len(),
                        "{codec}: {} bytes",
                        bytes.len()
                    );
                }
                _ => assert_eq!(worst, 0, "{codec} is lossless"),
            }
            let code = codec.wire_code();
            assert_eq!(ViewCodec::from_wire(code.0, code.1), Some(codec));
        }
        assert_eq!(ViewCodec::from_wire(2, 0), None);
        assert_eq!(ViewCodec::from_wire(9, 0), None);
    }

    #[test]
    fn a_view_of_another_size_or_garbage_is_refused_before_decoding() {
        let (w, h) = (32u32, 16u32);
        let rgb = scene(w, h);
        for codec in [ViewCodec::Png, ViewCodec::Jpeg { quality: 70 }] {
            let mut bytes = Vec::new();
            encode_view(codec, &rgb, w, h, &mut bytes).unwrap();
            // The message claims a smaller view than the image holds.
            let mut small = vec![0u8; 16 * 16 * 3];
            let err = decode_view(codec, &bytes, 16, 16, &mut small).unwrap_err();
            assert!(
                matches!(err, ViewError::Shape { .. } | ViewError::Codec { .. }),
                "{codec}: {err}"
            );
            assert!(small.iter().all(|&v| v == 0), "{codec}: nothing written");
            let mut out = vec![0u8; rgb.len()];
            if codec == ViewCodec::Png {
                // (A cut JPEG decodes with its missing blocks grey: still a picture.)
                assert!(decode_view(codec, &bytes[..bytes.len() / 2], w, h, &mut out).is_err());
            }
            assert!(decode_view(codec, b"not an image", w, h, &mut out).is_err());
        }
        let mut out = vec![0u8; rgb.len()];
        assert!(matches!(
            decode_view(ViewCodec::Raw, &rgb[1..], w, h, &mut out),
            Err(ViewError::Length { .. })
        ));
        assert!(matches!(
            encode_view(ViewCodec::Png, &rgb[1..], w, h, &mut Vec::new()),
            Err(ViewError::Length { .. })
        ));
    }
}
