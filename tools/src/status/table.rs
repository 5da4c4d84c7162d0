//! The human view of a status: one line per role, and in its DETAILS column the counters an
//! operator of that role looks at first. `eatrctl watch` draws the same rows.

use super::json::{detail, last_sample_age_ms, rate_hz, state_word};
use super::{jitter_us, latency_ms, mode_word, RoleReport, Status};
use eatr_shm_schema::health::{
    CaptureHealth, ExecutorHealth, PolicyHealth, ProprioHealth, RemoteHealth, SupervisorHealth,
    TaskHealth,
};
use eatr_shm_schema::{AnyHealth, HealthCommon, HealthNames, Role, MAX_BUSES};
use serde_json::Value;

/// The human view: one line per role.
pub fn render_table(status: &Status) -> String {
    render(
        status.state.as_str(),
        &status.service_prefix,
        &status.robot,
        &table_rows(status),
    )
}

/// The table before any status was taken: no state, no roles.
pub fn render_empty_table() -> String {
    render("?", "?", "?", &[])
}

fn render(state: &str, prefix: &str, robot: &str, rows: &[[String; 7]]) -> String {
    let mut out = format!(
        "eatr {}  prefix={prefix}  robot={robot}\n",
        state.to_uppercase()
    );
    out.push_str(&format!(
        "{:<10} {:<5} {:>7} {:<9} {:>8} {:>8}  {}\n",
        "ROLE", "ALIVE", "PID", "STATE", "RATE_HZ", "AGE_MS", "DETAILS"
    ));
    for [role, alive, pid, state, rate, age, details] in rows {
        out.push_str(&format!(
            "{role:<10} {alive:<5} {pid:>7} {state:<9} {rate:>8} {age:>8}  {details}\n"
        ));
    }
    out
}

/// The table's rows, by role name (the order of the JSON's `roles`): ROLE, ALIVE, PID, STATE,
/// RATE_HZ, AGE_MS, DETAILS.
pub fn table_rows(status: &Status) -> Vec<[String; 7]> {
    let mut reports: Vec<&RoleReport> = status.roles.iter().collect();
    reports.sort_by_key(|r| r.role.as_str());
    reports
        .into_iter()
        .map(|r| {
            let h = r.common();
            [
                r.role.as_str().to_string(),
                if r.alive { "yes" } else { "no" }.to_string(),
                cell(r.pid),
                state_word(r).to_string(),
                cell(h.map(rate_hz)),
                cell(h.and_then(|h| last_sample_age_ms(h, status.taken_ns))),
                // Details carry text other processes wrote (subtask names, files).
                crate::printable::printable(&role_details(r, &status.names)).into_owned(),
            ]
        })
        .collect()
}

/// A value as a table cell, written as the JSON writes it (`20.0`, not `20`): `-` for none
/// (and for a number JSON cannot hold).
pub fn cell(value: impl Into<Value>) -> String {
    match value.into() {
        Value::Null => "-".to_string(),
        Value::String(s) => s,
        other => other.to_string(),
    }
}

/// The DETAILS column of a role: its own counters with a health sample, nothing without.
fn role_details(report: &RoleReport, names: &HealthNames) -> String {
    let Some(sample) = &report.health else {
        return String::new();
    };
    let h = sample.common();
    match sample {
        AnyHealth::Executor(e) => executor_details(e),
        AnyHealth::Policy(p) => policy_details(p),
        AnyHealth::Task(t) if detail(h).is_some() => task_details(t),
        AnyHealth::Supervisor(s) => supervisor_details(s),
        AnyHealth::Remote(r) => remote_details(r),
        AnyHealth::Proprio(p) if p.counters.replaying == 0 => proprio_details(p, names),
        AnyHealth::Capture(c) if c.counters.source == 1 => v4l2_capture_details(c),
        // Replaying roles (capture, proprio) say what they play and how far they are.
        _ if detail(h).is_some_and(|d| d.starts_with("replay ")) => replay_details(sample),
        // The MuJoCo world (simrobot: episode, simulated time, task truth; capture: render).
        _ if detail(h).is_some_and(|d| d.starts_with("mujoco ")) => format!(
            "{} overruns={} jitter_p99={}us",
            detail(h).unwrap_or("-"),
            h.overruns,
            cell(jitter_us(h.jitter_us_p99))
        ),
        _ => format!(
            "overruns={} jitter_p99={}us",
            h.overruns,
            cell(jitter_us(h.jitter_us_p99))
        ),
    }
}

