//! Subtask completion from the task truth: what a judge with privileged access to the world
//! says about the five subtasks of bottle-to-basket. Pure; the lockstep runner scores episodes
//! with it and `eatr-task-monitor --sim-truth` signals the running sequencer with it.
//!
//! ```
//! use eatr_sim::judge::{Subtask, SubtaskJudge};
//! assert_eq!(Subtask::from_name("grasp"), Some(Subtask::Grasp));
//! assert_eq!(SubtaskJudge::default().approach_done_m, 0.15);
//! ```

use crate::episode::{BasketColour, Side};
use crate::instruction::{basket_target, BasketTarget};
use crate::truth::TaskTruth;

/// The task's subtasks, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Subtask {
    Search,
    Approach,
    Grasp,
    Place,
    Return,
}

impl Subtask {
    pub const ALL: [Subtask; 5] = [
        Subtask::Search,
        Subtask::Approach,
        Subtask::Grasp,
        Subtask::Place,
        Subtask::Return,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Subtask::Search => "search",
            Subtask::Approach => "approach",
            Subtask::Grasp => "grasp",
            Subtask::Place => "place",
            Subtask::Return => "return",
        }
    }

    /// The subtask a task file's `name` denotes, if it is one of the five.
    pub fn from_name(name: &str) -> Option<Subtask> {
        Subtask::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// The basket `target` denotes in the scene of `truth` (a side is resolved by where the
/// baskets stand: +y is the robot's left).
pub fn basket_colour(target: BasketTarget, truth: &TaskTruth) -> BasketColour {
    match target {
        BasketTarget::Colour(c) => c,
        BasketTarget::Side(side) => {
            let red_on_left = truth.baskets[0].pos_m[1] > truth.baskets[1].pos_m[1];
            match (side, red_on_left) {
                (Side::Left, true) | (Side::Right, false) => BasketColour::Red,
                _ => BasketColour::Blue,
            }
        }
    }
}

/// Judges one subtask at a time from the truth.
#[derive(Debug, Clone, PartialEq)]
pub struct SubtaskJudge {
    /// `approach` is done when a gripper's grasp point is this close to the bottle's axis, m.
    pub approach_done_m: f64,
}

impl Default for SubtaskJudge {
    fn default() -> Self {
        SubtaskJudge {
            approach_done_m: 0.15,
        }
    }
}

impl SubtaskJudge {
    /// Whether `subtask` is complete in `truth`. `target` is the instructed basket (`None`:
    /// none named yet, and no placement counts); `hand` the grasping hand when known (else
    /// either hand may approach).
    pub fn done(
        &self,
        subtask: Subtask,
        truth: &TaskTruth,
        target: Option<BasketColour>,
        hand: Option<Side>,
    ) -> bool {
        let placed = target.is_some() && truth.placed_in == target;
        match subtask {
            // The bottle's centre lies in the primary camera's view (occluders aside: in the
            // occluded condition the primary camera looks at it and sees the occluder).
            Subtask::Search => truth.bottle_in_view[0],
            Subtask::Approach => {
                let d = truth.hand_to_bottle_m;
                let near = match hand {
                    Some(Side::Left) => d[0],
                    Some(Side::Right) => d[1],
                    None => d[0].min(d[1]),
                };
                near < self.approach_done_m
            }
            Subtask::Grasp => truth.grasped,
            Subtask::Place => placed,
            Subtask::Return => placed && truth.returned,
        }
    }

    /// The instructed basket of `instruction` in `truth`'s scene, if it names one.
    pub fn target(instruction: &str, truth: &TaskTruth) -> Option<BasketColour> {
        basket_target(instruction).map(|t| basket_colour(t, truth))
    }

    /// Why `subtask` counts as complete, for the sequencer's log.
    pub fn reason(subtask: Subtask, truth: &TaskTruth) -> String {
        let what = match subtask {
            Subtask::Search => "bottle in the primary view".to_string(),
            Subtask::Approach => format!(
                "gripper {:.3} m from the bottle",
                truth.hand_to_bottle_m[0].min(truth.hand_to_bottle_m[1])
            ),
            Subtask::Grasp => format!("bottle lifted {:.3} m in a gripper", truth.bottle_lift_m),
            Subtask::Place => format!(
                "bottle resting in the {} basket",
                truth.placed_in.map_or("?", |b| b.as_str())
            ),
            Subtask::Return => "arms home, bottle placed".to_string(),
        };
        format!("sim truth at t={:.2} s: {what}", truth.t_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::{Condition, PositionSet};
    use crate::state::Pose;

    fn truth() -> TaskTruth {
        let at = |y: f64| Pose {
            pos_m: [0.5, y, 0.8],
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
        };
        TaskTruth {
            seed: 1,
            t_s: 3.0,
            condition: Condition::Clean,
            positions: PositionSet::Id,
            bottle: at(0.0),
            bottle_lift_m: 0.0,
            touching_gripper: [false; 2],
            grasped: false,
            grasping_hand: None,
            placed_in: None,
            returned: true,
            bottle_in_view: [false, true],
            bottle_px: [None; 2],
            hand_to_bottle_m: [0.4, 0.5],
            fallen: false,
            // Red on the robot's right (-y), blue on its left.
            baskets: [at(-0.3), at(0.3)],
        }
    }

    #[test]
    fn each_subtask_follows_its_flag() {
        let judge = SubtaskJudge::default();
        let mut t = truth();
        let blue = Some(BasketColour::Blue);
        for s in Subtask::ALL {
            assert!(!judge.done(s, &t, blue, None), "{s:?} done at the start");
        }
        t.bottle_in_view[0] = true;
        assert!(judge.done(Subtask::Search, &t, blue, None));
        t.hand_to_bottle_m = [0.4, 0.1];
        assert!(judge.done(Subtask::Approach, &t, blue, None));
        assert!(!judge.done(Subtask::Approach, &t, blue, Some(Side::Left)));
        t.grasped = true;
        assert!(judge.done(Subtask::Grasp, &t, blue, None));
        t.placed_in = Some(BasketColour::Red);
        assert!(!judge.done(Subtask::Place, &t, blue, None), "wrong basket");
        assert!(
            !judge.done(Subtask::Place, &t, None, None),
            "none instructed"
        );
        t.placed_in = Some(BasketColour::Blue);
        assert!(judge.done(Subtask::Place, &t, blue, None));
        assert!(judge.done(Subtask::Return, &t, blue, None));
        t.returned = false;
        assert!(!judge.done(Subtask::Return, &t, blue, None));
    }

    #[test]
    fn a_side_names_the_basket_that_stands_there() {
        let t = truth();
        assert_eq!(
            SubtaskJudge::target("put it in the left basket", &t),
            Some(BasketColour::Blue)
        );
        assert_eq!(
            SubtaskJudge::target("put it in the right basket", &t),
            Some(BasketColour::Red)
        );
        assert_eq!(
            SubtaskJudge::target("put it in the red basket", &t),
            Some(BasketColour::Red)
        );
        assert_eq!(SubtaskJudge::target("grasp the bottle", &t), None);
    }
}
