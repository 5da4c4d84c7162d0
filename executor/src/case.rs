//! One transition as data: the input and output of `eatrctl stitch`, run through the
//! executor's own [`Stitcher`] and [`SafetyChain`].
//!
//! ```
//! use eatr_executor::case::StitchCase;
//! let case: StitchCase = serde_json::from_str(r#"{
//!     "dt": 0.1, "commit_ticks": 1, "blend_steps": 8, "waypoints": 8, "now_tick": 103,
//!     "committed_start_tick": 100, "committed": [[0.0], [0.0], [0.0], [0.0]],
//!     "chunk_obs_tick": 101, "chunk": [[0.3], [0.3], [0.3], [0.3], [0.3], [0.3], [0.3], [0.3],
//!                                      [0.3], [0.3], [0.3], [0.3], [0.3], [0.3], [0.3]]
//! }"#).unwrap();
//! let outcome = case.run().unwrap();
//! assert!(outcome.accepted);
//! assert_eq!((outcome.blend_start_tick, outcome.blend_end_tick), (104, 112));
//! assert_eq!(outcome.trajectory.len(), 16);   // ticks 100..=115
//! assert_eq!(outcome.trajectory[12][0], 0.3); // tick 112: the chunk, unchanged
//! ```

use serde::{Deserialize, Serialize};

use crate::safety::SafetyChain;
use crate::stitch::{StitchGeometry, StitchInput, Stitcher};
use eatr_shm_schema::{MAX_HORIZON, MAX_WAYPOINTS};

/// Largest tick a case may name: the largest integer a JSON number carries exactly (28
/// million years at 10 Hz), so tick arithmetic cannot overflow.
pub const MAX_CASE_TICK: u64 = (1 << 53) - 1;

/// Most rows of `committed` or `chunk`: far beyond any buffer the executor keeps.
pub const MAX_CASE_ROWS: usize = 100_000;

/// Joint limits of a case (rad, rad/s, rad/s²).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseLimits {
    pub pos_min: Vec<f64>,
    pub pos_max: Vec<f64>,
    pub vel_max: Vec<f64>,
    /// Optional acceleration limit per joint (the executor uses one value for all joints).
    #[serde(default)]
    pub acc_max: Option<f64>,
    /// Distance kept from the position limits, rad.
    #[serde(default)]
    pub margin: f64,
}

/// A transition to compute. Angles in rad, `dt` in s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StitchCase {
    pub dt: f64,
    pub commit_ticks: usize,
    pub blend_steps: usize,
    pub waypoints: usize,
    pub now_tick: u64,
    pub committed_start_tick: u64,
    /// Rows for ticks `committed_start_tick..`.
    pub committed: Vec<Vec<f64>>,
    pub chunk_obs_tick: u64,
    /// Rows for ticks `chunk_obs_tick..`.
    pub chunk: Vec<Vec<f64>>,
    #[serde(default)]
    pub limits: Option<CaseLimits>,
}

/// The result, as `eatrctl stitch` prints it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StitchOutcome {
    pub accepted: bool,
    pub reason: Option<String>,
    pub start_tick: u64,
    pub blend_start_tick: u64,
    pub blend_end_tick: u64,
    /// Rows for ticks `start_tick..` (the committed rows unchanged when not accepted).
    pub trajectory: Vec<Vec<f64>>,
    pub clamps: u64,
}

/// A case that cannot be computed at all (malformed input), naming the field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct CaseError {
    pub field: String,
    pub message: String,
}

fn case_error(field: impl Into<String>, message: impl Into<String>) -> CaseError {
    CaseError {
        field: field.into(),
        message: message.into(),
    }
}