fn executor_details(e: &ExecutorHealth) -> String {
    let (h, c) = (&e.common, &e.counters);
    // A latched SAFE first: it is what the operator must act on.
    let latch = detail(h).map(|d| format!("{d}; ")).unwrap_or_default();
    format!(
        "{latch}mode={} tick={} epoch={} overruns={} deadline_misses={} jitter_p99={}us clamps(pos/vel/acc)={}/{}/{} reanchors={}",
        mode_word(h),
        h.tick,
        h.epoch,
        h.overruns,
        h.deadline_misses,
        cell(jitter_us(h.jitter_us_p99)),
        c.clamps_pos,
        c.clamps_vel,
        c.clamps_acc,
        c.gap_reanchors
    )
}

fn policy_details(p: &PolicyHealth) -> String {
    let c = &p.counters;
    let refused = c.refused_no_executor_state
        + c.refused_no_state
        + c.refused_no_frame
        + c.refused_stale_state
        + c.refused_stale_frame
        + c.refused_frame_state_skew;
    let [p50, p99] = latencies(Role::Policy, &p.common);
    format!(
        "{} chunks={} latency p50={p50}ms p99={p99}ms refused={refused}",
        detail(&p.common).unwrap_or("-"),
        c.chunks,
    )
}

/// The link: its state and peer (the detail line), what it lost and refused.
fn remote_details(r: &RemoteHealth) -> String {
    let c = &r.counters;
    let mut line = format!(
        "{} lost={} stale={} refused={} tls_refused={} link_losses={} reconnects={} overruns={}",
        detail(&r.common).unwrap_or("-"),
        c.messages_lost,
        c.messages_stale,
        c.decode_errors,
        c.peers_refused,
        c.link_losses,
        c.reconnects,
        r.common.overruns
    );
    // The robot's side: what the link adds to the policy's latency.
    if c.obs_to_chunk_us_p50 > 0 {
        line += &format!(
            " obs->chunk p50={:.1}ms p99={:.1}ms",
            c.obs_to_chunk_us_p50 as f64 / 1000.0,
            c.obs_to_chunk_us_p99 as f64 / 1000.0
        );
    }
    if c.stereo_sent > 0 {
        line += &format!(
            " stereo={:.1}KB/pair",
            c.stereo_bytes_sent as f64 / c.stereo_sent as f64 / 1000.0
        );
    }
    line
}

fn task_details(t: &TaskHealth) -> String {
    format!(
        "{} switches={} refused={}",
        detail(&t.common).unwrap_or("-"),
        t.counters.switches,
        t.counters.progress_refused
    )
}

/// Restarts of each role the supervisor runs, by role name.
fn supervisor_details(s: &SupervisorHealth) -> String {
    let c = &s.counters;
    let mut restarts: Vec<(&str, u64)> = Role::ALL
        .iter()
        .map(|&role| (role, u32::from(role) as usize))
        .filter(|&(_, slot)| slot < c.restarts.len() && c.running_mask & (1 << slot) != 0)
        .map(|(role, slot)| (role.as_str(), c.restarts[slot]))
        .collect();
    restarts.sort_unstable();
    let restarts: Vec<String> = restarts.iter().map(|(r, n)| format!("{r}={n}")).collect();
    format!("restarts {}", restarts.join(" "))
}

fn proprio_details(p: &ProprioHealth, names: &HealthNames) -> String {
    let c = &p.counters;
    // One word per bus, under the config's name for it: ok, passive, OFF, DOWN.
    let buses: Vec<String> = names
        .buses
        .iter()
        .zip(&c.buses)
        .take(MAX_BUSES)
        .map(|(name, bus)| {
            let word = match bus.bus_state {
                0 => "ok",
                1 => "passive",
                2 => "OFF",
                _ => "DOWN",
            };
            format!("{name}={word}/{}", bus.decode_errors)
        })
        .collect();
    // A guard clamp is the executor breaking its invariant: loud, not a count among many.
    let guard = match c.guard_clamps {
        0 => String::new(),
        n => format!(" GUARD_CLAMPS={n} (executor broke its limits)"),
    };
    format!(
        "valid={} buses(state/decode_errors) {} reply p99={}us overruns={}{guard}",
        c.valid_joints,
        buses.join(" "),
        c.reply_latency_us_p99,
        p.common.overruns
    )
}

