use super::*;
use eatr_rt_config::Config;
use eatr_shm_schema::ZeroValid;

const TICK_NS: u64 = 100_000_000;

struct Rig {
    config: Config,
    core: ExecutorCore,
    q: Vec<f32>,
    dq: Vec<f32>,
}

impl Rig {
    fn new() -> Self {
        Self::with(|_| {})
    }

    fn with(edit: impl FnOnce(&mut Config)) -> Self {
        let mut config = Config::load(None).unwrap();
        edit(&mut config);
        let core = ExecutorCore::new(&ExecutorParams::from_config(&config));
        let q = config
            .robot
            .joints
            .iter()
            .map(|j| j.home_rad as f32)
            .collect();
        Rig {
            config,
            core,
            q,
            dq: vec![0.0; 33],
        }
    }

    /// Steps `tick` with proprioception measured at `measured_tick`.
    fn step_with(&mut self, tick: u64, measured_tick: u64) -> TickOutput {
        let p = ProprioInput {
            t_ns: measured_tick * TICK_NS,
            all_valid: true,
            q_rad: &self.q,
            dq_rad_s: &self.dq,
            hold_since_ns: 0,
        };
        self.core.step(tick, tick * TICK_NS, Some(p)).clone()
    }

    fn step(&mut self, tick: u64) -> TickOutput {
        self.step_with(tick, tick)
    }

    fn chunk(&self, obs_tick: u64, value: impl Fn(u64, usize) -> f32) -> Box<ActionChunk> {
        let mut c = ActionChunk::zeroed_box();
        c.obs_tick = obs_tick;
        c.epoch = self.core.epoch();
        c.horizon = 30;
        c.dof = 33;
        for k in 0..30 {
            for j in 0..33 {
                c.targets_rad[k][j] = value(obs_tick + k as u64, j);
            }
        }
        c
    }

    fn offer(&mut self, now_tick: u64, chunk: &ActionChunk) -> Result<Transition, ChunkRejected> {
        self.core.on_chunk(now_tick, now_tick * TICK_NS, chunk)
    }
}

#[test]
fn starting_holds_the_measured_pose_then_follows_the_chunk_by_tick() {
    let mut rig = Rig::with(|c| c.executor.startup_ramp_s = 0.1);
    let out = rig.step(10);
    assert_eq!(out.mode, Mode::Starting);
    assert_eq!(out.q_target_rad[0], f64::from(rig.q[0]));
    assert!(out.kp_nm_per_rad[0] > 0.0, "holding, not damping");
    // A chunk observed at tick 8 arrives at tick 11: rows for ticks 8..=11 are dropped
    // (3 elapsed + 1 committed) — never more.
    let q = rig.q.clone();
    let c = rig.chunk(8, |_, j| q[j]);
    let transition = rig.offer(11, &c).unwrap();
    assert_eq!(transition.blend_start_tick, 12);
    assert_eq!(transition.blend_end_tick, 20);
    assert_eq!(rig.core.counters().rows_skipped, 4);
    assert_eq!(rig.step(11).mode, Mode::Running);
    // The chunk equals the held pose: the window is that pose (to rounding), the suffix
    // from tick 20 on is the chunk exactly.
    for tick in 12..37 {
        let target = rig.step(tick).q_target_rad[0];
        if tick < 20 {
            assert!((target - f64::from(q[0])).abs() < 1e-12, "tick {tick}");
        } else {
            assert_eq!(target, f64::from(q[0]), "tick {tick}");
        }
    }
}

#[test]
fn cold_start_never_skips_more_rows_than_ticks_have_passed() {
    let mut rig = Rig::new();
    rig.step(0);
    // The very first chunk, observed at tick 0, arrives at tick 0.
    let c = rig.chunk(0, |tick, j| 0.2 + 0.001 * (tick as f32) + j as f32 * 0.0);
    rig.offer(0, &c).unwrap();
    assert_eq!(
        rig.core.counters().rows_skipped,
        1,
        "only the committed tick 0"
    );
    // Row k of the chunk lands at tick k from the window end on.
    let j = rig.config.robot.joint("left_shoulder_pitch").unwrap().0;
    assert_eq!(rig.core.planned(9).unwrap()[j], f64::from(0.2f32 + 0.009));
}

