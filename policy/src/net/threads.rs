//! How many threads the network uses and how its idle workers wait, set once per process.
//!
//! candle sizes its pools at their first use from the environment, so these are environment
//! defaults, applied by [`set_thread_defaults`] at process start (the policy role, `eatrctl
//! model bench`) and overridable by the user:
//!
//! - `RAYON_NUM_THREADS`: the CPUs this process may run on (its affinity), not the machine's.
//! - `CANDLE_BARRIER_POOL_SPIN_LIMIT`: [`SPIN_LIMIT`] instead of candle's 25000. A worker
//!   spins this many rounds after a parallel product before it sleeps. candle's default
//!   kept the second thread busy-waiting through the step's serial parts; on the 2-vCPU VM
//!   the hypervisor then took both CPUs away for ~100 ms, 7–17 times per 200 steps (steal
//!   time), so the two-thread p99 was ~130 ms. At 3000 the steal all but vanished (0–2
//!   steps), p99 40–47 ms, p50 unchanged; at 1000 the wake-ups cost ~5 ms of p50
//!   (BENCHMARKS.md).

/// Barrier-pool spin rounds before a worker sleeps.
pub const SPIN_LIMIT: u32 = 3000;

/// The thread count candle runs with (`RAYON_NUM_THREADS`), for logs and reports; `?` when
/// it is not set (before [`set_thread_defaults`]).
pub fn thread_count_label() -> String {
    std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "?".into())
}

/// Sets `RAYON_NUM_THREADS` and `CANDLE_BARRIER_POOL_SPIN_LIMIT` where the environment does
/// not. Call it at process start, after the CPU affinity is set and before other threads
/// exist or candle runs anything (changing the environment races with threads reading it).
pub fn set_thread_defaults() {
    set_thread_defaults_shared(1);
}

/// [`set_thread_defaults`] for a process that runs `networks` copies of the network at once
/// (`eatrctl sim eval --jobs`): each gets its share of the CPUs, at least one. More threads
/// than CPUs would make the workers of one copy spin while another copy holds the CPU.
pub fn set_thread_defaults_shared(networks: usize) {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let share = (cpus / networks.max(1)).max(1);
        std::env::set_var("RAYON_NUM_THREADS", share.to_string());
    }
    if std::env::var_os("CANDLE_BARRIER_POOL_SPIN_LIMIT").is_none() {
        std::env::set_var("CANDLE_BARRIER_POOL_SPIN_LIMIT", SPIN_LIMIT.to_string());
    }
}
