//! The executor core the lockstep runner drives: the one place eatr-sim names its crate.
//! When the core moves to `eatr-executor` (same API), this is the line that changes.
pub use eatr_daemon::executor::core::{ExecutorCore, ProprioInput};
pub use eatr_daemon::executor::safety::ClampKind;
