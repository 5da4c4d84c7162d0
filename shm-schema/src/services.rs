//! Every eatr service: its name below the prefix, its payload type and its QoS, in one place.
//!
//! Each service is a zero-sized marker type implementing [`Topic`], so a publisher and a
//! subscriber of one service cannot disagree on payload or settings:
//!
//! ```
//! use eatr_shm_schema::services::{ProprioStateTopic, Topic};
//! assert_eq!(ProprioStateTopic::service_name("eatr"), "eatr/proprio/state");
//! assert!(ProprioStateTopic::QOS.safe_overflow);
//! ```

use crate::*;

/// Quality-of-service settings of a publish-subscribe service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples kept for subscribers that connect late.
    pub history_size: usize,
    /// Samples a subscriber can hold unread.
    pub subscriber_buffer: usize,
    /// When a subscriber's buffer is full: `true` drops the oldest sample (latest wins);
    /// `false` makes the publisher fail the send, which the writer counts.
    pub safe_overflow: bool,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
}

impl Qos {
    /// Sensor data and state: late joiners get the last sample, readers always see the newest.
    pub const LATEST: Qos = Qos {
        history_size: 1,
        subscriber_buffer: 2,
        safe_overflow: true,
        max_publishers: 2,
        max_subscribers: 8,
        max_nodes: 16,
    };

    /// A stream a reader must see completely (commands): a deep buffer, history 1.
    pub const BUFFERED: Qos = Qos {
        history_size: 1,
        subscriber_buffer: 64,
        safe_overflow: true,
        max_publishers: 2,
        max_subscribers: 8,
        max_nodes: 16,
    };

    /// Stereo frames are large: history 1 and a minimal buffer so few 1.8 MB samples exist.
    pub const FRAMES: Qos = Qos {
        history_size: 1,
        subscriber_buffer: 1,
        safe_overflow: true,
        max_publishers: 1,
        max_subscribers: 4,
        max_nodes: 8,
    };
}

/// A publish-subscribe service of eatr.
pub trait Topic {
    /// The payload type; its iceoryx2 type name is part of the service identity.
    type Payload: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + ZeroValid + 'static;
    /// Name below the prefix, e.g. `camera/stereo`.
    const SUFFIX: &'static str;
    const QOS: Qos;

    /// The full service name, `<prefix>/<SUFFIX>`.
    fn service_name(prefix: &str) -> String {
        format!("{prefix}/{}", Self::SUFFIX)
    }
}

macro_rules! topic {
    ($(#[$meta:meta])* $name:ident, $payload:ty, $suffix:expr, $qos:expr) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy)]
        pub struct $name;
        impl Topic for $name {
            type Payload = $payload;
            const SUFFIX: &'static str = $suffix;
            const QOS: Qos = $qos;
        }
    };
}

topic!(
    /// `camera/stereo`: capture → policy, recorder. Latest wins.
    StereoFrameTopic, StereoFrame, "camera/stereo", Qos::FRAMES
);
topic!(
    /// `proprio/state`: proprio → policy, executor. Latest wins.
    ProprioStateTopic, ProprioState, "proprio/state", Qos::LATEST
);
topic!(
    /// `policy/chunk`: policy → executor. The executor takes the newest.
    ActionChunkTopic, ActionChunk, "policy/chunk", Qos::LATEST
);
topic!(
    /// `executor/command`: executor → proprio, recorder. Buffered.
    JointCommandTopic, JointCommand, "executor/command", Qos::BUFFERED
);
topic!(
    /// `executor/state`: executor → policy, eatrctl.
    ExecutorStateTopic, ExecutorState, "executor/state", Qos::LATEST
);
topic!(
    /// `task/instruction`: eatrctl or task sequencer → policy.
    TaskInstructionTopic, TaskInstruction, "task/instruction", Qos::LATEST
);
topic!(
    /// `task/state`: task sequencer → eatrctl, recorder, monitors. Latest wins.
    TaskStateTopic, TaskState, "task/state", Qos::LATEST
);
/// `sim/can/<bus>`: one simulated CAN bus (simulation only). Deep buffer: a bus loses no
/// frame a reader keeps up with; an overflow drops the oldest batch like a full receive queue.
pub const SIM_CAN_QOS: Qos = Qos {
    history_size: 0,
    subscriber_buffer: 256,
    safe_overflow: true,
    max_publishers: 8,
    max_subscribers: 8,
    max_nodes: 16,
};

/// Name of the simulated bus `bus` (the config's bus name, e.g. `can0`).
pub fn sim_can_service_name(prefix: &str, bus: &str) -> String {
    format!("{prefix}/sim/can/{bus}")
}

/// Name of the event service that wakes the readers of simulated bus `bus`.
pub fn sim_can_wake_service_name(prefix: &str, bus: &str) -> String {
    format!("{prefix}/sim/can/{bus}/wake")
}

/// Name of the simulated robot's request-response fault-injection service.
pub fn sim_fault_service_name(prefix: &str) -> String {
    format!("{prefix}/sim/robot/faults")
}

/// `health/<role>`: each role → eatrctl, supervisor. One service per role, latest wins.
pub const HEALTH_QOS: Qos = Qos::LATEST;

/// Name of the health service of `role`.
pub fn health_service_name(prefix: &str, role: Role) -> String {
    format!("{prefix}/health/{}", role.as_str())
}

/// Name of the request-response control service of the executor.
pub fn control_service_name(prefix: &str) -> String {
    format!("{prefix}/control")
}

/// Name of the event service an e-stop requester fires along with its request to the
/// executor: the CAN bridge damps every joint at its next cycle instead of waiting for the
/// executor's next tick.
pub fn estop_alarm_service_name(prefix: &str) -> String {
    format!("{prefix}/control/estop")
}

/// Name of the task sequencer's request-response progress service.
pub fn task_progress_service_name(prefix: &str) -> String {
    format!("{prefix}/task/progress")
}

/// Name of the iceoryx2 node of `role`, so tools can tell roles apart by node name.
pub fn node_name(prefix: &str, role: Role) -> String {
    format!("{prefix}.{}", role.as_str())
}
