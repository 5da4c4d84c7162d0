//! The executor's command invariant, on a simulated clock (issue: a stall let the first
//! command after it jump 3x the velocity limit).
//!
//! Between any two consecutive commands the actuator receives, each joint's target moves at
//! most its velocity limit times one command period and stays inside its position limits
//! minus the margin — whatever the wall time between them. After a damping hold (the
//! executor's own, or the bridge's when the executor fell silent) the actuator holds the
//! measured pose, so the first stiff command after it starts there.
//!
//! The property test drives the real core through random stalls, late, stale, invalid and
//! missing chunks, stale, invalid and missing states, failed sends, operator requests and
//! upsampling, against a model of the CAN bridge and the robot (the bridge's real
//! [`CommandGuard`] included: it must never have to clamp).

use eatr_drivers::can::{CommandGuard, GuardLimits};
use eatr_executor::core::{ExecutorCore, ProprioInput, TickOutput};
use eatr_rt_config::Config;
use eatr_shm_schema::{ActionChunk, Mode, ZeroValid};
use proptest::prelude::*;

const TICK_NS: u64 = 100_000_000;

/// The bridge and the robot as the executor's commands meet them.
struct World {
    /// True joint positions, rad.
    q_rad: Vec<f64>,
    /// The stiff target each actuator holds; `None` while damped.
    held_target: Option<Vec<f64>>,
    /// When the bridge last received a command (`None`: never).
    last_command_ns: Option<u64>,
    /// When the bridge began its damping hold (0 = following the executor).
    hold_since_ns: u64,
    command_timeout_ns: u64,
    /// Joint limits minus the margin, and the step allowed per command.
    min_rad: Vec<f64>,
    max_rad: Vec<f64>,
    max_step_rad: Vec<f64>,
    guard: CommandGuard,
    commands_checked: u64,
    first_after_damping_checked: u64,
}

impl World {
    fn new(config: &Config) -> Self {
        let joints = &config.robot.joints;
        let exec = &config.executor;
        let margin = exec.limit_margin_rad;
        Self {
            q_rad: joints.iter().map(|j| j.home_rad).collect(),
            held_target: None,
            last_command_ns: None,
            hold_since_ns: 1,
            command_timeout_ns: (config.proprio.command_timeout_ms * 1e6) as u64,
            min_rad: joints
                .iter()
                .map(|j| j.limits.pos_min_rad + margin)
                .collect(),
            max_rad: joints
                .iter()
                .map(|j| j.limits.pos_max_rad - margin)
                .collect(),
            max_step_rad: joints
                .iter()
                .map(|j| j.limits.vel_rad_s / exec.command_rate_hz)
                .collect(),
            guard: CommandGuard::new(GuardLimits::from_config(config)),
            commands_checked: 0,
            first_after_damping_checked: 0,
        }
    }

    /// The bridge's view at `now_ns`: silent past its timeout, it damps every joint.
    fn bridge_at(&mut self, now_ns: u64) {
        let silent = self
            .last_command_ns
            .is_none_or(|t| now_ns.saturating_sub(t) > self.command_timeout_ns);
        if silent && self.hold_since_ns == 0 {
            self.hold_since_ns = self.last_command_ns.unwrap_or(0) + self.command_timeout_ns + 1;
            self.held_target = None;
            for j in 0..self.q_rad.len() {
                self.guard.held(j);
            }
        }
    }

    /// One command period of physics: a stiff joint tracks its target with a lag (and a
    /// gravity offset), a damped one sags.
    fn advance(&mut self, period_s: f64, sag_rad_s: f64) {
        for j in 0..self.q_rad.len() {
            let q = &mut self.q_rad[j];
            match &self.held_target {
                Some(target) => *q += 0.6 * (target[j] - *q) - 0.002,
                None => *q -= sag_rad_s * period_s,
            }
            *q = q.clamp(self.min_rad[j] - 0.2, self.max_rad[j] + 0.2);
        }
    }

