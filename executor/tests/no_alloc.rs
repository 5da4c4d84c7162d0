//! The executor core allocates nothing per tick: transitions, steps and upsampled steps run
//! on buffers allocated at construction. A counting global allocator proves it.

use eatr_executor::core::{ExecutorCore, ProprioInput};
use eatr_shm_schema::{ActionChunk, Mode, ZeroValid};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

thread_local! {
    // Only the test's own thread counts: the test harness allocates on its threads too.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

fn counting() -> bool {
    COUNTING.try_with(Cell::get).unwrap_or(false)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counting() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counting() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn ticks_transitions_and_substeps_do_not_allocate() {
    let mut config = eatr_rt_config::Config::load(None).unwrap();
    config.executor.command_rate_hz = 50.0;
    config.executor.accel_limit_rad_s2 = Some(40.0);
    let mut core = ExecutorCore::new(&eatr_executor::ExecutorParams::from_config(&config));
    let q: Vec<f32> = config
        .robot
        .joints
        .iter()
        .map(|j| j.home_rad as f32)
        .collect();
    let dq = vec![0f32; q.len()];
    let mut chunk = ActionChunk::zeroed_box();
    chunk.horizon = 30;
    chunk.dof = 33;
    let tick_ns = 100_000_000u64;
    let run = |core: &mut ExecutorCore, ticks: std::ops::Range<u64>, chunk: &mut ActionChunk| {
        for tick in ticks {
            let proprio = ProprioInput {
                t_ns: tick * tick_ns,
                all_valid: true,
                q_rad: &q,
                dq_rad_s: &dq,
                hold_since_ns: 0,
            };
            // A new chunk every other tick, moving every joint a little.
            if tick % 2 == 0 {
                chunk.obs_tick = tick.saturating_sub(1);
                chunk.epoch = core.epoch();
                for k in 0..30 {
                    for j in 0..33 {
                        chunk.targets_rad[k][j] = q[j] + 0.001 * ((tick + k as u64) % 17) as f32;
                    }
                }
                let _ = core.on_chunk(tick, tick * tick_ns, chunk);
            }
            core.step(tick, tick * tick_ns, Some(proprio));
            for sub in 1..core.substeps() {
                let sub_ns = tick * tick_ns + u64::from(sub) * tick_ns / 5;
                core.substep(sub, sub_ns, Some(proprio));
            }
        }
    };
    // Warm up: anchoring, the first transition, reaching steady state.
    run(&mut core, 0..50, &mut chunk);
    assert_eq!(core.mode(), Mode::Running);
    COUNTING.with(|c| c.set(true));
    run(&mut core, 50..550, &mut chunk);
    // Draining and holding too: no chunks for a while.
    for tick in 550..600 {
        let proprio = ProprioInput {
            t_ns: tick * tick_ns,
            all_valid: true,
            q_rad: &q,
            dq_rad_s: &dq,
            hold_since_ns: 0,
        };
        core.step(tick, tick * tick_ns, Some(proprio));
    }
    COUNTING.with(|c| c.set(false));
    assert_eq!(core.mode(), Mode::Hold);
    assert!(core.counters().chunks_accepted > 200);
    assert_eq!(
        ALLOCATIONS.load(Ordering::Relaxed),
        0,
        "allocations during 550 ticks"
    );
}
