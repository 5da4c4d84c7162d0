//! `eatrd`: the roles of eatr and the supervisor that runs them.
//!
//! Every role is its own process and talks to the others only through eatr's shared-memory
//! services ([`eatr_shm_schema::services`]). Pure logic lives apart from I/O: the executor
//! core and the task sequencer in `eatr-executor`, the network and the scripted policies in
//! `eatr-policy`, the CAN codec and bridge logic, cameras and the simulated robot in
//! `eatr-drivers`; the [`roles`] are thin shells around them, run by one [`runtime`].

pub mod preflight;
pub mod replay;
pub mod restart;
pub mod roles;
pub mod rt_log;
pub mod runtime;
pub mod supervisor;
pub mod timing;
pub mod watchdog;
