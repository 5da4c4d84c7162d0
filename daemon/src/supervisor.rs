//! `eatrd up`: starts every role as a child process in dependency order, waits for each to be
//! ready (its first health sample), watches them, and on SIGINT/SIGTERM, after `--duration`,
//! or when a role dies, stops all of them and removes the domain's shared-memory resources.
//!
//! Exit codes: 0 stopped on request or after `--duration`; 1 a role failed to start or died;
//! 2 bad arguments or config.

use eatr_rt_config::Config;
use eatr_shm_schema::ipc::{cleanup_domain, monotonic_ns, Ipc, Subscriber};
use eatr_shm_schema::services::{health_service_name, HEALTH_QOS};
use eatr_shm_schema::{HealthReport, Role};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus};
use std::time::Duration;

use crate::runtime::{ipc_options, StopFlag};

/// How `up` was asked to run.
#[derive(Debug, Clone)]
pub struct UpOptions {
    pub config_path: Option<PathBuf>,
    pub sim: bool,
    /// Start the simulated robot even though the buses are hardware (a vcan bench).
    pub sim_robot: bool,
    pub duration_s: Option<f64>,
    /// Longest wait for a role's first health sample.
    pub ready_timeout: Duration,
}

/// Why `up` ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum UpOutcome {
    Stopped,
    RoleFailed(String),
}

struct Running {
    role: Role,
    child: Child,
    health: Subscriber<HealthReport>,
}

/// The roles of a config in start order: the simulated robot first when every bus is
/// simulated or `sim_robot` asks for it on hardware buses.
pub fn start_order(config: &Config, sim_robot: bool) -> Vec<Role> {
    let mut roles = Vec::new();
    let buses_simulated = config
        .proprio
        .buses
        .iter()
        .all(|b| b.transport == eatr_rt_config::BusTransport::Sim);
    if buses_simulated || sim_robot {
        roles.push(Role::Simrobot);
    }
    roles.extend([Role::Proprio, Role::Capture, Role::Executor, Role::Policy]);
    roles
}

pub fn up(config: &Config, options: &UpOptions, stop: &StopFlag) -> UpOutcome {
    let ipc_opts = ipc_options(config);
    let outcome = match Ipc::with_node_name(
        &ipc_opts,
        &format!("{}.supervisor", config.ipc.service_prefix),
    ) {
        Err(e) => UpOutcome::RoleFailed(format!("supervisor: {e}")),
        Ok(ipc) => {
            let mut running: Vec<Running> = Vec::new();
            let outcome = start_and_watch(config, options, stop, &ipc, &mut running);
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
        let service = health_service_name(&config.ipc.service_prefix, role);
        let health = match ipc.subscriber_on::<HealthReport>(&service, HEALTH_QOS) {
            Ok(s) => s,
            Err(e) => return UpOutcome::RoleFailed(format!("{role}: {e}")),
        };
        let mut command = Command::new(&exe);
        command.arg(role.as_str());
        if let Some(path) = &options.config_path {
            command.arg("--config").arg(path);
        }
        if options.sim {
            command.arg("--sim");
        }
        let child = match command.spawn() {
            Ok(child) => child,
            Err(e) => return UpOutcome::RoleFailed(format!("cannot start {role}: {e}")),
        };
        tracing::info!(role = %role, pid = child.id(), "up: started");
        running.push(Running {
            role,
            child,
            health,
        });
        let entry = running.last_mut().expect("just pushed");
        if let Err(reason) = wait_ready(entry, options.ready_timeout, stop) {
            return UpOutcome::RoleFailed(reason);
        }
        tracing::info!(role = %role, "up: ready");
    }
    tracing::info!(roles = running.len(), "up: all roles running");

    let started = monotonic_ns();
    loop {
        if stop.is_raised() {
            tracing::info!("up: stop requested");
            return UpOutcome::Stopped;
        }
        if let Some(duration) = options.duration_s {
            if (monotonic_ns() - started) as f64 / 1e9 >= duration {
                tracing::info!(duration_s = duration, "up: duration reached");
                return UpOutcome::Stopped;
            }
        }
        for entry in running.iter_mut() {
            // Drain health so its buffer never holds stale samples.
            let _ = entry.health.latest();
            if let Ok(Some(status)) = entry.child.try_wait() {
                return UpOutcome::RoleFailed(format!(
                    "{} exited unexpectedly ({})",
                    entry.role,
                    describe(status)
                ));
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Waits for the role's first health sample; fails when the child exits or time runs out.
fn wait_ready(entry: &mut Running, timeout: Duration, stop: &StopFlag) -> Result<(), String> {
    let deadline = monotonic_ns() + timeout.as_nanos() as u64;
    loop {
        if let Ok(Some(_)) = entry.health.latest() {
            return Ok(());
        }
        if let Ok(Some(status)) = entry.child.try_wait() {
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
        // SAFETY: kill with a pid of our own child and a valid signal.
        unsafe { libc::kill(entry.child.id() as libc::pid_t, libc::SIGTERM) };
    }
    let deadline = monotonic_ns() + 5_000_000_000;
    for entry in running.iter_mut().rev() {
        loop {
            match entry.child.try_wait() {
                Ok(Some(status)) => {
                    tracing::info!(role = %entry.role, status = %describe(status), "up: stopped");
                    break;
                }
                Ok(None) if monotonic_ns() < deadline => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                _ => {
                    tracing::warn!(role = %entry.role, "up: did not stop within 5 s, killing");
                    let _ = entry.child.kill();
                    let _ = entry.child.wait();
                    break;
                }
            }
        }
    }
}
