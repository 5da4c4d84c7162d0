//! One chunk transition for the 33-joint robot (blend_steps 8, waypoints 8, 30-row chunk):
//! the executor's precomputed window matrix, with and without the safety chain, the whole
//! `ExecutorCore::on_chunk` (checks, conversion, stitch, safety, buffer update), and the
//! step-by-step construction (an LU solve per joint) the matrix replaces.
//!
//! `cargo bench -p eatr-daemon --bench stitch`; `tools/bench/stitch-bench.sh` runs it beside
//! the same transition written with scipy.

use criterion::{criterion_group, criterion_main, Criterion};
use eatr_executor::core::{ExecutorCore, ProprioInput};
use eatr_executor::safety::SafetyChain;
use eatr_executor::stitch::{window_reference, StitchGeometry, StitchInput, Stitcher};
use eatr_shm_schema::{ActionChunk, ZeroValid};
use std::hint::black_box;

const DOF: usize = 33;
const ROWS: usize = 30;

fn inputs() -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let prev2: Vec<f64> = (0..DOF)
        .map(|j| 0.3 * (0.08 * 102.0 + j as f64 * 0.3).sin())
        .collect();
    let prev1: Vec<f64> = (0..DOF)
        .map(|j| 0.3 * (0.08 * 103.0 + j as f64 * 0.3).sin())
        .collect();
    let chunk: Vec<f64> = (0..ROWS)
        .flat_map(|k| {
            (0..DOF)
                .map(move |j| 0.3 * (0.08 * (101 + k) as f64 + j as f64 * 0.3 + 0.35).sin() + 0.05)
        })
        .collect();
    (prev2, prev1, chunk)
}

fn transition(c: &mut Criterion) {
    let geometry = StitchGeometry {
        commit_ticks: 1,
        blend_steps: 8,
        waypoints: 8,
    };
    let stitcher = Stitcher::new(geometry);
    let config = eatr_rt_config::Config::load(None).unwrap();
    let (prev2, prev1, chunk) = inputs();
    let mut out = vec![0.0; (ROWS + 1) * DOF];

    c.bench_function("stitch_33_joints", |b| {
        b.iter(|| {
            stitcher
                .stitch(
                    &StitchInput {
                        start_tick: black_box(104),
                        committed_prev2: &prev2,
                        committed_prev1: &prev1,
                        obs_tick: 101,
                        chunk: black_box(&chunk),
                        rows: ROWS,
                        dof: DOF,
                    },
                    &mut out,
                )
                .unwrap()
        })
    });

    let mut chain = SafetyChain::from_params(&eatr_executor::ExecutorParams::from_config(&config));
    c.bench_function("stitch_and_safety_33_joints", |b| {
        b.iter(|| {
            let rows = stitcher
                .stitch(
                    &StitchInput {
                        start_tick: black_box(104),
                        committed_prev2: &prev2,
                        committed_prev1: &prev1,
                        obs_tick: 101,
                        chunk: black_box(&chunk),
                        rows: ROWS,
                        dof: DOF,
                    },
                    &mut out,
                )
                .unwrap();
            chain.apply(&prev2, &prev1, &mut out[..rows * DOF], DOF)
        })
    });

    c.bench_function("step_by_step_reference_33_joints", |b| {
        b.iter(|| {
            for j in 0..DOF {
                let mut x = [0.0; 13];
                x[0] = prev2[j];
                x[1] = prev1[j];
                for k in 0..11 {
                    x[2 + k] = chunk[(2 + k) * DOF + j];
                }
                black_box(window_reference(&geometry, black_box(&x), true));
            }
        })
    });

    // The executor's whole on_chunk on a running core.
    let mut core = ExecutorCore::new(&eatr_executor::ExecutorParams::from_config(&config));
    let q: Vec<f32> = config
        .robot
        .joints
        .iter()
        .map(|j| j.home_rad as f32)
        .collect();
    let dq = vec![0f32; DOF];
    let proprio = ProprioInput {
        t_ns: 0,
        all_valid: true,
        q_rad: &q,
        dq_rad_s: &dq,
        hold_since_ns: 0,
    };
    core.step(0, 0, Some(proprio));
    let mut msg = ActionChunk::zeroed_box();
    msg.horizon = ROWS as u32;
    msg.dof = DOF as u32;
    msg.epoch = core.epoch();
    for k in 0..ROWS {
        for j in 0..DOF {
            msg.targets_rad[k][j] = q[j] + 0.01 * (k as f32 * 0.3 + j as f32).sin();
        }
    }
    let mut tick = 0u64;
    c.bench_function("executor_on_chunk_33_joints", |b| {
        b.iter(|| {
            tick += 1;
            msg.obs_tick = tick - 1;
            core.step(
                tick,
                tick * 100_000_000,
                Some(ProprioInput {
                    t_ns: tick * 100_000_000,
                    ..proprio
                }),
            );
            core.on_chunk(tick, tick * 100_000_000, black_box(&msg))
                .unwrap()
        })
    });
}

criterion_group!(benches, transition);
criterion_main!(benches);
