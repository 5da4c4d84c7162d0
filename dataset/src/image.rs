//! The views are PNG, 8-bit RGB of the spec's size: checking a header, decoding the pixels.

use std::io::Cursor;

/// Reads just the PNG header; `Err(reason)` unless it is 8-bit RGB of `width_px` x `height_px`.
pub(crate) fn check_png(bytes: &[u8], width_px: u32, height_px: u32) -> Result<(), String> {
    let mut decoder =
        png::Decoder::new_with_limits(Cursor::new(bytes), limits(width_px, height_px));
    let info = decoder
        .read_header_info()
        .map_err(|e| format!("not a readable PNG ({e})"))?;
    let got = (info.width, info.height, info.color_type, info.bit_depth);
    if got
        != (
            width_px,
            height_px,
            png::ColorType::Rgb,
            png::BitDepth::Eight,
        )
    {
        return Err(format!(
            "the PNG is {}x{} {:?} {:?}-bit, expected {width_px}x{height_px} 8-bit RGB (the spec's \
             image_width_px x image_height_px)",
            info.width, info.height, info.color_type, info.bit_depth as u8
        ));
    }
    Ok(())
}

/// Decodes a PNG that [`check_png`] accepts into `width_px * height_px * 3` bytes, row-major RGB
/// (the decoder's memory bounded by the image's size). `Err(reason)` otherwise.
pub fn decode_rgb8(bytes: &[u8], width_px: u32, height_px: u32) -> Result<Vec<u8>, String> {
    check_png(bytes, width_px, height_px)?;
    let decoder = png::Decoder::new_with_limits(Cursor::new(bytes), limits(width_px, height_px));
    let mut reader = decoder
        .read_info()
        .map_err(|e| format!("not a readable PNG ({e})"))?;
    let size = width_px as usize * height_px as usize * 3;
    let mut rgb = vec![0u8; reader.output_buffer_size().unwrap_or(size).max(size)];
    reader
        .next_frame(&mut rgb)
        .map_err(|e| format!("the PNG's pixels do not decode ({e})"))?;
    rgb.truncate(size);
    Ok(rgb)
}

/// `width_px x height_px` RGB8 as PNG, compressed fast (a decoded video frame handed over
/// as an image dataset's view).
pub(crate) fn encode_png_rgb8(
    rgb: &[u8],
    width_px: u32,
    height_px: u32,
) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(rgb.len() / 2);
    let mut encoder = png::Encoder::new(&mut out, width_px, height_px);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    encoder
        .write_header()
        .and_then(|mut w| w.write_image_data(rgb))
        .map_err(|e| format!("a decoded frame does not encode as PNG ({e})"))?;
    Ok(out)
}

/// The decoder may allocate about the image and its rows, no more.
fn limits(width_px: u32, height_px: u32) -> png::Limits {
    png::Limits {
        bytes: (width_px as usize * height_px as usize * 3) * 2 + (1 << 20),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A PNG of `width` x `height` in `colour` (test images).
    pub(crate) fn encode(width: u32, height: u32, colour: png::ColorType, seed: u8) -> Vec<u8> {
        let channels = match colour {
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Grayscale => 1,
            _ => unreachable!("test colours only"),
        };
        let data: Vec<u8> = (0..width * height * channels)
            .map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed))
            .collect();
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(colour);
        encoder.set_depth(png::BitDepth::Eight);
        encoder
            .write_header()
            .unwrap()
            .write_image_data(&data)
            .unwrap();
        out
    }

    #[test]
    fn a_view_of_the_spec_size_decodes_and_others_are_named() {
        let png = encode(8, 6, png::ColorType::Rgb, 3);
        let rgb = decode_rgb8(&png, 8, 6).unwrap();
        assert_eq!(rgb.len(), 8 * 6 * 3);
        assert_eq!(rgb[1], 31u8.wrapping_add(3));
        let err = check_png(&png, 6, 8).unwrap_err();
        assert!(err.contains("8x6") && err.contains("expected 6x8"), "{err}");
        let rgba = encode(8, 6, png::ColorType::Rgba, 0);
        assert!(check_png(&rgba, 8, 6).unwrap_err().contains("Rgba"));
        assert!(check_png(b"\x89PNG not really", 8, 6).is_err());
        assert!(decode_rgb8(&png[..png.len() - 20], 8, 6).is_err());
    }
}