fn v4l2_capture_details(capture: &CaptureHealth) -> String {
    let c = &capture.counters;
    let [p50, p99] = latencies(Role::Capture, &capture.common);
    format!(
        "{} dropped={} duplicate={} stale={} pairing_failures={} decode_errors={} outages={} latency p50={p50}ms p99={p99}ms",
        detail(&capture.common).unwrap_or("-"),
        c.frames_dropped,
        c.frames_duplicate,
        c.frames_stale,
        c.pairing_failures,
        c.decode_errors,
        c.outages,
    )
}

/// What a replay sent and skipped as late, where the role counts them.
fn replay_details(sample: &AnyHealth) -> String {
    let (sent, skipped) = match sample {
        AnyHealth::Capture(c) => (
            Some(c.counters.frames_sent),
            // Counted by the replay source (a simulated one counts none).
            (c.counters.source != 0).then_some(c.counters.frames_skipped_late),
        ),
        AnyHealth::Proprio(p) if p.counters.replaying != 0 => (
            Some(p.counters.states_sent),
            Some(p.counters.states_skipped_late),
        ),
        _ => (None, None),
    };
    format!(
        "{} sent={} skipped_late={}",
        detail(sample.common()).unwrap_or("-"),
        cell(sent),
        cell(skipped)
    )
}

/// The latency cells of `role`: `-` where it measures none.
fn latencies(role: Role, h: &HealthCommon) -> [String; 2] {
    match latency_ms(role, h) {
        Some([p50, p99]) => [cell(p50), cell(p99)],
        None => ["-".to_string(), "-".to_string()],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::status::SystemState;
    use eatr_shm_schema::ZeroValid;

    fn status(roles: Vec<RoleReport>) -> Status {
        Status {
            state: SystemState::Degraded,
            service_prefix: "eatr".into(),
            robot: "r".into(),
            roles,
            names: HealthNames {
                joints: vec!["a".into()],
                buses: vec!["can0".into(), "can1".into(), "aux".into()],
            },
            taken_ns: 1_000_000_000,
        }
    }

    fn report(role: Role, health: Option<AnyHealth>) -> RoleReport {
        RoleReport {
            role,
            alive: true,
            pid: Some(9),
            health,
        }
    }

    #[test]
    fn rows_are_by_role_name_and_details_come_from_typed_counters() {
        let mut proprio = ProprioHealth::zeroed_box();
        proprio.counters.valid_joints = 1;
        proprio.counters.buses[0].decode_errors = 5;
        proprio.counters.buses[1].bus_state = 2;
        proprio.counters.guard_clamps = 2;
        let mut capture = CaptureHealth::zeroed_box();
        capture.counters.source = 2;
        capture.counters.frames_sent = 7;
        capture.counters.frames_skipped_late = 1;
        capture.common.set_detail("replay rec");
        let mut supervisor = SupervisorHealth::zeroed_box();
        supervisor.counters.running_mask =
            (1 << u32::from(Role::Policy)) | (1 << u32::from(Role::Capture));
        supervisor.counters.restarts[u32::from(Role::Policy) as usize] = 3;
        let rows = table_rows(&status(vec![
            report(Role::Proprio, Some(AnyHealth::Proprio(*proprio))),
            report(Role::Capture, Some(AnyHealth::Capture(*capture))),
            report(Role::Supervisor, Some(AnyHealth::Supervisor(*supervisor))),
            report(Role::Executor, None),
        ]));
        let names: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
        assert_eq!(names, ["capture", "executor", "proprio", "supervisor"]);
        assert_eq!(rows[0][6], "replay rec sent=7 skipped_late=1");
        assert_eq!(rows[1][3], "silent");
        assert_eq!(rows[1][6], "");
        // Every configured bus under its config name, whatever the name.
        assert_eq!(
            rows[2][6],
            "valid=1 buses(state/decode_errors) can0=ok/5 can1=OFF/0 aux=ok/0 reply p99=0us \
             overruns=0 GUARD_CLAMPS=2 (executor broke its limits)"
        );
        assert_eq!(rows[3][6], "restarts capture=0 policy=3");
    }

    #[test]
    fn cells_write_numbers_as_the_json_does() {
        assert_eq!(cell(20.0), "20.0");
        assert_eq!(cell(f64::NAN), "-");
        assert_eq!(cell(None::<u64>), "-");
        assert_eq!(cell(Some(7u64)), "7");
    }
}
