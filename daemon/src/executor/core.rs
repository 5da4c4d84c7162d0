//! The executor's pure core: the tick-indexed trajectory buffer, chunk acceptance and the mode
//! machine. No I/O and no clock reads: the shell passes ticks and times in, so every rule is
//! testable on a simulated clock.
//!
//! Chunk transitions here switch plainly to the new chunk from `now + commit_ticks` on; every
//! command still passes the position clamp and the per-tick velocity clamp, so a switch can
//! never step a joint faster than its limit.
//!
//! ```
//! use eatr_daemon::executor::core::{ExecutorCore, ProprioInput};
//! use eatr_shm_schema::{ActionChunk, Mode, ZeroValid};
//! let config = eatr_rt_config::Config::load(None).unwrap();
//! let mut core = ExecutorCore::new(&config);
//! let q: Vec<f32> = config.robot.joints.iter().map(|j| j.home_rad as f32).collect();
//! let proprio = ProprioInput { t_ns: 0, all_valid: true, q_rad: &q };
//! assert_eq!(core.step(0, 0, Some(proprio)).mode, Mode::Starting);
//! let mut chunk = ActionChunk::zeroed_box();
//! chunk.horizon = 30; chunk.dof = 33; chunk.epoch = core.epoch();
//! for row in chunk.targets_rad.iter_mut().take(30) { row[..33].copy_from_slice(&q); }
//! core.on_chunk(0, 0, &chunk).unwrap();
//! assert_eq!(core.step(1, 100_000_000, Some(ProprioInput { t_ns: 100_000_000, ..proprio })).mode, Mode::Running);
//! ```

use eatr_rt_config::Config;
use eatr_shm_schema::{ActionChunk, Mode, MAX_HORIZON};

/// What the shell knows of the measured state this tick.
#[derive(Debug, Clone, Copy)]
pub struct ProprioInput<'a> {
    /// When the state was assembled, ns.
    pub t_ns: u64,
    /// Every joint and the IMU valid.
    pub all_valid: bool,
    /// Joint positions, rad.
    pub q_rad: &'a [f32],
}

/// Why a chunk was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ChunkRejected {
    #[error("chunk of epoch {chunk} while the executor is in epoch {current}")]
    StaleEpoch { chunk: u32, current: u32 },
    #[error("chunk has {found} joints per row, the robot {expected}")]
    WrongDof { found: u32, expected: usize },
    #[error("chunk has {0} rows")]
    BadHorizon(u32),
    #[error("chunk row {row}, joint {joint} is not finite")]
    NotFinite { row: usize, joint: usize },
    #[error("chunk for tick {obs_tick} with {rows} rows ends before tick {first_open}")]
    TooLate {
        obs_tick: u64,
        rows: usize,
        first_open: u64,
    },
    #[error("in mode {0}, chunks are not taken")]
    NotAccepting(Mode),
}

/// Counters of the core, cumulative.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CoreCounters {
    pub chunks_accepted: u64,
    pub chunks_stale_epoch: u64,
    pub chunks_invalid: u64,
    pub chunks_too_late: u64,
    /// Rows dropped from accepted chunks because their ticks had passed.
    pub rows_skipped: u64,
    pub deadline_misses: u64,
    pub clamps_position: u64,
    pub clamps_velocity: u64,
    pub mode_changes: u64,
}

/// The command of one tick.
#[derive(Debug, Clone)]
pub struct TickOutput {
    pub mode: Mode,
    pub q_target_rad: Vec<f64>,
    pub dq_ff_rad_s: Vec<f64>,
    pub kp_nm_per_rad: Vec<f64>,
    pub kd_nm_s_per_rad: Vec<f64>,
    /// Ticks of trajectory buffered from this tick on.
    pub buffer_depth_ticks: usize,
    /// Epoch after this tick.
    pub epoch: u32,
    /// `obs_tick` of the chunk taken last.
    pub last_chunk_obs_tick: u64,
}

/// The executor's state.
#[derive(Debug, Clone)]
pub struct ExecutorCore {
    dof: usize,
    dt_s: f64,
    commit_ticks: u64,
    min_ticks_between_transitions: u64,
    chunk_deadline_ns: u64,
    proprio_timeout_ns: u64,
    min_rad: Vec<f64>,
    max_rad: Vec<f64>,
    max_step_rad: Vec<f64>,
    kp_nm_per_rad: Vec<f64>,
    kd_nm_s_per_rad: Vec<f64>,
    safe_kd_nm_s_per_rad: f64,

