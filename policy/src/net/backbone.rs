//! Frozen backbones: what turns the two views and the instruction into the token sequences
//! `M`, `A` (one view each, `(1, N, d)`) and `L` (`(1, N_L, d)`).
//!
//! - [`SeededBackbone`] (the default): a deterministic random patch encoder and a hashed word
//!   embedding, drawn from a seed. Needs no download; the same seed gives the same tokens on
//!   every machine.
//! - `pretrained` (EfficientNet-Lite0 + all-MiniLM-L6-v2): [`super::pretrained`].

use candle_core::{Device, Result, Tensor};
use serde::{Deserialize, Serialize};

use super::rng::SplitMix64;

/// An RGB8 image, row-major, `width_px * height_px * 3` bytes.
#[derive(Debug, Clone, Copy)]
pub struct Image<'a> {
    pub width_px: usize,
    pub height_px: usize,
    pub rgb: &'a [u8],
}

impl<'a> Image<'a> {
    /// `None` when `rgb` is shorter than the size says.
    pub fn new(width_px: usize, height_px: usize, rgb: &'a [u8]) -> Option<Self> {
        (rgb.len() >= width_px * height_px * 3).then_some(Self {
            width_px,
            height_px,
            rgb,
        })
    }

    fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width_px + x) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}

/// The two views side by side, resized to one view's size (each keeps every second column):
/// the input of the `wide` variant.
pub fn side_by_side(primary: &Image<'_>, auxiliary: &Image<'_>) -> Vec<u8> {
    let (w, h) = (primary.width_px, primary.height_px);
    let mut out = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let (view, sx) = if x < w / 2 {
                (primary, 2 * x)
            } else {
                (auxiliary, (2 * (x - w / 2)).min(auxiliary.width_px - 1))
            };
            let sy = y.min(view.height_px - 1);
            out.extend_from_slice(&view.pixel(sx.min(view.width_px - 1), sy));
        }
    }
    out
}

/// A frozen encoder of images and text.
pub trait Backbone: Send {
    /// Shown in health and logs.
    fn name(&self) -> String;
    /// Token width d.
    fn width(&self) -> usize;
    /// Tokens `(1, N, d)` of one view.
    fn encode_image(&self, image: &Image<'_>) -> Result<Tensor>;
    /// Tokens `(1, N_L, d)` of an instruction; never empty.
    fn encode_text(&self, text: &str) -> Result<Tensor>;
}

/// Which backbone a weights file was made for (metadata `eatr.backbone`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum BackboneConfig {
    Seeded {
        seed: u64,
        /// Square patch side; one token per patch.
        patch_px: usize,
        /// Instructions longer than this many words are cut.
        max_text_tokens: usize,
    },
    /// EfficientNet-Lite0 + all-MiniLM-L6-v2 (`pretrained.rs`), with adapters in the file.
    Pretrained {
        /// Feature-map stride: 16 (15 x 20 tokens per 240 x 320 view) or 32 (8 x 10).
        stride: usize,
        /// Text tokens kept, including `[CLS]` and `[SEP]`.
        max_text_tokens: usize,
    },
}

/// Largest patch side of the seeded backbone, in px (its projection is `3 p² x d`).
pub const MAX_PATCH_PX: usize = 64;
/// Most instruction tokens a backbone may keep.
pub const MAX_TEXT_TOKENS: usize = 512;

impl BackboneConfig {
    /// Every value outside what the backbone can run, each as one sentence naming the field.
    pub fn problems(&self) -> Vec<String> {
        let mut problems = Vec::new();
        let (max_text_tokens, what) = match self {
            BackboneConfig::Seeded {
                patch_px,
                max_text_tokens,
                ..
            } => {
                if !(1..=MAX_PATCH_PX).contains(patch_px) {
                    problems.push(format!(
                        "patch_px must be in 1..={MAX_PATCH_PX}, got {patch_px}"
                    ));
                }
                (*max_text_tokens, "seeded")
            }
            BackboneConfig::Pretrained {
                stride,
                max_text_tokens,
            } => {
                if ![16, 32].contains(stride) {
                    problems.push(format!("stride must be 16 or 32, got {stride}"));
                }
                (*max_text_tokens, "pretrained")
            }
        };
        if !(1..=MAX_TEXT_TOKENS).contains(&max_text_tokens) {
            problems.push(format!(
                "max_text_tokens of the {what} backbone must be in 1..={MAX_TEXT_TOKENS}, got {max_text_tokens}"
            ));
        }
        problems
    }

    pub fn seeded(seed: u64) -> Self {
        BackboneConfig::Seeded {
            seed,
            patch_px: 16,
            max_text_tokens: 32,
        }
    }
}

/// A random, frozen, seeded patch encoder with a hashed word embedding.
///
/// Image: each `patch_px` square patch (RGB scaled to [-0.5, 0.5]) is projected by a fixed
/// Gaussian matrix `(3 p², d) / sqrt(3 p²)` and gets a 2-D sinusoidal position code. Text:
/// lower-cased alphanumeric words, each a Gaussian vector seeded by the word's FNV-1a hash,
/// plus a 1-D position code.
pub struct SeededBackbone {
    seed: u64,
    patch_px: usize,
    max_text_tokens: usize,
    width: usize,
    projection: Tensor,
    /// The 2-D position codes of the last token grid seen, `(rows, cols)` and `(N, d)`: the
    /// camera's size does not change, so they are computed once.
    grid_codes: std::sync::Mutex<Option<((usize, usize), Tensor)>>,
    device: Device,
}

