//! PNG encoding of one RGB view (lossless, fast compression).

/// Why a view could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("PNG: {0}")]
    Png(String),
    #[error("the image is {got}, expected 8-bit RGB {width}x{height}")]
    Shape {
        got: String,
        width: u32,
        height: u32,
    },
}

/// Encodes `rgb` (`width` x `height` x 3 bytes) as PNG.
pub fn encode_png_rgb(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, ImageError> {
    let mut out = Vec::with_capacity(rgb.len() / 3);
    {
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        // Fast and adaptive filtering: ~1/3 of the raw size on the simulated scene in a few ms.
        encoder.set_compression(png::Compression::Fast);
        let mut writer = encoder
            .write_header()
            .map_err(|e| ImageError::Png(e.to_string()))?;
        writer
            .write_image_data(rgb)
            .map_err(|e| ImageError::Png(e.to_string()))?;
    }
    Ok(out)
}

/// Decodes a PNG into `out` (8-bit RGB of exactly `width` x `height`); other shapes and
/// formats are an error naming what the image is.
pub fn decode_png_rgb(
    data: &[u8],
    width: u32,
    height: u32,
    out: &mut [u8],
) -> Result<(), ImageError> {
    let decoder = png::Decoder::new(std::io::Cursor::new(data));
    let mut reader = decoder
        .read_info()
        .map_err(|e| ImageError::Png(e.to_string()))?;
    let info = reader.info();
    let shape = (info.width, info.height, info.color_type, info.bit_depth);
    if shape != (width, height, png::ColorType::Rgb, png::BitDepth::Eight) {
        return Err(ImageError::Shape {
            got: format!(
                "{:?} {:?} {}x{}",
                info.bit_depth, info.color_type, info.width, info.height
            ),
            width,
            height,
        });
    }
    let bytes = (width * height * 3) as usize;
    let mut buf = vec![0u8; reader.output_buffer_size().unwrap_or(bytes)];
    reader
        .next_frame(&mut buf)
        .map_err(|e| ImageError::Png(e.to_string()))?;
    out[..bytes].copy_from_slice(&buf[..bytes]);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_view_survives_png_exactly_and_a_wrong_shape_is_named() {
        let (w, h) = (8u32, 4u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
        let png = encode_png_rgb(&rgb, w, h).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        let mut back = vec![0u8; rgb.len()];
        decode_png_rgb(&png, w, h, &mut back).unwrap();
        assert_eq!(back, rgb);
        let err = decode_png_rgb(&png, 4, 8, &mut back)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("8x4") && err.contains("expected 8-bit RGB 4x8"),
            "{err}"
        );
        assert!(decode_png_rgb(b"not a png", w, h, &mut back).is_err());
    }
}
