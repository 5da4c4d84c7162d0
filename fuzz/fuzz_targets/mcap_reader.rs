//! A recording file (`eatrctl plot`, `eatrd up --replay`): opened, every query run on it.
#![no_main]

use eatr_recording::messages::{Chunk, Command, Executor, Instruction, Task};
use eatr_recording::{channel, Reader};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let Ok(reader) = Reader::from_bytes(std::path::Path::new("fuzz.mcap"), bytes.to_vec()) else {
        return;
    };
    let _ = reader.counts();
    let _ = reader.span_ns();
    let _ = reader.proprio_states();
    let _ = reader.frames();
    let _ = reader.messages::<Chunk>(channel::CHUNK);
    let _ = reader.messages::<Command>(channel::COMMAND);
    let _ = reader.messages::<Executor>(channel::EXECUTOR);
    let _ = reader.messages::<Instruction>(channel::INSTRUCTION);
    let _ = reader.messages::<Task>(channel::TASK);
});
