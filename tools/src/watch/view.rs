//! What a frame shows, derived from the [`WatchModel`] alone: both outputs draw the same
//! [`View`], and tests check it without a system or a terminal.
//!
//! The counters come from the status's typed health samples; the executor's state topic,
//! when there is one, is preferred because it is fresher than health.

use super::meters::RateMeter;
use super::model::{ExecutorSnapshot, WatchModel};
use super::HISTORY_S;
use crate::status::{self, cell, Status};
use eatr_shm_schema::health::{ExecutorHealth, PolicyHealth, ProprioHealth};
use eatr_shm_schema::{AnyHealth, Mode, Role};

/// Everything a frame shows, as text and points.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// `running`, `degraded` or `stopped` (`unknown` before the first status).
    pub system: String,
    /// The status the roles table is drawn from.
    pub status: Option<Status>,
    /// The roles table: ROLE, ALIVE, PID, STATE, RATE_HZ, AGE_MS, DETAILS.
    pub roles: Vec<[String; 7]>,
    pub mode: Option<Mode>,
    /// Labelled values: the executor panel.
    pub executor: Vec<(String, String)>,
    /// Labelled values: rates and latencies.
    pub rates: Vec<(String, String)>,
    pub joint: JointView,
    /// A connection problem, shown instead of silently showing nothing.
    pub note: Option<String>,
}

/// The joint's plot: `(seconds before now, rad)` points.
#[derive(Debug, Clone, PartialEq)]
pub struct JointView {
    pub name: String,
    pub index: usize,
    pub commanded: Vec<(f64, f64)>,
    pub measured: Vec<(f64, f64)>,
    pub last_commanded: Option<f64>,
    pub last_measured: Option<f64>,
    /// Y range covering both series, with a margin; `[-1, 1]` without data.
    pub y_bounds: [f64; 2],
    pub span_s: f64,
}

/// The executor's health sample in `status`.
fn executor_health(status: Option<&Status>) -> Option<&ExecutorHealth> {
    match status?.health(Role::Executor)? {
        AnyHealth::Executor(e) => Some(e),
        _ => None,
    }
}

fn policy_health(status: Option<&Status>) -> Option<&PolicyHealth> {
    match status?.health(Role::Policy)? {
        AnyHealth::Policy(p) => Some(p),
        _ => None,
    }
}

fn proprio_health(status: Option<&Status>) -> Option<&ProprioHealth> {
    match status?.health(Role::Proprio)? {
        AnyHealth::Proprio(p) => Some(p),
        _ => None,
    }
}

impl WatchModel {
    /// The frame at `now_ns`.
    pub fn view(&self, now_ns: u64) -> View {
        let status = self.status.as_ref();
        let ex_alive = status.is_some_and(|s| s.alive(Role::Executor));
        let health = executor_health(status);
        // The state topic is fresher than health; health's mode when there is no state yet.
        let mode = self
            .executor
            .filter(|_| ex_alive)
            .and_then(|e| e.mode)
            .or_else(|| {
                health
                    .and_then(|h| Mode::try_from(h.common.mode).ok())
                    .filter(|_| ex_alive)
            });
        View {
            system: status.map_or("unknown", |s| s.state.as_str()).to_string(),
            status: self.status.clone(),
            roles: status.map(status::table_rows).unwrap_or_default(),
            mode,
            executor: self.executor_panel(mode, self.executor.filter(|_| ex_alive), health),
            rates: self.rates_panel(now_ns),
            joint: self.joint_view(now_ns),
            note: self.note.clone(),
        }
    }

