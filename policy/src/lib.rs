//! eatr's policies, free of IPC. The `policy` role of `eatr-daemon` stamps their output with
//! executor ticks and publishes it.
//!
//! - [`gate`]: whether the inputs make an observation, and the executor tick it stands for.
//! - [`scripted`]: chunks from a trajectory file or a generated reaching motion, for running the
//!   robot loop without a model.
//! - [`net`]: the EATR-Stereo network (POLICY-SPEC) in candle, its frozen backbones and the
//!   weights-file format.
//! - [`robot`]: a robot config's network shape, normalisation, weights and encoder
//!   locations, and its state vector (the glue `eatrctl` and the policy role share).

pub mod gate;
pub mod net;
pub mod robot;
pub mod scripted;
