//! `eatrd`: the roles of eatr and the supervisor that runs them.
//!
//! Every role is its own process and talks to the others only through eatr's shared-memory
//! services ([`eatr_shm_schema::services`]). Pure logic lives apart from I/O: the executor's
//! [`executor::core`], the replay policy in `eatr-policy`, the scene and robot simulations in
//! `eatr-drivers`; the [`roles`] are thin shells around them.

pub mod executor;
pub mod replay;
pub mod restart;
pub mod roles;
pub mod rt_log;
pub mod runtime;
pub mod sequencer;
pub mod supervisor;
pub mod timing;
pub mod watchdog;