#[test]
fn stale_epochs_bad_and_late_chunks_are_counted_and_dropped() {
    let mut rig = Rig::new();
    rig.step(0);
    let q = rig.q.clone();
    let mut c = rig.chunk(0, |_, j| q[j]);
    c.epoch += 1;
    assert!(matches!(
        rig.offer(0, &c),
        Err(ChunkRejected::StaleEpoch { .. })
    ));
    let mut c = rig.chunk(0, |_, j| q[j]);
    c.targets_rad[3][5] = f32::NAN;
    assert_eq!(
        rig.offer(0, &c),
        Err(ChunkRejected::NotFinite { row: 3, joint: 5 })
    );
    let c = rig.chunk(0, |_, j| q[j]);
    assert!(matches!(
        rig.offer(25, &c),
        Err(ChunkRejected::Stitch(StitchReject::TooLate { .. }))
    ));
    let counters = rig.core.counters();
    assert_eq!(
        (
            counters.chunks_stale_epoch,
            counters.chunks_invalid,
            counters.chunks_too_late
        ),
        (1, 1, 1)
    );
    assert_eq!(rig.core.mode(), Mode::Starting);
}

#[test]
fn min_ticks_between_transitions_is_enforced() {
    let mut rig = Rig::with(|c| c.executor.min_ticks_between_transitions = 3);
    rig.step(0);
    let q = rig.q.clone();
    rig.offer(0, &rig.chunk(0, |_, j| q[j])).unwrap();
    rig.step(0);
    rig.step(1);
    assert!(matches!(
        rig.offer(2, &rig.chunk(1, |_, j| q[j])),
        Err(ChunkRejected::TooSoon { last: 0, next: 3 })
    ));
    rig.step(2);
    assert!(rig.offer(3, &rig.chunk(2, |_, j| q[j])).is_ok());
    assert_eq!(rig.core.counters().chunks_too_soon, 1);
}

#[test]
fn deadline_drains_then_holds_with_velocity_ramped_to_zero_then_resumes() {
    let mut rig = Rig::with(|c| c.executor.startup_ramp_s = 0.1);
    let j = rig.config.robot.joint("left_elbow").unwrap().0;
    let q = rig.q.clone();
    rig.step(0);
    // A chunk moving the elbow at 0.02 rad per tick.
    rig.offer(
        0,
        &rig.chunk(0, move |tick, k| {
            if k == j {
                q[k] + 0.02 * tick as f32
            } else {
                q[k]
            }
        }),
    )
    .unwrap();
    assert_eq!(rig.step(0).mode, Mode::Running);
    let mut tick = 1;
    while rig.step(tick).mode == Mode::Running {
        tick += 1;
    }
    // The chunk came at 0 ms; tick 4 (400 ms) is the first past the 350 ms deadline.
    assert_eq!((tick, rig.core.mode()), (4, Mode::Draining));
    assert_eq!(rig.core.counters().deadline_misses, 1);
    while rig.step(tick).mode == Mode::Draining {
        tick += 1;
    }
    assert_eq!((tick, rig.core.mode()), (30, Mode::Hold));
    // In HOLD the elbow keeps going, slower each tick, and comes to rest.
    let mut previous = rig.core.planned(tick - 1).unwrap()[j];
    let mut last_step = f64::INFINITY;
    for t in tick..tick + 20 {
        let out = rig.step(t);
        let step = out.q_target_rad[j] - previous;
        assert!(
            step >= 0.0 && step <= last_step + 1e-12,
            "tick {t}: step {step} after {last_step}"
        );
        last_step = step;
        previous = out.q_target_rad[j];
    }
    assert!(last_step.abs() < 1e-12, "at rest: {last_step}");
    tick += 20;
    // A new chunk resumes RUNNING from the held pose, continuously.
    let held = previous;
    let q = rig.q.clone();
    let c = rig.chunk(tick, move |_, k| if k == j { held as f32 } else { q[k] });
    rig.offer(tick, &c).unwrap();
    assert_eq!(rig.core.mode(), Mode::Running);
    let out = rig.step(tick);
    assert!((out.q_target_rad[j] - held).abs() < 1e-6);
}

