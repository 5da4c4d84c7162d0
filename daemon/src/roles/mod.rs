//! The roles of `eatrd`, each a thin shell: read its inputs from eatr services, run the pure
//! logic of its crate, write its outputs, publish health.

pub mod capture;
pub mod executor;
pub mod policy;
pub mod proprio;
pub mod remote;
pub mod simrobot;
pub mod task;