    mode: Mode,
    epoch: u32,
    /// Trajectory rows for ticks `buffer_start..buffer_start + buffer_rows`.
    buffer_start: u64,
    buffer_rows: usize,
    buffer: Vec<f64>,
    scratch: Vec<f64>,
    /// Last target sent (the reference of the velocity clamp); valid once `anchored`.
    last_sent: Vec<f64>,
    anchored: bool,
    last_chunk_ns: Option<u64>,
    last_transition_tick: Option<u64>,
    last_chunk_obs_tick: u64,
    counters: CoreCounters,
    output: TickOutput,
}

impl ExecutorCore {
    pub fn new(config: &Config) -> Self {
        let robot = &config.robot;
        let exec = &config.executor;
        let dof = robot.dof();
        let dt_s = 1.0 / exec.rate_hz;
        let capacity = 2 * MAX_HORIZON * dof;
        Self {
            dof,
            dt_s,
            commit_ticks: exec.commit_ticks as u64,
            min_ticks_between_transitions: exec.min_ticks_between_transitions as u64,
            chunk_deadline_ns: (exec.chunk_deadline_ms * 1e6) as u64,
            proprio_timeout_ns: (exec.proprio_timeout_ms * 1e6) as u64,
            min_rad: robot.command_min_rad(exec.limit_margin_rad).collect(),
            max_rad: robot.command_max_rad(exec.limit_margin_rad).collect(),
            max_step_rad: robot
                .joints
                .iter()
                .map(|j| j.limits.vel_rad_s * dt_s)
                .collect(),
            kp_nm_per_rad: robot.joints.iter().map(|j| j.kp_nm_per_rad).collect(),
            kd_nm_s_per_rad: robot.joints.iter().map(|j| j.kd_nm_s_per_rad).collect(),
            safe_kd_nm_s_per_rad: exec.safe_damping_nm_s_per_rad,
            mode: Mode::Starting,
            epoch: 1,
            buffer_start: 0,
            buffer_rows: 0,
            buffer: vec![0.0; capacity],
            scratch: vec![0.0; capacity],
            last_sent: vec![0.0; dof],
            anchored: false,
            last_chunk_ns: None,
            last_transition_tick: None,
            last_chunk_obs_tick: 0,
            counters: CoreCounters::default(),
            output: TickOutput {
                mode: Mode::Starting,
                q_target_rad: vec![0.0; dof],
                dq_ff_rad_s: vec![0.0; dof],
                kp_nm_per_rad: vec![0.0; dof],
                kd_nm_s_per_rad: vec![0.0; dof],
                buffer_depth_ticks: 0,
                epoch: 1,
                last_chunk_obs_tick: 0,
            },
        }
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    pub fn counters(&self) -> CoreCounters {
        self.counters
    }

    pub fn last_chunk_obs_tick(&self) -> u64 {
        self.last_chunk_obs_tick
    }

    /// Offers a chunk at tick `now_tick` (the tick whose command is computed next).
    pub fn on_chunk(
        &mut self,
        now_tick: u64,
        now_ns: u64,
        chunk: &ActionChunk,
    ) -> Result<(), ChunkRejected> {
        let result = self.check_chunk(now_tick, chunk);
        match result {
            Err(ChunkRejected::StaleEpoch { .. }) => self.counters.chunks_stale_epoch += 1,
            Err(ChunkRejected::TooLate { .. }) => self.counters.chunks_too_late += 1,
            Err(ChunkRejected::NotAccepting(_)) => {}
            Err(_) => self.counters.chunks_invalid += 1,
            Ok(first_open) => {
                self.take_chunk(now_tick, first_open, chunk);
                self.last_chunk_ns = Some(now_ns);
                self.last_transition_tick = Some(now_tick);
                self.last_chunk_obs_tick = chunk.obs_tick;
                self.counters.chunks_accepted += 1;
                if matches!(self.mode, Mode::Draining | Mode::Hold) {
                    self.set_mode(Mode::Running);
                }
            }
        }
        result.map(|_| ())
    }

    /// The first tick the chunk may change, after the checks.
    fn check_chunk(&self, now_tick: u64, chunk: &ActionChunk) -> Result<u64, ChunkRejected> {
        if matches!(self.mode, Mode::Safe | Mode::Estop) || !self.anchored {
            return Err(ChunkRejected::NotAccepting(self.mode));
        }
        if chunk.epoch != self.epoch {
            return Err(ChunkRejected::StaleEpoch {
                chunk: chunk.epoch,
                current: self.epoch,
            });
        }
        if chunk.dof as usize != self.dof {
            return Err(ChunkRejected::WrongDof {
                found: chunk.dof,
                expected: self.dof,
            });
        }
        if chunk.horizon == 0 || chunk.horizon as usize > MAX_HORIZON {
            return Err(ChunkRejected::BadHorizon(chunk.horizon));
        }
        let rows = chunk.rows();
        for row in 0..rows {
            if let Some(joint) = chunk.row(row).iter().position(|v| !v.is_finite()) {
                return Err(ChunkRejected::NotFinite { row, joint });
            }
        }
        if let Some(last) = self.last_transition_tick {
            if now_tick < last + self.min_ticks_between_transitions {
                // Too soon after the last transition: counts as too late for this window.
                return Err(ChunkRejected::TooLate {
                    obs_tick: chunk.obs_tick,
                    rows,
                    first_open: last + self.min_ticks_between_transitions,
                });
            }
        }
        let first_open = now_tick + self.commit_ticks;
        if chunk.obs_tick + rows as u64 <= first_open {
            return Err(ChunkRejected::TooLate {
                obs_tick: chunk.obs_tick,
                rows,
                first_open,
            });
        }
        Ok(first_open)
    }

    /// Keeps the committed rows `[now_tick, first_open)` and takes the chunk's rows from
    /// `first_open` on. Rows for ticks before `first_open` are dropped: exactly the ticks that
    /// have elapsed since the observation plus the committed ones, never more.
    fn take_chunk(&mut self, now_tick: u64, first_open: u64, chunk: &ActionChunk) {
        let dof = self.dof;
        let mut rows = 0usize;
        // Committed prefix (and any gap before the chunk's first row): buffered rows, or the
        // last target where nothing is buffered.
        let chunk_first = first_open.max(chunk.obs_tick);
        for tick in now_tick..chunk_first {
            let source = self.buffered_row(tick);
            let dst = &mut self.scratch[rows * dof..(rows + 1) * dof];
            match source {
                Some(offset) => dst.copy_from_slice(&self.buffer[offset..offset + dof]),
                None => dst.copy_from_slice(&self.last_sent),
            }
            rows += 1;
        }
        let skip = (chunk_first - chunk.obs_tick) as usize;
        self.counters.rows_skipped += skip as u64;
        for k in skip..chunk.rows() {
            let dst = &mut self.scratch[rows * dof..(rows + 1) * dof];
            for (d, s) in dst.iter_mut().zip(chunk.row(k)) {
                *d = f64::from(*s);
            }
            rows += 1;
        }
        std::mem::swap(&mut self.buffer, &mut self.scratch);
        self.buffer_start = now_tick;
        self.buffer_rows = rows;
    }

    fn buffered_row(&self, tick: u64) -> Option<usize> {
        let index = tick.checked_sub(self.buffer_start)? as usize;
        (index < self.buffer_rows).then_some(index * self.dof)
    }

    fn set_mode(&mut self, mode: Mode) {
        if mode != self.mode {
            self.mode = mode;
            self.counters.mode_changes += 1;
        }
    }

    /// Re-anchors at the measured pose: the buffer is dropped and the robot holds where it is.
    fn anchor(&mut self, q_rad: &[f32]) {
        for j in 0..self.dof {
            self.last_sent[j] = f64::from(q_rad[j]).clamp(self.min_rad[j], self.max_rad[j]);
        }
        self.buffer_rows = 0;
        self.anchored = true;
        self.last_chunk_ns = None;
        self.last_transition_tick = None;
    }

    /// Starts a new epoch (chunks computed before it are dropped).
    pub fn bump_epoch(&mut self) {
        self.epoch = self.epoch.wrapping_add(1).max(1);
    }

    /// Computes the command for tick `tick` at `now_ns`.
    pub fn step(&mut self, tick: u64, now_ns: u64, proprio: Option<ProprioInput>) -> &TickOutput {
        let fresh = proprio
            .filter(|p| p.all_valid && now_ns.saturating_sub(p.t_ns) <= self.proprio_timeout_ns);

        match (self.mode, fresh) {
            (Mode::Estop, _) => {}
            (Mode::Safe, Some(p)) => {
                // Proprioception is back: resume from where the robot is, never a stale target.
                self.anchor(p.q_rad);
                self.bump_epoch();
                self.set_mode(Mode::Starting);
            }
            (Mode::Starting, Some(p)) if !self.anchored => self.anchor(p.q_rad),
            (Mode::Starting, None) if !self.anchored => {}
            (_, None) => self.set_mode(Mode::Safe),
            _ => {}
        }

        if self.mode == Mode::Starting && self.buffered_row(tick).is_some() {
            self.set_mode(Mode::Running);
        }
        if self.mode == Mode::Running
            && self
                .last_chunk_ns
                .is_some_and(|t| now_ns.saturating_sub(t) > self.chunk_deadline_ns)
        {
            self.counters.deadline_misses += 1;
            self.set_mode(Mode::Draining);
        }
        if matches!(self.mode, Mode::Running | Mode::Draining) && self.buffered_row(tick).is_none()
        {
            self.set_mode(Mode::Hold);
        }

        let damping = matches!(self.mode, Mode::Safe | Mode::Estop) || !self.anchored;
        let dof = self.dof;
        let row = self.buffered_row(tick);
        for j in 0..dof {
            let wanted = match (self.mode, row) {
                (Mode::Running | Mode::Draining, Some(offset)) => self.buffer[offset + j],
                _ => self.last_sent[j],
            };
            let mut target = wanted;
            if target < self.min_rad[j] || target > self.max_rad[j] {
                target = target.clamp(self.min_rad[j], self.max_rad[j]);
                self.counters.clamps_position += 1;
            }
            if self.anchored {
                let step = target - self.last_sent[j];
                if step.abs() > self.max_step_rad[j] {
                    target = self.last_sent[j] + step.signum() * self.max_step_rad[j];
                    self.counters.clamps_velocity += 1;
                }
            }
            let out = &mut self.output;
            out.dq_ff_rad_s[j] = if damping || self.mode == Mode::Hold {
                0.0
            } else {
                (target - self.last_sent[j]) / self.dt_s
            };
            out.q_target_rad[j] = target;
            if damping {
                out.kp_nm_per_rad[j] = 0.0;
                out.kd_nm_s_per_rad[j] = self.safe_kd_nm_s_per_rad;
            } else {
                out.kp_nm_per_rad[j] = self.kp_nm_per_rad[j];
                out.kd_nm_s_per_rad[j] = self.kd_nm_s_per_rad[j];
                self.last_sent[j] = target;
            }
        }
        self.output.mode = self.mode;
        self.output.epoch = self.epoch;
        self.output.last_chunk_obs_tick = self.last_chunk_obs_tick;
        self.output.buffer_depth_ticks = match row {
            Some(offset) => self.buffer_rows - offset / dof,
            None => 0,
        };
        &self.output
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eatr_shm_schema::ZeroValid;

    const TICK_NS: u64 = 100_000_000;

    fn setup() -> (Config, ExecutorCore, Vec<f32>) {
        let config = Config::load(None).unwrap();
        let core = ExecutorCore::new(&config);
        let q = config
            .robot
            .joints
            .iter()
            .map(|j| j.home_rad as f32)
            .collect();
        (config, core, q)
    }

    fn chunk(
        core: &ExecutorCore,
        obs_tick: u64,
        value: impl Fn(u64, usize) -> f32,
    ) -> Box<ActionChunk> {
        let mut c = ActionChunk::zeroed_box();
        c.obs_tick = obs_tick;
        c.epoch = core.epoch();
        c.horizon = 30;
        c.dof = 33;
        for k in 0..30 {
            for j in 0..33 {
                c.targets_rad[k][j] = value(obs_tick + k as u64, j);
            }
        }
        c
    }

    fn p(q: &[f32], tick: u64) -> Option<ProprioInput<'_>> {
        Some(ProprioInput {
            t_ns: tick * TICK_NS,
            all_valid: true,
            q_rad: q,
        })
    }

    #[test]
    fn starting_holds_the_measured_pose_then_follows_the_chunk_by_tick() {
        let (_, mut core, q) = setup();
        let out = core.step(10, 10 * TICK_NS, p(&q, 10));
        assert_eq!(out.mode, Mode::Starting);
        assert_eq!(out.q_target_rad[0], f64::from(q[0]));
        // A chunk observed at tick 8 arrives at tick 11: rows for ticks 8..=11 are dropped
        // (3 elapsed + 1 committed), row 4 targets tick 12.
        let c = chunk(&core, 8, |tick, j| q[j] + 0.001 * tick as f32);
        core.on_chunk(11, 11 * TICK_NS, &c).unwrap();
        assert_eq!(core.counters().rows_skipped, 4);
        let out = core.step(11, 11 * TICK_NS, p(&q, 11));
        assert_eq!(out.q_target_rad[0], f64::from(q[0]), "tick 11 is committed");
        let out = core.step(12, 12 * TICK_NS, p(&q, 12));
        assert_eq!(out.mode, Mode::Running);
        assert!((out.q_target_rad[0] - f64::from(q[0] + 0.012)).abs() < 1e-6);
    }

    #[test]
    fn stale_epochs_and_bad_chunks_are_counted_and_dropped() {
        let (_, mut core, q) = setup();
        core.step(0, 0, p(&q, 0));
        let mut c = chunk(&core, 0, |_, j| q[j]);
        c.epoch += 1;
        assert!(matches!(
            core.on_chunk(0, 0, &c),
            Err(ChunkRejected::StaleEpoch { .. })
        ));
        let mut c = chunk(&core, 0, |_, j| q[j]);
        c.targets_rad[3][5] = f32::NAN;
        assert_eq!(
            core.on_chunk(0, 0, &c),
            Err(ChunkRejected::NotFinite { row: 3, joint: 5 })
        );
        let c = chunk(&core, 0, |_, j| q[j]);
        assert!(matches!(
            core.on_chunk(40, 0, &c),
            Err(ChunkRejected::TooLate { .. })
        ));
        let counters = core.counters();
        assert_eq!(
            (
                counters.chunks_stale_epoch,
                counters.chunks_invalid,
                counters.chunks_too_late
            ),
            (1, 1, 1)
        );
    }

    #[test]
    fn deadline_drains_then_holds_then_resumes() {
        let (_, mut core, q) = setup();
        core.step(0, 0, p(&q, 0));
        core.on_chunk(0, 0, &chunk(&core, 0, |_, j| q[j])).unwrap();
        assert_eq!(core.step(1, TICK_NS, p(&q, 1)).mode, Mode::Running);
        // No new chunk: past the 350 ms deadline the executor drains the buffer...
        let mut tick = 2;
        while core.step(tick, tick * TICK_NS, p(&q, tick)).mode == Mode::Running {
            tick += 1;
        }
        assert_eq!(core.mode(), Mode::Draining);
        // The chunk came at 0 ms; tick 4 (400 ms) is the first past the 350 ms deadline.
        assert_eq!(tick, 4);
        assert_eq!(core.counters().deadline_misses, 1);
        // ...until it runs out at tick 30, then holds the last target.
        while core.step(tick, tick * TICK_NS, p(&q, tick)).mode == Mode::Draining {
            tick += 1;
        }
        assert_eq!(tick, 30);
        assert_eq!(core.mode(), Mode::Hold);
        core.on_chunk(
            tick + 1,
            (tick + 1) * TICK_NS,
            &chunk(&core, tick, |_, j| q[j]),
        )
        .unwrap();
        assert_eq!(core.mode(), Mode::Running);
    }

    #[test]
    fn stale_proprio_damps_and_recovery_re_anchors() {
        let (_, mut core, q) = setup();
        core.step(0, 0, p(&q, 0));
        core.on_chunk(0, 0, &chunk(&core, 0, |_, j| q[j] + 0.05))
            .unwrap();
        core.step(1, TICK_NS, p(&q, 1));
        let epoch = core.epoch();
        let out = core.step(2, 2 * TICK_NS, p(&q, 1)); // state from tick 1: 100 ms old
        assert_eq!(out.mode, Mode::Safe);
        assert!(out.kp_nm_per_rad.iter().all(|&kp| kp == 0.0));
        let moved: Vec<f32> = q.iter().map(|v| v + 0.01).collect();
        let out = core.step(3, 3 * TICK_NS, p(&moved, 3));
        assert_eq!(out.mode, Mode::Starting);
        assert_eq!(out.q_target_rad[0], f64::from(moved[0]));
        assert_eq!(core.epoch(), epoch + 1, "a resume starts a new epoch");
    }

    #[test]
    fn commands_never_leave_the_limits_or_step_faster_than_the_velocity_limit() {
        let (config, mut core, q) = setup();
        core.step(0, 0, p(&q, 0));
        core.on_chunk(
            0,
            0,
            &chunk(&core, 0, |tick, _| if tick % 2 == 0 { 50.0 } else { -50.0 }),
        )
        .unwrap();
        let mut previous: Vec<f64> = q.iter().map(|&v| f64::from(v)).collect();
        for tick in 1..29 {
            let out = core.step(tick, tick * TICK_NS, p(&q, tick)).clone();
            for (j, joint) in config.robot.joints.iter().enumerate() {
                let target = out.q_target_rad[j];
                assert!(target >= joint.limits.pos_min_rad && target <= joint.limits.pos_max_rad);
                let step = (target - previous[j]).abs();
                assert!(
                    step <= joint.limits.vel_rad_s * 0.1 + 1e-9,
                    "{} step {step}",
                    joint.name
                );
                previous[j] = target;
            }
        }
        assert!(core.counters().clamps_velocity > 0);
        assert!(core.counters().clamps_position > 0);
    }
}
