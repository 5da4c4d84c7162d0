//! The time base of eatr: every `t_ns` in every sample is read from this one clock, so
//! timestamps of different processes compare without conversion.

/// `CLOCK_MONOTONIC` now, in ns: the time base of every eatr timestamp.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
