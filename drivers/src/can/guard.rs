//! The bridge's command guard: defence in depth behind the executor's own limits.
//!
//! The CAN bridge is the last process before the actuators. Every executor command it takes
//! passes this guard, joint by joint, with the same limits the executor applies: the target
//! inside the position limits minus `executor.limit_margin_rad`, and at most one command
//! period (`1 / executor.command_rate_hz`) of the velocity limit away from what the actuator
//! holds — the last stiff target the bridge sent, or, after a damping hold, the measured
//! position. A clamp here means the executor broke its invariant: it is counted per joint and
//! reported as an error, never silently absorbed.
//!
//! A joint commanded with zero stiffness (a damping command) is passed as it is: no spring
//! pulls it, and the next stiff command is measured from where the joint then is.
//!
//! ```
//! use eatr_drivers::can::guard::{CommandGuard, GuardLimits};
//! // One joint in [-1, 1] rad, 0.1 rad margin, 2 rad/s at 10 Hz: 0.2 rad per command.
//! let limits = GuardLimits::new(&[-1.0], &[1.0], &[2.0], 0.1, 10.0);
//! let mut guard = CommandGuard::new(limits);
//! // After a hold (or at start) the reference is the measured position, 0.0 rad.
//! assert_eq!(guard.limit(0, 0.5, 20.0, 0.0), Some(0.2));
//! assert_eq!(guard.limit(0, 0.3, 20.0, 0.0), Some(0.3));
//! assert_eq!(guard.limit(0, 5.0, 20.0, 0.0), Some(0.5));
//! assert_eq!(guard.clamps(0), 2);
//! ```

use eatr_shm_schema::MAX_DOF;

/// Float rounding allowed before a target counts as past a limit: the executor plans in f64
/// and sends f32 (a few 1e-7 rad at the largest joint ranges).
pub const GUARD_TOLERANCE_RAD: f64 = 1e-5;

/// The limits the guard enforces, per joint.
#[derive(Debug, Clone, PartialEq)]
pub struct GuardLimits {
    min_rad: Vec<f64>,
    max_rad: Vec<f64>,
    max_step_rad: Vec<f64>,
}

impl GuardLimits {
    /// Positions `[min + margin, max - margin]`, at most `vel_max * (1 / command_rate_hz)`
    /// per command.
    pub fn new(
        pos_min_rad: &[f64],
        pos_max_rad: &[f64],
        vel_max_rad_s: &[f64],
        margin_rad: f64,
        command_rate_hz: f64,
    ) -> Self {
        Self {
            min_rad: pos_min_rad.iter().map(|v| v + margin_rad).collect(),
            max_rad: pos_max_rad.iter().map(|v| v - margin_rad).collect(),
            max_step_rad: vel_max_rad_s.iter().map(|v| v / command_rate_hz).collect(),
        }
    }

    /// The executor's limits from a config.
    pub fn from_config(config: &eatr_rt_config::Config) -> Self {
        let joints = &config.robot.joints;
        let pick = |f: fn(&eatr_rt_config::JointLimits) -> f64| -> Vec<f64> {
            joints.iter().map(|j| f(&j.limits)).collect()
        };
        Self::new(
            &pick(|l| l.pos_min_rad),
            &pick(|l| l.pos_max_rad),
            &pick(|l| l.vel_rad_s),
            config.executor.limit_margin_rad,
            config.executor.command_rate_hz,
        )
    }

    pub fn dof(&self) -> usize {
        self.min_rad.len()
    }
}

/// What the actuators hold, and the clamps made.
#[derive(Debug, Clone)]
pub struct CommandGuard {
    limits: GuardLimits,
    /// The last stiff target sent per joint; NaN when the joint was damped since (or never
    /// commanded): then the measured position is the reference.
    held_rad: [f64; MAX_DOF],
    clamps: [u64; MAX_DOF],
    refused: u64,
}

impl CommandGuard {
    pub fn new(limits: GuardLimits) -> Self {
        Self {
            limits,
            held_rad: [f64::NAN; MAX_DOF],
            clamps: [0; MAX_DOF],
            refused: 0,
        }
    }

