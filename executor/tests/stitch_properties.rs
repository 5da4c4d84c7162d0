//! Properties of chunk transitions on cases nobody hand-picked: random smooth committed
//! trajectories and chunks (sums of sines with offsets), random timing.

use eatr_executor::case::{CaseLimits, StitchCase};
use proptest::prelude::*;

const DOF: usize = 3;

/// A smooth signal: offset + two sines (rad), sampled per tick.
#[derive(Debug, Clone)]
struct Smooth {
    offset: f64,
    amp: [f64; 2],
    freq: [f64; 2],
    phase: [f64; 2],
}

impl Smooth {
    fn at(&self, tick: u64) -> f64 {
        let t = tick as f64;
        self.offset
            + self.amp[0] * (self.freq[0] * t + self.phase[0]).sin()
            + self.amp[1] * (self.freq[1] * t + self.phase[1]).sin()
    }
}

fn smooth() -> impl Strategy<Value = Smooth> {
    (
        -0.5f64..0.5,
        [0.0f64..0.3, 0.0f64..0.1],
        [0.01f64..0.15, 0.1f64..0.4],
        [0.0f64..6.3, 0.0f64..6.3],
    )
        .prop_map(|(offset, amp, freq, phase)| Smooth {
            offset,
            amp,
            freq,
            phase,
        })
}

#[derive(Debug, Clone)]
struct Setup {
    committed: Vec<Smooth>,
    chunk: Vec<Smooth>,
    now_tick: u64,
    delay_ticks: u64,
    commit_ticks: usize,
    blend_steps: usize,
    waypoints: usize,
    committed_history: u64,
}

fn setup() -> impl Strategy<Value = Setup> {
    (
        proptest::collection::vec(smooth(), DOF),
        proptest::collection::vec(smooth(), DOF),
        10u64..10_000,
        0u64..6,
        1usize..4,
        4usize..12,
        4usize..12,
        2u64..6,
    )
        .prop_map(
            |(
                committed,
                chunk,
                now_tick,
                delay_ticks,
                commit_ticks,
                blend_steps,
                waypoints,
                committed_history,
            )| Setup {
                committed,
                chunk,
                now_tick,
                delay_ticks,
                commit_ticks,
                blend_steps,
                waypoints,
                committed_history,
            },
        )
}

fn case(setup: &Setup, limits: Option<CaseLimits>) -> StitchCase {
    let start = setup.now_tick - setup.committed_history;
    // The committed plan reaches past the seam, as the executor's does.
    let committed_end = setup.now_tick + setup.commit_ticks as u64 + 20;
    let obs = setup.now_tick - setup.delay_ticks;
    StitchCase {
        dt: 0.1,
        commit_ticks: setup.commit_ticks,
        blend_steps: setup.blend_steps,
        waypoints: setup.waypoints,
        now_tick: setup.now_tick,
        committed_start_tick: start,
        committed: (start..committed_end)
            .map(|t| setup.committed.iter().map(|s| s.at(t)).collect())
            .collect(),
        chunk_obs_tick: obs,
        chunk: (obs..obs + 30)
            .map(|t| setup.chunk.iter().map(|s| s.at(t)).collect())
            .collect(),
        limits,
    }
}

