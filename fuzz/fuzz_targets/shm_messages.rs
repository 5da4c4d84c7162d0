//! Control, task and simulation messages as another process can write them into shared memory:
//! any bytes in the sample, read through the accessors the roles and `eatrctl` use (the MuJoCo
//! world's state is checked before anything indexes with its lengths, as capture and the expert
//! do).
#![no_main]

use eatr_shm_schema::{
    ControlRequest, ControlResponse, TaskInstruction, TaskProgressRequest, TaskProgressResponse,
    TaskState, ZeroValid,
};
use eatr_sim::topics::{SimTaskSample, SimWorldSample};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

fn task_params() -> &'static eatr_sim::TaskParams {
    static PARAMS: OnceLock<eatr_sim::TaskParams> = OnceLock::new();
    PARAMS.get_or_init(|| {
        eatr_sim::TaskParams::from_config(&eatr_rt_config::Config::load(None).expect("built-in"))
    })
}

/// A zeroed `T` with `bytes` over its start: what a writer of the sample could leave there.
fn sample<T: ZeroValid>(bytes: &[u8]) -> Box<T> {
    let mut value = T::zeroed_box();
    let size = std::mem::size_of::<T>().min(bytes.len());
    // SAFETY: T is ZeroValid: every bit pattern of its integers, floats and byte arrays is a
    // value (enums travel as u32 and are checked by their accessors).
    unsafe {
        std::ptr::copy_nonoverlapping(bytes.as_ptr(), (&mut *value as *mut T).cast::<u8>(), size);
    }
    value
}

fuzz_target!(|bytes: &[u8]| {
    let request = sample::<ControlRequest>(bytes);
    let _ = (request.kind(), request.text());
    let response = sample::<ControlResponse>(bytes);
    let _ = response.message();
    let instruction = sample::<TaskInstruction>(bytes);
    let _ = instruction.text();
    let progress = sample::<TaskProgressRequest>(bytes);
    let _ = (progress.kind(), progress.note());
    let answer = sample::<TaskProgressResponse>(bytes);
    let _ = (answer.message(), answer.phase());
    let state = sample::<TaskState>(bytes);
    let _ = (state.phase(), state.task_name(), state.subtask_name());
    let world = sample::<SimWorldSample>(bytes);
    if world.state.check().is_ok() {
        let _ = eatr_sim::JointState::from_state(&world.state);
        let _ = eatr_sim::task_truth(&world.state, task_params());
    }
    let _ = sample::<SimTaskSample>(bytes).truth();
});
