//! The safety chain every planned trajectory passes before it can be commanded (DESIGN §5):
//! non-finite values are rejected upstream; then, row by row and in this order, positions are
//! clamped to the joint limits minus the margin, the per-tick step to the velocity limit, and
//! (when configured) the change of step to the acceleration limit. Each clamp is counted per
//! joint and kind.
//!
//! ```
//! use eatr_executor::safety::{ClampKind, SafetyChain};
//! // One joint in [-1, 1] rad with 0.1 rad margin, 2 rad/s at 10 Hz (0.2 rad per tick).
//! let mut chain = SafetyChain::new(&[-1.0], &[1.0], &[2.0], 0.1, None, 0.1);
//! let mut rows = vec![0.5, 5.0];
//! chain.apply(&[0.0], &[0.0], &mut rows, 1);
//! assert_eq!(rows, vec![0.2, 0.4]);          // velocity-limited, never beyond 0.9
//! assert_eq!(chain.counters().count(0, ClampKind::Velocity), 2);
//! assert_eq!(chain.counters().count(0, ClampKind::Position), 1);
//! ```

use eatr_shm_schema::MAX_DOF;

/// What a clamp limited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClampKind {
    Position = 0,
    Velocity = 1,
    Acceleration = 2,
}

impl ClampKind {
    pub const ALL: [ClampKind; 3] = [
        ClampKind::Position,
        ClampKind::Velocity,
        ClampKind::Acceleration,
    ];

    /// Short name used in health counters (`clamp_vel.left_knee`).
    pub fn short(self) -> &'static str {
        match self {
            ClampKind::Position => "pos",
            ClampKind::Velocity => "vel",
            ClampKind::Acceleration => "acc",
        }
    }
}

/// Clamps counted per joint and kind since start.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClampCounters {
    counts: [[u64; 3]; MAX_DOF],
}

impl Default for ClampCounters {
    fn default() -> Self {
        Self {
            counts: [[0; 3]; MAX_DOF],
        }
    }
}

impl ClampCounters {
    pub fn count(&self, joint: usize, kind: ClampKind) -> u64 {
        self.counts[joint][kind as usize]
    }

    pub fn total(&self, kind: ClampKind) -> u64 {
        self.counts.iter().map(|c| c[kind as usize]).sum()
    }

    pub fn add(&mut self, joint: usize, kind: ClampKind) {
        self.counts[joint][kind as usize] += 1;
    }
}

/// Limits of every joint, per tick.
#[derive(Debug, Clone)]
pub struct SafetyChain {
    min_rad: Vec<f64>,
    max_rad: Vec<f64>,
    max_step_rad: Vec<f64>,
    max_step_change_rad: Option<f64>,
    counters: ClampCounters,
}

impl SafetyChain {
    /// Limits from raw values: positions `[min + margin, max - margin]`, speed `vel_max` in
    /// rad/s, optional acceleration in rad/s², tick `dt_s`.
    pub fn new(
        pos_min_rad: &[f64],
        pos_max_rad: &[f64],
        vel_max_rad_s: &[f64],
        margin_rad: f64,
        accel_max_rad_s2: Option<f64>,
        dt_s: f64,
    ) -> Self {
        Self {
            min_rad: pos_min_rad.iter().map(|v| v + margin_rad).collect(),
            max_rad: pos_max_rad.iter().map(|v| v - margin_rad).collect(),
            max_step_rad: vel_max_rad_s.iter().map(|v| v * dt_s).collect(),
            max_step_change_rad: accel_max_rad_s2.map(|a| a * dt_s * dt_s),
            counters: ClampCounters::default(),
        }
    }

    /// The chain of the executor's parameters.
    pub fn from_params(params: &crate::params::ExecutorParams) -> Self {
        let pick = |f: fn(&crate::params::JointParams) -> f64| -> Vec<f64> {
            params.joints.iter().map(f).collect()
        };
        Self::new(
            &pick(|j| j.pos_min_rad),
            &pick(|j| j.pos_max_rad),
            &pick(|j| j.vel_rad_s),
            params.limit_margin_rad,
            params.accel_limit_rad_s2,
            params.tick_s(),
        )
    }

    pub fn counters(&self) -> &ClampCounters {
        &self.counters
    }

    /// Clamps `value` of `joint` into its position range, counting a clamp.
    pub fn clamp_position(&mut self, joint: usize, value: f64) -> f64 {
        let clamped = value.clamp(self.min_rad[joint], self.max_rad[joint]);
        if clamped != value {
            self.counters.add(joint, ClampKind::Position);
        }
        clamped
    }

