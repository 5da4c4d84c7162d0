//! What a watch keeps of the samples it reads: the executor's newest state, the joint's
//! commanded and measured positions paired in time, topic rates, and the newest typed status.
//!
//! Commands are buffered and measurements are latest-wins, so a command is held back until a
//! measurement at or after its time shows which target was in effect for that measurement.

use super::meters::{History, JointSample, RateMeter};
use super::{HISTORY_CAPACITY, HISTORY_S, RATE_WINDOW_NS};
use crate::status::Status;
use eatr_shm_schema::{AnyHealth, Mode, Role};
use std::collections::VecDeque;

/// Commands not yet matched by a measured sample; beyond it the oldest are kept unpaired.
const PENDING_CAPACITY: usize = 256;

/// What the executor last said about itself (`executor/state`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecutorSnapshot {
    pub t_ns: u64,
    pub seq: u64,
    pub tick: u64,
    pub epoch: u32,
    pub mode: Option<Mode>,
    pub buffer_depth_ticks: u32,
    pub tick_period_ns: u64,
    pub last_chunk_obs_tick: u64,
}

/// The pure state of the view: samples in, [`super::View`] out.
#[derive(Debug, Clone)]
pub struct WatchModel {
    pub(super) joint: usize,
    pub(super) joint_name: String,
    /// The executor's tick period from the config, until `executor/state` says otherwise.
    pub(super) tick_period_ns: u64,
    pub(super) history: History,
    /// Commands newer than the newest measured sample, oldest first: `(t_ns, q)`.
    pub(super) pending: VecDeque<(u64, Option<f64>)>,
    /// The newest command at or before the newest measured sample.
    pub(super) in_effect: Option<f64>,
    pub(super) last_command: Option<(u64, u64, Option<f64>)>,
    pub(super) last_measured: Option<(u64, Option<f64>)>,
    pub(super) commands: RateMeter,
    pub(super) proprio: RateMeter,
    pub(super) states: RateMeter,
    pub(super) commands_seen: u64,
    pub(super) commands_lost: u64,
    pub(super) commands_wrong_dof: u64,
    pub(super) executor: Option<ExecutorSnapshot>,
    /// Clamp totals (pos, vel, acc) and deadline misses against executor time (tick x period).
    pub(super) clamps: [RateMeter; 3],
    pub(super) deadline_misses: RateMeter,
    /// The newest status query (`None` before the first).
    pub(super) status: Option<Status>,
    pub(super) status_t_ns: u64,
    pub(super) note: Option<String>,
}

impl WatchModel {
    pub fn new(joint: usize, joint_name: &str, tick_period_ns: u64) -> Self {
        let meter = || RateMeter::new(RATE_WINDOW_NS);
        Self {
            joint,
            joint_name: joint_name.to_string(),
            tick_period_ns: tick_period_ns.max(1),
            history: History::new((HISTORY_S * 1e9) as u64, HISTORY_CAPACITY),
            pending: VecDeque::new(),
            in_effect: None,
            last_command: None,
            last_measured: None,
            commands: meter(),
            proprio: meter(),
            states: meter(),
            commands_seen: 0,
            commands_lost: 0,
            commands_wrong_dof: 0,
            executor: None,
            clamps: [meter(), meter(), meter()],
            deadline_misses: meter(),
            status: None,
            status_t_ns: 0,
            note: None,
        }
    }

    #[cfg(test)]
    fn history(&self) -> &History {
        &self.history
    }

    /// One `executor/command` sample: `q_targets` holds its `n_joints` targets. Commands are
    /// buffered, so every one is seen; a gap in `seq` counts lost ones.
    pub fn ingest_command(&mut self, t_ns: u64, seq: u64, q_targets: &[f32]) {
        if let Some((_, last_seq, _)) = self.last_command {
            if seq > last_seq + 1 {
                self.commands_lost += seq - last_seq - 1;
            }
        }
        self.commands_seen += 1;
        self.commands.push(t_ns, seq);
        let q = q_targets.get(self.joint).map(|&q| f64::from(q));
        if q.is_none() {
            self.commands_wrong_dof += 1;
        }
        self.last_command = Some((t_ns, seq, q));
        self.pending.push_back((t_ns, q));
        while self.pending.len() > PENDING_CAPACITY {
            // No measured sample for a long while: keep the target alone.
            let (t, q) = self.pending.pop_front().expect("non-empty");
            self.in_effect = q;
            self.history.push(JointSample {
                t_ns: t,
                commanded: q,
                measured: None,
            });
        }
    }