#[test]
fn stale_proprio_damps_and_recovery_re_anchors_in_a_new_epoch() {
    let mut rig = Rig::new();
    rig.step(0);
    let q = rig.q.clone();
    rig.offer(0, &rig.chunk(0, |_, j| q[j] + 0.05)).unwrap();
    rig.step(0);
    rig.step(1);
    let epoch = rig.core.epoch();
    let out = rig.step_with(2, 1); // measured at tick 1: 100 ms old
    assert_eq!(out.mode, Mode::Safe);
    assert!(out.kp_nm_per_rad.iter().all(|&kp| kp == 0.0));
    assert!(out
        .kd_nm_s_per_rad
        .iter()
        .all(|&kd| kd == rig.config.executor.safe_damping_nm_s_per_rad));
    // Chunks are not taken while SAFE.
    assert!(matches!(
        rig.offer(2, &rig.chunk(2, |_, j| q[j])),
        Err(ChunkRejected::NotAccepting(Mode::Safe))
    ));
    rig.q.iter_mut().for_each(|v| *v += 0.01);
    let out = rig.step(3);
    assert_eq!(out.mode, Mode::Starting);
    assert_eq!(out.q_target_rad[0], f64::from(rig.q[0]));
    assert!(rig.core.epoch() > epoch, "a resume starts a new epoch");
}

#[test]
fn a_safety_trip_latches_until_resume() {
    let mut rig = Rig::new();
    rig.step(0);
    rig.dq[7] = 100.0;
    assert_eq!(rig.step(1).mode, Mode::Safe);
    rig.dq[7] = 0.0;
    assert_eq!(rig.step(2).mode, Mode::Safe, "a trip does not clear itself");
    assert_eq!(rig.core.counters().safety_trips, 1);
    rig.core.resume().unwrap();
    assert_eq!(rig.step(3).mode, Mode::Starting);
}

#[test]
fn safe_left_too_often_latches_until_an_operator_reset() {
    // 3 recoveries within 10 s allowed (ticks of 100 ms).
    let mut rig = Rig::with(|c| {
        c.executor.max_safe_recoveries = 3;
        c.executor.safe_recovery_window_s = 10.0;
    });
    rig.step(0);
    // A motor that drops out and comes back every 2 ticks: the mode once it is back.
    fn flap(rig: &mut Rig, tick: &mut u64) -> Mode {
        assert_eq!(
            rig.step_with(*tick, *tick - 1).mode,
            Mode::Safe,
            "stale: SAFE"
        );
        let back = rig.step(*tick + 1).mode;
        *tick += 2;
        back
    }
    let mut tick = 1;
    for _ in 0..3 {
        assert_eq!(
            flap(&mut rig, &mut tick),
            Mode::Starting,
            "recovers within the budget"
        );
        assert_eq!(rig.core.latch(), None);
    }
    assert_eq!(
        flap(&mut rig, &mut tick),
        Mode::Safe,
        "the fourth recovery latches"
    );
    let latch = rig.core.latch().expect("latched");
    assert_eq!(
        latch,
        SafeLatch::Recoveries {
            recoveries: 3,
            window_s: 10.0
        }
    );
    assert!(latch.to_string().contains("eatrctl reset"), "{latch}");
    assert_eq!(rig.core.counters().safe_latches, 1);
    // Fresh state for a long time: still SAFE, until the operator resets.
    for t in tick..tick + 200 {
        assert_eq!(rig.step(t).mode, Mode::Safe);
    }
    tick += 200;
    rig.core.reset().unwrap();
    assert_eq!(rig.core.latch(), None);
    assert_eq!(rig.step(tick).mode, Mode::Starting);
    // The budget starts again after a reset.
    tick += 1;
    for _ in 0..3 {
        assert_eq!(flap(&mut rig, &mut tick), Mode::Starting);
    }
}

