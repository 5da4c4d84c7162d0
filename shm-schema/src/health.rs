//! `eatr/health/<role>`: each role's liveness, rates, latencies and counters.

use iceoryx2::prelude::ZeroCopySend;

use crate::{read_name, write_text, Role, RoleState, SampleHeader, UnknownWireValue};

/// Capacity of [`HealthReport::detail`], in bytes.
pub const DETAIL_BYTES: usize = 64;
/// Named counters a health sample can carry.
pub const MAX_COUNTERS: usize = 128;
/// Bytes of a counter name.
pub const COUNTER_NAME_BYTES: usize = 40;

/// One named, cumulative counter (e.g. `chunks_stale_epoch`, `clamp_vel.left_knee`).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::Counter")]
pub struct Counter {
    /// Zero-padded ASCII name.
    pub name: [u8; COUNTER_NAME_BYTES],
    pub value: u64,
}

/// A role's health, published every `ipc.health_period_ms`.
///
/// Fields that do not apply to a role are zero (for example `tick` outside the executor).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::HealthReport")]
pub struct HealthReport {
    pub header: SampleHeader,
    /// [`Role`] as `u32`.
    pub role: u32,
    /// Process id.
    pub pid: u32,
    /// [`RoleState`] as `u32`.
    pub state: u32,
    /// Executor [`crate::Mode`] as `u32` (executor only).
    pub mode: u32,
    /// When the role started, `CLOCK_MONOTONIC` ns.
    pub started_t_ns: u64,
    /// Iterations of the role's main loop.
    pub loop_count: u64,
    /// Samples of the role's main output sent.
    pub output_count: u64,
    /// When the last main output was sent, `CLOCK_MONOTONIC` ns (0 = never).
    pub last_output_t_ns: u64,
    /// Rate of the main output over the last health period, in Hz.
    pub output_rate_hz: f64,
    /// Late wake-ups of a periodic loop.
    pub overruns: u64,
    /// Periods skipped because of late wake-ups.
    pub missed_ticks: u64,
    /// Deadlines missed (executor: chunk deadline; policy: inference over its period).
    pub deadline_misses: u64,
    /// Executor tick (executor only).
    pub tick: u64,
    /// Executor epoch.
    pub epoch: u32,
    /// Counters in use.
    pub n_counters: u32,
    /// Wake-up lateness of a periodic loop, in µs (median, 99th percentile, maximum) since
    /// the role started.
    pub jitter_us_p50: f32,
    pub jitter_us_p99: f32,
    pub jitter_us_max: f32,
    /// Main-output latency, in ms (policy: observation to chunk ready).
    pub latency_ms_p50: f32,
    pub latency_ms_p99: f32,
    /// Wake-up lateness, 99.9th percentile, in µs.
    pub jitter_us_p999: f32,
    /// Bytes used in `detail`.
    pub detail_len: u32,
    /// What the role runs, in words (policy: model id and backbone), UTF-8, zero-padded.
    pub detail: [u8; DETAIL_BYTES],
    /// Reserved, zero.
    pub reserved: u32,
    pub counters: [Counter; MAX_COUNTERS],
}

impl HealthReport {
    pub fn role(&self) -> Result<Role, UnknownWireValue> {
        Role::try_from(self.role)
    }

    pub fn state(&self) -> Result<RoleState, UnknownWireValue> {
        RoleState::try_from(self.state)
    }

    /// Appends a counter; returns `false` (and stores nothing) when full.
    pub fn push_counter(&mut self, name: &str, value: u64) -> bool {
        let index = self.n_counters as usize;
        if index >= MAX_COUNTERS {
            return false;
        }
        write_text(&mut self.counters[index].name, name);
        self.counters[index].value = value;
        self.n_counters += 1;
        true
    }

    /// Sets `detail`, truncated at a character boundary to its capacity.
    pub fn set_detail(&mut self, text: &str) {
        self.detail_len = write_text(&mut self.detail, text);
    }

    /// `detail`, when it is valid UTF-8.
    pub fn detail(&self) -> Option<&str> {
        crate::read_text(&self.detail, self.detail_len)
    }

    /// The counters in use as `(name, value)`.
    pub fn counters(&self) -> impl Iterator<Item = (&str, u64)> {
        self.counters[..(self.n_counters as usize).min(MAX_COUNTERS)]
            .iter()
            .map(|c| (read_name(&c.name), c.value))
    }

    /// The value of counter `name`.
    pub fn counter(&self, name: &str) -> Option<u64> {
        self.counters().find(|(n, _)| *n == name).map(|(_, v)| v)
    }
}
