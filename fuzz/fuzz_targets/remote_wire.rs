//! The remote link's messages as a peer can send them (`eatrd remote`, docs/remote.md): any
//! bytes, and any body behind a valid envelope of each kind, decoded the way the remote role
//! decodes them — into samples it owns, with the peer's clock applied. A decoded chunk must
//! hold only finite targets within its capacity.
#![no_main]

use eatr_remote::clock::ClockMap;
use eatr_remote::wire::{self, Message};
use eatr_shm_schema::{
    ActionChunk, ExecutorState, ProprioState, StereoFrame, TaskInstruction, ZeroValid,
    SCHEMA_VERSION,
};
use libfuzzer_sys::fuzz_target;

fn decode(bytes: &[u8], clock: &ClockMap) {
    let Ok(message) = wire::peek(bytes) else {
        return;
    };
    match message {
        Message::Stereo => {
            let mut frame = StereoFrame::zeroed_box();
            if wire::decode_stereo(bytes, clock, &mut frame).is_ok() {
                assert!(frame.view_bytes() <= eatr_shm_schema::MAX_VIEW_BYTES);
            }
        }
        Message::Proprio => {
            let mut state = ProprioState::zeroed_box();
            if wire::decode_proprio(bytes, clock, &mut state).is_ok() {
                assert!(state.q_rad.iter().all(|q| q.is_finite()));
            }
        }
        Message::Executor => {
            let _ = wire::decode_executor(bytes, clock, &mut ExecutorState::zeroed_box());
        }
        Message::Instruction => {
            let mut instruction = TaskInstruction::zeroed_box();
            if wire::decode_instruction(bytes, clock, &mut instruction).is_ok() {
                assert!(instruction.text().is_some());
            }
        }
        Message::Chunk => {
            let mut chunk = ActionChunk::zeroed_box();
            if wire::decode_chunk(bytes, clock, &mut chunk).is_ok() {
                assert!(chunk.rows() <= eatr_shm_schema::MAX_HORIZON);
                for k in 0..chunk.rows() {
                    assert!(chunk.row(k).iter().all(|v| v.is_finite()));
                }
            }
        }
        Message::Ping => {
            let _ = wire::decode_ping(bytes);
        }
        Message::Pong => {
            let _ = wire::decode_pong(bytes);
        }
        Message::FrameAck => {
            let _ = wire::decode_frame_ack(bytes);
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let clock = ClockMap::from_offset_ns(i64::from_le_bytes(
        data.get(..8).and_then(|b| b.try_into().ok()).unwrap_or([0; 8]),
    ));
    decode(data, &clock);
    // The same bytes as the body of a valid envelope of the kind the first byte names, so
    // every decoder is reached without the fuzzer first finding magic and versions.
    if let Some((&kind, body)) = data.split_first() {
        let mut message = Vec::with_capacity(wire::ENVELOPE_BYTES + body.len());
        message.extend_from_slice(&wire::MAGIC);
        message.extend_from_slice(&wire::WIRE_VERSION.to_le_bytes());
        message.push(kind % 9);
        message.push(0);
        message.extend_from_slice(&SCHEMA_VERSION.to_le_bytes());
        message.extend_from_slice(&[1, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0]);
        message.extend_from_slice(body);
        decode(&message, &clock);
    }
});
