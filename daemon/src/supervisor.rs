//! `eatrd up`: starts every role as a child process in dependency order, waits for each to be
//! ready (its first health sample), watches them, restarts a role that dies (per its
//! `[supervisor.restart]` policy, after an exponential backoff, at most `max_restarts` within
//! `restart_window_s`, removing the dead process's iceoryx2 node and resources first), and on
//! SIGINT/SIGTERM, after `--duration`, or when a role is out of restarts, stops all of them and
//! removes the domain's shared-memory resources. Children are reaped as soon as they exit. The
//! supervisor reports its own health on `<prefix>/health/supervisor` (restarts per role).
//!
//! Before anything starts, `up` refuses to run beside a live system of the same service prefix
//! and removes what a dead one left (its supervisor killed, the power lost): nodes and shared
//! memory of processes that no longer exist. A panic of the supervisor itself still stops every
//! child and removes the shared memory (and a supervisor killed outright takes its children
//! with it: each is spawned with a parent-death signal).
//!
//! Exit codes: 0 stopped on request or after `--duration`; 1 a role failed to start, died with
//! restart policy `never`, or died more often than its restart budget allows; 2 bad arguments
//! or config; 3 another system runs with this service prefix.

use eatr_rt_config::{Config, RemoteSide, RestartPolicy};
use eatr_shm_schema::health::{SupervisorHealth, ROLE_SLOTS};
use eatr_shm_schema::ipc::{cleanup_domain, list_nodes, monotonic_ns, Ipc, IpcOptions};
use eatr_shm_schema::{HealthSubscriber, Role, RoleState};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus};
use std::time::Duration;

use crate::restart::{Decision, RestartTracker};
use crate::runtime::{ipc_options, HealthReporter, StopFlag};

/// How `up` was asked to run.
#[derive(Debug, Clone)]
pub struct UpOptions {
    pub config_path: Option<PathBuf>,
    /// `--task` given to `up`, passed on to every role.
    pub task_path: Option<PathBuf>,
    /// `--policy` given to `up`, passed on to every role.
    pub policy_kind: Option<eatr_rt_config::PolicyKind>,
    /// `--weights` given to `up`, passed on to every role.
    pub weights_path: Option<PathBuf>,
    /// `--replay` given to `up`, passed on to every role with one common anchor.
    pub replay_path: Option<PathBuf>,
    /// When the recording's first stamp plays (`CLOCK_MONOTONIC` ns), the same for every role
    /// and every restart (`EATR_REPLAY_ANCHOR_NS`).
    pub replay_anchor_ns: Option<u64>,
    pub sim: bool,
    /// Start the simulated robot even though the buses are hardware (a vcan bench).
    pub sim_robot: bool,
    pub duration_s: Option<f64>,
    /// Longest wait for a role's first health sample.
    pub ready_timeout: Duration,
    /// A ready role that sends no health sample for this long is killed and restarted.
    pub silent_timeout: Duration,
}

/// Why `up` ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum UpOutcome {
    Stopped,
    RoleFailed(String),
    /// Nothing was started: roles of a live system use this service prefix (what they are).
    AlreadyRunning(String),
}

struct Running {
    role: Role,
    /// `None` while the role is dead and waiting for its restart.
    child: Option<Child>,
    health: HealthSubscriber,
    tracker: RestartTracker,
    policy: RestartPolicy,
    /// When the pending restart is due, ns.
    restart_at_ns: Option<u64>,
    /// A restarted child not yet ready: the deadline of its first health sample, ns.
    ready_deadline_ns: Option<u64>,
    /// When the live child's last health sample arrived (or it was started), ns: a child
    /// that is alive but silent past `supervisor.silent_timeout_s` is killed and restarted.
    last_health_ns: u64,
}

impl Running {
    fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }
}

/// The roles of a config in start order: the simulated robot first when every bus is
/// simulated or `sim_robot` asks for it on hardware buses; with `[remote]` the robot runs the
/// remote role instead of the policy, and the policy host only the remote role and the policy.
pub fn start_order(config: &Config, sim_robot: bool) -> Vec<Role> {
    let mut roles = Vec::new();
    let buses_simulated = config
        .proprio
        .buses
        .iter()
        .all(|b| b.transport == eatr_rt_config::BusTransport::Sim);
    // A replay has no robot at all: the recorded states stand in for the bridge's.
    if (buses_simulated || sim_robot) && config.proprio.replay.is_none() {
        roles.push(Role::Simrobot);
    }
    match config.remote.side {
        // The policy host runs the policy on what the robot forwards: nothing else.
        RemoteSide::Policy => return vec![Role::Remote, Role::Policy],
        // The robot's policy runs elsewhere: the remote role brings its chunks.
        RemoteSide::Robot => {
            roles.extend([Role::Proprio, Role::Capture, Role::Executor, Role::Remote])
        }
        RemoteSide::Off => {
            roles.extend([Role::Proprio, Role::Capture, Role::Executor, Role::Policy])
        }
    }
    // The sequencer asks the executor for instructions: after it.
    if config.runs_task() {
        roles.push(Role::Task);
    }
    roles
}

