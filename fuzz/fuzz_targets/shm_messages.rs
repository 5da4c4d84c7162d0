//! Control and task messages as another process can write them into shared memory: any bytes
//! in the sample, read through the accessors the roles and `eatrctl` use.
#![no_main]

use eatr_shm_schema::{
    ControlRequest, ControlResponse, TaskInstruction, TaskProgressRequest, TaskProgressResponse,
    TaskState, ZeroValid,
};
use libfuzzer_sys::fuzz_target;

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
});
