//! systemd notifications: `READY=1` once the role publishes its first health sample, and
//! `WATCHDOG=1` only from the role's own loop — [`SystemdNotify::progress`] is called once per
//! loop iteration (through [`crate::runtime::HealthReporter::loop_iteration`]), so a loop that
//! hangs (deadlock, SIGSTOP, a stuck driver call) stops petting and systemd restarts the role
//! after `WatchdogSec`. Without `NOTIFY_SOCKET` (not under systemd) every call is a no-op.

use std::time::Duration;

/// One role's link to the service manager.
#[derive(Debug)]
pub struct SystemdNotify {
    enabled: bool,
    /// Pet period: half of `WATCHDOG_USEC`, as sd_watchdog_enabled(3) advises.
    pet_period_ns: Option<u64>,
    next_pet_ns: u64,
    ready_sent: bool,
    /// Pets sent so far.
    pub pets: u64,
}

impl SystemdNotify {
    /// Reads `NOTIFY_SOCKET`, `WATCHDOG_USEC` and `WATCHDOG_PID` of this process.
    pub fn from_env() -> Self {
        let enabled = std::env::var_os("NOTIFY_SOCKET").is_some();
        let pet_period_ns = sd_notify::watchdog_enabled()
            .filter(|_| enabled)
            .map(|d: Duration| (d.as_nanos() as u64 / 2).max(1));
        Self {
            enabled,
            pet_period_ns,
            next_pet_ns: 0,
            ready_sent: false,
            pets: 0,
        }
    }

    /// `READY=1`, once.
    pub fn ready(&mut self) {
        if self.enabled && !self.ready_sent {
            self.ready_sent = true;
            if let Err(e) = sd_notify::notify(&[sd_notify::NotifyState::Ready]) {
                tracing::warn!("systemd: cannot send READY=1: {e}");
            }
        }
    }

    /// The loop made progress at `now_ns`: pet the watchdog when a pet is due.
    pub fn progress(&mut self, now_ns: u64) {
        let Some(period) = self.pet_period_ns else {
            return;
        };
        if now_ns >= self.next_pet_ns {
            self.next_pet_ns = now_ns + period;
            self.pets += 1;
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
        }
    }

    /// `STOPPING=1`.
    pub fn stopping(&self) {
        if self.enabled {
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
        }
    }
}
