//! `[ipc]`: how the system is named in shared memory. Kept apart because two systems on one
//! machine differ only here.

use serde::{Deserialize, Serialize};

use crate::validate::Problems;

/// Shared-memory naming.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IpcConfig {
    /// First component of every service and node name (`<prefix>/camera/stereo`). Two eatr
    /// systems on one machine (or two parallel tests) must use different prefixes.
    #[serde(default = "default_service_prefix")]
    pub service_prefix: String,
    /// Prefix of iceoryx2's files in `/dev/shm` (iceoryx2's default is `iox2_`). Give a
    /// second system on the same machine its own prefix too.
    #[serde(default = "default_iceoryx2_prefix")]
    pub iceoryx2_prefix: String,
    /// Period of every role's health sample on `<prefix>/health/<role>`, in ms.
    #[serde(default = "default_health_period_ms")]
    pub health_period_ms: u64,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            service_prefix: default_service_prefix(),
            iceoryx2_prefix: default_iceoryx2_prefix(),
            health_period_ms: default_health_period_ms(),
        }
    }
}

fn default_service_prefix() -> String {
    "eatr".into()
}
fn default_iceoryx2_prefix() -> String {
    "iox2_".into()
}
fn default_health_period_ms() -> u64 {
    200
}

impl IpcConfig {
    /// Problems of `[ipc]`: prefixes iceoryx2 accepts, a sane health period.
    pub(crate) fn validate(&self, p: &mut Problems) {
        let ipc = self;
        let prefix_ok = !ipc.service_prefix.is_empty()
            && ipc.service_prefix.len() <= 64
            && ipc
                .service_prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !prefix_ok {
            p.push(
                "ipc.service_prefix",
                format!(
                    "must be 1..=64 characters of [A-Za-z0-9_-], got {:?}",
                    ipc.service_prefix
                ),
            );
        }
        let iox_ok = !ipc.iceoryx2_prefix.is_empty()
            && ipc.iceoryx2_prefix.len() <= 32
            && ipc
                .iceoryx2_prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !iox_ok {
            p.push(
                "ipc.iceoryx2_prefix",
                format!(
                    "must be 1..=32 characters of [A-Za-z0-9_-], got {:?}",
                    ipc.iceoryx2_prefix
                ),
            );
        }
        if ipc.health_period_ms == 0 || ipc.health_period_ms > 10_000 {
            p.push(
                "ipc.health_period_ms",
                format!("must be in 1..=10000, got {}", ipc.health_period_ms),
            );
        }
    }
}
