//! The shared-memory schema of eatr: every type that crosses a process boundary, the service
//! names and their QoS, and the schema version.
//!
//! Rules every payload follows (checked at compile time below):
//! - `#[repr(C)]`, `ZeroCopySend`, a pinned `#[type_name]`, no pointers, no `Drop`.
//! - Fixed capacity with explicit lengths (`MAX_DOF` = 64 joints, `MAX_HORIZON` = 64 rows,
//!   views up to 640x480 RGB), so one binary serves robots of other sizes.
//! - A [`SampleHeader`] first, with [`SCHEMA_VERSION`], `seq` and `t_ns`
//!   (`CLOCK_MONOTONIC` ns).
//! - Enumerations travel as `u32` and convert with `try_from`, so no bit pattern in shared
//!   memory is undefined behaviour.
//! - All-zero bytes are a valid value ([`ZeroValid`]): large payloads are loaned and zeroed in
//!   place, never built on the stack.
//!
//! ```
//! use eatr_shm_schema::{ProprioState, SampleHeader, ZeroValid, SCHEMA_VERSION};
//! let mut state = ProprioState::zeroed_box();
//! state.header = SampleHeader::new(1, 0);
//! assert_eq!(state.header.schema_version, SCHEMA_VERSION);
//! ```

mod camera;
mod chunk;
mod command;
mod control;
pub mod control_port;
mod enums;
pub mod event;
mod executor_state;
mod header;
pub mod health;
pub mod ipc;
mod proprio;
pub mod request_port;
pub mod services;
mod sim;
mod task;
pub mod task_port;
mod text;

pub use camera::*;
pub use chunk::*;
pub use command::*;
pub use control::*;
pub use enums::*;
pub use executor_state::*;
pub use header::*;
pub use health::{AnyHealth, HealthCommon, HealthNames, HealthSubscriber, RoleHealthPayload};
pub use proprio::*;
pub use sim::*;
pub use task::*;
pub use text::*;

/// Version of this schema. Bump it on any change of a payload's layout or meaning; roles of
/// different versions refuse to talk to each other instead of misreading samples.
pub const SCHEMA_VERSION: u32 = 8;

/// Most joints a sample can carry.
pub const MAX_DOF: usize = 64;
/// Longest state vector (joints + base quaternion) the policy may use.
pub const MAX_STATE: usize = 64;
/// Most rows a chunk can carry.
pub const MAX_HORIZON: usize = 64;
/// Most waypoints of the local B-spline that stitches a chunk in (`executor.waypoints`): it is
/// fitted over the blend window, which a chunk's horizon bounds.
pub const MAX_WAYPOINTS: usize = MAX_HORIZON;
/// Most automatic recoveries from SAFE the executor counts in its window
/// (`executor.max_safe_recoveries`): it keeps that many recovery times.
pub const MAX_SAFE_RECOVERIES: usize = 64;
/// Most CAN buses a proprio sample reports.
pub const MAX_BUSES: usize = 8;

/// A type for which the all-zero bit pattern is a valid value.
///
/// # Safety
/// Implement only for `#[repr(C)]` types made of integers, floats and arrays or structs of
/// them (no `bool`, `char`, references, pointers or enums).
pub unsafe trait ZeroValid: Sized {
    /// Writes zeros over `slot` and returns it initialised.
    fn zero_in_place(slot: &mut std::mem::MaybeUninit<Self>) -> &mut Self {
        // SAFETY: all-zero is a valid Self (trait contract); the pointer is valid for one Self.
        unsafe {
            std::ptr::write_bytes(slot.as_mut_ptr(), 0, 1);
            slot.assume_init_mut()
        }
    }

    /// Overwrites `self` with a bytewise copy of `other`, in place (payloads are too large for
    /// the stack and not `Clone`).
    fn copy_from(&mut self, other: &Self) {
        // SAFETY: ZeroValid types are plain old data (trait contract: integers, floats and
        // arrays of them, no Drop), so a bytewise copy is a valid value; `&mut self` and
        // `&other` cannot overlap.
        unsafe { std::ptr::copy_nonoverlapping(other, self, 1) };
    }

