//! Real-time process setup: memory locking, SCHED_FIFO priority and CPU affinity.
//!
//! Each step that the process lacks the privilege for (no `CAP_IPC_LOCK`/`LimitMEMLOCK`, no
//! `CAP_SYS_NICE`/`LimitRTPRIO`, a CPU the machine does not have) produces a warning that says
//! what to grant, and setup goes on: a workstation simulation must run without privileges, and
//! a robot that cannot get real-time scheduling should say so loudly rather than refuse to move
//! to a safe state.

use crate::model::RtRoleConfig;
use std::io;

/// What real-time setup achieved.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtReport {
    pub memory_locked: bool,
    pub fifo_priority: Option<i32>,
    pub cpus: Vec<usize>,
    /// One line per step that could not be done, each saying how to fix it.
    pub warnings: Vec<String>,
}

/// Makes the child `command` starts end with this process, however this process ends
/// (SIGKILL, a panic, the OOM killer): the kernel sends the child SIGTERM when its parent
/// dies, and the child stops the way SIGTERM stops it (the executor holds, the bridge damps).
/// The death signal follows the *thread* that spawns the child: spawn from one that lives as
/// long as the child should (the supervision loop, a command's main thread).
pub fn end_with_this_process(command: &mut std::process::Command) {
    use std::os::unix::process::CommandExt;
    let parent_pid = std::process::id() as libc::pid_t;
    // SAFETY: between fork and exec the closure calls only async-signal-safe functions
    // (prctl, getppid) and allocates nothing.
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(
                libc::PR_SET_PDEATHSIG,
                libc::SIGTERM as libc::c_ulong,
                0,
                0,
                0,
            ) != 0
            {
                return Err(io::Error::last_os_error());
            }
            // The parent died before the death signal was armed: it will never come.
            if libc::getppid() != parent_pid {
                return Err(io::Error::from_raw_os_error(libc::ESRCH));
            }
            Ok(())
        });
    }
}

/// Keeps freed heap memory in the process instead of handing it back to the kernel.
///
/// glibc serves allocations above its mmap threshold (128 KiB at first) with fresh
/// mappings and trims the heap's top when it is freed, so a loop that allocates the same
/// large buffers every cycle — the policy's tensors, a few MB per step — page-faults them in
/// again every cycle (about 4 % of a `cpu`-preset step in kernel page-fault and page-clearing
/// time, measured with perf), and under `mlockall(MCL_FUTURE)` every such mapping is
/// populated eagerly. Raising both thresholds makes a steady-state loop reuse its heap.
/// Process-wide; a no-op outside glibc.
pub fn keep_heap_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const MMAP_THRESHOLD_BYTES: libc::c_int = 64 << 20;
        const TRIM_THRESHOLD_BYTES: libc::c_int = 512 << 20;
        // SAFETY: mallopt takes two integers and only changes the allocator's tunables.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES);
            libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES);
        }
    }
}

/// The machine's total steal time (all CPUs) in ms, from `/proc/stat`: time a hypervisor ran
/// something else while one of this VM's CPUs wanted to run. `None` where there is no such
/// file or field. A rise during a measurement means the machine, not the code, was stalled.
pub fn vm_steal_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    // cpu user nice system idle iowait irq softirq steal ...
    let ticks: u64 = stat
        .lines()
        .next()?
        .split_whitespace()
        .nth(8)?
        .parse()
        .ok()?;
    // SAFETY: sysconf takes a constant and has no memory-safety preconditions.
    let per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    Some(ticks as f64 * 1e3 / if per_s > 0 { per_s as f64 } else { 100.0 })
}

/// The CPUs this machine has online. Not `available_parallelism`: that counts the CPUs of the
/// inherited affinity mask, so a role started under `taskset -c 1` or systemd's `CPUAffinity=1`
/// would find one CPU and refuse `cpus = [1]` as a CPU that does not exist.
pub fn cpus_online() -> usize {
    // SAFETY: sysconf has no preconditions.
    let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    usize::try_from(online).unwrap_or(1).max(1)
}

