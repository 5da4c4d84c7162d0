//! `eatr/health/<role>`: each role's health, one typed payload per role.
//!
//! Every payload is a [`SampleHeader`], the [`HealthCommon`] part (identity, loop timing,
//! output rate, latency, a detail line) and the role's own typed counters. Readers that do not
//! know which role they watch use [`AnyHealth`] and [`HealthSubscriber`]; `eatrctl status
//! --json` shows the common fields at the top of a role's entry and the counters (named from
//! the config, see [`HealthNames`]) under `counters`.
//!
//! ```
//! use eatr_shm_schema::health::{ExecutorHealth, HealthNames, RoleHealthPayload};
//! use eatr_shm_schema::ZeroValid;
//! let mut h = ExecutorHealth::zeroed_box();
//! h.counters.chunks_accepted = 12;
//! h.counters.clamps_by_joint[1][1] = 3; // joint 1, velocity
//! let names = HealthNames { joints: vec!["a".into(), "b".into()], buses: vec![] };
//! let json = h.counters_json(&names);
//! assert_eq!(json["chunks_accepted"], 12);
//! assert_eq!(json["clamp_vel.b"], 3);
//! assert!(json.get("clamp_vel.a").is_none(), "only joints that clamped");
//! ```

mod common;
mod roles;

pub use common::{HealthCommon, HealthNames, DETAIL_BYTES};
pub use roles::{
    BusHealth, CaptureCounters, CaptureSourceKind, CountersJson, ExecutorCounters, PolicyCounters,
    ProprioCounters, RemoteCounters, SimrobotCounters, SupervisorCounters, TaskCounters,
    ROLE_SLOTS,
};

use iceoryx2::prelude::ZeroCopySend;
use serde_json::{Map, Value};

use crate::ipc::{ConnectError, HasHeader, Ipc, ReceiveError, Subscriber};
use crate::services::{health_service_name, HEALTH_QOS};
use crate::{Role, SampleHeader, ZeroValid};

/// A role's health payload.
pub trait RoleHealthPayload:
    std::fmt::Debug + ZeroCopySend + ZeroValid + HasHeader + Copy + 'static
{
    const ROLE: Role;
    fn common(&self) -> &HealthCommon;
    fn common_mut(&mut self) -> &mut HealthCommon;
    /// The role's counters as shown by `eatrctl status --json`.
    fn counters_json(&self, names: &HealthNames) -> Map<String, Value>;
}

macro_rules! role_health {
    ($(#[$meta:meta])* $name:ident, $counters:ty, $role:expr, $type_name:literal) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
        #[repr(C)]
        #[type_name($type_name)]
        pub struct $name {
            pub header: SampleHeader,
            pub common: HealthCommon,
            pub counters: $counters,
        }

        // SAFETY: #[repr(C)] of integers, floats and arrays of them only.
        unsafe impl ZeroValid for $name {}

        impl HasHeader for $name {
            fn header(&self) -> &SampleHeader {
                &self.header
            }
            fn header_mut(&mut self) -> &mut SampleHeader {
                &mut self.header
            }
        }

        impl RoleHealthPayload for $name {
            const ROLE: Role = $role;
            fn common(&self) -> &HealthCommon {
                &self.common
            }
            fn common_mut(&mut self) -> &mut HealthCommon {
                &mut self.common
            }
            fn counters_json(&self, names: &HealthNames) -> Map<String, Value> {
                CountersJson::to_json(&self.counters, names)
            }
        }
    };
}

role_health!(
    /// `health/executor`.
    ExecutorHealth, ExecutorCounters, Role::Executor, "eatr::ExecutorHealth"
);
role_health!(
    /// `health/proprio`.
    ProprioHealth, ProprioCounters, Role::Proprio, "eatr::ProprioHealth"
);
role_health!(
    /// `health/policy`.
    PolicyHealth, PolicyCounters, Role::Policy, "eatr::PolicyHealth"
);
role_health!(
    /// `health/capture`.
    CaptureHealth, CaptureCounters, Role::Capture, "eatr::CaptureHealth"
);
role_health!(
    /// `health/simrobot`.
    SimrobotHealth, SimrobotCounters, Role::Simrobot, "eatr::SimrobotHealth"
);
role_health!(
    /// `health/task`.
    TaskHealth, TaskCounters, Role::Task, "eatr::TaskHealth"
);
role_health!(
    /// `health/remote`.
    RemoteHealth, RemoteCounters, Role::Remote, "eatr::RemoteHealth"
);
role_health!(
    /// `health/supervisor`.
    SupervisorHealth, SupervisorCounters, Role::Supervisor, "eatr::SupervisorHealth"
);

/// The health sample of any role.
// A sample is at most ~2 KB and copied out once per poll: not worth a box per variant.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AnyHealth {
    Executor(ExecutorHealth),
    Proprio(ProprioHealth),
    Policy(PolicyHealth),
    Capture(CaptureHealth),
    Simrobot(SimrobotHealth),
    Task(TaskHealth),
    Remote(RemoteHealth),
    Supervisor(SupervisorHealth),
}

