//! The scripted policy: joint targets per executor tick from a trajectory file or a generated
//! smooth reaching motion, faded in from the pose the robot was measured in.
//!
//! The motion is a function of the tick, `target(tick)`. A chunk for an observation at tick
//! `obs_tick` is `target(obs_tick + k)` for `k = 0..horizon`, so consecutive chunks agree where
//! they overlap, exactly like a well-behaved model's would. The first observation (and every
//! new epoch) anchors the motion: over `ramp_in_s` it blends from the measured pose into the
//! source with a smoothstep, so the robot never jumps to the first file row.
//!
//! ## Trajectory files
//!
//! One row of joint positions (rad) per executor tick, in the config's joint order.
//! - **CSV**: comma-separated numbers, one row per line; an optional first line of joint names
//!   (then columns may come in any order, and every configured joint must appear); `#` starts a
//!   comment line.
//! - **JSON**: `{"joints": ["name", ...], "rows": [[...], ...]}` (`joints` optional, as for CSV)
//!   or a bare array of rows.
//!
//! ```
//! use eatr_policy::scripted::{ScriptedPolicy, Trajectory};
//! let config = eatr_rt_config::Config::load(None).unwrap();
//! let csv = "0.1".repeat(1) + &",0.1".repeat(32) + "\n";
//! let file = Trajectory::from_csv(&csv, &config.robot).unwrap();
//! assert_eq!(file.rows(), 1);
//! let mut scripted = ScriptedPolicy::from_config(&config).unwrap();
//! let measured: Vec<f64> = config.robot.joints.iter().map(|j| j.home_rad).collect();
//! let mut chunk = vec![0.0; 30 * 33];
//! scripted.chunk(100, 1, &measured, &mut chunk);
//! assert_eq!(&chunk[..33], &measured[..]);   // row 0 is the measured pose: no jump
//! ```

use eatr_rt_config::{Config, RobotConfig, ScriptedSource};
use std::path::{Path, PathBuf};

/// Why a trajectory file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum TrajectoryError {
    #[error("cannot read trajectory file {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{origin}:{line}: {message}")]
    Csv {
        origin: String,
        line: usize,
        message: String,
    },
    #[error("{origin}: {message}")]
    Json { origin: String, message: String },
    #[error("{origin}: the trajectory has no rows")]
    Empty { origin: String },
    #[error("policy.scripted.file is required when policy.scripted.source = \"file\"")]
    NoFile,
}

/// Joint targets, one row per tick, in config joint order.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    dof: usize,
    values_rad: Vec<f64>,
}

impl Trajectory {
    /// Rows (ticks) in the trajectory.
    pub fn rows(&self) -> usize {
        self.values_rad.len() / self.dof
    }

    /// Row `index`.
    pub fn row(&self, index: usize) -> &[f64] {
        &self.values_rad[index * self.dof..(index + 1) * self.dof]
    }

    /// Loads a `.csv` or `.json` file (by extension; anything else is tried as CSV).
    pub fn load(path: &Path, robot: &RobotConfig) -> Result<Self, TrajectoryError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrajectoryError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let origin = path.display().to_string();
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"))
        {
            Self::from_json_named(&text, robot, &origin)
        } else {
            Self::from_csv_named(&text, robot, &origin)
        }
    }

    pub fn from_csv(text: &str, robot: &RobotConfig) -> Result<Self, TrajectoryError> {
        Self::from_csv_named(text, robot, "<csv>")
    }

    pub fn from_json(text: &str, robot: &RobotConfig) -> Result<Self, TrajectoryError> {
        Self::from_json_named(text, robot, "<json>")
    }

    fn from_csv_named(
        text: &str,
        robot: &RobotConfig,
        origin: &str,
    ) -> Result<Self, TrajectoryError> {
        let err = |line: usize, message: String| TrajectoryError::Csv {
            origin: origin.to_string(),
            line,
            message,
        };
        let mut columns: Option<Vec<usize>> = None;
        let mut builder = RowBuilder::new(robot);
        let mut seen_data = false;
        for (number, line) in text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())) {
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            if !seen_data && columns.is_none() && cells.iter().any(|c| c.parse::<f64>().is_err()) {
                columns = Some(header_columns(&cells, robot).map_err(|m| err(number, m))?);
                continue;
            }
            seen_data = true;
            let mut values = Vec::with_capacity(cells.len());
            for (col, cell) in cells.iter().enumerate() {
                let value: f64 = cell.parse().map_err(|_| {
                    err(
                        number,
                        format!("column {}: {cell:?} is not a number", col + 1),
                    )
                })?;
                if !value.is_finite() {
                    return Err(err(
                        number,
                        format!("column {}: {value} is not finite", col + 1),
                    ));
                }
                values.push(value);
            }
            builder
                .push(&values, columns.as_deref())
                .map_err(|m| err(number, m))?;
        }
        builder.finish(origin)
    }

    fn from_json_named(
        text: &str,
        robot: &RobotConfig,
        origin: &str,
    ) -> Result<Self, TrajectoryError> {
        #[derive(serde::Deserialize)]
        #[serde(untagged)]
        enum Doc {
            Rows(Vec<Vec<f64>>),
            Named {
                #[serde(default)]
                joints: Option<Vec<String>>,
                rows: Vec<Vec<f64>>,
            },
        }
        let err = |message: String| TrajectoryError::Json {
            origin: origin.to_string(),
            message,
        };
        let doc: Doc = serde_json::from_str(text).map_err(|e| {
            err(format!(
                "{e}; expected {{\"joints\": [..], \"rows\": [[..], ..]}} or [[..], ..]"
            ))
        })?;
        let (joints, rows) = match doc {
            Doc::Rows(rows) => (None, rows),
            Doc::Named { joints, rows } => (joints, rows),
        };
        let columns = match joints {
            None => None,
            Some(names) => {
                let refs: Vec<&str> = names.iter().map(String::as_str).collect();
                Some(header_columns(&refs, robot).map_err(|m| err(format!("joints: {m}")))?)
            }
        };
        let mut builder = RowBuilder::new(robot);
        for (i, row) in rows.iter().enumerate() {
            if let Some(bad) = row.iter().position(|v| !v.is_finite()) {
                return Err(err(format!("rows[{i}][{bad}]: not finite")));
            }
            builder
                .push(row, columns.as_deref())
                .map_err(|m| err(format!("rows[{i}]: {m}")))?;
        }
        builder.finish(origin)
    }
}

