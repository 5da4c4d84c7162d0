//! What the MuJoCo world publishes in the running system: `<prefix>/sim/state` (the world
//! state, for the renderer in the capture process and for the expert) and `<prefix>/sim/task`
//! (the task truth, for the task monitor and the expert). Both are simulation-only, privileged
//! services: nothing on the robot's control path reads them.
//!
//! ```
//! use eatr_shm_schema::services::Topic;
//! use eatr_sim::topics::{SimTaskTopic, SimWorldTopic};
//! assert_eq!(SimWorldTopic::service_name("eatr"), "eatr/sim/state");
//! assert_eq!(SimTaskTopic::service_name("eatr"), "eatr/sim/task");
//! ```

use eatr_shm_schema::ipc::HasHeader;
use eatr_shm_schema::services::{Qos, Topic};
use eatr_shm_schema::{SampleHeader, ZeroValid};
use iceoryx2::prelude::ZeroCopySend;

use crate::episode::{BasketColour, Condition, PositionSet, Side};
use crate::state::{Pose, SimState};
use crate::truth::TaskTruth;

/// One world state, stamped with the monotonic time it was taken at.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("eatr::SimWorldSample")]
pub struct SimWorldSample {
    pub header: SampleHeader,
    pub state: SimState,
}

// SAFETY: plain old data (integers, floats and arrays of them); all-zero bytes are a state
// that `SimState::check` refuses (layout version 0), never undefined behaviour.
unsafe impl ZeroValid for SimWorldSample {}

impl HasHeader for SimWorldSample {
    fn header(&self) -> &SampleHeader {
        &self.header
    }
    fn header_mut(&mut self) -> &mut SampleHeader {
        &mut self.header
    }
}

/// `sim/state`: simrobot → capture (renderer), policy (expert). Latest wins.
#[derive(Debug, Clone, Copy)]
pub struct SimWorldTopic;

impl Topic for SimWorldTopic {
    type Payload = SimWorldSample;
    const SUFFIX: &'static str = "sim/state";
    const QOS: Qos = Qos::LATEST;
}

/// No hand / basket in the codes of [`SimTaskSample`].
const NONE: u8 = 0;

/// The task truth as a fixed sample (see [`TaskTruth`] for the fields).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("eatr::SimTaskSample")]
pub struct SimTaskSample {
    pub header: SampleHeader,
    pub seed: u64,
    /// Physics time of the episode, ns.
    pub t_ns: u64,
    pub bottle: Pose,
    /// Red, blue.
    pub baskets: [Pose; 2],
    pub bottle_lift_m: f64,
    pub hand_to_bottle_m: [f64; 2],
    pub bottle_px: [[f64; 2]; 2],
    /// `Condition::code`.
    pub condition: u8,
    /// 0 = ID, 1 = OOD.
    pub positions: u8,
    pub grasped: u8,
    /// 0 none, 1 left, 2 right.
    pub grasping_hand: u8,
    /// 0 none, 1 red, 2 blue.
    pub placed_in: u8,
    pub returned: u8,
    pub fallen: u8,
    pub touching_gripper: [u8; 2],
    pub bottle_in_view: [u8; 2],
    /// Whether `bottle_px[view]` holds a pixel.
    pub bottle_px_valid: [u8; 2],
    pub _reserved: [u8; 3],
}

// SAFETY: plain old data; all-zero bytes read as "nothing grasped, nothing placed".
unsafe impl ZeroValid for SimTaskSample {}

impl HasHeader for SimTaskSample {
    fn header(&self) -> &SampleHeader {
        &self.header
    }
    fn header_mut(&mut self) -> &mut SampleHeader {
        &mut self.header
    }
}

/// `sim/task`: simrobot → task monitor (`--sim-truth`), policy (expert), recorder. Latest wins.
#[derive(Debug, Clone, Copy)]
pub struct SimTaskTopic;

impl Topic for SimTaskTopic {
    type Payload = SimTaskSample;
    const SUFFIX: &'static str = "sim/task";
    const QOS: Qos = Qos::LATEST;
}

fn flag(b: bool) -> u8 {
    u8::from(b)
}