macro_rules! each_health {
    ($self:expr, $h:ident => $body:expr) => {
        match $self {
            AnyHealth::Executor($h) => $body,
            AnyHealth::Proprio($h) => $body,
            AnyHealth::Policy($h) => $body,
            AnyHealth::Capture($h) => $body,
            AnyHealth::Simrobot($h) => $body,
            AnyHealth::Task($h) => $body,
            AnyHealth::Remote($h) => $body,
            AnyHealth::Supervisor($h) => $body,
        }
    };
}

impl AnyHealth {
    pub fn header(&self) -> &SampleHeader {
        each_health!(self, h => &h.header)
    }

    pub fn common(&self) -> &HealthCommon {
        each_health!(self, h => &h.common)
    }

    pub fn counters_json(&self, names: &HealthNames) -> Map<String, Value> {
        each_health!(self, h => h.counters_json(names))
    }
}

/// A subscriber to the health of one role, whatever its payload type.
pub enum HealthSubscriber {
    Executor(Subscriber<ExecutorHealth>),
    Proprio(Subscriber<ProprioHealth>),
    Policy(Subscriber<PolicyHealth>),
    Capture(Subscriber<CaptureHealth>),
    Simrobot(Subscriber<SimrobotHealth>),
    Task(Subscriber<TaskHealth>),
    Remote(Subscriber<RemoteHealth>),
    Supervisor(Subscriber<SupervisorHealth>),
}

impl HealthSubscriber {
    /// Subscribes to `<prefix>/health/<role>` on `ipc`.
    pub fn new(ipc: &Ipc, prefix: &str, role: Role) -> Result<Self, ConnectError> {
        let service = health_service_name(prefix, role);
        Ok(match role {
            Role::Executor => Self::Executor(ipc.subscriber_on(&service, HEALTH_QOS)?),
            Role::Proprio => Self::Proprio(ipc.subscriber_on(&service, HEALTH_QOS)?),
            Role::Policy => Self::Policy(ipc.subscriber_on(&service, HEALTH_QOS)?),
            Role::Capture => Self::Capture(ipc.subscriber_on(&service, HEALTH_QOS)?),
            Role::Simrobot => Self::Simrobot(ipc.subscriber_on(&service, HEALTH_QOS)?),
            Role::Task => Self::Task(ipc.subscriber_on(&service, HEALTH_QOS)?),
            Role::Remote => Self::Remote(ipc.subscriber_on(&service, HEALTH_QOS)?),
            Role::Supervisor => Self::Supervisor(ipc.subscriber_on(&service, HEALTH_QOS)?),
        })
    }

    /// The newest waiting sample (older waiting samples are consumed too).
    pub fn latest(&mut self) -> Result<Option<AnyHealth>, ReceiveError> {
        Ok(match self {
            Self::Executor(s) => s.latest()?.map(AnyHealth::Executor),
            Self::Proprio(s) => s.latest()?.map(AnyHealth::Proprio),
            Self::Policy(s) => s.latest()?.map(AnyHealth::Policy),
            Self::Capture(s) => s.latest()?.map(AnyHealth::Capture),
            Self::Simrobot(s) => s.latest()?.map(AnyHealth::Simrobot),
            Self::Task(s) => s.latest()?.map(AnyHealth::Task),
            Self::Remote(s) => s.latest()?.map(AnyHealth::Remote),
            Self::Supervisor(s) => s.latest()?.map(AnyHealth::Supervisor),
        })
    }
}
