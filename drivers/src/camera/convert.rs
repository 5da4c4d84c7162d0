//! Pixel conversion of captured images into eatr's RGB8 views, without allocating per frame:
//! a [`ViewMap`] (computed once per geometry) says which source pixel each output pixel takes,
//! so YUYV and RGB sources are converted, cropped and resized in one pass straight into the
//! loaned sample.
//!
//! The crop keeps the view's aspect ratio: a source region wider (or taller) than the
//! configured view is cropped at its centre, then sampled at output pixel centres (nearest
//! neighbour, which for the usual 2:1 downscales picks one of each 2x2 block).
//!
//! ```
//! use eatr_drivers::camera::convert::{yuyv_to_rgb, ViewMap};
//! // A 4x2 YUYV image of mid grey, the left half of it as a 2x2 view.
//! let yuyv = [128u8, 128, 128, 128].repeat(4);
//! let map = ViewMap::new(4, 2, 0, 2, 2, 2);
//! let mut view = [0u8; 2 * 2 * 3];
//! yuyv_to_rgb(&yuyv, 4, &map, &mut view);
//! assert!(view.iter().all(|&v| (128..=131).contains(&v)));
//! ```

/// Which source pixel each output pixel of one view takes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ViewMap {
    pub out_width_px: u32,
    pub out_height_px: u32,
    /// Source column of each output column.
    x_map: Vec<u32>,
    /// Source row of each output row.
    y_map: Vec<u32>,
}

impl ViewMap {
    /// The map from the source region `x0..x0 + region_width` (all rows of a
    /// `source_height`-row image) to an `out_width` x `out_height` view, centre-cropped to the
    /// view's aspect ratio. `source_width` is unused beyond checks: rows are addressed by the
    /// caller's stride.
    pub fn new(
        source_width: u32,
        source_height: u32,
        x0: u32,
        region_width: u32,
        out_width: u32,
        out_height: u32,
    ) -> ViewMap {
        assert!(
            x0 + region_width <= source_width,
            "region outside the image"
        );
        assert!(region_width > 0 && source_height > 0 && out_width > 0 && out_height > 0);
        // Crop the region to the output aspect ratio, centred.
        let (rw, rh) = (f64::from(region_width), f64::from(source_height));
        let out_aspect = f64::from(out_width) / f64::from(out_height);
        let (crop_w, crop_h) = if rw / rh > out_aspect {
            (rh * out_aspect, rh)
        } else {
            (rw, rw / out_aspect)
        };
        let (cx0, cy0) = ((rw - crop_w) / 2.0, (rh - crop_h) / 2.0);
        let sample = |i: u32, n: u32, start: f64, len: f64, limit: u32| -> u32 {
            let x = start + (f64::from(i) + 0.5) * len / f64::from(n);
            (x.floor() as u32).min(limit - 1)
        };
        ViewMap {
            out_width_px: out_width,
            out_height_px: out_height,
            x_map: (0..out_width)
                .map(|i| x0 + sample(i, out_width, cx0, crop_w, region_width))
                .collect(),
            y_map: (0..out_height)
                .map(|j| sample(j, out_height, cy0, crop_h, source_height))
                .collect(),
        }
    }

    fn out_bytes(&self) -> usize {
        (self.out_width_px * self.out_height_px * 3) as usize
    }
}

/// BT.601 limited-range YCbCr to RGB, in 16.16 fixed point.
#[inline]
fn ycbcr_to_rgb(y: u8, cb: u8, cr: u8) -> [u8; 3] {
    let c = (i32::from(y) - 16) * 76_284; // 1.164
    let d = i32::from(cb) - 128;
    let e = i32::from(cr) - 128;
    let clamp = |v: i32| ((v + 32_768) >> 16).clamp(0, 255) as u8;
    [
        clamp(c + 104_595 * e),             // 1.596
        clamp(c - 25_690 * d - 53_281 * e), // 0.392, 0.813
        clamp(c + 132_186 * d),             // 2.017
    ]
}

/// Writes every output pixel of `map`'s view into `out`, from the source row it maps to
/// (`bytes_per_pixel * source_width` bytes each) and its source column.
#[inline]
fn map_pixels(
    src: &[u8],
    source_width: u32,
    bytes_per_pixel: usize,
    map: &ViewMap,
    out: &mut [u8],
    mut pixel: impl FnMut(&[u8], usize, &mut [u8]),
) {
    let stride = source_width as usize * bytes_per_pixel;
    let out = &mut out[..map.out_bytes()];
    for (row_out, &sy) in out
        .chunks_exact_mut(map.out_width_px as usize * 3)
        .zip(&map.y_map)
    {
        let row = &src[sy as usize * stride..(sy as usize + 1) * stride];
        for (px, &sx) in row_out.chunks_exact_mut(3).zip(&map.x_map) {
            pixel(row, sx as usize, px);
        }
    }
}