impl SimTaskSample {
    /// Fills the sample's fields (not the header) from `truth`.
    pub fn set(&mut self, truth: &TaskTruth) {
        self.seed = truth.seed;
        self.t_ns = (truth.t_s * 1e9).round() as u64;
        self.bottle = truth.bottle;
        self.baskets = truth.baskets;
        self.bottle_lift_m = truth.bottle_lift_m;
        self.hand_to_bottle_m = truth.hand_to_bottle_m;
        self.condition = truth.condition.code();
        self.positions = flag(truth.positions == PositionSet::Ood);
        self.grasped = flag(truth.grasped);
        self.grasping_hand = match truth.grasping_hand {
            None => NONE,
            Some(Side::Left) => 1,
            Some(Side::Right) => 2,
        };
        self.placed_in = match truth.placed_in {
            None => NONE,
            Some(BasketColour::Red) => 1,
            Some(BasketColour::Blue) => 2,
        };
        self.returned = flag(truth.returned);
        self.fallen = flag(truth.fallen);
        self.touching_gripper = truth.touching_gripper.map(flag);
        self.bottle_in_view = truth.bottle_in_view.map(flag);
        for view in 0..2 {
            self.bottle_px_valid[view] = flag(truth.bottle_px[view].is_some());
            self.bottle_px[view] = truth.bottle_px[view].unwrap_or([0.0; 2]);
        }
        self._reserved = [0; 3];
    }

    /// The truth this sample carries; an error names the first field out of its range (a
    /// sample from another writer, or corrupt).
    pub fn truth(&self) -> Result<TaskTruth, String> {
        let condition = Condition::from_code(self.condition)
            .ok_or_else(|| format!("sim/task: unknown condition {}", self.condition))?;
        let positions = match self.positions {
            0 => PositionSet::Id,
            1 => PositionSet::Ood,
            other => return Err(format!("sim/task: unknown position set {other}")),
        };
        let grasping_hand = match self.grasping_hand {
            NONE => None,
            1 => Some(Side::Left),
            2 => Some(Side::Right),
            other => return Err(format!("sim/task: unknown grasping hand {other}")),
        };
        let placed_in = match self.placed_in {
            NONE => None,
            1 => Some(BasketColour::Red),
            2 => Some(BasketColour::Blue),
            other => return Err(format!("sim/task: unknown basket {other}")),
        };
        let numbers = [self.bottle_lift_m]
            .iter()
            .chain(&self.hand_to_bottle_m)
            .chain(self.bottle_px.iter().flatten())
            .chain(
                [self.bottle, self.baskets[0], self.baskets[1]]
                    .iter()
                    .flat_map(|p| p.pos_m.iter().chain(&p.quat_wxyz)),
            )
            .all(|v| v.is_finite());
        if !numbers {
            return Err("sim/task: a pose or distance is not finite".into());
        }
        let px = |view: usize| (self.bottle_px_valid[view] != 0).then_some(self.bottle_px[view]);
        Ok(TaskTruth {
            seed: self.seed,
            t_s: self.t_ns as f64 * 1e-9,
            condition,
            positions,
            bottle: self.bottle,
            bottle_lift_m: self.bottle_lift_m,
            touching_gripper: self.touching_gripper.map(|b| b != 0),
            grasped: self.grasped != 0,
            grasping_hand,
            placed_in,
            returned: self.returned != 0,
            bottle_in_view: self.bottle_in_view.map(|b| b != 0),
            bottle_px: [px(0), px(1)],
            hand_to_bottle_m: self.hand_to_bottle_m,
            fallen: self.fallen != 0,
            baskets: self.baskets,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth() -> TaskTruth {
        TaskTruth {
            seed: 42,
            t_s: 12.345,
            condition: Condition::Occluded,
            positions: PositionSet::Ood,
            bottle: Pose {
                pos_m: [0.5, -0.1, 0.8],
                quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            },
            bottle_lift_m: 0.07,
            touching_gripper: [false, true],
            grasped: true,
            grasping_hand: Some(Side::Right),
            placed_in: Some(BasketColour::Blue),
            returned: false,
            bottle_in_view: [false, true],
            bottle_px: [None, Some([160.5, 120.25])],
            hand_to_bottle_m: [0.4, 0.01],
            fallen: false,
            baskets: [Pose::IDENTITY, Pose::IDENTITY],
        }
    }

    #[test]
    fn the_truth_survives_the_sample() {
        let mut sample = SimTaskSample::zeroed_box();
        sample.set(&truth());
        assert_eq!(sample.truth().unwrap(), truth());
    }

    #[test]
    fn a_corrupt_sample_names_its_field() {
        let mut sample = SimTaskSample::zeroed_box();
        sample.set(&truth());
        sample.placed_in = 9;
        assert!(sample.truth().unwrap_err().contains("basket 9"));
        sample.set(&truth());
        sample.hand_to_bottle_m[0] = f64::NAN;
        assert!(sample.truth().unwrap_err().contains("not finite"));
    }

    #[test]
    fn a_zeroed_world_sample_is_refused() {
        let sample = SimWorldSample::zeroed_box();
        assert!(sample.state.check().unwrap_err().contains("version 0"));
        let mut ok = SimWorldSample::zeroed_box();
        ok.state = SimState::empty();
        assert_eq!(ok.state.check(), Ok(()));
        ok.state.nq = 1000;
        assert!(ok.state.check().unwrap_err().contains("nq = 1000"));
    }
}