/// For each file column, the config joint it holds.
fn header_columns(cells: &[&str], robot: &RobotConfig) -> Result<Vec<usize>, String> {
    let mut columns = Vec::with_capacity(cells.len());
    for cell in cells {
        match robot.joint(cell) {
            Some((index, _)) => columns.push(index),
            None => return Err(format!("unknown joint {cell:?} in the header")),
        }
    }
    for (index, joint) in robot.joints.iter().enumerate() {
        if !columns.contains(&index) {
            return Err(format!("joint {:?} has no column", joint.name));
        }
    }
    Ok(columns)
}

struct RowBuilder<'a> {
    robot: &'a RobotConfig,
    values_rad: Vec<f64>,
}

impl<'a> RowBuilder<'a> {
    fn new(robot: &'a RobotConfig) -> Self {
        Self {
            robot,
            values_rad: Vec::new(),
        }
    }

    fn push(&mut self, values: &[f64], columns: Option<&[usize]>) -> Result<(), String> {
        let dof = self.robot.dof();
        let start = self.values_rad.len();
        self.values_rad.resize(start + dof, 0.0);
        let row = &mut self.values_rad[start..];
        match columns {
            None if values.len() != dof => {
                return Err(format!(
                    "{} values, the robot has {dof} joints",
                    values.len()
                ))
            }
            None => row.copy_from_slice(values),
            Some(columns) if columns.len() != values.len() => {
                return Err(format!(
                    "{} values, the header names {} joints",
                    values.len(),
                    columns.len()
                ))
            }
            Some(columns) => {
                for (&joint, &value) in columns.iter().zip(values) {
                    row[joint] = value;
                }
            }
        }
        for (joint, &value) in self.robot.joints.iter().zip(row.iter()) {
            if value < joint.limits.pos_min_rad || value > joint.limits.pos_max_rad {
                return Err(format!(
                    "{} = {value} rad is outside its limits [{}, {}]",
                    joint.name, joint.limits.pos_min_rad, joint.limits.pos_max_rad
                ));
            }
        }
        Ok(())
    }

    fn finish(self, origin: &str) -> Result<Trajectory, TrajectoryError> {
        if self.values_rad.is_empty() {
            return Err(TrajectoryError::Empty {
                origin: origin.to_string(),
            });
        }
        Ok(Trajectory {
            dof: self.robot.dof(),
            values_rad: self.values_rad,
        })
    }
}

/// Where the motion comes from.
#[derive(Debug, Clone)]
enum Source {
    /// Periodic reach: per joint, `home + amplitude * bump(t)`.
    Reach {
        home_rad: Vec<f64>,
        amplitude_rad: Vec<f64>,
        period_ticks: f64,
    },
    File {
        trajectory: Trajectory,
        loop_file: bool,
    },
}

/// The scripted policy.
#[derive(Debug, Clone)]
pub struct ScriptedPolicy {
    source: Source,
    dof: usize,
    horizon: usize,
    ramp_ticks: f64,
    min_rad: Vec<f64>,
    max_rad: Vec<f64>,
    /// `(tick, epoch, measured pose)` the motion was anchored at.
    anchor: Option<(u64, u32, Vec<f64>)>,
    name: String,
}