    /// The bridge receives `out`, sent at `now_ns`; `measured` is what the executor was given
    /// for this command. Checks the invariant.
    fn receive(&mut self, out: &TickOutput, now_ns: u64, measured: &[f64], what: &str) {
        self.last_command_ns = Some(now_ns);
        self.hold_since_ns = 0;
        let stiff = out.kp_nm_per_rad.iter().any(|&kp| kp > 0.0);
        if !stiff {
            self.held_target = None;
            for j in 0..self.q_rad.len() {
                self.guard.limit(j, out.q_target_rad[j], 0.0, self.q_rad[j]);
            }
            return;
        }
        self.commands_checked += 1;
        if self.held_target.is_none() {
            self.first_after_damping_checked += 1;
        }
        for j in 0..self.q_rad.len() {
            let target = out.q_target_rad[j];
            assert!(
                target >= self.min_rad[j] - 1e-9 && target <= self.max_rad[j] + 1e-9,
                "{what}: joint {j} target {target} outside [{}, {}]",
                self.min_rad[j],
                self.max_rad[j]
            );
            let reference = match &self.held_target {
                Some(held) => held[j],
                None => measured[j].clamp(self.min_rad[j], self.max_rad[j]),
            };
            let step = (target - reference).abs();
            assert!(
                step <= self.max_step_rad[j] + 1e-9,
                "{what} (mode {:?}): joint {j} moved {step} rad from what the actuator held \
                 ({reference}, {}), allowed {}",
                out.mode,
                if self.held_target.is_some() {
                    "its last target"
                } else {
                    "the measured pose"
                },
                self.max_step_rad[j]
            );
            self.guard.limit(
                j,
                f64::from(target as f32),
                out.kp_nm_per_rad[j],
                measured[j],
            );
        }
        assert_eq!(
            self.guard.total_clamps(),
            0,
            "{what}: the bridge's guard clamped"
        );
        self.held_target = Some(out.q_target_rad.clone());
    }
}

#[derive(Debug, Clone)]
enum Event {
    /// Command this many periods in a row.
    Run(u8),
    /// The executor stalls for this many periods (SIGSTOP, a page-fault storm).
    Stall(u8),
    /// A chunk arrives at the next tick: its rows are the measured pose plus `offset_rad`
    /// (a stale or wild plan), observed `age_ticks` ago; `kind` spoils it.
    Chunk {
        offset_rad: f32,
        slope_rad: f32,
        age_ticks: u8,
        kind: u8,
    },
    /// The next states are stale (older than the timeout), invalid or missing for a while.
    BadState {
        kind: u8,
        periods: u8,
    },
    Estop,
    Resume,
    Reset,
    Instruction,
    /// The next command's send fails.
    SendFails,
}

fn event() -> impl Strategy<Value = Event> {
    prop_oneof![
        6 => (1u8..30).prop_map(Event::Run),
        3 => (1u8..45).prop_map(Event::Stall),
        4 => (-3.0f32..3.0, -0.3f32..0.3, 0u8..6, 0u8..10).prop_map(|(o, s, a, k)| Event::Chunk {
            offset_rad: o,
            slope_rad: s,
            age_ticks: a,
            kind: k,
        }),
        1 => (0u8..3, 1u8..8).prop_map(|(kind, periods)| Event::BadState { kind, periods }),
        1 => Just(Event::Estop),
        2 => Just(Event::Resume),
        1 => Just(Event::Reset),
        1 => Just(Event::Instruction),
        1 => Just(Event::SendFails),
    ]
}

struct Drive {
    config: Config,
    core: ExecutorCore,
    world: World,
    substeps: u64,
    period_ns: u64,
    /// The next command period (the executor's schedule: `cycle` of the timer).
    cycle: u64,
    last_stepped_tick: Option<u64>,
    pending_chunk: Option<Box<ActionChunk>>,
    bad_state: Option<(u8, u8)>,
    send_fails: bool,
    sag_rad_s: f64,
    q_f32: Vec<f32>,
    dq_f32: Vec<f32>,
}

