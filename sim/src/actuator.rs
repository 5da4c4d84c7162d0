//! MIT-mode actuation: the torque law every simulated motor applies.
//!
//! `tau = kp (q* - q) + kd (dq* - dq) + tau_ff`, clamped to the joint's effort limit. The
//! inputs are exactly what a motor decodes from a CAN command frame
//! ([`eatr_drivers::can::mit`]); [`eatr_drivers::sim::ActuatorCommand`] (what the CAN path
//! hands the simulated robot today) has no torque field, so it converts with `tau_ff = 0`.

use eatr_drivers::sim::ActuatorCommand;

/// One motor's MIT-mode command.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MitCommand {
    pub q_rad: f64,
    pub dq_rad_s: f64,
    pub kp_nm_per_rad: f64,
    pub kd_nm_s_per_rad: f64,
    pub tau_ff_nm: f64,
}

impl From<ActuatorCommand> for MitCommand {
    fn from(c: ActuatorCommand) -> Self {
        MitCommand {
            q_rad: c.q_rad,
            dq_rad_s: c.dq_rad_s,
            kp_nm_per_rad: c.kp_nm_per_rad,
            kd_nm_s_per_rad: c.kd_nm_s_per_rad,
            tau_ff_nm: c.tau_ff_nm,
        }
    }
}

/// The torque a motor applies for `command` at the measured `q_rad`, `dq_rad_s`, limited to
/// `±effort_nm`. A command with a non-finite field produces no torque (a real driver rejects
/// such a frame; the CAN codec cannot even encode one).
pub fn mit_torque_nm(command: &MitCommand, q_rad: f64, dq_rad_s: f64, effort_nm: f64) -> f64 {
    let c = command;
    let tau = c.kp_nm_per_rad * (c.q_rad - q_rad)
        + c.kd_nm_s_per_rad * (c.dq_rad_s - dq_rad_s)
        + c.tau_ff_nm;
    if tau.is_finite() {
        tau.clamp(-effort_nm, effort_nm)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_law_against_a_hand_computation() {
        // kp 60 * (0.5 - 0.3) = 12; kd 1.5 * (0.2 - (-0.4)) = 0.9; + 0.25 = 13.15 N·m.
        let c = MitCommand {
            q_rad: 0.5,
            dq_rad_s: 0.2,
            kp_nm_per_rad: 60.0,
            kd_nm_s_per_rad: 1.5,
            tau_ff_nm: 0.25,
        };
        assert!((mit_torque_nm(&c, 0.3, -0.4, 18.0) - 13.15).abs() < 1e-12);
        // Past the effort limit it saturates, in both directions.
        assert_eq!(mit_torque_nm(&c, -1.0, 0.0, 18.0), 18.0);
        assert_eq!(mit_torque_nm(&c, 2.0, 0.0, 18.0), -18.0);
        // Pure damping (the executor's SAFE command): -kd dq.
        let damp = MitCommand {
            kd_nm_s_per_rad: 2.0,
            ..MitCommand::default()
        };
        assert!((mit_torque_nm(&damp, 1.0, 0.7, 18.0) + 1.4).abs() < 1e-12);
    }

    #[test]
    fn a_can_command_converts_with_its_feed_forward_torque() {
        let a = ActuatorCommand {
            q_rad: 0.1,
            dq_rad_s: 0.2,
            kp_nm_per_rad: 3.0,
            kd_nm_s_per_rad: 4.0,
            tau_ff_nm: 0.5,
        };
        let m = MitCommand::from(a);
        assert_eq!(
            (
                m.q_rad,
                m.dq_rad_s,
                m.kp_nm_per_rad,
                m.kd_nm_s_per_rad,
                m.tau_ff_nm
            ),
            (0.1, 0.2, 3.0, 4.0, 0.5)
        );
    }

    #[test]
    fn a_non_finite_command_applies_no_torque() {
        let c = MitCommand {
            q_rad: f64::NAN,
            kp_nm_per_rad: 10.0,
            ..MitCommand::default()
        };
        assert_eq!(mit_torque_nm(&c, 0.0, 0.0, 5.0), 0.0);
    }
}
