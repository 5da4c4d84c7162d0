//! `eatrctl status --json` keeps its fields: scripts read them by name
//! (`r["counters"]["clamps_pos"]`), so a refactor of how roles report must not rename or drop
//! one. The pinned lists below are the fields of a running simulated system (the replay
//! policy, the task sequencer) as of the role runtime; per-joint and per-bus counters are
//! pinned by pattern. A new field is fine — add it here; a missing one fails.

use std::collections::BTreeSet;
use std::time::Duration;

use eatr_tests::{wait_for, TestSystem};
use serde_json::Value;

/// Top-level fields of every role entry with a health sample.
const ROLE_FIELDS: &[&str] = &[
    "alive",
    "counters",
    "deadline_misses",
    "health_age_ms",
    "jitter_us_max",
    "jitter_us_p50",
    "jitter_us_p99",
    "jitter_us_p999",
    "last_sample_age_ms",
    "loop_count",
    "missed_ticks",
    "outputs",
    "overruns",
    "pid",
    "rate_hz",
    "state",
];

/// Further top-level fields by role.
const EXTRA_FIELDS: &[(&str, &[&str])] = &[
    ("executor", &["epoch", "mode", "tick"]),
    (
        "policy",
        &["chunks", "detail", "latency_ms_p50", "latency_ms_p99"],
    ),
    ("capture", &["latency_ms_p50", "latency_ms_p99"]),
    ("task", &["detail"]),
];

/// Counters by role (per-joint and per-bus ones are checked by pattern).
const COUNTERS: &[(&str, &[&str])] = &[
    (
        "executor",
        &[
            "buffer_depth_ticks",
            "chunks_accepted",
            "chunks_invalid",
            "chunks_stale_epoch",
            "chunks_too_late",
            "chunks_too_soon",
            "clamps_acc",
            "clamps_pos",
            "clamps_vel",
            "command_send_failures",
            "control_requests",
            "instruction_id",
            "log_records_dropped",
            "mode_changes",
            "rows_skipped",
            "safety_trips",
            "gap_reanchors",
            "bridge_holds",
            "safe_latches",
        ],
    ),
    (
        "proprio",
        &[
            "commands_received",
            "commands_wrong_dof",
            "cycle_cost_us_p50",
            "cycle_cost_us_p99",
            "hold_cycles",
            "non_finite_holds",
            "out_of_range_fields",
            "reply_latency_us_p50",
            "reply_latency_us_p99",
            "rx_queue_overflow",
            "states_published",
            "transmit_us_p50",
            "transmit_us_p99",
            "valid_joints",
            "guard_clamps",
            "guard_refused",
        ],
    ),
    (
        "policy",
        &[
            "chunks",
            "refused_frame_state_skew",
            "refused_no_executor_state",
            "refused_no_frame",
            "refused_no_state",
            "refused_stale_frame",
            "refused_stale_state",
        ],
    ),
    ("capture", &["frames_sent", "occluded", "send_failures"]),
    (
        "simrobot",
        &[
            "commands",
            "fault_requests",
            "frames_undecodable",
            "imu_frames",
            "imu_send_errors",
            "replies",
            "replies_corrupted",
            "replies_dropped",
            "special_frames",
        ],
    ),
    (
        "task",
        &[
            "instruction_refusals",
            "instruction_requests",
            "progress_refused",
            "progress_requests",
            "receive_errors",
            "subtask",
            "switches",
        ],
    ),
];

/// Per-bus counters of the bridge, `<bus>.<name>`.
const BUS_COUNTERS: &[&str] = &[
    "bus_state",
    "decode_errors",
    "error_frames",
    "frames_rx",
    "frames_tx",
    "load_permille",
    "recoveries",
    "reply_timeouts",
    "tx_queue_full",
];

fn keys(value: &Value) -> BTreeSet<String> {
    value
        .as_object()
        .map(|o| o.keys().cloned().collect())
        .unwrap_or_default()
}

#[test]
fn status_json_keeps_every_field_scripts_read() {
    let task = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/tasks/bottle-to-basket.toml"
    );
    let mut sys = TestSystem::new("fields", |t| t);
    sys.spawn_eatrd_logged(&["up", "--sim", "--task", task]);
    let json = wait_for(Duration::from_secs(60), || {
        let (_, json) = sys.status();
        let roles = &json["roles"];
        let all = [
            "capture",
            "executor",
            "policy",
            "proprio",
            "simrobot",
            "task",
            "supervisor",
        ]
        .iter()
        .all(|r| roles[r]["state"] == "ok" || roles[r]["state"] == "degraded");
        (all && roles["executor"]["mode"] == "running").then_some(json)
    })
    .unwrap_or_else(|| panic!("not running: {:?}\n{}", sys.status(), sys.log_tail(40)));
    for field in ["state", "service_prefix", "robot", "roles"] {
        assert!(!json[field].is_null(), "top-level field {field} missing");
    }
    let mut missing = Vec::new();
    for (role, entry) in json["roles"].as_object().expect("roles") {
        let have = keys(entry);
        let extra = EXTRA_FIELDS
            .iter()
            .find(|(r, _)| r == role)
            .map_or(&[][..], |(_, f)| f);
        for field in ROLE_FIELDS.iter().chain(extra) {
            if !have.contains(*field) {
                missing.push(format!("roles.{role}.{field}"));
            }
        }
        let counters = keys(&entry["counters"]);
        let pinned = COUNTERS
            .iter()
            .find(|(r, _)| r == role)
            .map_or(&[][..], |(_, c)| c);
        for counter in pinned {
            if !counters.contains(*counter) {
                missing.push(format!("roles.{role}.counters.{counter}"));
            }
        }
        if role == "proprio" {
            for bus in ["can0", "can1", "can2", "can3"] {
                for counter in BUS_COUNTERS {
                    if !counters.contains(&format!("{bus}.{counter}")) {
                        missing.push(format!("roles.proprio.counters.{bus}.{counter}"));
                    }
                }
            }
        }
        if role == "supervisor" {
            for child in [
                "capture", "executor", "policy", "proprio", "simrobot", "task",
            ] {
                if !counters.contains(&format!("restarts.{child}")) {
                    missing.push(format!("roles.supervisor.counters.restarts.{child}"));
                }
            }
        }
    }
    assert!(
        missing.is_empty(),
        "fields gone from status --json: {missing:#?}"
    );
    // Per-joint clamp counters appear under the documented pattern when there are any.
    for name in keys(&json["roles"]["executor"]["counters"]) {
        if name.contains('.') {
            let (kind, joint) = name.split_once('.').expect("dotted");
            assert!(
                matches!(kind, "clamp_pos" | "clamp_vel" | "clamp_acc"),
                "unexpected per-joint counter {name}"
            );
            assert!(!joint.is_empty());
        }
    }
}