/// Converts a packed YUYV (YUY2) image of `source_width` pixels per row into an RGB8 view.
///
/// # Panics
/// When `src` is shorter than the rows the map reads or `out` shorter than the view.
pub fn yuyv_to_rgb(src: &[u8], source_width: u32, map: &ViewMap, out: &mut [u8]) {
    map_pixels(src, source_width, 2, map, out, |row, sx, px| {
        // Pixels come in pairs sharing Cb and Cr: Y0 Cb Y1 Cr.
        let pair = (sx / 2) * 4;
        px.copy_from_slice(&ycbcr_to_rgb(row[sx * 2], row[pair + 1], row[pair + 3]));
    });
}

/// Copies an RGB8 image of `source_width` pixels per row (a decoded MJPEG frame) into a view.
///
/// # Panics
/// When `src` is shorter than the rows the map reads or `out` shorter than the view.
pub fn rgb_to_rgb(src: &[u8], source_width: u32, map: &ViewMap, out: &mut [u8]) {
    map_pixels(src, source_width, 3, map, out, |row, sx, px| {
        px.copy_from_slice(&row[sx * 3..sx * 3 + 3]);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primaries_convert_to_their_rgb() {
        // BT.601 limited range: (Y, Cb, Cr) of pure red, green, blue, white, black.
        let cases = [
            ((81, 90, 240), [255, 0, 0]),
            ((145, 54, 34), [0, 255, 0]),
            ((41, 240, 110), [0, 0, 255]),
            ((235, 128, 128), [255, 255, 255]),
            ((16, 128, 128), [0, 0, 0]),
        ];
        for ((y, cb, cr), rgb) in cases {
            let got = ycbcr_to_rgb(y, cb, cr);
            for c in 0..3 {
                assert!(
                    (i32::from(got[c]) - rgb[c]).abs() <= 2,
                    "{y},{cb},{cr} -> {got:?}"
                );
            }
        }
    }

    #[test]
    fn a_side_by_side_frame_splits_into_two_views_of_the_configured_size() {
        // 640x240 side by side: the left half red, the right half blue, to two 320x240 views.
        let (w, h) = (640u32, 240u32);
        let mut yuyv = Vec::with_capacity((w * h * 2) as usize);
        for _ in 0..h {
            for x in (0..w).step_by(2) {
                let (y, cb, cr) = if x < w / 2 {
                    (81, 90, 240)
                } else {
                    (41, 240, 110)
                };
                yuyv.extend_from_slice(&[y, cb, y, cr]);
            }
        }
        let left_map = ViewMap::new(w, h, 0, w / 2, 320, 240);
        let right_map = ViewMap::new(w, h, w / 2, w / 2, 320, 240);
        let (mut left, mut right) = (vec![0u8; 320 * 240 * 3], vec![0u8; 320 * 240 * 3]);
        yuyv_to_rgb(&yuyv, w, &left_map, &mut left);
        yuyv_to_rgb(&yuyv, w, &right_map, &mut right);
        assert!(left.chunks_exact(3).all(|p| p[0] > 250 && p[2] < 5));
        assert!(right.chunks_exact(3).all(|p| p[2] > 250 && p[0] < 5));
    }

    #[test]
    fn a_wider_region_is_cropped_at_its_centre_and_halved() {
        // 1280x480 side by side -> each half is 640x480 (4:3) -> 320x240 without crop: every
        // output pixel takes an even source pixel of its 2x2 block's top-left quarter centre.
        let map = ViewMap::new(1280, 480, 640, 640, 320, 240);
        assert_eq!(map.x_map[0], 641);
        assert_eq!(*map.x_map.last().unwrap(), 1279);
        assert_eq!((map.y_map[0], *map.y_map.last().unwrap()), (1, 479));
        // 640x360 per view (16:9) -> 4:3: the sides are cropped, rows are all used.
        let map = ViewMap::new(1280, 360, 0, 640, 320, 240);
        assert!(
            map.x_map[0] >= 80 && *map.x_map.last().unwrap() <= 560,
            "{:?}",
            &map.x_map[..2]
        );
        let rgb: Vec<u8> = (0..1280 * 360)
            .flat_map(|i| [(i % 1280 / 5) as u8, 0, 0])
            .collect();
        let mut view = vec![0u8; 320 * 240 * 3];
        rgb_to_rgb(&rgb, 1280, &map, &mut view);
        assert_eq!(view[0], (map.x_map[0] / 5) as u8);
    }
}