    /// The executor panel: `state` is the state topic's newest sample, `health` the
    /// executor's health, each when there is one.
    fn executor_panel(
        &self,
        mode: Option<Mode>,
        state: Option<ExecutorSnapshot>,
        health: Option<&ExecutorHealth>,
    ) -> Vec<(String, String)> {
        let common = health.map(|h| &h.common);
        let counter = |read: fn(&ExecutorHealth) -> u64| cell(health.map(read));
        let per_s = |meter: &RateMeter| {
            // Executor time: the rate is per second of ticks, stale or not.
            meter
                .rate_hz(meter.last().map_or(0, |(t, _)| t))
                .map_or("-".to_string(), |r| format!("{r:.1}"))
        };
        let tick_epoch = match state {
            Some(e) => format!("{} / {}", e.tick, e.epoch),
            None => format!(
                "{} / {}",
                cell(common.map(|h| h.tick)),
                cell(common.map(|h| h.epoch))
            ),
        };
        let buffer = match state {
            Some(e) => format!(
                "{} ticks ({:.2} s)",
                e.buffer_depth_ticks,
                f64::from(e.buffer_depth_ticks) * e.tick_period_ns as f64 / 1e9
            ),
            None => format!("{} ticks", counter(|h| h.counters.buffer_depth_ticks)),
        };
        let last_chunk = state.map_or("-".to_string(), |e| {
            if e.last_chunk_obs_tick == 0 {
                "none yet".to_string()
            } else {
                format!(
                    "{} ({} ticks ago)",
                    e.last_chunk_obs_tick,
                    e.tick.saturating_sub(e.last_chunk_obs_tick)
                )
            }
        });
        let clamps = format!(
            "{}/{}/{}  ({}/{}/{} per s)",
            counter(|h| h.counters.clamps_pos),
            counter(|h| h.counters.clamps_vel),
            counter(|h| h.counters.clamps_acc),
            per_s(&self.clamps[0]),
            per_s(&self.clamps[1]),
            per_s(&self.clamps[2]),
        );
        let deadline_misses = format!(
            "{}  ({} per s)",
            counter(|h| h.common.deadline_misses),
            per_s(&self.deadline_misses)
        );
        let overruns = format!(
            "{} / {}",
            counter(|h| h.common.overruns),
            counter(|h| h.common.missed_ticks)
        );
        let chunks = format!(
            "{} / {}  safety trips {}",
            counter(|h| h.counters.chunks_accepted),
            counter(|h| h.counters.chunks_too_late),
            counter(|h| h.counters.safety_trips)
        );
        [
            (
                "mode",
                mode.map_or("-".to_string(), |m| m.as_str().to_uppercase()),
            ),
            ("tick / epoch", tick_epoch),
            ("buffer", buffer),
            ("last chunk obs_tick", last_chunk),
            ("clamps pos/vel/acc", clamps),
            ("deadline misses", deadline_misses),
            ("overruns / missed ticks", overruns),
            ("chunks accepted / too late", chunks),
        ]
        .into_iter()
        .map(|(label, value)| (label.to_string(), value))
        .collect()
    }

    /// The rates and latencies panel: the topics this watch reads, and the latencies the
    /// roles measure themselves.
    fn rates_panel(&self, now_ns: u64) -> Vec<(String, String)> {
        let status = self.status.as_ref();
        let age_ms = |t_ns: u64| format!("{:.1} ms", now_ns.saturating_sub(t_ns) as f64 / 1e6);
        let rate = |meter: &RateMeter| match meter.rate_hz(now_ns) {
            Some(hz) => format!("{hz:.1} Hz"),
            None => "-".to_string(),
        };
        let policy = policy_health(status);
        let latency = policy.and_then(|p| status::latency_ms(Role::Policy, &p.common));
        // A replaying proprio role has no bridge, so no reply or cycle times.
        let bridge = proprio_health(status)
            .map(|p| &p.counters)
            .filter(|c| c.replaying == 0);
        let jitter = executor_health(status).map(|e| &e.common);
        let jitter_cell = |read: fn(&eatr_shm_schema::HealthCommon) -> f32| {
            cell(jitter.map(|h| status::jitter_us(read(h))))
        };
        let mut rates = vec![
            (
                "executor/command".to_string(),
                format!(
                    "{}  age {}  seen {} lost {}",
                    rate(&self.commands),
                    self.last_command
                        .map_or("-".to_string(), |(t, _, _)| age_ms(t)),
                    self.commands_seen,
                    self.commands_lost
                ),
            ),
            (
                "executor/state".to_string(),
                format!(
                    "{}  age {}",
                    rate(&self.states),
                    self.executor.map_or("-".to_string(), |e| age_ms(e.t_ns))
                ),
            ),
            (
                "proprio/state".to_string(),
                format!(
                    "{}  age {}",
                    rate(&self.proprio),
                    self.last_measured
                        .map_or("-".to_string(), |(t, _)| age_ms(t))
                ),
            ),
            (
                "policy latency".to_string(),
                format!(
                    "p50 {} ms  p99 {} ms  chunks {}",
                    cell(latency.map(|l| l[0])),
                    cell(latency.map(|l| l[1])),
                    cell(policy.map(|p| p.counters.chunks))
                ),
            ),
            (
                "proprio reply".to_string(),
                format!(
                    "p99 {} us  cycle p99 {} us",
                    cell(bridge.map(|c| c.reply_latency_us_p99)),
                    cell(bridge.map(|c| c.cycle_cost_us_p99))
                ),
            ),
            (
                "executor jitter".to_string(),
                format!(
                    "p50 {} us  p99 {} us  max {} us",
                    jitter_cell(|h| h.jitter_us_p50),
                    jitter_cell(|h| h.jitter_us_p99),
                    jitter_cell(|h| h.jitter_us_max)
                ),
            ),
        ];
        if self.commands_wrong_dof > 0 {
            rates.push((
                "commands without joint".to_string(),
                self.commands_wrong_dof.to_string(),
            ));
        }
        rates
    }

