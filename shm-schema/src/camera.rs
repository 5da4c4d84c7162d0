//! `eatr/camera/stereo`: one synchronised stereo pair.

use iceoryx2::prelude::ZeroCopySend;
use std::fmt;

use crate::{PixelFormat, SampleHeader, UnknownWireValue};

/// Widest view a frame can carry, in pixels.
pub const MAX_VIEW_WIDTH_PX: usize = 640;
/// Tallest view a frame can carry, in pixels.
pub const MAX_VIEW_HEIGHT_PX: usize = 480;
/// Bytes of one view at full capacity (RGB8).
pub const MAX_VIEW_BYTES: usize = MAX_VIEW_WIDTH_PX * MAX_VIEW_HEIGHT_PX * 3;

/// A stereo pair: left (primary) and right (auxiliary) view of the head camera.
///
/// About 1.8 MB: never build one on the stack; loan it zeroed from the publisher
/// ([`crate::ipc::loan_zeroed`]) and render into [`StereoFrame::left_mut`] / `right_mut`.
#[derive(ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::StereoFrame")]
pub struct StereoFrame {
    /// `t_ns` is the capture time of the pair (the later of the two views).
    pub header: SampleHeader,
    /// Width of each view, in pixels.
    pub width_px: u32,
    /// Height of each view, in pixels.
    pub height_px: u32,
    /// [`PixelFormat`] as `u32`.
    pub pixel_format: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Capture time of the left view, `CLOCK_MONOTONIC` ns.
    pub left_t_ns: u64,
    /// Capture time of the right view, `CLOCK_MONOTONIC` ns.
    pub right_t_ns: u64,
    /// Frames the source dropped since it started (driver sequence gaps, overruns).
    pub dropped_frames: u64,
    /// Left view pixels; the first `width_px * height_px * 3` bytes are valid.
    pub left: [u8; MAX_VIEW_BYTES],
    /// Right view pixels; the first `width_px * height_px * 3` bytes are valid.
    pub right: [u8; MAX_VIEW_BYTES],
}

impl StereoFrame {
    /// Bytes of one view at the frame's size.
    pub fn view_bytes(&self) -> usize {
        self.width_px as usize * self.height_px as usize * 3
    }

    /// Sets the view size; `None` when it exceeds the capacity.
    pub fn set_size(&mut self, width_px: u32, height_px: u32) -> Option<()> {
        if width_px as usize > MAX_VIEW_WIDTH_PX || height_px as usize > MAX_VIEW_HEIGHT_PX {
            return None;
        }
        self.width_px = width_px;
        self.height_px = height_px;
        self.pixel_format = PixelFormat::Rgb8.into();
        Some(())
    }

    pub fn pixel_format(&self) -> Result<PixelFormat, UnknownWireValue> {
        PixelFormat::try_from(self.pixel_format)
    }

    /// The valid bytes of the left view (clamped to the capacity if the size is corrupt).
    pub fn left(&self) -> &[u8] {
        &self.left[..self.view_bytes().min(MAX_VIEW_BYTES)]
    }

    /// The valid bytes of the right view (clamped to the capacity if the size is corrupt).
    pub fn right(&self) -> &[u8] {
        &self.right[..self.view_bytes().min(MAX_VIEW_BYTES)]
    }

    /// Both views, mutable, at the frame's size, for rendering in place.
    pub fn views_mut(&mut self) -> (&mut [u8], &mut [u8]) {
        let n = self.view_bytes().min(MAX_VIEW_BYTES);
        (&mut self.left[..n], &mut self.right[..n])
    }
}

impl fmt::Debug for StereoFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("StereoFrame")
            .field("header", &self.header)
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .field("pixel_format", &self.pixel_format)
            .field("left_t_ns", &self.left_t_ns)
            .field("right_t_ns", &self.right_t_ns)
            .field("dropped_frames", &self.dropped_frames)
            .finish_non_exhaustive()
    }
}
