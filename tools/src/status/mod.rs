//! `eatrctl status`: what runs, from iceoryx2 node liveness and each role's health sample.
//!
//! Exit codes: 0 every role runs and reports; 1 degraded (a role is missing, dead or silent);
//! 2 bad arguments or config; 3 no eatr process runs.
//!
//! A query gives a typed [`Status`]: each shown role's liveness and its newest typed health
//! sample. The `--json` output ([`Status::json`]) and the table ([`render_table`]) are views of
//! it, and `eatrctl watch` reads its fields directly, so no reader parses counters back out of
//! JSON by name and a renamed counter is a compile error rather than a silent `-`.

mod json;
mod table;

pub use json::{jitter_us, latency_ms, mode_word};
pub use table::{cell, render_empty_table, render_table, table_rows};

use eatr_rt_config::Config;
use eatr_shm_schema::ipc::{cleanup_domain, list_nodes, monotonic_ns, Ipc, IpcOptions, NodeInfo};
use eatr_shm_schema::services::node_name;
use eatr_shm_schema::{AnyHealth, HealthCommon, HealthNames, HealthSubscriber, Role, RoleState};
use std::time::Duration;

/// Roles a running system must have.
pub const REQUIRED_ROLES: [Role; 4] = [Role::Capture, Role::Proprio, Role::Policy, Role::Executor];

/// The roles a system of `config` cannot run without: [`REQUIRED_ROLES`], with `[remote]`
/// the robot's remote role instead of its policy, and on the policy host only the remote
/// role and the policy.
pub fn required_roles(config: &Config) -> Vec<Role> {
    match config.remote.side {
        eatr_rt_config::RemoteSide::Off => REQUIRED_ROLES.to_vec(),
        eatr_rt_config::RemoteSide::Robot => {
            vec![Role::Capture, Role::Proprio, Role::Remote, Role::Executor]
        }
        eatr_rt_config::RemoteSide::Policy => vec![Role::Remote, Role::Policy],
    }
}

/// Roles shown only while they have a node.
const OPTIONAL_ROLES: [Role; 5] = [
    Role::Simrobot,
    Role::Task,
    Role::Remote,
    Role::Policy,
    Role::Supervisor,
];

/// The state of the system as a whole.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SystemState {
    /// Every required role is alive and reports ok or degraded.
    Running,
    /// Some eatr process runs, but a required role is missing, dead, silent or failed, or the
    /// supervisor that started them is dead (nothing would restart a failing role).
    Degraded,
    /// No eatr process runs.
    Stopped,
}

impl SystemState {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Running => "running",
            Self::Degraded => "degraded",
            Self::Stopped => "stopped",
        }
    }

    /// The exit code of `eatrctl status`.
    pub fn exit_code(self) -> u8 {
        match self {
            Self::Running => 0,
            Self::Degraded => 1,
            Self::Stopped => 3,
        }
    }
}

/// One shown role, as a query saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoleReport {
    pub role: Role,
    /// Its node is alive.
    pub alive: bool,
    /// From its health sample, else from its node.
    pub pid: Option<i64>,
    /// The newest health sample of a live role (`None`: silent or not alive).
    pub health: Option<AnyHealth>,
}

impl RoleReport {
    pub fn common(&self) -> Option<&HealthCommon> {
        self.health.as_ref().map(AnyHealth::common)
    }
}

/// The outcome of a status query.
#[derive(Debug, Clone, PartialEq)]
pub struct Status {
    pub state: SystemState,
    pub service_prefix: String,
    pub robot: String,
    /// The required roles, then the optional ones that have a node, in that order.
    pub roles: Vec<RoleReport>,
    /// Joint and bus names the per-joint and per-bus counters are shown with.
    pub names: HealthNames,
    /// When the query looked (`CLOCK_MONOTONIC` ns): the ages it shows are against this.
    pub taken_ns: u64,
}

impl Status {
    pub fn exit_code(&self) -> u8 {
        self.state.exit_code()
    }

    /// The report of `role`, when it is shown.
    pub fn role(&self, role: Role) -> Option<&RoleReport> {
        self.roles.iter().find(|r| r.role == role)
    }

    /// Whether `role` is shown and its node is alive.
    pub fn alive(&self, role: Role) -> bool {
        self.role(role).is_some_and(|r| r.alive)
    }

    /// The newest health sample of `role`.
    pub fn health(&self, role: Role) -> Option<&AnyHealth> {
        self.role(role)?.health.as_ref()
    }
}

/// Queries the system of `config`, waiting up to `timeout` for health samples.
pub fn query(config: &Config, timeout: Duration) -> Result<Status, String> {
    Monitor::new(config).poll(timeout)
}

