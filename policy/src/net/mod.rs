//! The EATR-Stereo network (POLICY-SPEC) in candle.
//!
//! One model component per file, each loading its tensors through a [`Scope`] whose dotted
//! paths are POLICY-SPEC's names: [`cvat`] (Cross-View Auxiliary Tokens), [`state_encoder`]
//! (body-segmented and flat), [`router`], [`stereo_fusion`] (StereoPolicy-style fusion for
//! two of the baselines), [`expert`] (the flow-matching action expert), assembled by
//! [`model`] for each of the nine [`Variant`]s. [`backbone`] holds the frozen encoders,
//! [`file`] the weights-file format, [`policy`] the whole observation → chunk path,
//! [`kernels`] the hand-written CPU kernels and the choice among them, [`objective`] the
//! flow-matching training loss. The robot glue
//! (a robot config's network shape, normalisation and file locations) is
//! [`crate::robot`], outside `net`.
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use eatr_policy::net::{EatrStereo, NetConfig, Observation, Preset, Scope, Variant};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let device = Device::Cpu;
//! let config = NetConfig::preset(Variant::Eatr, Preset::Tiny);
//! // Seeded weights; `Scope::from_tensors` reads a file's instead.
//! let net = EatrStereo::load(&config, &Scope::seeded(7, &device))?;
//! let m = Tensor::randn(0f32, 1.0, (1, 12, 64), &device)?;
//! let a = Tensor::randn(0f32, 1.0, (1, 12, 64), &device)?;
//! let l = Tensor::randn(0f32, 1.0, (1, 5, 64), &device)?;
//! let s = Tensor::zeros((1, 6, 37), candle_core::DType::F32, &device)?;
//! let ctx = net.step_context(&Observation { m: &m, a: &a, l: &l, s: &s })?;
//! let noise = Tensor::randn(0f32, 1.0, (1, 30, 33), &device)?;
//! let chunk = net.sample(&ctx, &noise)?;
//! assert_eq!(chunk.dims(), &[1, 30, 33]);
//! assert_eq!(ctx.r.unwrap().dims(), &[1, 12]);
//! # Ok(()) }
//! ```

pub mod backbone;
pub mod bert;
pub mod config;
pub mod cvat;
pub mod expert;
pub mod file;
pub mod kernels;
pub mod layers;
pub mod model;
pub mod objective;
pub mod policy;
pub mod pretrained;
pub mod rng;
pub mod router;
pub mod state_encoder;
pub mod stereo_fusion;
pub mod tensors;
pub mod threads;

pub use backbone::{Backbone, BackboneConfig, Image, SeededBackbone};
pub use config::{BodyGroup, NetConfig, Preset, Variant};
pub use file::{Normalisation, WeightsFile};
pub use kernels::{KernelPath, KernelsError};
pub use model::{BuildError, EatrStereo, Observation, StepContext};
pub use policy::{init_weights, EatrPolicy, PolicyError};
pub use tensors::{Scope, WeightError};
pub use threads::{set_thread_defaults, set_thread_defaults_shared};
