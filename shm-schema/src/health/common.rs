//! The fields every role's health carries: who, how its loop runs, its main output.

use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;

use crate::{write_text, Role, RoleState, UnknownWireValue};

/// Capacity of [`HealthCommon::detail`], in bytes.
pub const DETAIL_BYTES: usize = 64;

/// A role's identity, loop timing and output rate; the first part of every role's health.
///
/// Fields that do not apply to a role are zero (for example `tick` outside the executor).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("eatr::HealthCommon")]
pub struct HealthCommon {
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
    /// Rate of the main output over the last ~2 s, in Hz.
    pub output_rate_hz: f64,
    /// Late wake-ups of a periodic loop.
    pub overruns: u64,
    /// Periods skipped because of late wake-ups.
    pub missed_ticks: u64,
    /// Deadlines missed (executor: chunk deadline; policy: inference over its period).
    pub deadline_misses: u64,
    /// Executor tick (executor only).
    pub tick: u64,
    /// Executor epoch (executor, policy).
    pub epoch: u32,
    /// Bytes used in `detail`.
    pub detail_len: u32,
    /// Wake-up lateness of a periodic loop, in µs, since the role started.
    pub jitter_us_p50: f32,
    pub jitter_us_p99: f32,
    pub jitter_us_p999: f32,
    pub jitter_us_max: f32,
    /// Main-output latency, in ms (policy: observation to chunk ready; capture: render,
    /// decode, or exposure to publish).
    pub latency_ms_p50: f32,
    pub latency_ms_p99: f32,
    /// What the role runs, in words (policy: model id and backbone), UTF-8, zero-padded.
    pub detail: [u8; DETAIL_BYTES],
}

impl HealthCommon {
    pub fn role(&self) -> Result<Role, UnknownWireValue> {
        Role::try_from(self.role)
    }

    pub fn state(&self) -> Result<RoleState, UnknownWireValue> {
        RoleState::try_from(self.state)
    }

    /// Sets `detail`, truncated at a character boundary to its capacity.
    pub fn set_detail(&mut self, text: &str) {
        self.detail_len = write_text(&mut self.detail, text);
    }

    /// `detail`, when it is valid UTF-8.
    pub fn detail(&self) -> Option<&str> {
        crate::read_text(&self.detail, self.detail_len)
    }
}

/// The names the counters of a health sample are shown with: the sample carries per-joint
/// and per-bus counters by index, the config knows their names.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct HealthNames {
    /// Joint names in the robot's joint order.
    pub joints: Vec<String>,
    /// CAN bus names in the config's bus order.
    pub buses: Vec<String>,
}
