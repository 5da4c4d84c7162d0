//! eatr's configuration: the TOML model of a robot deployment, its validation, and the
//! real-time setup every role performs at start.
//!
//! The default configuration, `config/humanoid-33dof.toml`, is compiled in and used whenever
//! no file is given, so every binary runs on a fresh checkout without arguments.
//!
//! ```
//! use eatr_rt_config::{Config, ConfigError};
//!
//! let config = Config::load(None).expect("the built-in config is valid");
//! assert_eq!(config.robot.dof(), 33);
//! assert_eq!(config.robot.state_dim(), 37);
//!
//! // Every problem is reported with its field path.
//! let bad = eatr_rt_config::BUILTIN_CONFIG.replacen("vel_rad_s = 12.0", "vel_rad_s = -1.0", 1);
//! match Config::from_toml_str(&bad, "bad.toml") {
//!     Err(ConfigError::Invalid { problems, .. }) => {
//!         assert!(problems[0].to_string().ends_with("limits.vel_rad_s: must be finite and > 0, got -1"));
//!     }
//!     other => panic!("expected problems, got {other:?}"),
//! }
//! ```

pub mod busload;
pub mod cache;
pub mod files;
pub mod model;
pub mod robot;
pub mod rt;
pub mod task;
pub mod validate;

pub use model::*;
pub use robot::BodyGroup;
pub use validate::{
    validate, Problem, MAX_BUSES, MAX_DOF, MAX_HORIZON, MAX_STATE, REMOTE_FRAME_MARGIN_MS,
    REMOTE_INFERENCE_MARGIN_MS, REMOTE_SKEW_MARGIN_MS, REMOTE_STATE_MARGIN_MS,
};

use std::fmt;
use std::path::{Path, PathBuf};

/// The text of `config/humanoid-33dof.toml`, the default configuration.
pub const BUILTIN_CONFIG: &str = include_str!("../../config/humanoid-33dof.toml");

/// How the built-in config is named in messages.
pub const BUILTIN_CONFIG_NAME: &str = "<built-in config/humanoid-33dof.toml>";

/// Why a configuration could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{origin}:{line}:{column}: {field}: {message}")]
    Parse {
        origin: String,
        /// Path of the field being parsed, e.g. `robot.joints[3].limits`; `.` at top level.
        field: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{origin}: {} problem(s):\n{}", problems.len(), ProblemList(problems))]
    Invalid {
        origin: String,
        problems: Vec<Problem>,
    },
}

struct ProblemList<'a>(&'a [Problem]);

impl fmt::Display for ProblemList<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, problem) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "  {problem}")?;
        }
        Ok(())
    }
}