impl Drive {
    fn new(command_rate_multiple: u32, accel: Option<f64>, sag_rad_s: f64) -> Self {
        let mut config = Config::load(None).unwrap();
        config.executor.command_rate_hz =
            config.executor.rate_hz * f64::from(command_rate_multiple);
        config.executor.accel_limit_rad_s2 = accel;
        let core = ExecutorCore::new(&eatr_executor::ExecutorParams::from_config(&config));
        let world = World::new(&config);
        let dof = config.robot.dof();
        Self {
            substeps: u64::from(core.substeps()),
            period_ns: TICK_NS / u64::from(core.substeps()),
            core,
            world,
            config,
            // The bridge has been holding since it started, before the executor's first tick.
            cycle: 10,
            last_stepped_tick: None,
            pending_chunk: None,
            bad_state: None,
            send_fails: false,
            sag_rad_s,
            q_f32: vec![0.0; dof],
            dq_f32: vec![0.0; dof],
        }
    }

    fn now_ns(&self) -> u64 {
        self.cycle * self.period_ns
    }

    /// The world moves on one period without a command from the executor.
    fn idle_period(&mut self) {
        self.world.bridge_at(self.now_ns());
        self.world
            .advance(self.period_ns as f64 * 1e-9, self.sag_rad_s);
        self.cycle += 1;
    }

    /// One cycle of the executor's loop, as the role runs it.
    fn command_period(&mut self) {
        let now = self.now_ns();
        self.world.bridge_at(now);
        let tick = self.cycle / self.substeps;
        let sub = (self.cycle % self.substeps) as u32;
        for (dst, &src) in self.q_f32.iter_mut().zip(&self.world.q_rad) {
            *dst = src as f32;
        }
        let measured: Vec<f64> = self.q_f32.iter().map(|&v| f64::from(v)).collect();
        let (t_ns, all_valid, present) = match self.bad_state {
            Some((0, _)) => (now.saturating_sub(200_000_000), true, true),
            Some((1, _)) => (now, false, true),
            Some(_) => (0, false, false),
            None => (now.saturating_sub(3_000_000), true, true),
        };
        if let Some((kind, left)) = self.bad_state {
            self.bad_state = (left > 1).then_some((kind, left - 1));
        }
        let input = present.then_some(ProprioInput {
            t_ns,
            all_valid,
            q_rad: &self.q_f32,
            dq_rad_s: &self.dq_f32,
            hold_since_ns: self.world.hold_since_ns,
        });
        if self.last_stepped_tick != Some(tick) {
            if let Some(mut chunk) = self.pending_chunk.take() {
                chunk.obs_tick = tick.saturating_sub(chunk.obs_tick);
                let _ = self.core.on_chunk(tick, now, &chunk);
            }
            self.last_stepped_tick = Some(tick);
            self.core.step_at(tick, sub, now, input);
        } else {
            self.core.substep(sub, now, input);
        }
        let out = self.core.output().clone();
        if self.send_fails {
            self.send_fails = false;
            self.core.command_not_delivered();
        } else {
            let what = format!("tick {tick} sub {sub}");
            self.world.receive(&out, now, &measured, &what);
        }
        self.world
            .advance(self.period_ns as f64 * 1e-9, self.sag_rad_s);
        self.cycle += 1;
    }

