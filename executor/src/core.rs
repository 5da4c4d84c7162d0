//! The executor's pure core: the tick-indexed trajectory, chunk transitions, the safety chain
//! and the mode machine. No I/O and no clock reads: the shell passes ticks and times in, so
//! every rule is testable on a simulated clock.
//!
//! Modes (DESIGN §5):
//! - `STARTING`: no motion yet. Before the first fresh proprioception the command is damping
//!   only (there is no pose to hold); then the measured pose is held. The first chunk starts
//!   `RUNNING`, through a transition from the held pose and a startup ramp.
//! - `RUNNING`: following the trajectory built from fresh chunks.
//! - `DRAINING`: no fresh chunk within `chunk_deadline_ms`: following the buffered suffix.
//! - `HOLD`: the buffer ran out: the last target, with the velocity ramped to zero.
//! - `SAFE`: proprioception stale (recovers by itself when it is fresh again) or a safety trip
//!   (measured speed above `trip_velocity_factor` x the limit; latched until `resume`):
//!   damping command (zero stiffness).
//! - `ESTOP`: operator e-stop, damping until `resume`.
//!
//! Every way out of SAFE and ESTOP re-anchors to the measured pose and starts a new epoch, so a
//! stale target is never followed.
//!
//! **The command invariant** (checked where commands leave, in [`ExecutorCore::step`] and
//! [`ExecutorCore::substep`]): between two consecutive commands the actuator receives, each
//! joint's target moves at most its velocity limit times one command period, and stays inside
//! its position limits minus the margin, whatever the wall time between them. The allowance
//! never grows with elapsed time. What the actuator last received is the previous stiff
//! command — unless the executor damped since (SAFE, ESTOP, no state yet) or the CAN bridge
//! held the robot in damping (the executor was silent for the bridge's `command_timeout_ms`,
//! or the state's `hold_since_ns` says so): then it is the measured pose.
//!
//! **Gaps**: when the executor has not commanded for longer than one command period (its own
//! stall, a bridge hold), it re-anchors at the measured pose: HOLD and STARTING hold where the
//! robot is; RUNNING and DRAINING ramp from there back onto the trajectory over
//! `startup_ramp_s`, as after start-up.
//!
//! ```
//! use eatr_executor::{ExecutorCore, ExecutorParams, ProprioInput};
//! use eatr_shm_schema::{ActionChunk, Mode, ZeroValid};
//! let config = eatr_rt_config::Config::load(None).unwrap();
//! let mut core = ExecutorCore::new(&ExecutorParams::from_config(&config));
//! let q: Vec<f32> = config.robot.joints.iter().map(|j| j.home_rad as f32).collect();
//! let dq = vec![0f32; 33];
//! let proprio = ProprioInput { t_ns: 0, all_valid: true, q_rad: &q, dq_rad_s: &dq, hold_since_ns: 0 };
//! assert_eq!(core.step(0, 0, Some(proprio)).mode, Mode::Starting);
//! let mut chunk = ActionChunk::zeroed_box();
//! chunk.horizon = 30; chunk.dof = 33; chunk.epoch = core.epoch();
//! for row in chunk.targets_rad.iter_mut().take(30) { row[..33].copy_from_slice(&q); }
//! core.on_chunk(1, 0, &chunk).unwrap();
//! let later = ProprioInput { t_ns: 100_000_000, ..proprio };
//! assert_eq!(core.step(1, 100_000_000, Some(later)).mode, Mode::Running);
//! ```

use crate::params::ExecutorParams;
use eatr_shm_schema::{ActionChunk, Mode, MAX_DOF, MAX_HORIZON, MAX_SAFE_RECOVERIES};

use crate::plan::{TickPlan, HISTORY_TICKS};
use crate::safety::{ClampCounters, SafetyChain};
use crate::stitch::{StitchGeometry, StitchInput, StitchReject, Stitcher};

