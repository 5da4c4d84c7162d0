//! The multi-process tests of eatr: every role as its own process over real iceoryx2 shared
//! memory, started by `eatrd` the way systemd or an operator starts it. One test binary with
//! one module per concern, so that the workspace links it once instead of once per file (18
//! test binaries over the same dependencies took ~450 of the test build's ~1500 CPU-seconds).
//! Select a concern by its module path:
//! `cargo test --release -p eatr-tests --test multiprocess -- stall_invariant::`.
//! Systems share the machine as the tests of one file always did, except the few that need it
//! to themselves (`TestSystem::alone`: the MuJoCo world, the recorded run, the network at its
//! rate), which run while no other system does.

mod camera_sim;
mod can_bridge;
mod control;
mod estop_latency;
mod executor_drain;
mod fault_injection;
mod hostile_input;
mod model_system;
mod payload_roundtrip;
mod recording;
mod remote;
mod security;
mod sim_world;
mod soak;
mod stall_invariant;
mod status_fields;
mod supervisor;
mod system;
mod task;