    fn apply(&mut self, event: &Event) {
        match *event {
            Event::Run(n) => (0..n).for_each(|_| self.command_period()),
            Event::Stall(n) => (0..n).for_each(|_| self.idle_period()),
            Event::Chunk {
                offset_rad,
                slope_rad,
                age_ticks,
                kind,
            } => {
                let dof = self.config.robot.dof();
                let mut chunk = ActionChunk::zeroed_box();
                chunk.horizon = 30;
                chunk.dof = dof as u32;
                chunk.epoch = self.core.epoch();
                // Relative here; made absolute at the tick it arrives.
                chunk.obs_tick = u64::from(age_ticks);
                for k in 0..30 {
                    for j in 0..dof {
                        chunk.targets_rad[k][j] = self.world.q_rad[j] as f32
                            + offset_rad
                            + slope_rad * k as f32 * if j % 2 == 0 { 1.0 } else { -1.0 };
                    }
                }
                match kind {
                    0 => chunk.targets_rad[3][5] = f32::NAN,
                    1 => chunk.epoch = chunk.epoch.wrapping_sub(1),
                    2 => chunk.dof = 7,
                    3 => chunk.obs_tick = 40,
                    _ => {}
                }
                self.pending_chunk = Some(chunk);
            }
            Event::BadState { kind, periods } => self.bad_state = Some((kind, periods)),
            Event::Estop => self.core.estop(),
            Event::Resume => {
                let _ = self.core.resume();
            }
            Event::Reset => {
                let _ = self.core.reset();
            }
            Event::Instruction => self.core.bump_epoch(),
            Event::SendFails => self.send_fails = true,
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1000, ..ProptestConfig::default() })]

    #[test]
    fn every_command_keeps_the_limits_against_what_the_actuator_holds(
        events in proptest::collection::vec(event(), 1..60),
        command_rate_multiple in prop_oneof![Just(1u32), Just(2), Just(5)],
        accel in proptest::option::of(5.0f64..60.0),
        sag_rad_s in 0.0f64..4.0,
    ) {
        let mut drive = Drive::new(command_rate_multiple, accel, sag_rad_s);
        // Start-up: states first, then a chunk, as the system starts.
        drive.apply(&Event::Run(3));
        for event in &events {
            drive.apply(event);
        }
        drive.apply(&Event::Run(5));
    }
}

/// Found by the property test: after an e-stop and a resume, the first stiff commands came
/// between two ticks while the states were stale. The robot had sagged on in damping, but
/// the executor stepped from the pose of its last fresh state: 0.12 rad from where the robot
/// was, 1.5x the step allowed. Nothing stiff is sent until a fresh state says where it is.
#[test]
fn a_stale_state_between_ticks_after_damping_gives_no_stiff_command() {
    let mut drive = Drive::new(5, None, 3.12);
    drive.apply(&Event::Run(3));
    for event in [
        Event::Run(20),
        Event::Estop,
        Event::Run(13),
        Event::Run(5),
        Event::Resume,
        Event::SendFails,
        Event::BadState {
            kind: 0,
            periods: 2,
        },
        Event::Run(1),
        Event::Run(5),
    ] {
        drive.apply(&event);
    }
    assert!(drive.world.first_after_damping_checked >= 1);
}

/// The reported case: RUNNING, the executor stopped for 3 s while the bridge damped and the
/// arms sagged 2.4 rad; its first command after was 30 ticks of velocity limit away.
#[test]
fn after_a_three_second_stall_the_first_command_is_the_measured_pose() {
    let mut drive = Drive::new(1, None, 0.8);
    drive.apply(&Event::Run(3));
    drive.apply(&Event::Chunk {
        offset_rad: 0.0,
        slope_rad: 0.0,
        age_ticks: 0,
        kind: 9,
    });
    drive.apply(&Event::Run(25));
    assert!(matches!(drive.core.mode(), Mode::Running | Mode::Draining));
    drive.apply(&Event::Stall(30));
    assert!(drive.world.held_target.is_none(), "the bridge damped");
    let reanchors = drive.core.counters().gap_reanchors;
    let checked = drive.world.first_after_damping_checked;
    drive.apply(&Event::Run(1));
    assert_eq!(drive.world.first_after_damping_checked, checked + 1);
    assert_eq!(drive.core.counters().gap_reanchors, reanchors + 1);
    assert_eq!(
        drive.core.mode(),
        Mode::Hold,
        "the buffer ran out during the stall"
    );
    // HOLD holds where the robot is, not where the old trajectory ended.
    let out = drive.core.output().clone();
    for j in 0..drive.world.q_rad.len() {
        let expected =
            (drive.q_f32[j] as f64).clamp(drive.world.min_rad[j], drive.world.max_rad[j]);
        assert!(
            (out.q_target_rad[j] - expected).abs() < 1e-12,
            "joint {j}: {} vs measured {expected}",
            out.q_target_rad[j]
        );
    }
    drive.apply(&Event::Run(20));
}

