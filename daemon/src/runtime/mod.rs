//! The role runtime: what every role process has ([`RoleContext`]: config, node, stop
//! signal, real-time settings), the health sample it publishes ([`health`]), and the one loop
//! that runs it ([`run`], with the [`Role`] trait: read → update → write → report).
//!
//! A role is a type with the phases of a cycle; the loop owns the schedule, overruns, jitter,
//! health publishing, the watchdog pet and the stop signal. Decisions live in pure types
//! (the executor core, the bridge cycle, the observation gate) with their own unit tests; a
//! role wires services to them.

mod context;
pub mod health;
mod role_loop;

pub use context::{init_logging, ipc_options, load_config, RoleContext, RoleError, StopFlag};
pub use health::{report_latency, report_loop_timing, HealthReporter};
pub use role_loop::{run, run_cycle, Cycle, Outputs, Pace, Paced, Role};