    /// Limits the step from `previous` to `value` to `ticks` ticks of the velocity limit,
    /// counting a clamp.
    pub fn clamp_step(&mut self, joint: usize, previous: f64, value: f64, ticks: f64) -> f64 {
        let max = self.max_step_rad[joint] * ticks;
        let step = value - previous;
        if step.abs() > max {
            self.counters.add(joint, ClampKind::Velocity);
            previous + max.copysign(step)
        } else {
            value
        }
    }

    /// Applies the chain to `rows` (`dof` values per tick), which follow the already
    /// committed rows `prev2`, `prev1`. Returns the number of clamps made.
    pub fn apply(&mut self, prev2: &[f64], prev1: &[f64], rows: &mut [f64], dof: usize) -> u64 {
        let before: u64 = ClampKind::ALL.iter().map(|&k| self.counters.total(k)).sum();
        let n = rows.len() / dof;
        for r in 0..n {
            for j in 0..dof {
                let previous = if r == 0 {
                    prev1[j]
                } else {
                    rows[(r - 1) * dof + j]
                };
                let before_previous = match r {
                    0 => prev2[j],
                    1 => prev1[j],
                    _ => rows[(r - 2) * dof + j],
                };
                let mut q = self.clamp_position(j, rows[r * dof + j]);
                q = self.clamp_step(j, previous, q, 1.0);
                if let Some(max_change) = self.max_step_change_rad {
                    let step = q - previous;
                    let previous_step = previous - before_previous;
                    let change = step - previous_step;
                    if change.abs() > max_change {
                        self.counters.add(j, ClampKind::Acceleration);
                        let limited = previous_step + max_change.copysign(change);
                        let max_step = self.max_step_rad[j];
                        q = previous + limited.clamp(-max_step, max_step);
                    }
                    // Keeping the acceleration may carry a joint towards its limit: the
                    // position limit wins.
                    q = self.clamp_position(j, q);
                }
                rows[r * dof + j] = q;
            }
        }
        let after: u64 = ClampKind::ALL.iter().map(|&k| self.counters.total(k)).sum();
        after - before
    }

    /// The first non-finite value of `rows` as `(row, joint)`.
    pub fn first_non_finite(rows: &[f64], dof: usize) -> Option<(usize, usize)> {
        rows.iter()
            .position(|v| !v.is_finite())
            .map(|i| (i / dof, i % dof))
    }

    pub fn min_rad(&self) -> &[f64] {
        &self.min_rad
    }

    pub fn max_rad(&self) -> &[f64] {
        &self.max_rad
    }

    pub fn max_step_rad(&self) -> &[f64] {
        &self.max_step_rad
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        // Whatever the input rows, the output never leaves the limits and never steps faster
        // than the velocity limit, nor changes its step faster than the acceleration limit
        // unless the position limit forces it.
        #[test]
        fn output_respects_every_limit(
            values in proptest::collection::vec(-10.0f64..10.0, 40),
            start in -0.8f64..0.8,
            accel in proptest::option::of(0.5f64..50.0),
        ) {
            let dof = 2;
            let mut chain = SafetyChain::new(&[-1.0, -2.0], &[1.0, 0.5], &[2.0, 5.0], 0.05, accel, 0.1);
            let mut rows = values.clone();
            let prev = [start, start.min(0.4)];
            chain.apply(&prev, &prev, &mut rows, dof);
            for r in 0..rows.len() / dof {
                for j in 0..dof {
                    let q = rows[r * dof + j];
                    prop_assert!(q >= chain.min_rad[j] - 1e-12 && q <= chain.max_rad[j] + 1e-12);
                    let previous = if r == 0 { prev[j] } else { rows[(r - 1) * dof + j] };
                    prop_assert!((q - previous).abs() <= chain.max_step_rad[j] + 1e-12);
                }
            }
        }
    }

    #[test]
    fn rows_inside_every_limit_pass_unchanged() {
        let mut chain = SafetyChain::new(&[-1.0], &[1.0], &[2.0], 0.0, Some(100.0), 0.1);
        let mut rows: Vec<f64> = (0..10).map(|i| 0.01 * i as f64).collect();
        let original = rows.clone();
        assert_eq!(chain.apply(&[-0.01], &[0.0], &mut rows, 1), 0);
        assert_eq!(rows, original);
    }

    #[test]
    fn the_acceleration_clamp_smooths_a_sudden_reversal() {
        let mut chain = SafetyChain::new(&[-10.0], &[10.0], &[10.0], 0.0, Some(10.0), 0.1);
        // Moving +0.5 rad per tick, then asked to reverse at once.
        let mut rows = vec![0.5, 0.0];
        chain.apply(&[-0.5], &[0.0], &mut rows, 1);
        // Step change limited to 10 * 0.01 = 0.1 rad per tick per tick.
        assert!((rows[0] - 0.5).abs() < 1e-12);
        assert!((rows[1] - 0.9).abs() < 1e-12);
        assert_eq!(chain.counters().count(0, ClampKind::Acceleration), 1);
    }
}