/// A stall shorter than the bridge's timeout: the robot stayed stiff at the last target, so
/// the command after steps from it — toward the measured pose, never 2 periods' worth.
#[test]
fn after_a_short_stall_the_command_steps_from_the_held_target_and_ramps_back() {
    let mut drive = Drive::new(1, None, 0.0);
    drive.apply(&Event::Run(3));
    drive.apply(&Event::Chunk {
        offset_rad: 0.0,
        slope_rad: 0.1,
        age_ticks: 0,
        kind: 9,
    });
    drive.apply(&Event::Run(6));
    assert!(matches!(drive.core.mode(), Mode::Running | Mode::Draining));
    drive.apply(&Event::Stall(2));
    assert!(
        drive.world.held_target.is_some(),
        "the bridge kept the target"
    );
    let reanchors = drive.core.counters().gap_reanchors;
    drive.apply(&Event::Run(25));
    assert_eq!(drive.core.counters().gap_reanchors, reanchors + 1);
    assert_eq!(drive.core.counters().bridge_holds, 0);
}

/// The bridge reports a hold the executor did not cause (its commands were lost): the next
/// command starts from the measured pose.
#[test]
fn a_hold_reported_by_the_bridge_re_anchors() {
    let mut drive = Drive::new(1, None, 1.5);
    drive.apply(&Event::Run(3));
    drive.apply(&Event::Chunk {
        offset_rad: 0.0,
        slope_rad: 0.0,
        age_ticks: 0,
        kind: 9,
    });
    drive.apply(&Event::Run(5));
    // The bridge damps while the executor believes it commands.
    drive.world.hold_since_ns = drive.now_ns();
    drive.world.held_target = None;
    for j in 0..drive.world.q_rad.len() {
        drive.world.guard.held(j);
    }
    drive.world.advance(0.3, 1.5);
    drive.apply(&Event::Run(2));
    assert_eq!(drive.core.counters().bridge_holds, 1);
    assert!(drive.core.counters().gap_reanchors >= 1);
}

/// Every operator request and mode change in a row, with the sag that makes a stale target
/// dangerous: no transition jumps.
#[test]
fn mode_transitions_never_jump() {
    let mut drive = Drive::new(2, Some(20.0), 2.0);
    let chunk = |offset_rad| Event::Chunk {
        offset_rad,
        slope_rad: 0.05,
        age_ticks: 1,
        kind: 9,
    };
    let script = [
        Event::Run(3),
        chunk(0.5),
        Event::Run(30),
        Event::Instruction,
        chunk(-0.5),
        Event::Run(10),
        Event::Reset,
        Event::Run(10),
        chunk(1.0),
        Event::Run(10),
        Event::Estop,
        Event::Run(10),
        Event::Resume,
        Event::Run(3),
        chunk(0.0),
        Event::Run(100),
        Event::BadState {
            kind: 0,
            periods: 4,
        },
        Event::Run(10),
        chunk(2.0),
        Event::Run(10),
        Event::Stall(8),
        Event::Run(10),
    ];
    for event in &script {
        drive.apply(event);
    }
    assert!(drive.world.commands_checked > 150);
    assert!(drive.world.first_after_damping_checked >= 3);
}
