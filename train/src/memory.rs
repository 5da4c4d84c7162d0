//! The allocator setting training wants.
//!
//! A training step allocates and frees many tensors of a few MB each (attention scores, the
//! activations kept for the backward pass). glibc serves blocks above its mmap threshold
//! (at most 32 MiB, often far less) with fresh `mmap`s, so every step page-faulted its
//! activations in again and handed them back with `munmap`: a third of a `tiny` step's time
//! was the kernel zeroing pages (measured: 470-525 ms per step before, 307-340 ms after,
//! BENCHMARKS.md). Raising the mmap and trim thresholds keeps freed blocks in the heap for
//! the next step.

/// Keeps freed blocks below 256 MiB in the process's heap (glibc; elsewhere a no-op). Call
/// once, before the first step.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; called before the training threads
    // allocate, and glibc serialises it with the allocator's own lock.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