/// Largest |second difference| of a sampled signal over `ticks`.
fn max_accel(signal: impl Fn(u64) -> f64, ticks: std::ops::Range<u64>) -> f64 {
    ticks
        .map(|t| (signal(t + 1) - 2.0 * signal(t) + signal(t - 1)).abs())
        .fold(0.0, f64::max)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn prefix_and_suffix_are_bit_identical_and_both_seams_are_smooth(setup in setup()) {
        let case = case(&setup, None);
        let out = case.run().unwrap();
        prop_assert!(out.accepted, "{:?}", out.reason);
        let s = out.blend_start_tick;
        let e = out.blend_end_tick;
        let q = |tick: u64, j: usize| out.trajectory[(tick - out.start_tick) as usize][j];
        // Committed prefix: bit-identical.
        for tick in out.start_tick..s {
            prop_assert_eq!(&out.trajectory[(tick - out.start_tick) as usize], &case.committed[(tick - case.committed_start_tick) as usize]);
        }
        // Suffix: the chunk rows, bit-identical, to the chunk's end.
        let last = case.chunk_obs_tick + case.chunk.len() as u64 - 1;
        prop_assert_eq!(out.start_tick + out.trajectory.len() as u64 - 1, last);
        for tick in e..=last {
            prop_assert_eq!(&out.trajectory[(tick - out.start_tick) as usize], &case.chunk[(tick - case.chunk_obs_tick) as usize]);
        }
        for j in 0..DOF {
            let c = |t: u64| setup.committed[j].at(t);
            let a = |t: u64| setup.chunk[j].at(t);
            // The window absorbs the offset between committed and chunk at the seam over its
            // length L: a cubic blend needs accelerations of about 6|d0|/L² + 4|dv0|/L on top
            // of the curvature of the two trajectories themselves.
            let span = (setup.blend_steps + 1) as f64;
            let d0 = (c(s - 1) - a(s - 1)).abs();
            let dv0 = ((c(s - 1) - c(s - 2)) - (a(s) - a(s - 1))).abs();
            let curvature = max_accel(c, s - 1..s + 1).max(max_accel(a, s - 1..last));
            let bound = 2.0 * (6.0 * d0 / (span * span) + 4.0 * dv0 / span + curvature) + 1e-9;
            // Start seam: the step into the window continues the committed velocity.
            let jump_start = ((q(s, j) - q(s - 1, j)) - (q(s - 1, j) - q(s - 2, j))).abs();
            prop_assert!(jump_start <= bound, "joint {j}: start seam velocity jump {jump_start} > {bound}");
            // End seam: the last window step leads into the chunk's own step.
            let jump_end = ((q(e + 1, j) - q(e, j)) - (q(e, j) - q(e - 1, j))).abs();
            prop_assert!(jump_end <= bound, "joint {j}: end seam velocity jump {jump_end} > {bound}");
            // Position continuity: no step inside the window or at its seams is larger than
            // the largest step of the two trajectories plus what absorbing the offset takes.
            let max_step = (s - 1..=e).map(|t| (q(t, j) - q(t - 1, j)).abs()).fold(0.0, f64::max);
            let own = (s - 2..=e).map(|t| (c(t) - c(t - 1)).abs().max((a(t) - a(t - 1)).abs())).fold(0.0, f64::max);
            prop_assert!(max_step <= own + 2.0 * d0 / span * 1.5 + dv0 + 1e-9, "joint {j}: step {max_step}");
        }
    }

    #[test]
    fn limits_are_never_exceeded(setup in setup(), vel in 0.2f64..3.0, margin in 0.0f64..0.05) {
        let limits = CaseLimits {
            pos_min: vec![-0.4; DOF],
            pos_max: vec![0.45; DOF],
            vel_max: vec![vel; DOF],
            acc_max: None,
            margin,
        };
        let mut case = case(&setup, Some(limits));
        // The committed rows are inside the limits (they were commanded).
        for row in &mut case.committed {
            for v in row.iter_mut() {
                *v = v.clamp(-0.4 + margin, 0.45 - margin);
            }
        }
        for t in 1..case.committed.len() {
            for j in 0..DOF {
                let previous = case.committed[t - 1][j];
                let step = (case.committed[t][j] - previous).clamp(-vel * 0.1, vel * 0.1);
                case.committed[t][j] = previous + step;
            }
        }
        let out = case.run().unwrap();
        prop_assert!(out.accepted);
        let s = out.blend_start_tick;
        for tick in s..out.start_tick + out.trajectory.len() as u64 {
            let row = &out.trajectory[(tick - out.start_tick) as usize];
            let previous = &out.trajectory[(tick - 1 - out.start_tick) as usize];
            for j in 0..DOF {
                prop_assert!(row[j] >= -0.4 + margin - 1e-12 && row[j] <= 0.45 - margin + 1e-12);
                prop_assert!((row[j] - previous[j]).abs() <= vel * 0.1 + 1e-12);
            }
        }
    }
}

#[test]
fn an_unusable_chunk_leaves_the_committed_trajectory_unchanged() {
    let base = StitchCase {
        dt: 0.1,
        commit_ticks: 1,
        blend_steps: 8,
        waypoints: 8,
        now_tick: 103,
        committed_start_tick: 100,
        committed: vec![vec![0.1, 0.2]; 4],
        chunk_obs_tick: 101,
        chunk: vec![vec![0.3, 0.3]; 30],
        limits: None,
    };
    let mut late = base.clone();
    late.chunk_obs_tick = 70;
    let mut nan = base.clone();
    nan.chunk[4][1] = f64::NAN;
    let mut wide = base.clone();
    wide.chunk[2].push(0.0);
    for (case, reason) in [
        (late, "before the end of the blending window"),
        (nan, "row 4, joint 1 is not finite"),
        (wide, "chunk row 2 has 3 joints"),
    ] {
        let out = case.run().unwrap();
        assert!(!out.accepted);
        assert!(
            out.reason.as_deref().unwrap().contains(reason),
            "{:?}",
            out.reason
        );
        assert_eq!(out.trajectory, case.committed);
        assert_eq!(out.clamps, 0);
    }
}