impl ScriptedPolicy {
    /// The scripted policy configured in `config.policy.scripted`.
    pub fn from_config(config: &Config) -> Result<Self, TrajectoryError> {
        let scripted = &config.policy.scripted;
        let robot = &config.robot;
        let dt_s = 1.0 / config.executor.rate_hz;
        let (source, name) = match scripted.source {
            ScriptedSource::Reach => (
                Source::Reach {
                    home_rad: robot.joints.iter().map(|j| j.home_rad).collect(),
                    amplitude_rad: robot
                        .joints
                        .iter()
                        .map(|j| reach_weight(&j.name) * scripted.reach_amplitude_rad)
                        .collect(),
                    period_ticks: scripted.reach_period_s / dt_s,
                },
                "scripted:reach".to_string(),
            ),
            ScriptedSource::File => {
                let path = scripted.file.as_deref().ok_or(TrajectoryError::NoFile)?;
                (
                    Source::File {
                        trajectory: Trajectory::load(path, robot)?,
                        loop_file: scripted.loop_file,
                    },
                    "scripted:file".to_string(),
                )
            }
        };
        let margin = config.executor.limit_margin_rad;
        Ok(Self {
            source,
            dof: robot.dof(),
            horizon: config.executor.horizon,
            ramp_ticks: (scripted.ramp_in_s / dt_s).max(1.0),
            min_rad: robot.command_min_rad(margin).collect(),
            max_rad: robot.command_max_rad(margin).collect(),
            anchor: None,
            name,
        })
    }

    /// Model id stamped into chunks.
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Fills `out` (`horizon x dof`, row-major) with the targets for ticks
    /// `obs_tick..obs_tick + horizon`. The first call, and the first of every new `epoch`,
    /// anchors the motion at `measured_rad` and `obs_tick`.
    pub fn chunk(&mut self, obs_tick: u64, epoch: u32, measured_rad: &[f64], out: &mut [f64]) {
        let anchored = matches!(&self.anchor, Some((_, e, _)) if *e == epoch);
        if !anchored {
            self.anchor = Some((obs_tick, epoch, measured_rad[..self.dof].to_vec()));
        }
        let (anchor_tick, _, start) = self.anchor.as_ref().expect("anchored above");
        for (k, row) in out
            .chunks_exact_mut(self.dof)
            .take(self.horizon)
            .enumerate()
        {
            let since_anchor = (obs_tick + k as u64).saturating_sub(*anchor_tick);
            self.source_row(since_anchor, row);
            let x = (since_anchor as f64 / self.ramp_ticks).min(1.0);
            let blend = x * x * (3.0 - 2.0 * x);
            for j in 0..self.dof {
                let target = start[j] + blend * (row[j] - start[j]);
                row[j] = target.clamp(self.min_rad[j], self.max_rad[j]);
            }
        }
    }

    fn source_row(&self, since_anchor: u64, row: &mut [f64]) {
        match &self.source {
            Source::Reach {
                home_rad,
                amplitude_rad,
                period_ticks,
            } => {
                let phase = std::f64::consts::TAU * since_anchor as f64 / period_ticks;
                let bump = 0.5 * (1.0 - phase.cos());
                for j in 0..self.dof {
                    row[j] = home_rad[j] + amplitude_rad[j] * bump;
                }
            }
            Source::File {
                trajectory,
                loop_file,
            } => {
                let rows = trajectory.rows() as u64;
                let index = if *loop_file {
                    since_anchor % rows
                } else {
                    since_anchor.min(rows - 1)
                };
                row.copy_from_slice(trajectory.row(index as usize));
            }
        }
    }
}

