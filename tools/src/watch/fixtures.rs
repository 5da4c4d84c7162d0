//! A status to feed the model in tests: what a running system's health says, typed, so the
//! tests build it as the roles do rather than as JSON.

use crate::status::{RoleReport, Status, SystemState};
use eatr_shm_schema::health::{ExecutorHealth, PolicyHealth};
use eatr_shm_schema::{AnyHealth, HealthNames, Mode, Role, RoleState, ZeroValid};

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;

/// A running system's status, taken at 10 s: an executor at tick 100 with 10 position
/// clamps and a policy with 3 chunks.
pub(super) fn status_sample() -> Status {
    let mut ex = ExecutorHealth::zeroed_box();
    ex.common.role = u32::from(Role::Executor);
    ex.common.pid = 7;
    ex.common.state = u32::from(RoleState::Ok);
    ex.common.output_rate_hz = 10.0;
    ex.common.last_output_t_ns = 10 * S - 3 * MS;
    ex.common.tick = 100;
    ex.common.epoch = 1;
    ex.common.mode = u32::from(Mode::Running);
    ex.common.deadline_misses = 2;
    ex.common.jitter_us_p50 = 10.0;
    ex.common.jitter_us_p99 = 20.0;
    ex.common.jitter_us_max = 30.0;
    ex.counters.clamps_pos = 10;
    ex.counters.buffer_depth_ticks = 25;
    let mut policy = PolicyHealth::zeroed_box();
    policy.common.role = u32::from(Role::Policy);
    policy.common.pid = 8;
    policy.common.state = u32::from(RoleState::Ok);
    policy.common.output_rate_hz = 5.0;
    policy.common.last_output_t_ns = 10 * S - 50 * MS;
    policy.common.latency_ms_p50 = 120.5;
    policy.common.latency_ms_p99 = 250.25;
    policy.common.set_detail("net");
    policy.counters.chunks = 3;
    let report = |role, pid, health| RoleReport {
        role,
        alive: true,
        pid: Some(pid),
        health: Some(health),
    };
    Status {
        state: SystemState::Running,
        service_prefix: "eatr".into(),
        robot: "r".into(),
        roles: vec![
            report(Role::Executor, 7, AnyHealth::Executor(*ex)),
            report(Role::Policy, 8, AnyHealth::Policy(*policy)),
        ],
        names: HealthNames::default(),
        taken_ns: 10 * S,
    }
}

/// Changes the executor's health sample in `status`.
pub(super) fn with_executor(status: &mut Status, mut change: impl FnMut(&mut ExecutorHealth)) {
    for r in &mut status.roles {
        if let Some(AnyHealth::Executor(e)) = &mut r.health {
            change(e);
        }
    }
}