impl StitchCase {
    /// Checks the parts that make the case computable at all.
    fn validate(&self) -> Result<usize, CaseError> {
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(case_error(
                "dt",
                format!("must be finite and > 0, got {}", self.dt),
            ));
        }
        // The ranges the executor itself runs (a chunk's horizon bounds the window), so a
        // case cannot ask for an allocation or a loop no robot would.
        for (field, value) in [
            ("commit_ticks", self.commit_ticks),
            ("blend_steps", self.blend_steps),
        ] {
            if !(1..=MAX_HORIZON).contains(&value) {
                return Err(case_error(
                    field,
                    format!("must be in 1..={MAX_HORIZON}, got {value}"),
                ));
            }
        }
        if !(2..=MAX_WAYPOINTS).contains(&self.waypoints) {
            return Err(case_error(
                "waypoints",
                format!("must be in 2..={MAX_WAYPOINTS}, got {}", self.waypoints),
            ));
        }
        for (field, tick) in [
            ("now_tick", self.now_tick),
            ("committed_start_tick", self.committed_start_tick),
            ("chunk_obs_tick", self.chunk_obs_tick),
        ] {
            if tick > MAX_CASE_TICK {
                return Err(case_error(
                    field,
                    format!("must be at most {MAX_CASE_TICK}, got {tick}"),
                ));
            }
        }
        for (field, rows) in [("committed", &self.committed), ("chunk", &self.chunk)] {
            if rows.len() > MAX_CASE_ROWS {
                return Err(case_error(
                    field,
                    format!("has {} rows, at most {MAX_CASE_ROWS}", rows.len()),
                ));
            }
        }
        let dof = self
            .committed
            .first()
            .map(Vec::len)
            .ok_or_else(|| case_error("committed", "needs at least one row"))?;
        if dof == 0 || dof > eatr_shm_schema::MAX_DOF {
            return Err(case_error(
                "committed[0]",
                format!("must have 1..=64 joints, got {dof}"),
            ));
        }
        for (i, row) in self.committed.iter().enumerate() {
            if row.len() != dof {
                return Err(case_error(
                    format!("committed[{i}]"),
                    format!("has {} values, committed[0] has {dof}", row.len()),
                ));
            }
            if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                return Err(case_error(format!("committed[{i}][{j}]"), "is not finite"));
            }
        }
        if let Some(limits) = &self.limits {
            for (name, values) in [
                ("pos_min", &limits.pos_min),
                ("pos_max", &limits.pos_max),
                ("vel_max", &limits.vel_max),
            ] {
                if values.len() != dof {
                    return Err(case_error(
                        format!("limits.{name}"),
                        format!("has {} values, the trajectory {dof} joints", values.len()),
                    ));
                }
                if let Some(j) = values.iter().position(|v| !v.is_finite()) {
                    return Err(case_error(format!("limits.{name}[{j}]"), "is not finite"));
                }
            }
            for j in 0..dof {
                if limits.pos_min[j] + limits.margin >= limits.pos_max[j] - limits.margin {
                    return Err(case_error(
                        format!("limits.pos_min[{j}]"),
                        "must be below pos_max minus twice the margin",
                    ));
                }
                if limits.vel_max[j] <= 0.0 {
                    return Err(case_error(format!("limits.vel_max[{j}]"), "must be > 0"));
                }
            }
            if let Some(a) = limits.acc_max {
                if !(a.is_finite() && a > 0.0) {
                    return Err(case_error("limits.acc_max", "must be finite and > 0"));
                }
            }
        }
        Ok(dof)
    }

    /// Runs the transition. `Err` only for malformed input; an unusable chunk is an
    /// `accepted: false` outcome with the committed trajectory unchanged.
    pub fn run(&self) -> Result<StitchOutcome, CaseError> {
        let dof = self.validate()?;
        let s = self.now_tick + self.commit_ticks as u64;
        let e = s + self.blend_steps as u64;
        let refuse = |reason: String| StitchOutcome {
            accepted: false,
            reason: Some(reason),
            start_tick: self.committed_start_tick,
            blend_start_tick: s,
            blend_end_tick: e,
            trajectory: self.committed.clone(),
            clamps: 0,
        };
        if let Some((i, row)) = self.chunk.iter().enumerate().find(|(_, r)| r.len() != dof) {
            return Ok(refuse(format!(
                "chunk row {i} has {} joints, the trajectory {dof}",
                row.len()
            )));
        }
        if self.chunk.is_empty() {
            return Ok(refuse("the chunk has no rows".into()));
        }
        for (i, row) in self.chunk.iter().enumerate() {
            if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                return Ok(refuse(format!("chunk row {i}, joint {j} is not finite")));
            }
        }
        let committed_end = self.committed_start_tick + self.committed.len() as u64;
        if s - 1 < self.committed_start_tick || s > committed_end {
            return Ok(refuse(format!(
                "the committed trajectory covers ticks {}..{committed_end}, it must contain the seam tick {}",
                self.committed_start_tick,
                s - 1
            )));
        }
        let committed_row =
            |tick: u64| &self.committed[(tick - self.committed_start_tick) as usize];
        let prev1 = committed_row(s - 1).clone();
        let prev2 = if s >= 2 && s - 2 >= self.committed_start_tick {
            committed_row(s - 2).clone()
        } else {
            prev1.clone()
        };
        let stitcher = Stitcher::new(StitchGeometry {
            commit_ticks: self.commit_ticks,
            blend_steps: self.blend_steps,
            waypoints: self.waypoints,
        });
        let flat: Vec<f64> = self.chunk.iter().flatten().copied().collect();
        let mut out = vec![0.0; (self.chunk.len() + self.blend_steps + 1) * dof];
        let rows = match stitcher.stitch(
            &StitchInput {
                start_tick: s,
                committed_prev2: &prev2,
                committed_prev1: &prev1,
                obs_tick: self.chunk_obs_tick,
                chunk: &flat,
                rows: self.chunk.len(),
                dof,
            },
            &mut out,
        ) {
            Ok(rows) => rows,
            Err(reason) => return Ok(refuse(reason.to_string())),
        };
        let mut clamps = 0;
        if let Some(limits) = &self.limits {
            let mut chain = SafetyChain::new(
                &limits.pos_min,
                &limits.pos_max,
                &limits.vel_max,
                limits.margin,
                limits.acc_max,
                self.dt,
            );
            clamps = chain.apply(&prev2, &prev1, &mut out[..rows * dof], dof);
        }
        let mut trajectory: Vec<Vec<f64>> =
            self.committed[..(s - self.committed_start_tick) as usize].to_vec();
        trajectory.extend(out[..rows * dof].chunks_exact(dof).map(<[f64]>::to_vec));
        Ok(StitchOutcome {
            accepted: true,
            reason: None,
            start_tick: self.committed_start_tick,
            blend_start_tick: s,
            blend_end_tick: e,
            trajectory,
            clamps,
        })
    }
}