impl Config {
    /// Loads and validates `path`, or the built-in default config when `path` is `None`.
    pub fn load(path: Option<&Path>) -> Result<Config, ConfigError> {
        match path {
            None => Self::from_toml_str(BUILTIN_CONFIG, BUILTIN_CONFIG_NAME),
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
                    path: path.to_path_buf(),
                    source,
                })?;
                let mut config = Self::parse(&text, &path.display().to_string())?;
                // A trajectory file named in the config is found next to the config.
                if let (Some(file), Some(dir)) = (&config.policy.scripted.file, path.parent()) {
                    if file.is_relative() {
                        config.policy.scripted.file = Some(dir.join(file));
                    }
                }
                let model = &mut config.policy.model;
                for file in [
                    &mut config.task.file,
                    &mut config.camera.replay.file,
                    &mut config.proprio.replay,
                    &mut model.weights,
                    &mut model.cache_dir,
                    &mut model.encoders_dir,
                ]
                .into_iter()
                .flatten()
                {
                    if file.is_relative() {
                        if let Some(dir) = path.parent() {
                            *file = dir.join(&*file);
                        }
                    }
                }
                if let (Some(tls), Some(dir)) = (&mut config.remote.tls, path.parent()) {
                    for file in [
                        &mut tls.root_ca_certificate,
                        &mut tls.certificate,
                        &mut tls.private_key,
                    ] {
                        if file.is_relative() {
                            *file = dir.join(&*file);
                        }
                    }
                }
                config.check(&path.display().to_string())?;
                Ok(config)
            }
        }
    }

    /// Parses and validates TOML text; `origin` names it in messages.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let config = Self::parse(text, origin)?;
        config.check(origin)?;
        Ok(config)
    }

    /// Parses without semantic validation (types and unknown fields are still checked).
    pub fn parse(text: &str, origin: &str) -> Result<Config, ConfigError> {
        parse_toml(text, origin)
    }

    /// Validates semantics; `Err` lists every problem.
    pub fn check(&self, origin: &str) -> Result<(), ConfigError> {
        let problems = validate(self);
        if problems.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::Invalid {
                origin: origin.to_string(),
                problems,
            })
        }
    }

    /// Switches every hardware source to its simulation: the synthetic camera scene and the
    /// shared-memory CAN transport. What `--sim` does.
    pub fn use_simulation(&mut self) {
        self.camera.source = CameraSource::Sim;
        for bus in &mut self.proprio.buses {
            bus.transport = BusTransport::Sim;
        }
    }

    /// Replays `recording` (`--replay`): frames through the capture role, proprioception
    /// through the proprio role, no CAN bridge and no simulated robot. A folder of PNG pairs
    /// replaces the camera only.
    pub fn use_replay(&mut self, recording: &Path) {
        self.camera.source = CameraSource::Replay;
        self.camera.replay.file = Some(recording.to_path_buf());
        // A folder of PNG pairs holds frames only: proprio stays what the config says.
        if !recording.is_dir() {
            self.proprio.replay = Some(recording.to_path_buf());
        }
    }

    /// Whether this is the MuJoCo task world: every source simulated and
    /// `simrobot.engine = "mujoco"`.
    pub fn is_mujoco_world(&self) -> bool {
        self.is_simulation() && self.simrobot.engine == SimEngine::Mujoco
    }

    /// The task the sequencer runs: `task.file`, else in the MuJoCo world the built-in
    /// bottle-to-basket task, else none (`Ok(None)`: no sequencer, instructions come from
    /// `eatrctl instruct`). The text is read and validated.
    pub fn task(&self) -> Result<Option<(task::TaskFile, String)>, ConfigError> {
        match &self.task.file {
            Some(path) => Ok(Some((
                task::TaskFile::load(path)?,
                path.display().to_string(),
            ))),
            None if self.is_mujoco_world() => Ok(Some((
                task::TaskFile::bottle_to_basket(),
                task::BOTTLE_TO_BASKET_ORIGIN.to_string(),
            ))),
            None => Ok(None),
        }
    }

    /// The instruction the policy acts on until one arrives on `<prefix>/task/instruction`:
    /// with a task, its first subtask's (what the sequencer publishes first: the policy may
    /// run its first observations before that arrives), else `policy.instruction`.
    pub fn initial_instruction(&self) -> String {
        match self.task() {
            Ok(Some((task, _))) => task
                .subtask
                .first()
                .map(|s| s.instruction.clone())
                .unwrap_or_else(|| self.policy.instruction.clone()),
            _ => self.policy.instruction.clone(),
        }
    }

    /// Whether a task sequencer runs (see [`Config::task`]).
    pub fn runs_task(&self) -> bool {
        self.task.file.is_some() || self.is_mujoco_world()
    }

    /// Whether every source is simulated (camera and all buses).
    pub fn is_simulation(&self) -> bool {
        self.camera.source == CameraSource::Sim
            && self
                .proprio
                .buses
                .iter()
                .all(|b| b.transport == BusTransport::Sim)
    }
}

/// Parses TOML `text` into `T`, naming the field path, line and column of the first error;
/// `origin` names the text in messages.
pub(crate) fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    origin: &str,
) -> Result<T, ConfigError> {
    let parse_error = |field: String, err: toml::de::Error| {
        let (line, column) = err
            .span()
            .map(|span| line_column(text, span.start))
            .unwrap_or((0, 0));
        ConfigError::Parse {
            origin: origin.to_string(),
            field,
            line,
            column,
            message: err.message().to_string(),
        }
    };
    let deserializer =
        toml::Deserializer::parse(text).map_err(|e| parse_error(".".to_string(), e))?;
    serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let field = e.path().to_string();
        parse_error(field, e.into_inner())
    })
}

/// 1-based line and column of byte `offset` in `text`.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rfind('\n')
        .map_or(before.len(), |nl| before.len() - nl - 1)
        + 1;
    (line, column)
}

#[cfg(test)]
mod tests;
