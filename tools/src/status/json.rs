//! `eatrctl status --json`: the status as scripts read it, by field name
//! (`tests/tests/multiprocess/status_fields.rs` pins the fields).
//!
//! The rounding of each number lives here, and the table and `eatrctl watch` show the numbers
//! through these functions too, so every view of a value agrees with the JSON.

use super::{RoleReport, Status};
use eatr_shm_schema::{AnyHealth, HealthCommon, HealthNames, Mode, Role, RoleState};
use serde_json::{json, Map, Value};

impl Status {
    /// The `--json` document.
    pub fn json(&self) -> Value {
        let roles: Map<String, Value> = self
            .roles
            .iter()
            .map(|r| {
                let entry = role_entry(r, self.taken_ns, &self.names);
                (r.role.as_str().to_string(), Value::Object(entry))
            })
            .collect();
        json!({
            "state": self.state.as_str(),
            "service_prefix": self.service_prefix,
            "robot": self.robot,
            "roles": roles,
        })
    }
}

/// One role's entry: liveness, and, with a health sample, its loop, output and counters.
fn role_entry(report: &RoleReport, now_ns: u64, names: &HealthNames) -> Map<String, Value> {
    let mut entry = Map::new();
    entry.insert("alive".into(), json!(report.alive));
    entry.insert("pid".into(), json!(report.pid));
    entry.insert("state".into(), json!(state_word(report)));
    match &report.health {
        None => {
            for key in ["rate_hz", "last_sample_age_ms"] {
                entry.insert(key.into(), Value::Null);
            }
        }
        Some(sample) => {
            let h = sample.common();
            entry.insert("rate_hz".into(), json!(rate_hz(h)));
            entry.insert(
                "last_sample_age_ms".into(),
                json!(last_sample_age_ms(h, now_ns)),
            );
            entry.insert(
                "health_age_ms".into(),
                json!(age_ms(now_ns, sample.header().t_ns)),
            );
            insert_loop_fields(&mut entry, h);
            if report.role == Role::Executor {
                entry.insert("tick".into(), json!(h.tick));
                entry.insert("epoch".into(), json!(h.epoch));
                entry.insert("mode".into(), json!(mode_word(h)));
            }
            if let Some(detail) = detail(h) {
                entry.insert("detail".into(), json!(detail));
            }
            if let AnyHealth::Policy(p) = sample {
                entry.insert("chunks".into(), json!(p.counters.chunks));
            }
            if let Some([p50, p99]) = latency_ms(report.role, h) {
                entry.insert("latency_ms_p50".into(), json!(p50));
                entry.insert("latency_ms_p99".into(), json!(p99));
            }
            entry.insert(
                "counters".into(),
                Value::Object(sample.counters_json(names)),
            );
        }
    }
    entry
}

/// The loop counts and the wake-up jitter.
fn insert_loop_fields(entry: &mut Map<String, Value>, h: &HealthCommon) {
    entry.insert("loop_count".into(), json!(h.loop_count));
    entry.insert("outputs".into(), json!(h.output_count));
    entry.insert("overruns".into(), json!(h.overruns));
    entry.insert("missed_ticks".into(), json!(h.missed_ticks));
    entry.insert("deadline_misses".into(), json!(h.deadline_misses));
    for (key, value) in [
        ("jitter_us_p50", h.jitter_us_p50),
        ("jitter_us_p99", h.jitter_us_p99),
        ("jitter_us_p999", h.jitter_us_p999),
        ("jitter_us_max", h.jitter_us_max),
    ] {
        entry.insert(key.into(), json!(jitter_us(value)));
    }
}

/// `state`: what the role says of itself; `silent` alive without a health sample, `absent`
/// not alive.
pub(super) fn state_word(report: &RoleReport) -> &'static str {
    match report.common() {
        None if report.alive => "silent",
        None => "absent",
        Some(h) => h.state().map_or("unknown", RoleState::as_str),
    }
}

/// The executor's mode, in words.
pub fn mode_word(h: &HealthCommon) -> &'static str {
    Mode::try_from(h.mode).map_or("unknown", Mode::as_str)
}

/// The detail line, when the role gave one.
pub(super) fn detail(h: &HealthCommon) -> Option<&str> {
    h.detail().filter(|d| !d.is_empty())
}

pub(super) fn rate_hz(h: &HealthCommon) -> f64 {
    round(h.output_rate_hz, 2)
}

/// Since the role's last main output; `None` before its first.
pub(super) fn last_sample_age_ms(h: &HealthCommon, now_ns: u64) -> Option<f64> {
    (h.last_output_t_ns != 0).then(|| age_ms(now_ns, h.last_output_t_ns))
}

fn age_ms(now_ns: u64, t_ns: u64) -> f64 {
    round(now_ns.saturating_sub(t_ns) as f64 / 1e6, 1)
}

/// A wake-up jitter percentile, as shown.
pub fn jitter_us(value: f32) -> f64 {
    round(f64::from(value), 1)
}

/// The main output's latency `[p50, p99]`, as shown: the policy's inference, capture's
/// capture-to-publish (V4L2) or render time; `None` for roles that measure none.
pub fn latency_ms(role: Role, h: &HealthCommon) -> Option<[f64; 2]> {
    (role == Role::Policy || h.latency_ms_p99 > 0.0).then(|| {
        [
            round(f64::from(h.latency_ms_p50), 3),
            round(f64::from(h.latency_ms_p99), 3),
        ]
    })
}

fn round(value: f64, digits: i32) -> f64 {
    let scale = 10f64.powi(digits);
    (value * scale).round() / scale
}
