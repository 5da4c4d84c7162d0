//! The chunk sample: the targets with the stamps the executor checks them by (tick, epoch,
//! when observed and ready) and the sequence numbers of the inputs used, for the recorder.

use eatr_shm_schema::{write_text, ActionChunk};

/// The stamps of one chunk.
#[derive(Debug, Clone, Copy)]
pub(super) struct ChunkMeta {
    pub obs_tick: u64,
    pub t_obs_ns: u64,
    pub t_ready_ns: u64,
    pub frame_seq: u64,
    pub state_seq: u64,
    pub epoch: u32,
    pub instruction_id: u32,
    pub horizon: usize,
    pub dof: usize,
}

/// Fills the sample; `targets` is horizon x dof rad, row-major (f64 here, f32 on the wire).
pub(super) fn fill_chunk(c: &mut ActionChunk, meta: &ChunkMeta, model_id: &str, targets: &[f64]) {
    c.obs_tick = meta.obs_tick;
    c.t_obs_ns = meta.t_obs_ns;
    c.t_ready_ns = meta.t_ready_ns;
    c.frame_seq = meta.frame_seq;
    c.state_seq = meta.state_seq;
    c.epoch = meta.epoch;
    c.instruction_id = meta.instruction_id;
    c.horizon = meta.horizon as u32;
    c.dof = meta.dof as u32;
    write_text(&mut c.model_id, model_id);
    for (k, row) in targets.chunks_exact(meta.dof).enumerate() {
        for (dst, src) in c.targets_rad[k].iter_mut().zip(row) {
            *dst = *src as f32;
        }
    }
}
