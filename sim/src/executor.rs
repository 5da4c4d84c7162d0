//! The executor core the lockstep runner drives: the same `eatr-executor` core the executor
//! role runs, so a lockstep episode stitches and guards exactly as the running system does.
pub use eatr_executor::core::{ExecutorCore, ProprioInput, TickOutput};
pub use eatr_executor::safety::ClampKind;
pub use eatr_executor::ExecutorParams;