    fn joint_view(&self, now_ns: u64) -> JointView {
        let x = |t_ns: u64| -(now_ns.saturating_sub(t_ns) as f64 / 1e9);
        let mut commanded = Vec::new();
        let mut measured = Vec::new();
        for s in self.history.samples() {
            if let Some(q) = s.commanded {
                commanded.push((x(s.t_ns), q));
            }
            if let Some(q) = s.measured {
                measured.push((x(s.t_ns), q));
            }
        }
        let (lo, hi) = commanded
            .iter()
            .chain(&measured)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(_, q)| {
                (lo.min(q), hi.max(q))
            });
        let y_bounds = if lo.is_finite() {
            // At least 0.01 rad tall, so a still joint is a flat line, not noise blown up.
            let margin = ((hi - lo) * 0.1).max(0.005);
            [lo - margin, hi + margin]
        } else {
            [-1.0, 1.0]
        };
        JointView {
            name: self.joint_name.clone(),
            index: self.joint,
            commanded,
            measured,
            last_commanded: self.in_effect.or(self.last_command.and_then(|c| c.2)),
            last_measured: self.last_measured.and_then(|m| m.1),
            y_bounds,
            span_s: HISTORY_S,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::watch::fixtures::{status_sample, with_executor};

    const MS: u64 = 1_000_000;
    const S: u64 = 1_000_000_000;

    #[test]
    fn clamp_rates_use_executor_time_and_the_view_shows_status_values() {
        let mut m = WatchModel::new(0, "a", 100 * MS);
        let mut status = status_sample();
        m.ingest_status(0, status.clone());
        // 10 ticks (1 s) later, 20 more position clamps; the same health twice counts once.
        with_executor(&mut status, |e| {
            e.common.tick = 110;
            e.counters.clamps_pos = 30;
        });
        m.ingest_status(S, status.clone());
        m.ingest_status(S + 200 * MS, status);
        let v = m.view(2 * S);
        assert_eq!(v.system, "running");
        assert_eq!(v.mode, Some(Mode::Running));
        let get = |items: &[(String, String)], k: &str| {
            items.iter().find(|(key, _)| key == k).unwrap().1.clone()
        };
        assert_eq!(
            get(&v.executor, "clamps pos/vel/acc"),
            "30/0/0  (20.0/0.0/0.0 per s)"
        );
        assert_eq!(get(&v.executor, "buffer"), "25 ticks");
        assert_eq!(
            get(&v.rates, "policy latency"),
            "p50 120.5 ms  p99 250.25 ms  chunks 3"
        );
        assert_eq!(
            get(&v.rates, "executor jitter"),
            "p50 10.0 us  p99 20.0 us  max 30.0 us"
        );
        assert_eq!(get(&v.rates, "proprio reply"), "p99 - us  cycle p99 - us");
        assert_eq!(v.roles.len(), 2);
        assert_eq!(v.roles[0][0], "executor");
        assert_eq!(v.roles[0][5], "3.0");
        assert!(v.roles[0][6].starts_with("mode=running tick=110"));
        // The state topic, when there is one, is fresher than health.
        m.ingest_executor_state(ExecutorSnapshot {
            t_ns: 2 * S,
            seq: 5,
            tick: 111,
            epoch: 1,
            mode: Some(Mode::Draining),
            buffer_depth_ticks: 12,
            tick_period_ns: 100 * MS,
            last_chunk_obs_tick: 101,
        });
        let v = m.view(2 * S);
        assert_eq!(v.mode, Some(Mode::Draining));
        assert_eq!(get(&v.executor, "buffer"), "12 ticks (1.20 s)");
        assert_eq!(
            get(&v.executor, "last chunk obs_tick"),
            "101 (10 ticks ago)"
        );
    }

    #[test]
    fn without_a_status_the_panels_show_dashes() {
        let v = WatchModel::new(0, "a", 100 * MS).view(S);
        assert_eq!(v.system, "unknown");
        assert!(v.roles.is_empty());
        assert_eq!(v.mode, None);
        assert!(v
            .executor
            .iter()
            .any(|(k, v)| k == "tick / epoch" && v == "- / -"));
    }
}
