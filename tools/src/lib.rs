//! The parts of `eatrctl` other crates use: the `candump` log decoder (the fuzz targets drive
//! it as `eatrctl can-decode` does).

pub mod can_decode;