impl SeededBackbone {
    pub fn new(
        seed: u64,
        patch_px: usize,
        max_text_tokens: usize,
        width: usize,
        device: &Device,
    ) -> Result<Self> {
        let rows = 3 * patch_px * patch_px;
        let mut rng = SplitMix64::new(seed ^ 0x5EED_BAC4_B0E5_0001);
        let scale = 1.0 / (rows as f32).sqrt();
        let values: Vec<f32> = (0..rows * width)
            .map(|_| rng.normal_f32() * scale)
            .collect();
        Ok(Self {
            seed,
            patch_px,
            max_text_tokens: max_text_tokens.max(1),
            width,
            projection: Tensor::from_vec(values, (rows, width), device)?,
            grid_codes: std::sync::Mutex::new(None),
            device: device.clone(),
        })
    }

    /// Tokens of a view of this size.
    pub fn tokens_per_view(&self, width_px: usize, height_px: usize) -> usize {
        (width_px / self.patch_px) * (height_px / self.patch_px)
    }
}

impl SeededBackbone {
    /// `0.1 x` the 2-D position codes of a `rows x cols` grid, `(rows * cols, d)`.
    fn grid_codes(&self, rows: usize, cols: usize) -> Result<Tensor> {
        let mut cached = self
            .grid_codes
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some((grid, codes)) = cached.as_ref() {
            if *grid == (rows, cols) {
                return Ok(codes.clone());
            }
        }
        let mut codes = vec![0f32; rows * cols * self.width];
        let half = self.width / 2;
        for (t, code) in codes.chunks_exact_mut(self.width).enumerate() {
            position_code((t / cols) as f64, half, &mut code[..half]);
            position_code((t % cols) as f64, half, &mut code[half..]);
        }
        let codes = (Tensor::from_vec(codes, (rows * cols, self.width), &self.device)? * 0.1)?;
        *cached = Some(((rows, cols), codes.clone()));
        Ok(codes)
    }
}

/// `sin/cos` position code of width `width` at position `pos` (one axis).
fn position_code(pos: f64, width: usize, out: &mut [f32]) {
    let half = width / 2;
    for i in 0..half {
        let freq = 10000f64.powf(-(i as f64) / half.max(1) as f64);
        out[i] = (pos * freq).sin() as f32;
        out[half + i] = (pos * freq).cos() as f32;
    }
}

/// FNV-1a, 64 bit.
fn fnv1a(text: &str) -> u64 {
    let mut hash = 0xCBF2_9CE4_8422_2325u64;
    for byte in text.bytes() {
        hash ^= u64::from(byte);
        hash = hash.wrapping_mul(0x0000_0100_0000_01B3);
    }
    hash
}

/// The words the seeded text encoder sees.
pub fn words(text: &str) -> Vec<String> {
    text.split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_lowercase)
        .collect()
}

impl Backbone for SeededBackbone {
    fn name(&self) -> String {
        format!("seeded(seed={}, patch={}px)", self.seed, self.patch_px)
    }

    fn width(&self) -> usize {
        self.width
    }

    fn encode_image(&self, image: &Image<'_>) -> Result<Tensor> {
        let p = self.patch_px;
        let (cols, rows) = (image.width_px / p, image.height_px / p);
        if cols == 0 || rows == 0 {
            candle_core::bail!(
                "image {}x{} is smaller than one {p}x{p} patch",
                image.width_px,
                image.height_px
            );
        }
        let patch_len = 3 * p * p;
        let mut patches = vec![0f32; rows * cols * patch_len];
        for (t, patch) in patches.chunks_exact_mut(patch_len).enumerate() {
            let (py, px) = (t / cols, t % cols);
            for y in 0..p {
                let row = ((py * p + y) * image.width_px + px * p) * 3;
                let src = &image.rgb[row..row + 3 * p];
                for (dst, &v) in patch[y * 3 * p..(y + 1) * 3 * p].iter_mut().zip(src) {
                    *dst = f32::from(v) / 255.0 - 0.5;
                }
            }
        }
        let patches = Tensor::from_vec(patches, (rows * cols, patch_len), &self.device)?;
        let codes = self.grid_codes(rows, cols)?;
        (patches.matmul(&self.projection)? + codes)?.unsqueeze(0)
    }

    fn encode_text(&self, text: &str) -> Result<Tensor> {
        let mut tokens = words(text);
        tokens.truncate(self.max_text_tokens);
        if tokens.is_empty() {
            tokens.push("<empty>".into());
        }
        let scale = 1.0 / (self.width as f32).sqrt();
        let mut values = vec![0f32; tokens.len() * self.width];
        for (i, (word, row)) in tokens
            .iter()
            .zip(values.chunks_exact_mut(self.width))
            .enumerate()
        {
            let mut rng = SplitMix64::new(self.seed ^ fnv1a(word));
            let mut code = vec![0f32; self.width];
            position_code(i as f64, self.width, &mut code);
            for (v, c) in row.iter_mut().zip(code) {
                *v = rng.normal_f32() * scale * 4.0 + 0.1 * c;
            }
        }
        Tensor::from_vec(values, (1, tokens.len(), self.width), &self.device)
    }
}