/// What the shell knows of the measured state this tick.
#[derive(Debug, Clone, Copy)]
pub struct ProprioInput<'a> {
    /// When the state was assembled, ns.
    pub t_ns: u64,
    /// Every joint and the IMU valid.
    pub all_valid: bool,
    /// Joint positions, rad.
    pub q_rad: &'a [f32],
    /// Joint velocities, rad/s.
    pub dq_rad_s: &'a [f32],
    /// When the CAN bridge began holding one or more joints in damping instead of following
    /// the executor's command, ns (0 while it follows every joint).
    pub hold_since_ns: u64,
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
    #[error("{0}")]
    Stitch(#[from] StitchReject),
    #[error("a transition happened at tick {last}; the next may come at tick {next}")]
    TooSoon { last: u64, next: u64 },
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
    pub chunks_too_soon: u64,
    /// Rows dropped from accepted chunks because their ticks had passed or were committed.
    pub rows_skipped: u64,
    pub deadline_misses: u64,
    pub safety_trips: u64,
    pub mode_changes: u64,
    /// Re-anchors at the measured pose after a gap in the commands (a stall, a bridge hold).
    pub gap_reanchors: u64,
    /// Times the bridge was seen holding the robot in damping while the executor commanded.
    pub bridge_holds: u64,
    /// Times SAFE was latched because the robot kept leaving it (see [`SafeLatch`]).
    pub safe_latches: u64,
}

/// Why SAFE holds until an operator acts, when it does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SafeLatch {
    /// A measured joint speed beyond its trip speed: `resume` after checking the robot.
    Trip,
    /// SAFE was left on its own `recoveries` times within `window_s` (a motor or bus that
    /// keeps dropping out and coming back): `reset` or `resume` after checking it.
    Recoveries { recoveries: u32, window_s: f64 },
}

impl std::fmt::Display for SafeLatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Trip => write!(f, "SAFE latched: a joint moved faster than its trip speed; `eatrctl resume` after checking the robot"),
            Self::Recoveries { recoveries, window_s } => write!(
                f,
                "SAFE latched: {recoveries} recoveries from SAFE within {window_s:.0} s (a motor or bus dropping out and back?); `eatrctl reset` after checking it"
            ),
        }
    }
}

/// The command of one tick (or one upsampled step between ticks).
#[derive(Debug, Clone)]
pub struct TickOutput {
    pub mode: Mode,
    pub q_target_rad: Vec<f64>,
    pub dq_ff_rad_s: Vec<f64>,
    pub kp_nm_per_rad: Vec<f64>,
    pub kd_nm_s_per_rad: Vec<f64>,
    /// Ticks of planned trajectory from this tick on.
    pub buffer_depth_ticks: usize,
    /// Epoch after this tick.
    pub epoch: u32,
    /// `obs_tick` of the chunk taken last.
    pub last_chunk_obs_tick: u64,
}

/// What a successful transition did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    /// First tick the chunk changed (`now + commit_ticks`).
    pub blend_start_tick: u64,
    /// First tick taken from the chunk unchanged (unless clamped).
    pub blend_end_tick: u64,
    /// Clamps the safety chain made on the new trajectory.
    pub clamps: u64,
}

/// Why `resume` was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ResumeRefused {
    #[error("no fresh, valid proprioception to anchor to")]
    NoFreshState,
    #[error("nothing to resume from in mode {0}")]
    NotStopped(Mode),
    #[error("in mode {0}: resume first")]
    Latched(Mode),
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
    ramp_ticks: f64,
    kp_nm_per_rad: Vec<f64>,
    kd_nm_s_per_rad: Vec<f64>,
    safe_kd_nm_s_per_rad: f64,
    /// Step change per tick that brings a joint to rest in HOLD, rad/tick².
    hold_decel_rad: Vec<f64>,
    trip_speed_rad_s: Vec<f64>,
    substeps: u32,
    /// Command periods of silence after which the bridge has certainly damped the robot
    /// (`proprio.command_timeout_ms` and one period more).
    bridge_timeout_subticks: u64,

    stitcher: Stitcher,
    safety: SafetyChain,
    plan: TickPlan,
    chunk_rows: Vec<f64>,
    stitched: Vec<f64>,

    mode: Mode,
    epoch: u32,
    anchored: bool,
    anchor: Vec<f64>,
    /// Tick the current startup ramp began at.
    ramp_start_tick: Option<u64>,
    latched_trip: bool,
    /// SAFE left on its own too often: held until `reset` or `resume`.
    latched_recoveries: bool,
    /// When SAFE was last left on its own, ns (a ring of the newest `max_safe_recoveries`).
    recoveries_ns: [u64; MAX_SAFE_RECOVERIES],
    recoveries_seen: usize,
    max_safe_recoveries: usize,
    safe_recovery_window_ns: u64,
    measured_rad: Vec<f64>,
    measured_fresh: bool,
    /// Last stiff target and when it was sent, in sub-ticks; `None` after a damping command.
    last_sent: Vec<f64>,
    last_sent_subtick: Option<u64>,
    /// `last_sent` before the last command, restored when that command was not delivered.
    before_last_sent: Vec<f64>,
    before_last_sent_subtick: Option<u64>,
    /// The step reference of this command: what the actuator holds now.
    reference_rad: Vec<f64>,
    /// `now_ns` of the first stiff command of the current unbroken run of them.
    stiff_since_ns: Option<u64>,
    /// The bridge held the robot in damping during the current run of stiff commands.
    bridge_held: bool,
    now_ns: u64,
    tick: u64,
    last_chunk_ns: Option<u64>,
    last_transition_tick: Option<u64>,
    last_chunk_obs_tick: u64,
    counters: CoreCounters,
    output: TickOutput,
}

