//! The robot loop survives losing the policy: with every role running over real shared
//! memory, the policy process is stopped, the executor drains its buffer and holds, and when
//! the policy returns it runs again — and no command ever steps faster than the joint's
//! velocity limit or leaves its position limits.
//!
//! `EATR_DRAIN_RUN_S` stretches each phase (default 6 s) for a longer soak.

use eatr_shm_schema::ipc::Ipc;
use eatr_shm_schema::services::{ExecutorStateTopic, JointCommandTopic};
use eatr_shm_schema::Mode;
use eatr_tests::TestSystem;
use std::process::Child;
use std::time::{Duration, Instant};

struct Watch {
    limits: Vec<(f64, f64, f64)>,
    dt_s: f64,
    previous: Option<(u64, Vec<f32>)>,
    modes: Vec<Mode>,
    commands: u64,
    worst_step_ratio: f64,
    violations: Vec<String>,
}

impl Watch {
    fn command(&mut self, tick: u64, mode: Mode, q: &[f32], kp: &[f32]) {
        self.commands += 1;
        if self.modes.last() != Some(&mode) {
            self.modes.push(mode);
        }
        if kp.iter().all(|&k| k == 0.0) {
            // Damping: no position target is tracked.
            self.previous = None;
            return;
        }
        for (j, &(lo, hi, _)) in self.limits.iter().enumerate() {
            let v = f64::from(q[j]);
            if v < lo - 1e-6 || v > hi + 1e-6 {
                self.violations.push(format!(
                    "tick {tick}: joint {j} at {v} outside [{lo}, {hi}]"
                ));
            }
        }
        if let Some((previous_tick, previous)) = &self.previous {
            let ticks = tick.saturating_sub(*previous_tick).max(1) as f64;
            for (j, &(_, _, vel)) in self.limits.iter().enumerate() {
                let step = (f64::from(q[j]) - f64::from(previous[j])).abs();
                let max = vel * self.dt_s * ticks;
                self.worst_step_ratio = self.worst_step_ratio.max(step / max);
                if step > max * (1.0 + 1e-5) + 1e-6 {
                    self.violations
                        .push(format!("tick {tick}: joint {j} stepped {step} > {max}"));
                }
            }
        }
        self.previous = Some((tick, q.to_vec()));
    }
}

#[test]
fn policy_loss_drains_holds_and_resumes_without_a_jump() {
    let phase = Duration::from_secs_f64(
        std::env::var("EATR_DRAIN_RUN_S")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(6.0),
    );
    let mut sys = TestSystem::new("drain", |t| t);
    let config = eatr_rt_config::Config::load(Some(&sys.config_path)).unwrap();
    let margin = config.executor.limit_margin_rad;
    let mut watch = Watch {
        limits: config
            .robot
            .joints
            .iter()
            .map(|j| {
                (
                    j.limits.pos_min_rad + margin,
                    j.limits.pos_max_rad - margin,
                    j.limits.vel_rad_s,
                )
            })
            .collect(),
        dt_s: 1.0 / config.executor.rate_hz,
        previous: None,
        modes: Vec::new(),
        commands: 0,
        worst_step_ratio: 0.0,
        violations: Vec::new(),
    };
    let ipc = Ipc::with_node_name(
        &sys.options,
        &format!("{}.test", sys.options.service_prefix),
    )
    .unwrap();
    let mut commands = ipc.subscriber::<JointCommandTopic>().unwrap();
    let mut states = ipc.subscriber::<ExecutorStateTopic>().unwrap();

    for role in ["simrobot", "proprio", "capture", "executor"] {
        sys.spawn_eatrd(&[role, "--sim"]);
    }
    let mut policy: Child = sys.take_child_of(&["policy", "--sim"]);

    let mut pump =
        |watch: &mut Watch, until: &dyn Fn(Mode) -> bool, timeout: Duration| -> Option<Mode> {
            let deadline = Instant::now() + timeout;
            let mut mode = None;
            loop {
                commands
                    .for_each(|c| {
                        let m = Mode::try_from(c.mode).expect("valid mode");
                        watch.command(c.tick, m, &c.q_target_rad[..33], &c.kp_nm_per_rad[..33]);
                    })
                    .unwrap();
                if let Ok(Some(s)) = states.latest() {
                    mode = Mode::try_from(s.mode).ok();
                }
                if mode.is_some_and(until) || Instant::now() > deadline {
                    return mode;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        };

    let mode = pump(&mut watch, &|m| m == Mode::Running, Duration::from_secs(30));
    assert_eq!(
        mode,
        Some(Mode::Running),
        "the system did not start running"
    );
    pump(&mut watch, &|_| false, phase);

    // Lose the policy.
    // SAFETY: signalling our own child.
    unsafe { libc::kill(policy.id() as i32, libc::SIGTERM) };
    assert!(policy.wait().unwrap().success());
    let mode = pump(
        &mut watch,
        &|m| m == Mode::Hold,
        Duration::from_secs(10) + phase,
    );
    assert_eq!(mode, Some(Mode::Hold), "modes so far: {:?}", watch.modes);
    pump(&mut watch, &|_| false, phase);

    // The policy comes back.
    let mut policy = sys.take_child_of(&["policy", "--sim"]);
    let mode = pump(&mut watch, &|m| m == Mode::Running, Duration::from_secs(20));
    assert_eq!(mode, Some(Mode::Running), "modes so far: {:?}", watch.modes);
    pump(&mut watch, &|_| false, phase);
    unsafe { libc::kill(policy.id() as i32, libc::SIGTERM) };
    let _ = policy.wait();

    println!(
        "modes {:?}; {} commands checked; worst step {:.1}% of the velocity limit",
        watch.modes,
        watch.commands,
        100.0 * watch.worst_step_ratio
    );
    let running_from = watch
        .modes
        .iter()
        .position(|&m| m == Mode::Running)
        .unwrap();
    assert_eq!(
        &watch.modes[running_from..],
        &[Mode::Running, Mode::Draining, Mode::Hold, Mode::Running],
        "mode sequence"
    );
    assert!(
        watch.violations.is_empty(),
        "{:#?}",
        &watch.violations[..watch.violations.len().min(10)]
    );
    assert!(watch.commands > 50);
}
