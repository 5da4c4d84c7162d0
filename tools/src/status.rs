//! `eatrctl status`: what runs, from iceoryx2 node liveness and each role's health sample.
//!
//! Exit codes: 0 every role runs and reports; 1 degraded (a role is missing, dead or silent);
//! 2 bad arguments or config; 3 no eatr process runs.

use eatr_rt_config::Config;
use eatr_shm_schema::ipc::{cleanup_domain, list_nodes, monotonic_ns, Ipc, IpcOptions, NodeInfo};
use eatr_shm_schema::services::node_name;
use eatr_shm_schema::{AnyHealth, HealthNames, HealthSubscriber, Mode, Role, RoleState};
use serde_json::{json, Map, Value};
use std::time::Duration;

/// Roles a running system must have.
pub const REQUIRED_ROLES: [Role; 4] = [Role::Capture, Role::Proprio, Role::Policy, Role::Executor];

/// The outcome of a status query.
pub struct Status {
    pub json: Value,
    pub exit_code: u8,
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
        let shown_roles: Vec<Role> = REQUIRED_ROLES
            .iter()
            .copied()
            .chain(
                [Role::Simrobot, Role::Task, Role::Supervisor]
                    .into_iter()
                    .filter(|&r| node_of(&nodes, &prefix, r).is_some()),
            )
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
            if self.ipc.is_none() {
                self.release_pending = false;
                self.ipc =
                    Some(Ipc::observer(&self.options, &self.own_node).map_err(|e| e.to_string())?);
            }
            let ipc = self.ipc.as_ref().expect("connected above");
            for (&role, _) in shown_roles.iter().zip(&alive).filter(|(_, &a)| a) {
                if !self.subscribers.iter().any(|(r, _)| *r == role) {
                    let subscriber =
                        HealthSubscriber::new(ipc, &prefix, role).map_err(|e| e.to_string())?;
                    self.subscribers.push((role, subscriber));
                }
            }
            let deadline = monotonic_ns() + timeout.as_nanos() as u64;
            loop {
                for ((&role, report), _) in shown_roles
                    .iter()
                    .zip(reports.iter_mut())
                    .zip(&alive)
                    .filter(|(_, &a)| a)
                {
                    let sub = self.subscribers.iter_mut().find(|(r, _)| *r == role);
                    if let Some((_, sub)) = sub {
                        if let Ok(Some(h)) = sub.latest() {
                            *report = Some(h);
                        }
                    }
                }
                let waiting = reports.iter().zip(&alive).any(|(r, &a)| a && r.is_none());
                if !waiting || monotonic_ns() > deadline {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        self.reports = shown_roles
            .iter()
            .zip(&reports)
            .filter_map(|(&role, report)| Some((role, (*report)?)))
            .collect();
        Ok(build(
            &prefix,
            &self.robot,
            &self.names,
            &nodes,
            &shown_roles,
            &reports,
            any_alive,
        ))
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

/// The status JSON and exit code from the nodes and health samples seen.
fn build(
    prefix: &str,
    robot: &str,
    names: &HealthNames,
    nodes: &[NodeInfo],
    shown_roles: &[Role],
    reports: &[Option<AnyHealth>],
    any_alive: bool,
) -> Status {
    let now = monotonic_ns();
    let mut roles = Map::new();
    let mut healthy = 0;
    for (&role, report) in shown_roles.iter().zip(reports) {
        let node = node_of(nodes, prefix, role);
        let alive = node.is_some_and(|n| n.alive);
        let mut entry = Map::new();
        entry.insert("alive".into(), json!(alive));
        entry.insert(
            "pid".into(),
            report
                .map(|h| json!(h.common().pid))
                .or_else(|| node.and_then(|n| n.pid).map(|p| json!(p)))
                .unwrap_or(Value::Null),
        );
        match report {
            None => {
                entry.insert(
                    "state".into(),
                    json!(if alive { "silent" } else { "absent" }),
                );
                for key in ["rate_hz", "last_sample_age_ms"] {
                    entry.insert(key.into(), Value::Null);
                }
            }
            Some(sample) => {
                let h = sample.common();
                let state = h.state().map_or("unknown", RoleState::as_str);
                if alive && matches!(h.state(), Ok(RoleState::Ok | RoleState::Degraded)) {
                    healthy += usize::from(REQUIRED_ROLES.contains(&role));
                }
                entry.insert("state".into(), json!(state));
                entry.insert("rate_hz".into(), json!(round(h.output_rate_hz, 2)));
                entry.insert(
                    "last_sample_age_ms".into(),
                    if h.last_output_t_ns == 0 {
                        Value::Null
                    } else {
                        json!(round(
                            now.saturating_sub(h.last_output_t_ns) as f64 / 1e6,
                            1
                        ))
                    },
                );
                entry.insert(
                    "health_age_ms".into(),
                    json!(round(
                        now.saturating_sub(sample.header().t_ns) as f64 / 1e6,
                        1
                    )),
                );
                entry.insert("loop_count".into(), json!(h.loop_count));
                entry.insert("outputs".into(), json!(h.output_count));
                entry.insert("overruns".into(), json!(h.overruns));
                entry.insert("missed_ticks".into(), json!(h.missed_ticks));
                entry.insert("deadline_misses".into(), json!(h.deadline_misses));
                entry.insert(
                    "jitter_us_p50".into(),
                    json!(round(f64::from(h.jitter_us_p50), 1)),
                );
                entry.insert(
                    "jitter_us_p99".into(),
                    json!(round(f64::from(h.jitter_us_p99), 1)),
                );
                entry.insert(
                    "jitter_us_p999".into(),
                    json!(round(f64::from(h.jitter_us_p999), 1)),
                );
                entry.insert(
                    "jitter_us_max".into(),
                    json!(round(f64::from(h.jitter_us_max), 1)),
                );
                if role == Role::Executor {
                    entry.insert("tick".into(), json!(h.tick));
                    entry.insert("epoch".into(), json!(h.epoch));
                    entry.insert(
                        "mode".into(),
                        json!(Mode::try_from(h.mode).map_or("unknown", Mode::as_str)),
                    );
                }
                if let Some(detail) = h.detail().filter(|d| !d.is_empty()) {
                    entry.insert("detail".into(), json!(detail));
                }
                let counters = sample.counters_json(names);
                if role == Role::Policy {
                    entry.insert(
                        "chunks".into(),
                        counters.get("chunks").cloned().unwrap_or(json!(0)),
                    );
                }
                // The policy's inference, capture's capture-to-publish (V4L2) or render time.
                if role == Role::Policy || h.latency_ms_p99 > 0.0 {
                    entry.insert(
                        "latency_ms_p50".into(),
                        json!(round(f64::from(h.latency_ms_p50), 3)),
                    );
                    entry.insert(
                        "latency_ms_p99".into(),
                        json!(round(f64::from(h.latency_ms_p99), 3)),
                    );
                }
                entry.insert("counters".into(), Value::Object(counters));
            }
        }
        roles.insert(role.as_str().into(), Value::Object(entry));
    }

    let (state, exit_code) = if !any_alive {
        ("stopped", 3)
    } else if healthy == REQUIRED_ROLES.len() {
        ("running", 0)
    } else {
        ("degraded", 1)
    };
    let json = json!({
        "state": state,
        "service_prefix": prefix,
        "robot": robot,
        "roles": roles,
    });
    Status { json, exit_code }
}

fn round(value: f64, digits: i32) -> f64 {
    let scale = 10f64.powi(digits);
    (value * scale).round() / scale
}

/// The human view: one line per role.
pub fn render_table(json: &Value) -> String {
    let mut out = format!(
        "eatr {}  prefix={}  robot={}\n",
        json["state"].as_str().unwrap_or("?").to_uppercase(),
        json["service_prefix"].as_str().unwrap_or("?"),
        json["robot"].as_str().unwrap_or("?"),
    );
    out.push_str(&format!(
        "{:<10} {:<5} {:>7} {:<9} {:>8} {:>8}  {}\n",
        "ROLE", "ALIVE", "PID", "STATE", "RATE_HZ", "AGE_MS", "DETAILS"
    ));
    if let Some(roles) = json["roles"].as_object() {
        for (name, r) in roles {
            let details = role_details(name, r);
            out.push_str(&format!(
                "{:<10} {:<5} {:>7} {:<9} {:>8} {:>8}  {}\n",
                name,
                if r["alive"].as_bool() == Some(true) {
                    "yes"
                } else {
                    "no"
                },
                text(&r["pid"]),
                text(&r["state"]),
                text(&r["rate_hz"]),
                text(&r["last_sample_age_ms"]),
                details
            ));
        }
    }
    out
}

/// A value as a table cell: `-` for null, strings without quotes.
pub fn text(v: &Value) -> String {
    match v {
        Value::Null => "-".to_string(),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// The DETAILS column of role `name` (an entry of the status JSON's `roles`).
pub fn role_details(name: &str, r: &Value) -> String {
    match name {
        "executor" if !r["tick"].is_null() => format!(
            "mode={} tick={} epoch={} overruns={} deadline_misses={} jitter_p99={}us clamps(pos/vel/acc)={}/{}/{} reanchors={}",
            text(&r["mode"]),
            text(&r["tick"]),
            text(&r["epoch"]),
            text(&r["overruns"]),
            text(&r["deadline_misses"]),
            text(&r["jitter_us_p99"]),
            text(&r["counters"]["clamps_pos"]),
            text(&r["counters"]["clamps_vel"]),
            text(&r["counters"]["clamps_acc"]),
            text(&r["counters"]["gap_reanchors"])
        ),
        "policy" if !r["chunks"].is_null() => format!(
            "{} chunks={} latency p50={}ms p99={}ms refused={}",
            r["detail"].as_str().unwrap_or("-"),
            text(&r["chunks"]),
            text(&r["latency_ms_p50"]),
            text(&r["latency_ms_p99"]),
            r["counters"]
                .as_object()
                .map(|c| c
                    .iter()
                    .filter(|(k, _)| k.starts_with("refused_"))
                    .filter_map(|(_, v)| v.as_u64())
                    .sum::<u64>())
                .unwrap_or(0)
        ),
        "task" if r["detail"].is_string() => format!(
            "{} switches={} refused={}",
            r["detail"].as_str().unwrap_or("-"),
            text(&r["counters"]["switches"]),
            text(&r["counters"]["progress_refused"])
        ),
        "supervisor" if r["counters"].is_object() => {
            let restarts: Vec<String> = r["counters"]
                .as_object()
                .into_iter()
                .flatten()
                .filter_map(|(k, v)| Some(format!("{}={v}", k.strip_prefix("restarts.")?)))
                .collect();
            format!("restarts {}", restarts.join(" "))
        }
        "proprio" if !r["counters"]["valid_joints"].is_null() => {
            let c = &r["counters"];
            // One word per bus: ok, passive, OFF, DOWN.
            let buses: Vec<String> = (0..eatr_shm_schema::MAX_BUSES)
                .map_while(|b| {
                    let state = c[format!("can{b}.bus_state")].as_u64()?;
                    let word = match state {
                        0 => "ok",
                        1 => "passive",
                        2 => "OFF",
                        _ => "DOWN",
                    };
                    let errors = c[format!("can{b}.decode_errors")].as_u64().unwrap_or(0);
                    Some(format!("can{b}={word}/{errors}"))
                })
                .collect();
            // A guard clamp is the executor breaking its invariant: loud, not a count among
            // many.
            let guard = match c["guard_clamps"].as_u64() {
                Some(n) if n > 0 => format!(" GUARD_CLAMPS={n} (executor broke its limits)"),
                _ => String::new(),
            };
            format!(
                "valid={} buses(state/decode_errors) {} reply p99={}us overruns={}{guard}",
                text(&c["valid_joints"]),
                buses.join(" "),
                text(&c["reply_latency_us_p99"]),
                text(&r["overruns"])
            )
        }
        "capture" if !r["counters"]["frames_dropped"].is_null() => {
            let c = &r["counters"];
            format!(
                "{} dropped={} duplicate={} stale={} pairing_failures={} decode_errors={} outages={} latency p50={}ms p99={}ms",
                r["detail"].as_str().unwrap_or("-"),
                text(&c["frames_dropped"]),
                text(&c["frames_duplicate"]),
                text(&c["frames_stale"]),
                text(&c["pairing_failures"]),
                text(&c["decode_errors"]),
                text(&c["outages"]),
                text(&r["latency_ms_p50"]),
                text(&r["latency_ms_p99"])
            )
        }
        // Replaying roles (capture, proprio) say what they play and how far they are.
        _ if r["detail"].as_str().is_some_and(|d| d.starts_with("replay ")) => {
            let c = &r["counters"];
            let sent = c["frames_sent"].as_u64().or(c["states_sent"].as_u64());
            let skipped = c["frames_skipped_late"]
                .as_u64()
                .or(c["states_skipped_late"].as_u64());
            format!(
                "{} sent={} skipped_late={}",
                r["detail"].as_str().unwrap_or("-"),
                sent.map_or("-".into(), |v| v.to_string()),
                skipped.map_or("-".into(), |v| v.to_string())
            )
        }
        _ if !r["overruns"].is_null() => format!(
            "overruns={} jitter_p99={}us",
            text(&r["overruns"]),
            text(&r["jitter_us_p99"])
        ),
        _ => String::new(),
    }
}