/// The live role nodes (and their pids) of the domain of `config`, when there are any: a
/// system that runs. Tools' nodes (`eatrctl status`, `record`) do not count.
fn live_system(config: &Config, ipc_opts: &IpcOptions) -> Result<Option<String>, String> {
    let prefix = &config.ipc.service_prefix;
    let role_nodes: Vec<String> = Role::ALL
        .iter()
        .map(|&r| eatr_shm_schema::services::node_name(prefix, r))
        .collect();
    let nodes = list_nodes(ipc_opts).map_err(|e| e.to_string())?;
    let live: Vec<String> = nodes
        .iter()
        .filter(|n| n.alive && role_nodes.contains(&n.name))
        .map(|n| match n.pid {
            Some(pid) => format!("{} (pid {pid})", n.name),
            None => n.name.clone(),
        })
        .collect();
    Ok((!live.is_empty()).then(|| live.join(", ")))
}

pub fn up(config: &Config, options: &UpOptions, stop: &StopFlag) -> UpOutcome {
    let ipc_opts = ipc_options(config);
    match live_system(config, &ipc_opts) {
        Ok(Some(live)) => {
            return UpOutcome::AlreadyRunning(format!(
                "an eatr system already runs with service prefix {:?}: {live}; stop it first \
                 (Ctrl-C or SIGTERM to its `eatrd up`), or give this one its own \
                 ipc.service_prefix",
                config.ipc.service_prefix
            ))
        }
        Ok(None) => {}
        Err(e) => return UpOutcome::RoleFailed(format!("cannot list the domain's nodes: {e}")),
    }
    // What a dead system left (a supervisor killed with its roles, a power loss): removed
    // before anything starts, so no new role meets a dead one's ports.
    match cleanup_domain(&ipc_opts) {
        Ok(report)
            if report.dead_nodes_removed > 0
                || report.global_segment_removed
                || report.orphan_segments_removed > 0 =>
        {
            tracing::info!(
                dead_nodes_removed = report.dead_nodes_removed,
                global_segment_removed = report.global_segment_removed,
                orphan_segments_removed = report.orphan_segments_removed,
                "up: removed what a dead system left"
            )
        }
        Ok(_) => {}
        Err(e) => tracing::warn!("up: cleanup before start: {e}"),
    }
    let outcome = match Ipc::with_node_name(
        &ipc_opts,
        &format!("{}.supervisor", config.ipc.service_prefix),
    ) {
        Err(e) => UpOutcome::RoleFailed(format!("supervisor: {e}")),
        Ok(ipc) => {
            let mut running: Vec<Running> = Vec::new();
            // A panic here must not skip stopping the children and removing the memory.
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                start_and_watch(config, options, stop, &ipc, &mut running)
            }))
            .unwrap_or_else(|_| {
                UpOutcome::RoleFailed("the supervisor panicked (see above); stopping".into())
            });
            stop_all(&mut running);
            drop(running);
            drop(ipc);
            outcome
        }
    };
    match cleanup_domain(&ipc_opts) {
        Ok(report) => tracing::info!(
            dead_nodes_removed = report.dead_nodes_removed,
            global_segment_removed = report.global_segment_removed,
            orphan_segments_removed = report.orphan_segments_removed,
            "up: shared memory cleaned"
        ),
        Err(e) => tracing::warn!("up: cleanup: {e}"),
    }
    outcome
}

