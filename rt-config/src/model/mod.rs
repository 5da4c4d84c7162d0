//! The configuration model: one module per TOML table, each holding that table's types, their
//! defaults and the checks of its values; [`crate::validate`] runs them in order and holds the
//! checks that relate tables.
//!
//! Every struct rejects unknown fields, so a typo (`rate_hzz`) is an error with its path instead
//! of a silently ignored setting. Defaults are the values of `config/humanoid-33dof.toml`
//! wherever a robot-independent default exists; the robot description itself has no default.

use serde::{Deserialize, Serialize};

mod camera;
mod camera_sim;
mod executor;
mod ipc;
mod joints;
mod policy;
mod proprio;
mod remote;
mod robot;
mod rt;
mod simrobot;
mod supervisor;
mod task;

pub use camera::{
    CameraConfig, CameraReplayConfig, CameraSource, ReplayPacing, V4l2Config, V4l2Layout,
    V4l2PixelFormat,
};
pub use camera_sim::{OcclusionConfig, SimSceneConfig, HEAD_MOTION_JOINTS};
pub use executor::ExecutorConfig;
pub use ipc::IpcConfig;
pub use joints::{JointConfig, JointLimits};
pub use policy::{
    BackboneKind, ModelConfig, PolicyConfig, PolicyKind, ScriptedConfig, ScriptedSource,
    MODEL_PRESETS, MODEL_VARIANTS,
};
pub use proprio::{BusConfig, BusTransport, ProprioConfig};
pub use remote::{
    Endpoint, RemoteConfig, RemoteSide, RemoteTlsConfig, RemoteViews, MAX_REMOTE_ENDPOINTS,
    REMOTE_LINK_DELAY_MS, REMOTE_PING_HZ, REMOTE_RATE_HZ, REMOTE_STATE_HZ,
};
pub use robot::{ActuatorModel, PoseConfig, RobotConfig};
pub use rt::{RtConfig, RtRoleConfig};
pub use simrobot::{
    SimCondition, SimEngine, SimPositions, SimRobotConfig, MUJOCO_MIN_PHYSICS_RATE_HZ,
};
pub use supervisor::{RestartPolicies, RestartPolicy, SupervisorConfig};
pub use task::TaskConfig;

/// The whole configuration of one robot deployment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    #[serde(default)]
    pub ipc: IpcConfig,
    pub robot: RobotConfig,
    #[serde(default)]
    pub camera: CameraConfig,
    #[serde(default)]
    pub policy: PolicyConfig,
    #[serde(default)]
    pub executor: ExecutorConfig,
    pub proprio: ProprioConfig,
    #[serde(default)]
    pub simrobot: SimRobotConfig,
    #[serde(default)]
    pub rt: RtConfig,
    #[serde(default)]
    pub supervisor: SupervisorConfig,
    #[serde(default)]
    pub task: TaskConfig,
    #[serde(default)]
    pub remote: RemoteConfig,
}
