//! Writes a small recording with a message on every channel: the fuzzer's starting point
//! (`tools/fuzz.sh`), which mutates it into the files a reader must survive.
//!
//! `cargo run --release -p eatr-recording --example seed_recording -- OUT.mcap`

use eatr_recording::messages::StereoFrameInfo;
use eatr_recording::Writer;
use eatr_shm_schema::{
    ActionChunk, ExecutorState, JointCommand, ProprioState, SampleHeader, TaskInstruction,
    TaskState, ZeroValid,
};

fn main() {
    let Some(out) = std::env::args_os().nth(1) else {
        eprintln!("usage: seed_recording OUT.mcap");
        std::process::exit(2);
    };
    let out = std::path::PathBuf::from(out);
    let names = vec!["hip".to_string(), "knee".to_string()];
    let mut writer = Writer::create(&out, &names).unwrap_or_else(|e| {
        eprintln!("seed_recording: {e}");
        std::process::exit(2)
    });
    let (w, h) = (4u32, 2u32);
    let view = vec![90u8; (w * h * 3) as usize];
    for k in 0..2u64 {
        let t_ns = 1_000_000_000 + k * 100_000_000;
        let header = SampleHeader::new(k + 1, t_ns);
        let info = StereoFrameInfo {
            seq: k + 1,
            t_ns,
            left_t_ns: t_ns,
            right_t_ns: t_ns,
            width_px: w,
            height_px: h,
            dropped_frames: 0,
        };
        writer.frame_views(&info, &view, &view).expect("frame");
        let mut state = ProprioState::zeroed_box();
        state.header = header;
        state.n_joints = 2;
        state.valid_mask = 0b11;
        state.q_rad[1] = 0.25 * k as f32;
        writer.proprio(&state).expect("proprio");
        let mut chunk = ActionChunk::zeroed_box();
        chunk.header = header;
        chunk.horizon = 2;
        chunk.dof = 2;
        writer.chunk(&chunk).expect("chunk");
        let mut command = JointCommand::zeroed_box();
        command.header = header;
        command.n_joints = 2;
        writer.command(&command).expect("command");
        let mut executor = ExecutorState::zeroed_box();
        executor.header = header;
        writer.executor(&executor).expect("executor");
        let mut instruction = TaskInstruction::zeroed_box();
        instruction.header = header;
        instruction.set_text("put the bottle in the red basket");
        writer.instruction(&instruction).expect("instruction");
        let mut task = TaskState::zeroed_box();
        task.header = header;
        task.set_names("bottle-to-basket", "search");
        writer.task(&task).expect("task");
    }
    writer.finish().expect("finish");
}
