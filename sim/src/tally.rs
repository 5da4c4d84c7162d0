//! What an episode's task truth added up to: when the bottle was first grasped, how near a
//! gripper came to it and how high it was lifted. One [`Tally`] is fed every truth of an
//! episode, whoever runs it — the lockstep runner at each executor tick, `eatrctl sim eval
//! --live` at each `sim/task` sample of the running system — so both score a trial alike.
//!
//! ```
//! use eatr_sim::tally::Tally;
//! let tally = Tally::default();
//! // Nothing seen yet: no grasp, no nearest hand, and an infinite distance (rounded as is).
//! assert_eq!(tally.t_grasp_s(), None);
//! assert_eq!(tally.nearest_hand(), None);
//! assert!(tally.min_hand_to_bottle_m().is_infinite());
//! ```

use crate::episode::Side;
use crate::truth::TaskTruth;

/// The running totals of one episode (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Tally {
    t_grasp_s: Option<f64>,
    min_hand_m: f64,
    nearest_hand: Option<Side>,
    max_lift_m: f64,
}

impl Default for Tally {
    fn default() -> Self {
        Tally {
            t_grasp_s: None,
            min_hand_m: f64::INFINITY,
            nearest_hand: None,
            max_lift_m: 0.0,
        }
    }
}

/// Rounded to the mm: no float dust in the JSON.
fn to_mm(m: f64) -> f64 {
    (m * 1e3).round() / 1e3
}

impl Tally {
    /// Takes the truth seen at episode time `t_s`.
    pub fn observe(&mut self, truth: &TaskTruth, t_s: f64) {
        for (hand, side) in [(0, Side::Left), (1, Side::Right)] {
            if truth.hand_to_bottle_m[hand] < self.min_hand_m {
                self.min_hand_m = truth.hand_to_bottle_m[hand];
                self.nearest_hand = Some(side);
            }
        }
        self.max_lift_m = self.max_lift_m.max(truth.bottle_lift_m);
        if truth.grasped && self.t_grasp_s.is_none() {
            self.t_grasp_s = Some(t_s);
        }
    }

    /// Episode time of the first truth that had the bottle grasped, s.
    pub fn t_grasp_s(&self) -> Option<f64> {
        self.t_grasp_s
    }

    /// The closest either gripper came to the bottle's axis, m (to the mm).
    pub fn min_hand_to_bottle_m(&self) -> f64 {
        to_mm(self.min_hand_m)
    }

    /// The gripper that came closest; `None` before the first truth.
    pub fn nearest_hand(&self) -> Option<Side> {
        self.nearest_hand
    }

    /// The highest the bottle was lifted, m (to the mm).
    pub fn max_bottle_lift_m(&self) -> f64 {
        to_mm(self.max_lift_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::Pose;
    use crate::BasketColour;

    fn truth(hand_to_bottle_m: [f64; 2], lift_m: f64, grasped: bool) -> TaskTruth {
        let pose = Pose {
            pos_m: [0.0; 3],
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
        };
        TaskTruth {
            seed: 0,
            t_s: 0.0,
            bottle: pose,
            baskets: [pose, pose],
            bottle_lift_m: lift_m,
            hand_to_bottle_m,
            bottle_px: [None, None],
            condition: crate::Condition::Clean,
            positions: crate::PositionSet::Id,
            grasped,
            grasping_hand: None,
            placed_in: None::<BasketColour>,
            returned: false,
            fallen: false,
            touching_gripper: [false; 2],
            bottle_in_view: [false; 2],
        }
    }

    #[test]
    fn the_first_grasp_the_nearest_hand_and_the_highest_lift_are_kept() {
        let mut tally = Tally::default();
        tally.observe(&truth([0.30, 0.20], 0.0, false), 0.0);
        tally.observe(&truth([0.25, 0.04321], 0.01, true), 1.5);
        tally.observe(&truth([0.01, 0.20], 0.12345, true), 2.0);
        tally.observe(&truth([0.50, 0.50], 0.02, false), 3.0);
        assert_eq!(tally.t_grasp_s(), Some(1.5));
        assert_eq!(tally.nearest_hand(), Some(Side::Left));
        assert_eq!(tally.min_hand_to_bottle_m(), 0.01);
        assert_eq!(tally.max_bottle_lift_m(), 0.123);
    }
}