/// A status query that stays connected: `eatrctl watch` polls one every refresh, so the
/// observer node and the health subscribers are made once (and again only after the system
/// stopped and came back), not per frame.
pub struct Monitor {
    options: IpcOptions,
    prefix: String,
    robot: String,
    /// This process's observer node, which must not count as a running eatr process.
    own_node: String,
    /// The roles the system cannot run without ([`required_roles`]).
    required: Vec<Role>,
    /// Joint and bus names the health counters are shown with.
    names: HealthNames,
    ipc: Option<Ipc>,
    subscribers: Vec<(Role, HealthSubscriber)>,
    /// The newest health sample of each live role (a role publishes every
    /// `ipc.health_period_ms`, so a poll between two samples shows the previous one).
    reports: Vec<(Role, AnyHealth)>,
    /// Disconnected from a stopped system; its last segment may still have to go.
    release_pending: bool,
}

impl Monitor {
    pub fn new(config: &Config) -> Self {
        let prefix = config.ipc.service_prefix.clone();
        Self {
            options: IpcOptions::new(&config.ipc.service_prefix, &config.ipc.iceoryx2_prefix),
            own_node: format!("{prefix}.eatrctl-{}", std::process::id()),
            required: required_roles(config),
            prefix,
            robot: config.robot.name.clone(),
            names: HealthNames {
                joints: config.robot.joints.iter().map(|j| j.name.clone()).collect(),
                buses: config
                    .proprio
                    .buses
                    .iter()
                    .map(|b| b.name.clone())
                    .collect(),
            },
            ipc: None,
            subscribers: Vec::new(),
            reports: Vec::new(),
            release_pending: false,
        }
    }

    /// The observer node, while an eatr process runs (for subscribing to more services).
    pub fn ipc(&self) -> Option<&Ipc> {
        self.ipc.as_ref()
    }

    /// After the system stopped while this monitor was connected (so the supervisor could not
    /// remove the domain's last `/dev/shm` segment): removes it once no node at all is left.
    /// Dead nodes are never touched: an observer does not change a system. [`Self::poll`]
    /// calls it; a caller that opened ports on [`Self::ipc`] calls it again after dropping them.
    pub fn release_domain(&mut self) {
        if self.ipc.is_none()
            && self.release_pending
            && list_nodes(&self.options).is_ok_and(|n| n.is_empty())
        {
            let _ = cleanup_domain(&self.options);
            self.release_pending = false;
        }
    }

    /// Looks at the system now, waiting up to `timeout` for the health samples of live roles
    /// this monitor has none of yet. When no eatr process runs, the node and its subscribers
    /// are dropped, so an observer never keeps a stopped system's services alive.
    pub fn poll(&mut self, timeout: Duration) -> Result<Status, String> {
        let prefix = self.prefix.clone();
        let nodes = list_nodes(&self.options).map_err(|e| e.to_string())?;
        let shown_roles: Vec<Role> =
            self.required
                .iter()
                .copied()
                .chain(OPTIONAL_ROLES.into_iter().filter(|&r| {
                    !self.required.contains(&r) && node_of(&nodes, &prefix, r).is_some()
                }))
                .collect();
        let any_alive = nodes.iter().any(|n| {
            n.alive && n.name != self.own_node && n.name.starts_with(&format!("{prefix}."))
        });
        let alive: Vec<bool> = shown_roles
            .iter()
            .map(|&r| node_of(&nodes, &prefix, r).is_some_and(|n| n.alive))
            .collect();
        let mut reports: Vec<Option<AnyHealth>> = shown_roles
            .iter()
            .zip(&alive)
            .map(|(&role, &alive)| {
                let cached = self.reports.iter().find(|(r, _)| *r == role);
                cached.filter(|_| alive).map(|(_, h)| *h)
            })
            .collect();

        if !any_alive {
            self.subscribers.clear();
            if self.ipc.take().is_some() {
                self.release_pending = true;
            }
            self.release_domain();
        } else {
            self.subscribe(&shown_roles, &alive)?;
            self.read_reports(&shown_roles, &alive, &mut reports, timeout);
        }
        self.reports = shown_roles
            .iter()
            .zip(&reports)
            .filter_map(|(&role, report)| Some((role, (*report)?)))
            .collect();
        let roles = shown_roles
            .iter()
            .zip(reports)
            .map(|(&role, health)| report_of(&nodes, &prefix, role, health))
            .collect();
        Ok(summarise(
            &self.required,
            &prefix,
            &self.robot,
            &self.names,
            roles,
            any_alive,
        ))
    }

    /// Connects the observer node, when it is not, and subscribes to the health of every
    /// live shown role it has no subscriber for.
    fn subscribe(&mut self, shown_roles: &[Role], alive: &[bool]) -> Result<(), String> {
        if self.ipc.is_none() {
            self.release_pending = false;
            self.ipc =
                Some(Ipc::observer(&self.options, &self.own_node).map_err(|e| e.to_string())?);
        }
        let ipc = self.ipc.as_ref().expect("connected above");
        for (&role, _) in shown_roles.iter().zip(alive).filter(|(_, &a)| a) {
            if !self.subscribers.iter().any(|(r, _)| *r == role) {
                let subscriber =
                    HealthSubscriber::new(ipc, &self.prefix, role).map_err(|e| e.to_string())?;
                self.subscribers.push((role, subscriber));
            }
        }
        Ok(())
    }