    /// The target `joint` may be sent for a command of `target_rad` with stiffness
    /// `kp_nm_per_rad`, the joint measured at `measured_rad` (NaN when unknown). `None`: no
    /// stiff target can be checked (nothing held and nothing measured), so the caller damps
    /// the joint instead; counted as refused.
    pub fn limit(
        &mut self,
        joint: usize,
        target_rad: f64,
        kp_nm_per_rad: f64,
        measured_rad: f64,
    ) -> Option<f64> {
        if !target_rad.is_finite() || !kp_nm_per_rad.is_finite() {
            // The bridge damps a non-finite command itself.
            self.held_rad[joint] = f64::NAN;
            return Some(target_rad);
        }
        if kp_nm_per_rad == 0.0 {
            self.held_rad[joint] = f64::NAN;
            return Some(target_rad);
        }
        let (min, max) = (self.limits.min_rad[joint], self.limits.max_rad[joint]);
        let reference = if self.held_rad[joint].is_nan() {
            if !measured_rad.is_finite() {
                self.refused += 1;
                return None;
            }
            measured_rad.clamp(min, max)
        } else {
            self.held_rad[joint]
        };
        let mut q = target_rad;
        let mut clamped = false;
        if q < min - GUARD_TOLERANCE_RAD || q > max + GUARD_TOLERANCE_RAD {
            q = q.clamp(min, max);
            clamped = true;
        }
        let max_step = self.limits.max_step_rad[joint];
        let step = q - reference;
        if step.abs() > max_step + GUARD_TOLERANCE_RAD {
            q = reference + max_step.copysign(step);
            clamped = true;
        }
        if clamped {
            self.clamps[joint] += 1;
        }
        self.held_rad[joint] = q;
        Some(q)
    }

    /// The bridge sent `joint` a damping hold: the next stiff command is measured from where
    /// the joint then is.
    pub fn held(&mut self, joint: usize) {
        self.held_rad[joint] = f64::NAN;
    }

    /// Clamps of `joint` since start.
    pub fn clamps(&self, joint: usize) -> u64 {
        self.clamps[joint]
    }

    /// Clamps of every joint since start.
    pub fn total_clamps(&self) -> u64 {
        self.clamps[..self.limits.dof()].iter().sum()
    }

    /// Stiff commands refused for want of a measured position.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    pub fn limits(&self) -> &GuardLimits {
        &self.limits
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn guard() -> CommandGuard {
        CommandGuard::new(GuardLimits::new(
            &[-1.0, -2.0],
            &[1.0, 0.5],
            &[2.0, 5.0],
            0.05,
            10.0,
        ))
    }

    proptest! {
        // Whatever the executor sends, consecutive stiff targets step at most one period of
        // the velocity limit and stay inside the limits; after a damping command the first
        // stiff one is that close to the measured position.
        #[test]
        fn what_leaves_the_guard_keeps_every_limit(
            commands in proptest::collection::vec(
                (0usize..2, -10.0f64..10.0, prop_oneof![Just(0.0), 1.0f64..100.0], -3.0f64..3.0),
                1..80,
            ),
        ) {
            let mut g = guard();
            let mut last: [Option<f64>; 2] = [None, None];
            for (joint, target, kp, measured) in commands {
                let out = g.limit(joint, target, kp, measured).expect("measured is finite");
                if kp == 0.0 {
                    last[joint] = None;
                    continue;
                }
                let (min, max) = (g.limits.min_rad[joint], g.limits.max_rad[joint]);
                prop_assert!(out >= min - 1e-12 && out <= max + 1e-12);
                let reference = last[joint].unwrap_or(measured.clamp(min, max));
                prop_assert!((out - reference).abs() <= g.limits.max_step_rad[joint] + GUARD_TOLERANCE_RAD + 1e-12);
                last[joint] = Some(out);
            }
        }
    }

    #[test]
    fn commands_inside_the_limits_pass_unchanged_and_uncounted() {
        let mut g = guard();
        let mut q = 0.0;
        for _ in 0..20 {
            q += 0.19;
            q = f64::min(q, 0.9);
            assert_eq!(g.limit(0, q, 30.0, 0.0), Some(q));
        }
        // f32 rounding of a target on the limit is not a clamp.
        assert_eq!(g.limit(0, 0.95 + 1e-7, 30.0, 0.0), Some(0.95 + 1e-7));
        assert_eq!(g.total_clamps(), 0);
    }

    #[test]
    fn after_a_hold_the_measured_position_is_the_reference() {
        let mut g = guard();
        assert_eq!(g.limit(0, 0.1, 30.0, 0.0), Some(0.1));
        g.held(0);
        // The arm sagged to -0.8 while damped: a command back to 0.1 is a jump of 0.9 rad.
        let first = g.limit(0, 0.1, 30.0, -0.8).unwrap();
        assert!((first - -0.6).abs() < 1e-12, "{first}");
        assert_eq!(g.clamps(0), 1);
        // A damping command from the executor resets it the same way.
        assert_eq!(g.limit(0, 0.4, 0.0, -0.6), Some(0.4));
        assert_eq!(g.limit(0, -0.6, 30.0, -0.6), Some(-0.6));
        assert_eq!(g.clamps(0), 1);
    }

    #[test]
    fn nothing_to_measure_against_refuses_a_stiff_command() {
        let mut g = guard();
        assert_eq!(g.limit(1, 0.1, 30.0, f64::NAN), None);
        assert_eq!(g.refused(), 1);
        assert_eq!(g.limit(1, 0.1, 0.0, f64::NAN), Some(0.1), "damping passes");
    }
}