/// Locks memory (process-wide) and sets the calling thread's scheduling and affinity as
/// `settings` asks. Warnings are logged and returned; nothing here fails.
pub fn setup_current_thread(role: &str, settings: &RtRoleConfig) -> RtReport {
    let mut report = RtReport::default();

    if settings.lock_memory {
        keep_heap_memory();
        // SAFETY: mlockall takes flags only and has no memory-safety preconditions.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            report.memory_locked = true;
        } else {
            report.warnings.push(format!(
                "{role}: could not lock memory (mlockall: {}); page faults may delay the loop. \
                 Run with LimitMEMLOCK=infinity or CAP_IPC_LOCK",
                io::Error::last_os_error()
            ));
        }
    }

    if let Some(priority) = settings.fifo_priority {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: `param` is a valid sched_param; pid 0 means the calling thread.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            report.fifo_priority = Some(priority);
        } else {
            report.warnings.push(format!(
                "{role}: could not set SCHED_FIFO priority {priority} ({}); running with normal \
                 scheduling, so deadlines may be missed under load. Run with LimitRTPRIO={priority} \
                 or CAP_SYS_NICE",
                io::Error::last_os_error()
            ));
        }
    }

    if !settings.cpus.is_empty() {
        let online = cpus_online();
        let (usable, missing): (Vec<usize>, Vec<usize>) =
            settings.cpus.iter().partition(|&&cpu| cpu < online);
        if !missing.is_empty() {
            report.warnings.push(format!(
                "{role}: CPUs {missing:?} do not exist on this machine ({online} online); ignoring them"
            ));
        }
        if !usable.is_empty() {
            // SAFETY: cpu_set_t is plain data; zeroed is the empty set.
            let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
            for &cpu in &usable {
                // SAFETY: cpu < online <= CPU_SETSIZE was checked above.
                unsafe { libc::CPU_SET(cpu, &mut set) };
            }
            // SAFETY: `set` is a valid cpu_set_t of the size passed; pid 0 = calling thread.
            let rc =
                unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
            if rc == 0 {
                report.cpus = usable;
            } else {
                report.warnings.push(format!(
                    "{role}: could not pin to CPUs {usable:?} ({}); running on any CPU",
                    io::Error::last_os_error()
                ));
            }
        }
    }

    for warning in &report.warnings {
        tracing::warn!("{warning}");
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_cpus_warn_and_setup_goes_on() {
        let settings = RtRoleConfig {
            lock_memory: false,
            fifo_priority: None,
            cpus: vec![0, 4096],
        };
        let report = setup_current_thread("test", &settings);
        assert!(report.warnings.iter().any(|w| w.contains("[4096]")));
        assert_eq!(report.cpus, vec![0]);
    }

    #[test]
    fn nothing_requested_changes_nothing() {
        let report = setup_current_thread("test", &RtRoleConfig::default());
        assert_eq!(report, RtReport::default());
    }

    /// A thread already restricted to its last CPU (as `taskset` or systemd's `CPUAffinity=`
    /// leave a role) can still be pinned to that CPU: the CPU count is the machine's, not the
    /// mask's. Runs in its own thread, so the test harness's threads keep their affinity.
    #[test]
    fn pinning_inside_a_narrowed_mask_finds_the_machines_cpus() {
        let last = cpus_online() - 1;
        std::thread::spawn(move || {
            let narrowed = setup_current_thread(
                "test",
                &RtRoleConfig {
                    cpus: vec![last],
                    ..RtRoleConfig::default()
                },
            );
            assert_eq!(narrowed.cpus, vec![last]);
            let again = setup_current_thread(
                "test",
                &RtRoleConfig {
                    cpus: vec![last],
                    ..RtRoleConfig::default()
                },
            );
            assert!(again.warnings.is_empty(), "{:?}", again.warnings);
            assert_eq!(again.cpus, vec![last]);
            // SAFETY: sched_getcpu has no preconditions.
            assert_eq!(unsafe { libc::sched_getcpu() }, last as i32);
        })
        .join()
        .unwrap();
    }
}
