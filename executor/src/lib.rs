//! The executor's pure logic, free of I/O and clocks: the shell passes ticks, times, chunks
//! and states in, so every rule is testable on a simulated clock — by the `executor` role,
//! the lockstep simulation and `eatrctl stitch` alike.
//!
//! - [`core`]: the tick-indexed trajectory, chunk transitions, the safety chain and the mode
//!   machine ([`ExecutorCore`]), with the command invariant.
//! - [`stitch`]: the B-spline chunk transition (a precomputed window matrix).
//! - [`safety`]: the per-row position, velocity and acceleration clamps, counted.
//! - [`plan`]: the planned targets by tick ([`TickPlan`]).
//! - [`case`]: a transition as a JSON case (`eatrctl stitch`).
//! - [`sequencer`]: the task sequencer's subtask logic.
//! - [`params`]: what the core needs of the config ([`ExecutorParams`]).

pub mod case;
pub mod core;
pub mod params;
pub mod plan;
pub mod safety;
pub mod sequencer;
pub mod stitch;

pub use crate::core::{ExecutorCore, ProprioInput, TickOutput};
pub use params::{ExecutorParams, JointParams};
pub use plan::TickPlan;