fn start_and_watch(
    config: &Config,
    options: &UpOptions,
    stop: &StopFlag,
    ipc: &Ipc,
    running: &mut Vec<Running>,
) -> UpOutcome {
    let exe = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => return UpOutcome::RoleFailed(format!("cannot find the eatrd binary: {e}")),
    };
    for role in start_order(config, options.sim_robot) {
        if stop.is_raised() {
            return UpOutcome::Stopped;
        }
        let health = match HealthSubscriber::new(ipc, &config.ipc.service_prefix, role) {
            Ok(s) => s,
            Err(e) => return UpOutcome::RoleFailed(format!("{role}: {e}")),
        };
        let child = match spawn(&exe, role, options) {
            Ok(child) => child,
            Err(e) => return UpOutcome::RoleFailed(e),
        };
        tracing::info!(role = %role, pid = child.id(), "up: started");
        running.push(Running {
            role,
            child: Some(child),
            health,
            tracker: RestartTracker::from_config(&config.supervisor),
            policy: config.supervisor.restart.of(role.as_str()),
            restart_at_ns: None,
            ready_deadline_ns: None,
            last_health_ns: 0,
        });
        let entry = running.last_mut().expect("just pushed");
        if let Err(reason) = wait_ready(entry, options.ready_timeout, stop) {
            return UpOutcome::RoleFailed(reason);
        }
        entry.last_health_ns = monotonic_ns();
        tracing::info!(role = %role, "up: ready");
    }
    tracing::info!(roles = running.len(), "up: all roles running");

    let mut reporter = match HealthReporter::<SupervisorHealth>::on(ipc, config) {
        Ok(r) => Some(r),
        Err(e) => {
            tracing::warn!("up: no supervisor health: {e}");
            None
        }
    };
    let ipc_opts = ipc_options(config);
    let ready_timeout_ns = options.ready_timeout.as_nanos() as u64;
    let started = monotonic_ns();
    loop {
        if stop.is_raised() {
            tracing::info!("up: stop requested");
            return UpOutcome::Stopped;
        }
        let now = monotonic_ns();
        if let Some(duration) = options.duration_s {
            if (now - started) as f64 / 1e9 >= duration {
                tracing::info!(duration_s = duration, "up: duration reached");
                return UpOutcome::Stopped;
            }
        }
        for entry in running.iter_mut() {
            if let Err(reason) = watch(entry, now, &exe, options, &ipc_opts, ready_timeout_ns) {
                return UpOutcome::RoleFailed(reason);
            }
        }
        if let Some(reporter) = reporter.as_mut() {
            reporter.loop_iteration();
            let all_up = running
                .iter()
                .all(|r| r.child.is_some() && r.ready_deadline_ns.is_none());
            let state = if all_up {
                RoleState::Ok
            } else {
                RoleState::Degraded
            };
            reporter.maybe_publish(now, |h| {
                for entry in running.iter() {
                    let slot = u32::from(entry.role) as usize;
                    if slot < ROLE_SLOTS {
                        h.counters.running_mask |= 1 << slot;
                        h.counters.restarts[slot] = entry.tracker.total_restarts;
                    }
                }
                state
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Spawns `eatrd ROLE` with the options `up` got.
fn spawn(exe: &std::path::Path, role: Role, options: &UpOptions) -> Result<Child, String> {
    let mut command = Command::new(exe);
    command.arg(role.as_str());
    // systemd's notification socket and watchdog belong to `eatrd up` itself, not its children.
    for var in ["NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"] {
        command.env_remove(var);
    }
    if let Some(path) = &options.config_path {
        command.arg("--config").arg(path);
    }
    if options.sim {
        command.arg("--sim");
    }
    if let Some(path) = &options.task_path {
        command.arg("--task").arg(path);
    }
    if let Some(kind) = options.policy_kind {
        command.arg("--policy").arg(kind.as_str());
    }
    if let Some(path) = &options.weights_path {
        command.arg("--weights").arg(path);
    }
    if let Some(path) = &options.replay_path {
        command.arg("--replay").arg(path);
    }
    if let Some(anchor) = options.replay_anchor_ns {
        command.env(crate::replay::ANCHOR_ENV, anchor.to_string());
    }
    // A role must not outlive its supervisor, however the supervisor ends; the death signal
    // follows the thread that spawned the child, which is the supervision loop: the `up`
    // thread for the system's whole life.
    eatr_rt_config::rt::end_with_this_process(&mut command);
    command
        .spawn()
        .map_err(|e| format!("cannot start {role}: {e}"))
}

/// One supervision step of one role: reap it if it died and schedule its restart, start it
/// when the restart is due, check a restarted child's readiness. `Err` stops the system.
fn watch(
    entry: &mut Running,
    now: u64,
    exe: &std::path::Path,
    options: &UpOptions,
    ipc_opts: &IpcOptions,
    ready_timeout_ns: u64,
) -> Result<(), String> {
    let role = entry.role;
    // Health: drain, and note a restarted child's first sample (by its pid, so a last sample
    // of the dead process cannot count).
    let mut ready_pid = None;
    if let Ok(Some(h)) = entry.health.latest() {
        ready_pid = Some(h.common().pid);
        if entry.pid().is_some_and(|pid| h.common().pid == pid) {
            entry.last_health_ns = now;
        }
    }
    // Alive but silent: a role stuck in its loop (or stopped) publishes no health and would
    // hold the system in whatever it last did. It is killed; the exit below restarts it.
    if let (None, Some(child)) = (entry.ready_deadline_ns, entry.child.as_mut()) {
        let silent_ns = now.saturating_sub(entry.last_health_ns);
        if silent_ns > options.silent_timeout.as_nanos() as u64 {
            tracing::error!(
                role = %role,
                pid = child.id(),
                silent_s = silent_ns as f64 / 1e9,
                "up: role is alive but sent no health sample within supervisor.silent_timeout_s; killing it"
            );
            let _ = child.kill();
            entry.last_health_ns = now;
        }
    }
    if let (Some(deadline), Some(pid)) = (entry.ready_deadline_ns, entry.pid()) {
        if ready_pid == Some(pid) {
            entry.ready_deadline_ns = None;
            tracing::info!(role = %role, pid, "up: restarted role is ready");
        } else if now > deadline {
            tracing::error!(role = %role, pid, "up: restarted role sent no health sample in time; killing it");
            if let Some(child) = entry.child.as_mut() {
                let _ = child.kill();
            }
        }
    }
    let exited = match entry.child.as_mut().map(Child::try_wait) {
        Some(Ok(Some(status))) => Some(status),
        _ => None,
    };
    if let Some(status) = exited {
        entry.child = None;
        entry.ready_deadline_ns = None;
        if entry.policy == RestartPolicy::Never {
            return Err(format!(
                "{role} exited unexpectedly ({}) and its restart policy is never",
                describe(status)
            ));
        }
        match entry.tracker.on_exit(now) {
            Decision::GiveUp {
                restarts_in_window,
                window,
            } => {
                return Err(format!(
                    "{role} exited unexpectedly ({}) after {restarts_in_window} restarts within {:.0} s; giving up (supervisor.max_restarts)",
                    describe(status),
                    window.as_secs_f64()
                ))
            }
            Decision::RestartAfter(delay) => {
                tracing::warn!(
                    role = %role,
                    status = %describe(status),
                    delay_ms = delay.as_millis() as u64,
                    restarts = entry.tracker.total_restarts,
                    "up: role died; restarting"
                );
                entry.restart_at_ns = Some(now + delay.as_nanos() as u64);
            }
        }
    }
    if entry.child.is_none() && entry.restart_at_ns.is_some_and(|t| now >= t) {
        entry.restart_at_ns = None;
        // The dead process's node still holds its ports: remove it so the new process's
        // services open cleanly (nodes that are alive are left alone).
        match cleanup_domain(ipc_opts) {
            Ok(report) if report.dead_nodes_removed > 0 => tracing::info!(
                role = %role,
                dead_nodes_removed = report.dead_nodes_removed,
                "up: stale iceoryx2 resources removed"
            ),
            Ok(_) => {}
            Err(e) => tracing::warn!(role = %role, "up: cleanup before restart: {e}"),
        }
        let child = spawn(exe, role, options)?;
        tracing::info!(role = %role, pid = child.id(), "up: restarted");
        entry.child = Some(child);
        entry.ready_deadline_ns = Some(now + ready_timeout_ns);
        entry.last_health_ns = now;
    }
    Ok(())
}

/// Waits for the role's first health sample; fails when the child exits or time runs out.
fn wait_ready(entry: &mut Running, timeout: Duration, stop: &StopFlag) -> Result<(), String> {
    let deadline = monotonic_ns() + timeout.as_nanos() as u64;
    loop {
        if let Ok(Some(_)) = entry.health.latest() {
            return Ok(());
        }
        if let Some(Ok(Some(status))) = entry.child.as_mut().map(Child::try_wait) {
            return Err(format!(
                "{} exited during start-up ({}); its log above says why",
                entry.role,
                describe(status)
            ));
        }
        if stop.is_raised() {
            return Ok(());
        }
        if monotonic_ns() > deadline {
            return Err(format!(
                "{} sent no health sample within {:.1} s",
                entry.role,
                timeout.as_secs_f64()
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit code {code}"),
        (None, Some(signal)) => format!("killed by signal {signal}"),
        _ => "unknown status".into(),
    }
}

/// SIGTERM to every child in reverse start order, then SIGKILL to any still running after
/// 5 s; every child is reaped.
fn stop_all(running: &mut [Running]) {
    for entry in running.iter().rev() {
        if let Some(pid) = entry.pid() {
            // SAFETY: kill with a pid of our own child and a valid signal.
            unsafe { libc::kill(pid as libc::pid_t, libc::SIGTERM) };
        }
    }
    let deadline = monotonic_ns() + 5_000_000_000;
    for entry in running.iter_mut().rev() {
        let role = entry.role;
        let Some(child) = entry.child.as_mut() else {
            continue;
        };
        loop {
            match child.try_wait() {
                Ok(Some(status)) => {
                    tracing::info!(role = %role, status = %describe(status), "up: stopped");
                    break;
                }
                Ok(None) if monotonic_ns() < deadline => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                _ => {
                    tracing::warn!(role = %role, "up: did not stop within 5 s, killing");
                    let _ = child.kill();
                    let _ = child.wait();
                    break;
                }
            }
        }
    }
}
