//! Training EATR-Stereo in candle (issue 16): GR00T's fine-tuning recipe on the network of
//! `eatr-policy`.
//!
//! - [`optimizer`]: AdamW (beta 0.95/0.999, weight decay 1e-5) with global-norm clipping at
//!   1.0, its state exposed for exact resumption;
//! - [`schedule`]: 5% linear warm-up, then cosine decay;
//! - [`features`]: a LeRobot dataset through the frozen backbone, once, into a
//!   [`TrainingSet`] ([`samples`]): the normalised states, actions and tokens a step batches;
//! - [`order`]: which samples, times and noise each step takes, a pure function of the seed
//!   and the step (so a resumed run is the run it continues);
//! - [`trainer`]: one step = loss, gradients, one update; [`checkpoint`]: weights and
//!   checkpoints as weights files.
//!
//! The objective itself (flow matching, the time draw) is
//! [`eatr_policy::net::objective`], next to the network it trains.

pub mod cache;
pub mod checkpoint;
pub mod features;
pub mod memory;
pub mod optimizer;
pub mod order;
pub mod samples;
pub mod schedule;
pub mod trainer;

pub use optimizer::{AdamW, AdamWConfig, StepReport};
pub use order::Balance;
pub use samples::{EpisodeFeatures, SampleShape, TrainingSet};
pub use schedule::WarmupCosine;
pub use trainer::{HeldOut, StepLog, TrainConfig, TrainError, Trainer};