    /// One `proprio/state` sample (the newest; older ones are not seen). `valid` is the joint's
    /// valid bit.
    pub fn ingest_measured(&mut self, t_ns: u64, seq: u64, q: &[f32], valid: bool) {
        self.proprio.push(t_ns, seq);
        while self.pending.front().is_some_and(|&(t, _)| t <= t_ns) {
            self.in_effect = self.pending.pop_front().expect("non-empty").1;
        }
        let measured = q
            .get(self.joint)
            .filter(|_| valid)
            .map(|&q| f64::from(q))
            .filter(|q| q.is_finite());
        self.last_measured = Some((t_ns, measured));
        self.history.push(JointSample {
            t_ns,
            commanded: self.in_effect,
            measured,
        });
    }

    /// One `executor/state` sample.
    pub fn ingest_executor_state(&mut self, state: ExecutorSnapshot) {
        self.states.push(state.t_ns, state.seq);
        if state.tick_period_ns > 0 {
            self.tick_period_ns = state.tick_period_ns;
        }
        self.executor = Some(state);
    }

    /// A status query, taken at `now_ns`. Clamps and deadline misses are measured against
    /// executor time (tick x period), so a stalled executor shows its rate, not zero.
    pub fn ingest_status(&mut self, now_ns: u64, status: Status) {
        if let Some(AnyHealth::Executor(e)) = status.health(Role::Executor) {
            let t = e.common.tick.saturating_mul(self.tick_period_ns);
            let c = &e.counters;
            for (meter, n) in self
                .clamps
                .iter_mut()
                .zip([c.clamps_pos, c.clamps_vel, c.clamps_acc])
            {
                meter.push(t, n);
            }
            self.deadline_misses.push(t, e.common.deadline_misses);
        }
        self.status = Some(status);
        self.status_t_ns = now_ns;
    }

    /// Why samples are missing (a service could not be opened), or `None` to clear it.
    pub fn set_note(&mut self, note: Option<String>) {
        self.note = note;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const S: u64 = 1_000_000_000;

    #[test]
    fn a_measured_sample_pairs_with_the_command_in_effect_at_its_time() {
        let mut m = WatchModel::new(1, "b", 100 * MS);
        // Measured before any command: no target yet.
        m.ingest_measured(50 * MS, 1, &[9.0, 0.5], true);
        // Three commands arrive in one drain; the measured sample after it falls between them.
        m.ingest_command(100 * MS, 1, &[0.0, 1.0]);
        m.ingest_command(200 * MS, 2, &[0.0, 2.0]);
        m.ingest_command(300 * MS, 3, &[0.0, 3.0]);
        m.ingest_measured(250 * MS, 2, &[9.0, 1.9], true);
        // The 300 ms command is in effect only from 300 ms on.
        m.ingest_measured(350 * MS, 3, &[9.0, 2.9], true);
        // An invalid joint has no measured value but keeps the target.
        m.ingest_measured(360 * MS, 4, &[9.0, 2.9], false);
        let samples: Vec<_> = m.history().samples().copied().collect();
        assert_eq!(
            samples,
            vec![
                JointSample {
                    t_ns: 50 * MS,
                    commanded: None,
                    measured: Some(0.5)
                },
                JointSample {
                    t_ns: 250 * MS,
                    commanded: Some(2.0),
                    measured: Some(1.899999976158142)
                },
                JointSample {
                    t_ns: 350 * MS,
                    commanded: Some(3.0),
                    measured: Some(2.9000000953674316)
                },
                JointSample {
                    t_ns: 360 * MS,
                    commanded: Some(3.0),
                    measured: None
                },
            ]
        );
        let v = m.view(S);
        assert_eq!(v.joint.commanded.len(), 3);
        assert_eq!(v.joint.measured.len(), 3);
        assert_eq!(v.joint.last_commanded, Some(3.0));
        assert_eq!(v.joint.last_measured, None);
        // x is seconds before now.
        assert!((v.joint.measured[0].0 + 0.95).abs() < 1e-9);
    }

    #[test]
    fn commands_without_measurements_are_kept_unpaired_and_gaps_are_counted() {
        let mut m = WatchModel::new(0, "a", 100 * MS);
        for seq in 1..=(PENDING_CAPACITY as u64 + 10) {
            m.ingest_command(seq * MS, seq, &[seq as f32]);
        }
        assert_eq!(m.history().len(), 10);
        assert!(m.history().samples().all(|s| s.measured.is_none()));
        m.ingest_command(10 * S, 300, &[0.0]);
        assert_eq!(m.commands_lost, 300 - (PENDING_CAPACITY as u64 + 10) - 1);
        // A command with fewer joints than the watched index.
        let mut m = WatchModel::new(5, "f", 100 * MS);
        m.ingest_command(MS, 1, &[0.0; 3]);
        m.ingest_measured(2 * MS, 1, &[0.0; 6], true);
        assert_eq!(m.history().samples().next().unwrap().commanded, None);
        assert!(m
            .view(3 * MS)
            .rates
            .iter()
            .any(|(k, v)| k == "commands without joint" && v == "1"));
    }
}
