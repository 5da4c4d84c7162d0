//! Errors of the simulation: each says what is wrong, where, and what to install or fix.

/// What went wrong in the simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The robot description does not fit the MuJoCo humanoid.
    #[error("config {field}: {message}")]
    Config { field: String, message: String },
    /// MuJoCo refused the MJCF (its parser's message names the element and line).
    #[error("MJCF {source_name}: {message}")]
    Mjcf {
        source_name: String,
        message: String,
    },
    /// The compiled model does not match the config (names, order, limits, cameras).
    #[error(
        "MJCF {source_name} does not match the config: {message} (fix the MJCF or the config)"
    )]
    ModelMismatch {
        source_name: String,
        message: String,
    },
    /// Offscreen rendering could not start.
    #[error("offscreen rendering through EGL failed: {0}. Install EGL and Mesa's software renderer (Debian: `apt-get install libegl1 libgl1-mesa-dri`, or run tools/fetch-mujoco.sh, which does)")]
    Render(String),
    /// This build has no MuJoCo.
    #[error("this binary was built without MuJoCo: run `export MUJOCO_DYNAMIC_LINK_DIR=\"$(tools/fetch-mujoco.sh)\"` and build with `--features eatr-sim/mujoco`")]
    NoMujoco,
    /// A bad argument (unknown joint, condition, set, instruction...).
    #[error("{what}: {message}")]
    BadInput { what: String, message: String },
    /// The world state cannot be represented (e.g. more qpos than `MAX_QPOS`).
    #[error("world state: {0}")]
    State(String),
    /// An episode could not be set up as specified (e.g. no occluder placement exists).
    #[error("episode {seed}: {message}")]
    Episode { seed: u64, message: String },
    /// The policy driving a lockstep episode failed (its message says why).
    #[error("policy {name}: {message}")]
    Policy { name: String, message: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

impl SimError {
    pub(crate) fn bad(what: impl Into<String>, message: impl Into<String>) -> Self {
        SimError::BadInput {
            what: what.into(),
            message: message.into(),
        }
    }
}
