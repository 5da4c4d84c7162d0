//! Why talking over shared memory failed. The messages say what to do about it, because the
//! usual cause is an operator mistake (two builds, a second instance), not a bug.

use std::fmt;

use crate::SCHEMA_VERSION;

/// Why a role's node could not be created.
#[derive(Debug, thiserror::Error)]
pub enum NodeCreateError {
    #[error("invalid name: {0}")]
    InvalidName(String),
    #[error("cannot create iceoryx2 node {name}: {reason} (is /dev/shm writable and /tmp/iceoryx2 owned by this user?)")]
    Iceoryx2 { name: String, reason: String },
}

/// Why a publisher or subscriber could not be connected to its service.
#[derive(Debug, thiserror::Error)]
pub struct ConnectError {
    pub service: String,
    pub kind: ConnectErrorKind,
}

/// What went wrong connecting to a service.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ConnectErrorKind {
    /// The service exists with another eatr schema version.
    SchemaMismatch { found: Option<String> },
    /// The service exists with another payload type or layout.
    IncompatibleTypes,
    /// The service exists with other QoS settings.
    IncompatibleQos(String),
    /// The service is full (too many publishers, subscribers or nodes).
    Full(String),
    /// The service name is not valid.
    InvalidName,
    /// Any other iceoryx2 failure.
    Iceoryx2(String),
}

impl fmt::Display for ConnectError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let service = &self.service;
        match &self.kind {
            ConnectErrorKind::SchemaMismatch { found } => write!(
                f,
                "service {service} was created by an eatr build with schema_version {}, this binary speaks {SCHEMA_VERSION}: \
                 every eatr process must come from one build; stop the other eatr processes and start them all from the same build",
                found.as_deref().unwrap_or("<none>")
            ),
            ConnectErrorKind::IncompatibleTypes => write!(
                f,
                "service {service} carries another payload type or layout than this binary expects: \
                 every eatr process must come from one build; stop the other eatr processes and start them all from the same build"
            ),
            ConnectErrorKind::IncompatibleQos(what) => write!(
                f,
                "service {service} exists with other settings ({what}): another eatr build or tool created it; stop it and retry"
            ),
            ConnectErrorKind::Full(what) => write!(
                f,
                "service {service} is full ({what}): too many eatr processes are attached; is a second instance running?"
            ),
            ConnectErrorKind::InvalidName => write!(f, "{service:?} is not a valid iceoryx2 service name"),
            ConnectErrorKind::Iceoryx2(reason) => write!(f, "cannot connect to service {service}: {reason}"),
        }
    }
}

/// Why a sample could not be sent.
#[derive(Debug, thiserror::Error)]
#[error("cannot send on {service}: {reason}")]
pub struct SendError {
    pub service: String,
    pub reason: String,
}

/// Why samples could not be received.
#[derive(Debug, Clone, thiserror::Error)]
#[error("cannot receive on {service}: {reason}")]
pub struct ReceiveError {
    pub service: String,
    pub reason: String,
}

pub(crate) fn connect_error(service: &str, reason: String) -> ConnectError {
    ConnectError {
        service: service.to_string(),
        kind: ConnectErrorKind::Iceoryx2(reason),
    }
}
