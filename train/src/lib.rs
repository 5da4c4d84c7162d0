//! Training EATR-Stereo in candle (issue 16): GR00T's fine-tuning recipe on the network of
//! `eatr-policy`.
//!
//! - [`optimizer`]: AdamW (beta 0.95/0.999, weight decay 1e-5) with global-norm clipping at
//!   1.0, its state exposed for exact resumption;
//! - [`schedule`]: 5% linear warm-up, then cosine decay.
//!
//! The objective itself (flow matching, the time draw) is
//! [`eatr_policy::net::objective`], next to the network it trains.

pub mod optimizer;
pub mod schedule;

pub use optimizer::{AdamW, AdamWConfig, StepReport};
pub use schedule::WarmupCosine;