    /// Takes the newest health sample of each live role into `reports`, waiting up to
    /// `timeout` while a live role has none yet.
    fn read_reports(
        &mut self,
        shown_roles: &[Role],
        alive: &[bool],
        reports: &mut [Option<AnyHealth>],
        timeout: Duration,
    ) {
        let deadline = monotonic_ns() + timeout.as_nanos() as u64;
        loop {
            for ((&role, report), _) in shown_roles
                .iter()
                .zip(reports.iter_mut())
                .zip(alive)
                .filter(|(_, &a)| a)
            {
                let sub = self.subscribers.iter_mut().find(|(r, _)| *r == role);
                if let Some((_, sub)) = sub {
                    if let Ok(Some(h)) = sub.latest() {
                        *report = Some(h);
                    }
                }
            }
            let waiting = reports.iter().zip(alive).any(|(r, &a)| a && r.is_none());
            if !waiting || monotonic_ns() > deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// The node of `role`. A restarted role may leave a dead node beside its live one: prefer
/// the live one.
fn node_of<'a>(nodes: &'a [NodeInfo], prefix: &str, role: Role) -> Option<&'a NodeInfo> {
    let name = node_name(prefix, role);
    nodes
        .iter()
        .filter(|n| n.name == name)
        .max_by_key(|n| n.alive)
}

/// `role` as its node and its health sample show it.
fn report_of(
    nodes: &[NodeInfo],
    prefix: &str,
    role: Role,
    health: Option<AnyHealth>,
) -> RoleReport {
    let node = node_of(nodes, prefix, role);
    RoleReport {
        role,
        alive: node.is_some_and(|n| n.alive),
        pid: health
            .map(|h| i64::from(h.common().pid))
            .or_else(|| node.and_then(|n| n.pid).map(i64::from)),
        health,
    }
}

/// The status of the shown `roles`: running when every required role is alive and says it
/// is ok or degraded.
fn summarise(
    required: &[Role],
    prefix: &str,
    robot: &str,
    names: &HealthNames,
    roles: Vec<RoleReport>,
    any_alive: bool,
) -> Status {
    let healthy = roles
        .iter()
        .filter(|r| required.contains(&r.role) && r.alive)
        .filter_map(RoleReport::common)
        .filter(|h| matches!(h.state(), Ok(RoleState::Ok | RoleState::Degraded)))
        .count();
    // The supervisor is shown only when it has a node: a dead one means roles run on without
    // it (started by hand, or outliving it) and nobody restarts them.
    let supervisor_dead = roles.iter().any(|r| r.role == Role::Supervisor && !r.alive);
    let state = if !any_alive {
        SystemState::Stopped
    } else if healthy == required.len() && !supervisor_dead {
        SystemState::Running
    } else {
        SystemState::Degraded
    };
    Status {
        state,
        service_prefix: prefix.to_string(),
        robot: robot.to_string(),
        roles,
        names: names.clone(),
        taken_ns: monotonic_ns(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eatr_shm_schema::health::{CaptureHealth, ExecutorHealth, PolicyHealth, ProprioHealth};
    use eatr_shm_schema::ZeroValid;

    fn healthy(role: Role) -> RoleReport {
        let mut health = match role {
            Role::Capture => AnyHealth::Capture(*CaptureHealth::zeroed_box()),
            Role::Proprio => AnyHealth::Proprio(*ProprioHealth::zeroed_box()),
            Role::Policy => AnyHealth::Policy(*PolicyHealth::zeroed_box()),
            _ => AnyHealth::Executor(*ExecutorHealth::zeroed_box()),
        };
        match &mut health {
            AnyHealth::Capture(h) => h.common.state = u32::from(RoleState::Ok),
            AnyHealth::Proprio(h) => h.common.state = u32::from(RoleState::Ok),
            AnyHealth::Policy(h) => h.common.state = u32::from(RoleState::Ok),
            AnyHealth::Executor(h) => h.common.state = u32::from(RoleState::Ok),
            _ => unreachable!("only required roles here"),
        }
        RoleReport {
            role,
            alive: true,
            pid: Some(1),
            health: Some(health),
        }
    }

    fn state_of(roles: Vec<RoleReport>) -> SystemState {
        summarise(
            &REQUIRED_ROLES,
            "eatr",
            "r",
            &HealthNames::default(),
            roles,
            true,
        )
        .state
    }

    #[test]
    fn a_system_whose_supervisor_died_is_not_running() {
        let required: Vec<RoleReport> = REQUIRED_ROLES.iter().map(|&r| healthy(r)).collect();
        assert_eq!(state_of(required.clone()), SystemState::Running);
        let supervisor = |alive| RoleReport {
            role: Role::Supervisor,
            alive,
            pid: Some(2),
            health: None,
        };
        let mut with_live = required.clone();
        with_live.push(supervisor(true));
        assert_eq!(state_of(with_live), SystemState::Running);
        let mut with_dead = required;
        with_dead.push(supervisor(false));
        assert_eq!(state_of(with_dead), SystemState::Degraded);
    }
}
