//! The parts of `eatrctl` other crates use: the ranges of the tools' numeric arguments, and
//! the `candump` log decoder (the fuzz targets drive it as `eatrctl can-decode` does).

pub mod args;
pub mod can_decode;