/// How strongly a joint takes part in the reach (by name; other robots' joints stay still).
fn reach_weight(name: &str) -> f64 {
    if name.ends_with("shoulder_pitch") {
        -1.0
    } else if name.ends_with("elbow") {
        0.8
    } else if name.ends_with("hand") {
        0.6
    } else if name.ends_with("wrist_pitch") {
        0.3
    } else if name == "head_pitch" {
        0.2
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn config() -> Config {
        Config::load(None).unwrap()
    }

    #[test]
    fn overlapping_chunks_agree() {
        let config = config();
        let mut scripted = ScriptedPolicy::from_config(&config).unwrap();
        let measured: Vec<f64> = config.robot.joints.iter().map(|j| j.home_rad).collect();
        let (mut a, mut b) = (vec![0.0; 30 * 33], vec![0.0; 30 * 33]);
        scripted.chunk(50, 1, &measured, &mut a);
        scripted.chunk(53, 1, &measured, &mut b);
        assert_eq!(&a[3 * 33..], &b[..27 * 33]);
    }

    #[test]
    fn a_new_epoch_re_anchors_at_the_measured_pose() {
        let config = config();
        let mut scripted = ScriptedPolicy::from_config(&config).unwrap();
        let measured: Vec<f64> = config.robot.joints.iter().map(|j| j.home_rad).collect();
        let mut out = vec![0.0; 30 * 33];
        scripted.chunk(10, 1, &measured, &mut out);
        scripted.chunk(80, 1, &measured, &mut out);
        let moved: Vec<f64> = measured.iter().map(|q| q + 0.01).collect();
        scripted.chunk(81, 2, &moved, &mut out);
        for (j, (o, m)) in out[..33].iter().zip(&moved).enumerate() {
            let clamped = m.clamp(scripted.min_rad[j], scripted.max_rad[j]);
            assert_eq!(*o, clamped);
        }
    }

    #[test]
    fn the_reach_moves_the_arms() {
        let config = config();
        let mut scripted = ScriptedPolicy::from_config(&config).unwrap();
        let measured: Vec<f64> = config.robot.joints.iter().map(|j| j.home_rad).collect();
        let mut out = vec![0.0; 30 * 33];
        // Half a reach period (80 ticks) after anchoring, past the ramp: full excursion.
        scripted.chunk(0, 1, &measured, &mut out);
        scripted.chunk(40, 1, &measured, &mut out);
        let (shoulder, _) = config.robot.joint("left_shoulder_pitch").unwrap();
        let excursion = out[shoulder] - measured[shoulder];
        assert!((excursion + 0.5).abs() < 1e-9, "{excursion}");
    }

    #[test]
    fn csv_with_header_maps_columns_by_name() {
        let robot = config().robot;
        let mut names = robot.joint_names();
        names.reverse();
        let values: Vec<String> = (0..33)
            .map(|i| format!("{}", 0.001 * (32 - i) as f64))
            .collect();
        let csv = format!("# reversed\n{}\n{}\n", names.join(","), values.join(","));
        let t = Trajectory::from_csv(&csv, &robot).unwrap();
        for j in 0..33 {
            assert!((t.row(0)[j] - 0.001 * j as f64).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_files_name_the_line_and_column() {
        let robot = config().robot;
        let row = vec!["0.0"; 33].join(",");
        let err = Trajectory::from_csv(&format!("{row}\n0.0,abc\n"), &robot).unwrap_err();
        assert_eq!(
            err.to_string(),
            "<csv>:2: column 2: \"abc\" is not a number"
        );
        let err = Trajectory::from_csv("0.0,0.0\n", &robot).unwrap_err();
        assert_eq!(
            err.to_string(),
            "<csv>:1: 2 values, the robot has 33 joints"
        );
        let mut far = vec!["0.0"; 33];
        far[3] = "9.0";
        let err = Trajectory::from_csv(&far.join(","), &robot).unwrap_err();
        assert!(
            err.to_string()
                .contains("left_knee = 9 rad is outside its limits"),
            "{err}"
        );
        let err = Trajectory::from_json("{\"rows\": []}", &robot).unwrap_err();
        assert!(matches!(err, TrajectoryError::Empty { .. }));
        let err = Trajectory::from_json("{\"rows\": 3}", &robot).unwrap_err();
        assert!(err.to_string().starts_with("<json>: "), "{err}");
    }

    #[test]
    fn json_rows_load() {
        let robot = config().robot;
        let row = vec![0.05; 33];
        let text = serde_json::json!({ "rows": [row, row] }).to_string();
        assert_eq!(Trajectory::from_json(&text, &robot).unwrap().rows(), 2);
    }

    proptest! {
        // Whatever the measured pose and ticks, targets stay inside the command limits and
        // the first row of the first chunk is the (clamped) measured pose.
        #[test]
        fn targets_stay_inside_limits(
            offsets in proptest::collection::vec(-3.0f64..3.0, 33),
            obs_tick in 0u64..100_000,
            later in 0u64..1000,
        ) {
            let config = config();
            let mut scripted = ScriptedPolicy::from_config(&config).unwrap();
            let measured: Vec<f64> = config.robot.joints.iter().zip(&offsets).map(|(j, o)| j.home_rad + o).collect();
            let mut out = vec![0.0; 30 * 33];
            scripted.chunk(obs_tick, 7, &measured, &mut out);
            for j in 0..33 {
                prop_assert_eq!(out[j], measured[j].clamp(scripted.min_rad[j], scripted.max_rad[j]));
            }
            scripted.chunk(obs_tick + later, 7, &measured, &mut out);
            for row in out.chunks_exact(33) {
                for j in 0..33 {
                    prop_assert!(row[j] >= scripted.min_rad[j] && row[j] <= scripted.max_rad[j]);
                }
            }
        }
    }
}
