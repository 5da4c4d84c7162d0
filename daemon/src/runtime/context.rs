//! What every role has: its config, its iceoryx2 node, the stop signal, its real-time
//! settings; and what a role process does before its loop (logging, signals).

use eatr_rt_config::{Config, ConfigError};
use eatr_shm_schema::ipc::{ConnectError, Ipc, IpcOptions, NodeCreateError};
use eatr_shm_schema::Role;

use super::health::HealthReporter;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Why a role could not run.
#[derive(Debug, thiserror::Error)]
pub enum RoleError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Node(#[from] NodeCreateError),
    #[error(transparent)]
    Connect(#[from] ConnectError),
    #[error("{0}")]
    Setup(String),
}

/// Loads the config (built-in default without a path) and applies `--sim`.
pub fn load_config(path: Option<&Path>, sim: bool) -> Result<Config, ConfigError> {
    let mut config = Config::load(path)?;
    if sim {
        config.use_simulation();
    }
    Ok(config)
}

/// Logging to stderr (journald picks it up under systemd); `EATR_LOG` filters
/// (default `info`). iceoryx2's own logger is limited to warnings.
pub fn init_logging(role: &str) {
    use crate::roles::remote::tls_refusals::{self, TlsRefusals};
    use tracing_subscriber::filter::Targets;
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    use tracing_subscriber::{EnvFilter, Layer};
    let filter = EnvFilter::try_from_env("EATR_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let log = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_filter(filter);
    // Zenoh's refused TLS peers, counted for the remote role's health (its own filter: it sees
    // those warnings whatever EATR_LOG says, and nothing else).
    let refusals = TlsRefusals
        .with_filter(Targets::new().with_target(tls_refusals::TARGET, tracing::Level::WARN));
    let _ = tracing_subscriber::registry()
        .with(log)
        .with(refusals)
        .try_init();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Warn);
    tracing::debug!(role, "logging ready");
}

/// Set by SIGINT or SIGTERM: every loop checks it once per cycle and returns cleanly, so
/// iceoryx2 resources are released by their destructors.
#[derive(Debug, Clone)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// A flag raised by SIGINT and SIGTERM.
    pub fn from_signals() -> Result<Self, RoleError> {
        let flag = Arc::new(AtomicBool::new(false));
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(signal, Arc::clone(&flag))
                .map_err(|e| RoleError::Setup(format!("cannot install signal handler: {e}")))?;
        }
        Ok(Self(flag))
    }

    /// A flag no signal raises (tests, examples).
    pub fn never() -> Self {
        Self(Arc::new(AtomicBool::new(false)))
    }

    /// Asks every loop holding this flag to stop (a failed start of a sibling thread).
    pub fn raise(&self) {
        self.0.store(true, Ordering::Relaxed);
    }

    pub fn is_raised(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// The IPC options of a config.
pub fn ipc_options(config: &Config) -> IpcOptions {
    IpcOptions::new(&config.ipc.service_prefix, &config.ipc.iceoryx2_prefix)
}

/// Everything a role needs.
pub struct RoleContext {
    pub role: Role,
    pub config: Config,
    pub ipc: Ipc,
    pub stop: StopFlag,
}

impl RoleContext {
    /// Creates the role's node. Real-time settings are applied by the role on the thread that
    /// runs its loop ([`RoleContext::apply_rt`]).
    pub fn new(role: Role, config: Config, stop: StopFlag) -> Result<Self, RoleError> {
        let ipc = Ipc::new(&ipc_options(&config), role)?;
        Ok(Self {
            role,
            config,
            ipc,
            stop,
        })
    }

    /// Applies the config's real-time settings of this role to the calling thread.
    pub fn apply_rt(&self) {
        let settings = self.config.rt.role(self.role).clone();
        let report = eatr_rt_config::rt::setup_current_thread(self.role.as_str(), &settings);
        tracing::info!(
            memory_locked = report.memory_locked,
            fifo_priority = ?report.fifo_priority,
            cpus = ?report.cpus,
            "real-time setup"
        );
    }

    /// The health publisher of this role.
    pub fn health<H: eatr_shm_schema::RoleHealthPayload>(
        &self,
    ) -> Result<HealthReporter<H>, RoleError> {
        HealthReporter::new(self)
    }
}