impl ExecutorCore {
    pub fn new(params: &ExecutorParams) -> Self {
        let dof = params.dof();
        let dt_s = params.tick_s();
        let hold_decel_rad = params
            .joints
            .iter()
            .map(|j| {
                let accel = params
                    .accel_limit_rad_s2
                    .unwrap_or(j.vel_rad_s / params.hold_stop_s);
                accel * dt_s * dt_s
            })
            .collect();
        let zeros = vec![0.0; dof];
        let substeps = (params.command_rate_hz / params.rate_hz).round().max(1.0) as u32;
        let command_period_ms = 1000.0 / (params.rate_hz * f64::from(substeps));
        Self {
            dof,
            dt_s,
            commit_ticks: params.commit_ticks as u64,
            min_ticks_between_transitions: params.min_ticks_between_transitions as u64,
            chunk_deadline_ns: (params.chunk_deadline_ms * 1e6) as u64,
            proprio_timeout_ns: (params.proprio_timeout_ms * 1e6) as u64,
            ramp_ticks: (params.startup_ramp_s / dt_s).max(1.0),
            kp_nm_per_rad: params.joints.iter().map(|j| j.kp_nm_per_rad).collect(),
            kd_nm_s_per_rad: params.joints.iter().map(|j| j.kd_nm_s_per_rad).collect(),
            safe_kd_nm_s_per_rad: params.safe_damping_nm_s_per_rad,
            hold_decel_rad,
            trip_speed_rad_s: params
                .joints
                .iter()
                .map(|j| j.vel_rad_s * params.trip_velocity_factor)
                .collect(),
            substeps,
            // A gap a full period longer than the bridge's timeout certainly ended in its
            // damping hold; a shorter one did only if the state's `hold_since_ns` says so.
            bridge_timeout_subticks: (params.bridge_command_timeout_ms / command_period_ms - 1e-9)
                .ceil()
                .max(0.0) as u64
                + 1,
            stitcher: Stitcher::new(StitchGeometry {
                commit_ticks: params.commit_ticks,
                blend_steps: params.blend_steps,
                waypoints: params.waypoints,
            }),
            safety: SafetyChain::from_params(params),
            plan: TickPlan::new(dof),
            chunk_rows: vec![0.0; MAX_HORIZON * MAX_DOF],
            stitched: vec![0.0; (MAX_HORIZON + 1) * MAX_DOF],
            mode: Mode::Starting,
            epoch: 1,
            anchored: false,
            anchor: zeros.clone(),
            ramp_start_tick: None,
            latched_trip: false,
            latched_recoveries: false,
            recoveries_ns: [0; MAX_SAFE_RECOVERIES],
            recoveries_seen: 0,
            max_safe_recoveries: params.max_safe_recoveries.clamp(1, MAX_SAFE_RECOVERIES),
            safe_recovery_window_ns: (params.safe_recovery_window_s * 1e9) as u64,
            measured_rad: zeros.clone(),
            measured_fresh: false,
            last_sent: zeros.clone(),
            last_sent_subtick: None,
            before_last_sent: zeros.clone(),
            before_last_sent_subtick: None,
            reference_rad: zeros.clone(),
            stiff_since_ns: None,
            bridge_held: false,
            now_ns: 0,
            tick: 0,
            last_chunk_ns: None,
            last_transition_tick: None,
            last_chunk_obs_tick: 0,
            counters: CoreCounters::default(),
            output: TickOutput {
                mode: Mode::Starting,
                q_target_rad: zeros.clone(),
                dq_ff_rad_s: zeros.clone(),
                kp_nm_per_rad: zeros.clone(),
                kd_nm_s_per_rad: zeros,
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

    pub fn clamps(&self) -> &ClampCounters {
        self.safety.counters()
    }

    /// The command computed last.
    pub fn output(&self) -> &TickOutput {
        &self.output
    }

    /// Commands per tick (`command_rate_hz / rate_hz`).
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// The planned target of `tick`, if planned.
    pub fn planned(&self, tick: u64) -> Option<&[f64]> {
        self.plan.row(tick)
    }

    /// Offers a chunk at tick `now_tick` (the tick whose command is computed next).
    pub fn on_chunk(
        &mut self,
        now_tick: u64,
        now_ns: u64,
        chunk: &ActionChunk,
    ) -> Result<Transition, ChunkRejected> {
        let result = self.try_chunk(now_tick, chunk);
        match &result {
            Err(ChunkRejected::StaleEpoch { .. }) => self.counters.chunks_stale_epoch += 1,
            Err(ChunkRejected::Stitch(StitchReject::TooLate { .. })) => {
                self.counters.chunks_too_late += 1
            }
            Err(ChunkRejected::TooSoon { .. }) => self.counters.chunks_too_soon += 1,
            Err(ChunkRejected::NotAccepting(_)) => {}
            Err(_) => self.counters.chunks_invalid += 1,
            Ok(_) => {
                self.last_chunk_ns = Some(now_ns);
                self.last_transition_tick = Some(now_tick);
                self.last_chunk_obs_tick = chunk.obs_tick;
                self.counters.chunks_accepted += 1;
                match self.mode {
                    Mode::Starting => {
                        self.ramp_start_tick = Some(now_tick);
                        self.set_mode(Mode::Running);
                    }
                    Mode::Draining | Mode::Hold => self.set_mode(Mode::Running),
                    _ => {}
                }
            }
        }
        result
    }

    fn try_chunk(
        &mut self,
        now_tick: u64,
        chunk: &ActionChunk,
    ) -> Result<Transition, ChunkRejected> {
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
        let dof = self.dof;
        for k in 0..rows {
            for (j, v) in chunk.row(k).iter().enumerate() {
                if !v.is_finite() {
                    return Err(ChunkRejected::NotFinite { row: k, joint: j });
                }
                self.chunk_rows[k * dof + j] = f64::from(*v);
            }
        }
        if let Some(last) = self.last_transition_tick {
            let next = last + self.min_ticks_between_transitions;
            if now_tick < next {
                return Err(ChunkRejected::TooSoon { last, next });
            }
        }
        let s = now_tick + self.commit_ticks;
        // The committed prefix must be planned up to s - 1: extend it by the current mode's
        // rule (hold, or decelerate) where the plan ends earlier.
        self.extend_plan_to(s - 1);
        let prev1 = self.plan.row(s - 1).expect("extended").to_vec_fixed();
        let prev2 = self.plan.row(s - 2).map_or(prev1, |r| r.to_vec_fixed());
        let written = self.stitcher.stitch(
            &StitchInput {
                start_tick: s,
                committed_prev2: &prev2[..dof],
                committed_prev1: &prev1[..dof],
                obs_tick: chunk.obs_tick,
                chunk: &self.chunk_rows[..rows * dof],
                rows,
                dof,
            },
            &mut self.stitched,
        )?;
        let clamps = self.safety.apply(
            &prev2[..dof],
            &prev1[..dof],
            &mut self.stitched[..written * dof],
            dof,
        );
        self.counters.rows_skipped += s.saturating_sub(chunk.obs_tick);
        self.plan
            .drop_before(now_tick.saturating_sub(HISTORY_TICKS));
        self.plan.replace_from(s, &self.stitched[..written * dof]);
        Ok(Transition {
            blend_start_tick: s,
            blend_end_tick: s + self.stitcher.geometry().blend_steps as u64,
            clamps,
        })
    }

    /// Appends planned rows up to `tick` (inclusive): the last row held, with its velocity
    /// ramped to zero.
    fn extend_plan_to(&mut self, tick: u64) {
        let dof = self.dof;
        while self.plan.end_tick() <= tick {
            let end = self.plan.end_tick();
            let mut row = [0.0; MAX_DOF];
            match (
                end.checked_sub(1).and_then(|t| self.plan.row(t)),
                end.checked_sub(2).and_then(|t| self.plan.row(t)),
            ) {
                (Some(last), previous) => {
                    for j in 0..dof {
                        let velocity = previous.map_or(0.0, |p| last[j] - p[j]);
                        let slowed = (velocity.abs() - self.hold_decel_rad[j])
                            .max(0.0)
                            .copysign(velocity);
                        row[j] = self.safety.clamp_position(j, last[j] + slowed);
                    }
                }
                (None, _) => row[..dof].copy_from_slice(&self.anchor),
            }
            if self.plan.is_empty() {
                self.plan.reset(tick, &row[..dof]);
            } else {
                self.plan.push(&row[..dof]);
            }
        }
    }

    fn set_mode(&mut self, mode: Mode) {
        if mode != self.mode {
            self.mode = mode;
            self.counters.mode_changes += 1;
        }
    }

    /// Re-anchors at the measured pose at `tick`: the plan becomes "hold here", a new epoch
    /// begins, and the next chunk starts with a ramp.
    fn anchor_at(&mut self, tick: u64) {
        for j in 0..self.dof {
            self.anchor[j] =
                self.measured_rad[j].clamp(self.safety.min_rad()[j], self.safety.max_rad()[j]);
        }
        let anchor = self.anchor.to_vec_fixed();
        self.plan.reset(tick, &anchor[..self.dof]);
        // What the actuator last received stays the step reference: after damping that is the
        // measured pose (the anchor), while stiff it is the last target, which the commands
        // then leave at no more than the velocity limit.
        self.anchored = true;
        self.ramp_start_tick = None;
        self.last_chunk_ns = None;
        self.last_transition_tick = None;
    }

    /// Starts a new epoch (chunks computed before it are dropped).
    pub fn bump_epoch(&mut self) {
        self.epoch = self.epoch.wrapping_add(1).max(1);
    }

    /// Operator e-stop: damping from now on until [`Self::resume`].
    pub fn estop(&mut self) {
        self.set_mode(Mode::Estop);
        self.bump_epoch();
        self.plan.clear();
    }

    /// Leaves ESTOP or a latched SAFE: anchors at the measured pose (which must be fresh),
    /// starts a new epoch and waits for a chunk in STARTING.
    pub fn resume(&mut self) -> Result<(), ResumeRefused> {
        if !matches!(self.mode, Mode::Estop | Mode::Safe) {
            return Err(ResumeRefused::NotStopped(self.mode));
        }
        if !self.measured_fresh {
            return Err(ResumeRefused::NoFreshState);
        }
        self.latched_trip = false;
        self.clear_recoveries();
        self.anchor_at(self.tick);
        self.bump_epoch();
        self.set_mode(Mode::Starting);
        Ok(())
    }

    /// Drops the planned trajectory and holds the measured pose (which must be fresh) in a
    /// new epoch, waiting for a chunk in STARTING. Refused in ESTOP and after a trip: those
    /// need [`Self::resume`].
    pub fn reset(&mut self) -> Result<(), ResumeRefused> {
        if self.mode == Mode::Estop || self.latched_trip {
            return Err(ResumeRefused::Latched(self.mode));
        }
        if !self.measured_fresh {
            return Err(ResumeRefused::NoFreshState);
        }
        self.clear_recoveries();
        self.anchor_at(self.tick);
        self.bump_epoch();
        self.set_mode(Mode::Starting);
        Ok(())
    }

    /// Why SAFE holds until an operator acts, if it does.
    pub fn latch(&self) -> Option<SafeLatch> {
        if self.latched_trip {
            Some(SafeLatch::Trip)
        } else if self.latched_recoveries {
            Some(SafeLatch::Recoveries {
                recoveries: self.max_safe_recoveries as u32,
                window_s: self.safe_recovery_window_ns as f64 / 1e9,
            })
        } else {
            None
        }
    }

    /// An operator's `reset` or `resume`: the recoveries counted so far are forgotten.
    fn clear_recoveries(&mut self) {
        self.latched_recoveries = false;
        self.recoveries_seen = 0;
    }

    /// SAFE is about to be left on its own at `now_ns`: `false` (and latched) when that would
    /// be one recovery more than `max_safe_recoveries` within the window.
    fn allow_recovery(&mut self, now_ns: u64) -> bool {
        let max = self.max_safe_recoveries;
        let in_window = self.recoveries_ns[..self.recoveries_seen.min(max)]
            .iter()
            .filter(|&&t| now_ns.saturating_sub(t) <= self.safe_recovery_window_ns)
            .count();
        if in_window >= max {
            self.latched_recoveries = true;
            self.counters.safe_latches += 1;
            return false;
        }
        self.recoveries_ns[self.recoveries_seen % max] = now_ns;
        self.recoveries_seen += 1;
        true
    }

    /// Computes the command for tick `tick` at `now_ns` (the first command of the tick when
    /// upsampling).
    pub fn step(&mut self, tick: u64, now_ns: u64, proprio: Option<ProprioInput>) -> &TickOutput {
        self.step_at(tick, 0, now_ns, proprio)
    }

    /// Starts tick `tick` and computes its command `sub` (of [`Self::substeps`]): what the loop
    /// calls when it wakes late into a tick, past its first command. Only the command sent
    /// counts as sent.
    pub fn step_at(
        &mut self,
        tick: u64,
        sub: u32,
        now_ns: u64,
        proprio: Option<ProprioInput>,
    ) -> &TickOutput {
        self.tick = tick;
        let fresh = self.observe(now_ns, proprio);
        if let Some(p) = fresh {
            let tripped = (0..self.dof.min(p.dq_rad_s.len()))
                .any(|j| f64::from(p.dq_rad_s[j]).abs() > self.trip_speed_rad_s[j]);
            if tripped && !matches!(self.mode, Mode::Estop) && !self.latched_trip {
                self.latched_trip = true;
                self.counters.safety_trips += 1;
                self.bump_epoch();
                self.plan.clear();
                self.set_mode(Mode::Safe);
            }
        }

        match (self.mode, fresh.is_some()) {
            (Mode::Estop, _) => {}
            (Mode::Safe, true)
                if !self.latched_trip
                    && !self.latched_recoveries
                    && self.allow_recovery(now_ns) =>
            {
                // Proprioception is back: resume from where the robot is.
                self.anchor_at(tick);
                self.bump_epoch();
                self.set_mode(Mode::Starting);
            }
            (Mode::Safe, _) => {}
            (Mode::Starting, true) if !self.anchored => self.anchor_at(tick),
            (Mode::Starting, false) if !self.anchored => {}
            (_, false) => {
                self.bump_epoch();
                self.plan.clear();
                self.set_mode(Mode::Safe);
            }
            _ => {}
        }

        if self.mode == Mode::Running
            && self
                .last_chunk_ns
                .is_some_and(|t| now_ns.saturating_sub(t) > self.chunk_deadline_ns)
        {
            self.counters.deadline_misses += 1;
            self.set_mode(Mode::Draining);
        }
        if matches!(self.mode, Mode::Running | Mode::Draining) && self.plan.row(tick).is_none() {
            self.set_mode(Mode::Hold);
        }
        if matches!(self.mode, Mode::Starting | Mode::Hold) && self.anchored {
            self.extend_plan_to(tick);
        }
        self.plan.drop_before(tick.saturating_sub(HISTORY_TICKS));
        self.emit(sub.min(self.substeps.saturating_sub(1)));
        &self.output
    }

    /// The command `sub` of `substeps()` steps after the current tick, sampled between the
    /// planned rows (a Catmull-Rom curve through them, exact at the ticks).
    /// `proprio` is the newest state, if any: a fresh one is where a command after damping or
    /// a gap starts from (the mode changes it causes wait for the next tick's [`Self::step`]).
    pub fn substep(&mut self, sub: u32, now_ns: u64, proprio: Option<ProprioInput>) -> &TickOutput {
        self.observe(now_ns, proprio);
        self.emit(sub.min(self.substeps.saturating_sub(1)));
        &self.output
    }

    /// Takes the measured state if it is fresh and valid (and notes a bridge hold begun during
    /// the current run of stiff commands); returns it then.
    fn observe<'p>(
        &mut self,
        now_ns: u64,
        proprio: Option<ProprioInput<'p>>,
    ) -> Option<ProprioInput<'p>> {
        self.now_ns = now_ns;
        let fresh = proprio.filter(|p| {
            p.all_valid
                && p.q_rad.len() >= self.dof
                && now_ns.saturating_sub(p.t_ns) <= self.proprio_timeout_ns
        });
        self.measured_fresh = fresh.is_some();
        if let Some(p) = fresh {
            for j in 0..self.dof {
                self.measured_rad[j] = f64::from(p.q_rad[j]);
            }
            // A hold that began after this run of stiff commands did: the robot was damped
            // (it may have sagged), so the commands start again from where it is.
            if p.hold_since_ns != 0
                && self
                    .stiff_since_ns
                    .is_some_and(|since| p.hold_since_ns > since)
                && !self.bridge_held
            {
                self.bridge_held = true;
                self.counters.bridge_holds += 1;
            }
        }
        fresh
    }

    /// The last command was not delivered (the send failed): the actuator still holds the one
    /// before, so that is the reference of the next.
    pub fn command_not_delivered(&mut self) {
        self.last_sent.copy_from_slice(&self.before_last_sent);
        self.last_sent_subtick = self.before_last_sent_subtick;
    }

    /// After a gap in the commands: the robot may be anywhere near where it was held, so
    /// start again from where it is. HOLD and STARTING hold there; RUNNING and DRAINING ramp
    /// from there onto the trajectory.
    fn re_anchor_after_gap(&mut self, tick: u64) {
        self.counters.gap_reanchors += 1;
        for j in 0..self.dof {
            self.anchor[j] =
                self.measured_rad[j].clamp(self.safety.min_rad()[j], self.safety.max_rad()[j]);
        }
        let following =
            matches!(self.mode, Mode::Running | Mode::Draining) && self.plan.row(tick).is_some();
        if following {
            self.ramp_start_tick = Some(tick);
        } else {
            let anchor = self.anchor.to_vec_fixed();
            self.plan.reset(tick, &anchor[..self.dof]);
            self.ramp_start_tick = None;
        }
    }

    fn emit(&mut self, sub: u32) {
        let dof = self.dof;
        let tick = self.tick;
        let frac = f64::from(sub) / f64::from(self.substeps);
        let subtick = tick * u64::from(self.substeps) + u64::from(sub);
        // Nothing holds the robot when the last command damped it, or when the bridge damped
        // it after the commands stopped: the next stiff command must start where it is.
        let actuator_damped = match self.last_sent_subtick {
            None => true,
            Some(last) => {
                self.bridge_held || subtick.saturating_sub(last) >= self.bridge_timeout_subticks
            }
        };
        // Where it is is unknown without a fresh state (a stale one between two ticks: the
        // mode follows at the next tick), so such a command damps too.
        let blind = actuator_damped && !self.measured_fresh;
        let damping = matches!(self.mode, Mode::Safe | Mode::Estop) || !self.anchored || blind;
        self.output.mode = self.mode;
        self.output.epoch = self.epoch;
        self.output.last_chunk_obs_tick = self.last_chunk_obs_tick;
        self.before_last_sent.copy_from_slice(&self.last_sent);
        self.before_last_sent_subtick = self.last_sent_subtick;
        if damping {
            for j in 0..dof {
                // Damping only: the target is where the robot is, in case a controller uses it.
                self.output.q_target_rad[j] = self.measured_rad[j];
                self.output.dq_ff_rad_s[j] = 0.0;
                self.output.kp_nm_per_rad[j] = 0.0;
                self.output.kd_nm_s_per_rad[j] = self.safe_kd_nm_s_per_rad;
            }
            // No spring holds the robot any more: the next stiff command starts from its pose.
            self.last_sent_subtick = None;
            self.stiff_since_ns = None;
            self.bridge_held = false;
            self.output.buffer_depth_ticks = 0;
            return;
        }

        // What the actuator holds now, the reference of this command's step.
        // A command recomputed for the same sub-tick follows the one sent for it.
        let consecutive = self
            .last_sent_subtick
            .is_some_and(|last| subtick <= last + 1);
        let gap = match self.last_sent_subtick {
            Some(_) => !consecutive || self.bridge_held,
            // The first command after damping: anchored at the measured pose (below).
            None => false,
        };
        if self.last_sent_subtick.is_none() && self.mode == Mode::Starting {
            // The robot may have moved since STARTING anchored (it was damped, and states
            // may have been stale in between): hold it where it is now.
            self.anchor_at(tick);
        }
        if gap {
            self.re_anchor_after_gap(tick);
        }
        for j in 0..dof {
            self.reference_rad[j] = if actuator_damped {
                self.measured_rad[j].clamp(self.safety.min_rad()[j], self.safety.max_rad()[j])
            } else {
                self.last_sent[j]
            };
        }
        if gap || self.last_sent_subtick.is_none() {
            self.stiff_since_ns = Some(self.now_ns);
            self.bridge_held = false;
        }

        let ramp = self.ramp_start_tick.map(|start| {
            let x = ((tick as f64 + frac - start as f64) / self.ramp_ticks).clamp(0.0, 1.0);
            x * x * (3.0 - 2.0 * x)
        });
        if ramp == Some(1.0) {
            self.ramp_start_tick = None;
        }
        let command_period_ticks = 1.0 / f64::from(self.substeps);
        for j in 0..dof {
            let row = |t: u64| self.plan.row(t).map(|r| r[j]);
            let p1 = row(tick).unwrap_or(self.reference_rad[j]);
            let mut target = if sub == 0 {
                p1
            } else {
                let p0 = tick.checked_sub(1).and_then(row).unwrap_or(p1);
                let p2 = row(tick + 1).unwrap_or(p1);
                let p3 = row(tick + 2).unwrap_or(p2);
                catmull_rom(p0, p1, p2, p3, frac)
            };
            if let Some(w) = ramp {
                target = self.anchor[j] + w * (target - self.anchor[j]);
            }
            // Last line of defence: whatever the plan says, a command stays inside the limits
            // and steps at most one command period of the velocity limit from what the
            // actuator holds — however long ago that was sent.
            target = self.safety.clamp_position(j, target);
            target = self
                .safety
                .clamp_step(j, self.reference_rad[j], target, command_period_ticks);
            let moving = matches!(self.mode, Mode::Running | Mode::Draining | Mode::Hold);
            self.output.dq_ff_rad_s[j] = if moving && consecutive && !gap {
                (target - self.reference_rad[j]) / (command_period_ticks * self.dt_s)
            } else {
                0.0
            };
            self.output.q_target_rad[j] = target;
            self.output.kp_nm_per_rad[j] = self.kp_nm_per_rad[j];
            self.output.kd_nm_s_per_rad[j] = self.kd_nm_s_per_rad[j];
            self.last_sent[j] = target;
        }
        self.last_sent_subtick = Some(subtick);
        self.output.mode = self.mode;
        self.output.buffer_depth_ticks = if matches!(self.mode, Mode::Running | Mode::Draining) {
            self.plan.end_tick().saturating_sub(tick) as usize
        } else {
            0
        };
    }
}

/// Catmull-Rom interpolation between `p1` (f = 0) and `p2` (f = 1).
fn catmull_rom(p0: f64, p1: f64, p2: f64, p3: f64, f: f64) -> f64 {
    let f2 = f * f;
    let f3 = f2 * f;
    0.5 * (2.0 * p1
        + (p2 - p0) * f
        + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * f2
        + (3.0 * p1 - p0 - 3.0 * p2 + p3) * f3)
}

/// A row copied into a fixed array (no allocation).
trait ToFixed {
    fn to_vec_fixed(&self) -> [f64; MAX_DOF];
}

impl ToFixed for [f64] {
    fn to_vec_fixed(&self) -> [f64; MAX_DOF] {
        let mut out = [0.0; MAX_DOF];
        out[..self.len()].copy_from_slice(self);
        out
    }
}

#[cfg(test)]
mod tests;