    /// A copy of `self` on the heap.
    fn boxed_copy(&self) -> Box<Self> {
        let mut copy = Self::zeroed_box();
        copy.copy_from(self);
        copy
    }

    /// A zeroed value on the heap, for tests and tools (never on the stack).
    fn zeroed_box() -> Box<Self> {
        let mut slot = Box::<Self>::new_uninit();
        Self::zero_in_place(&mut slot);
        // SAFETY: zero_in_place initialised it.
        unsafe { slot.assume_init() }
    }
}

// SAFETY: each is #[repr(C)] of integers, floats and arrays of them only.
unsafe impl ZeroValid for StereoFrame {}
unsafe impl ZeroValid for ProprioState {}
unsafe impl ZeroValid for ActionChunk {}
unsafe impl ZeroValid for JointCommand {}
unsafe impl ZeroValid for ExecutorState {}
unsafe impl ZeroValid for TaskInstruction {}
unsafe impl ZeroValid for ControlRequest {}
unsafe impl ZeroValid for ControlResponse {}
unsafe impl ZeroValid for TaskProgressRequest {}
unsafe impl ZeroValid for TaskProgressResponse {}
unsafe impl ZeroValid for TaskState {}
unsafe impl ZeroValid for SimCanBatch {}

macro_rules! assert_layout {
    ($ty:ty, $size:expr, $align:expr) => {
        const _: () = assert!(
            std::mem::size_of::<$ty>() == $size,
            concat!("size of ", stringify!($ty), " changed: bump SCHEMA_VERSION")
        );
        const _: () = assert!(std::mem::align_of::<$ty>() == $align);
        const _: () = assert!(std::mem::offset_of!($ty, header) == 0);
    };
}

// A layout change must be deliberate: these fail to compile until the numbers (and
// SCHEMA_VERSION) are updated.
assert_layout!(StereoFrame, 24 + 16 + 24 + 2 * MAX_VIEW_BYTES, 8);
assert_layout!(
    ProprioState,
    24 + 16 + 16 + 4 * 4 * MAX_DOF + 16 + 8 + MAX_BUSES * 48,
    8
);
assert_layout!(
    ActionChunk,
    24 + 40 + 16 + 32 + 4 * MAX_DOF * MAX_HORIZON,
    8
);
assert_layout!(JointCommand, 24 + 8 + 16 + 4 * 4 * MAX_DOF, 8);
assert_layout!(ExecutorState, 24 + 32 + 16, 8);
assert_layout!(TaskInstruction, 24 + 16 + MAX_INSTRUCTION_BYTES, 8);
assert_layout!(ControlRequest, 24 + 16 + MAX_INSTRUCTION_BYTES, 8);
assert_layout!(ControlResponse, 24 + 16 + MAX_CONTROL_MESSAGE_BYTES, 8);
assert_layout!(TaskProgressRequest, 24 + 16 + MAX_TASK_NOTE_BYTES, 8);
assert_layout!(TaskProgressResponse, 24 + 24 + MAX_TASK_NOTE_BYTES, 8);
assert_layout!(TaskState, 24 + 32 + 16 + 2 * MAX_TASK_NAME_BYTES, 8);
assert_layout!(
    health::ExecutorHealth,
    24 + HEALTH_COMMON_BYTES + 19 * 8 + 3 * 8 * MAX_DOF,
    8
);
assert_layout!(SimCanBatch, 24 + 16 + 16 * MAX_SIM_CAN_BATCH, 8);
const _: () = assert!(std::mem::size_of::<BusCounters>() == 48);
/// Size of [`HealthCommon`], the part every health payload shares.
const HEALTH_COMMON_BYTES: usize = 16 + 4 * 8 + 8 + 4 * 8 + 8 + 6 * 4 + health::DETAIL_BYTES;
const _: () = assert!(std::mem::size_of::<HealthCommon>() == HEALTH_COMMON_BYTES);