#[test]
fn recoveries_spread_beyond_the_window_never_latch() {
    let mut rig = Rig::with(|c| {
        c.executor.max_safe_recoveries = 2;
        c.executor.safe_recovery_window_s = 1.0;
    });
    rig.step(0);
    // One dropout every 1.5 s (15 ticks): never two within a second.
    for n in 0..10u64 {
        let tick = 1 + n * 15;
        assert_eq!(rig.step_with(tick, tick - 1).mode, Mode::Safe);
        assert_eq!(rig.step(tick + 1).mode, Mode::Starting, "dropout {n}");
    }
    assert_eq!(rig.core.counters().safe_latches, 0);
}

#[test]
fn estop_damps_and_resume_re_anchors() {
    let mut rig = Rig::new();
    rig.step(0);
    let q = rig.q.clone();
    rig.offer(0, &rig.chunk(0, |_, j| q[j])).unwrap();
    rig.step(0);
    let epoch = rig.core.epoch();
    rig.core.estop();
    let out = rig.step(1);
    assert_eq!(out.mode, Mode::Estop);
    assert!(out.kp_nm_per_rad.iter().all(|&kp| kp == 0.0));
    assert_eq!(rig.core.resume(), Ok(()));
    assert!(rig.core.epoch() >= epoch + 2);
    let out = rig.step(2);
    assert_eq!(out.mode, Mode::Starting);
    assert_eq!(
        rig.core.resume(),
        Err(ResumeRefused::NotStopped(Mode::Starting))
    );
}

#[test]
fn commands_never_leave_the_limits_or_step_faster_than_the_velocity_limit() {
    let mut rig = Rig::new();
    rig.step(0);
    rig.offer(
        0,
        &rig.chunk(0, |tick, _| if tick % 2 == 0 { 50.0 } else { -50.0 }),
    )
    .unwrap();
    let mut previous: Vec<f64> = rig.q.iter().map(|&v| f64::from(v)).collect();
    for tick in 0..40 {
        let out = rig.step(tick);
        for (j, joint) in rig.config.robot.joints.iter().enumerate() {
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
    assert!(rig.core.clamps().total(crate::safety::ClampKind::Velocity) > 0);
    assert!(rig.core.clamps().total(crate::safety::ClampKind::Position) > 0);
}

#[test]
fn upsampled_commands_pass_through_the_ticks_and_lie_between_them() {
    let mut rig = Rig::with(|c| {
        c.executor.command_rate_hz = 50.0;
        c.executor.startup_ramp_s = 0.1;
    });
    assert_eq!(rig.core.substeps(), 5);
    let j = 0;
    let q = rig.q.clone();
    rig.step(0);
    rig.offer(
        0,
        &rig.chunk(0, move |tick, k| {
            q[k] + if k == j { 0.01 * tick as f32 } else { 0.0 }
        }),
    )
    .unwrap();
    for tick in 0..5 {
        rig.step(tick);
        for sub in 1..5 {
            rig.core.substep(sub, tick * TICK_NS, None);
        }
    }
    for tick in 5..20 {
        let at_tick = rig.step(tick).q_target_rad[j];
        assert_eq!(at_tick, rig.core.planned(tick).unwrap()[j]);
        let next = rig.core.planned(tick + 1).unwrap()[j];
        let mut previous = at_tick;
        for sub in 1..5 {
            let v = rig.core.substep(sub, tick * TICK_NS, None).q_target_rad[j];
            assert!(
                v >= previous - 1e-12 && v <= next + 1e-12,
                "tick {tick} sub {sub}: {v}"
            );
            previous = v;
        }
    }
}

#[test]
fn the_startup_ramp_blends_from_the_measured_pose() {
    let mut rig = Rig::new(); // 2 s ramp = 20 ticks
    let j = 0;
    let start = f64::from(rig.q[j]);
    rig.step(0);
    let target = start as f32 + 0.2;
    rig.offer(0, &rig.chunk(0, move |_, _| target)).unwrap();
    let mut previous = start;
    for tick in 0..25 {
        let out = rig.step(tick);
        assert!(
            out.q_target_rad[j] >= previous - 1e-12,
            "monotonic towards the chunk"
        );
        previous = out.q_target_rad[j];
    }
    assert!((previous - f64::from(target)).abs() < 1e-6, "{previous}");
}
