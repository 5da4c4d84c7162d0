//! What the executor reads each command: the newest proprioception (every command, so one
//! after damping or a gap starts from the measured pose) and, once per tick, the newest chunk.

use eatr_executor::core::ProprioInput;
use eatr_shm_schema::ipc::Subscriber;
use eatr_shm_schema::services::{ActionChunkTopic, ProprioStateTopic};
use eatr_shm_schema::{ActionChunk, ProprioState, ZeroValid};

use crate::runtime::{RoleContext, RoleError};

/// The subscriptions and the samples last taken from them (boxed: a chunk is ~8 KB).
pub(super) struct Inputs {
    dof: usize,
    chunks: Subscriber<ActionChunk>,
    proprio_in: Subscriber<ProprioState>,
    proprio: Box<ProprioState>,
    have_proprio: bool,
    pub chunk: Box<ActionChunk>,
    /// A chunk arrived in this tick's read and has not been offered to the core yet.
    pub new_chunk: bool,
    // The core takes f32 slices of exactly `dof` joints: copied once per new state.
    q_measured: Vec<f32>,
    dq_measured: Vec<f32>,
}

impl Inputs {
    pub fn new(ctx: &RoleContext, dof: usize) -> Result<Self, RoleError> {
        Ok(Self {
            dof,
            chunks: ctx.ipc.subscriber::<ActionChunkTopic>()?,
            proprio_in: ctx.ipc.subscriber::<ProprioStateTopic>()?,
            proprio: ProprioState::zeroed_box(),
            have_proprio: false,
            chunk: ActionChunk::zeroed_box(),
            new_chunk: false,
            q_measured: vec![0f32; dof],
            dq_measured: vec![0f32; dof],
        })
    }

    /// Takes the newest proprio state, if one arrived since the last command.
    pub fn read_proprio(&mut self) {
        if let Ok(Some(state)) = self.proprio_in.latest() {
            *self.proprio = state;
            self.have_proprio = true;
            self.q_measured
                .copy_from_slice(&self.proprio.q_rad[..self.dof]);
            self.dq_measured
                .copy_from_slice(&self.proprio.dq_rad_s[..self.dof]);
        }
    }

    /// Drains the chunk topic, keeping the newest (older ones are superseded by it).
    pub fn read_chunks(&mut self) {
        self.new_chunk = false;
        let (chunk, new_chunk) = (&mut self.chunk, &mut self.new_chunk);
        let _ = self.chunks.for_each(|c| {
            **chunk = *c;
            *new_chunk = true;
        });
    }

    /// The measured state as the core takes it; `None` until the first state arrived.
    pub fn proprio(&self) -> Option<ProprioInput<'_>> {
        self.have_proprio.then(|| ProprioInput {
            t_ns: self.proprio.header.t_ns,
            all_valid: self.proprio.all_valid() && self.proprio.n_joints as usize == self.dof,
            q_rad: &self.q_measured,
            dq_rad_s: &self.dq_measured,
            hold_since_ns: self.proprio.hold_since_ns,
        })
    }
}
