//! Episodes: one seed gives the whole scene (bottle position from the ID or the OOD set,
//! basket sides, lighting, table texture) and the evaluation condition.

use std::fmt;
use std::str::FromStr;

use crate::mjcf::{TABLE_MATERIALS, TABLE_TOP_Z_M};
use crate::rng::SplitMix64;
use crate::SimError;

/// The evaluation condition.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Default,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Condition {
    #[default]
    Clean,
    /// The method's severe asymmetric occlusion: the bottle is hidden in the primary (left)
    /// view and at least partly visible in the auxiliary (right) one.
    Occluded,
    /// Head and waist follow a gait-like disturbance on top of their commands.
    HeadMotion,
}

impl Condition {
    pub const ALL: [Condition; 3] = [Condition::Clean, Condition::Occluded, Condition::HeadMotion];

    pub fn as_str(self) -> &'static str {
        match self {
            Condition::Clean => "clean",
            Condition::Occluded => "occluded",
            Condition::HeadMotion => "head-motion",
        }
    }

    pub fn code(self) -> u8 {
        self as u8
    }

    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(code as usize).copied()
    }
}

impl fmt::Display for Condition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Condition {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        Self::ALL
            .into_iter()
            .find(|c| c.as_str() == s)
            .ok_or_else(|| {
                SimError::bad(
                    "condition",
                    format!("{s:?} is not one of clean, occluded, head-motion"),
                )
            })
    }
}

/// Which set the bottle's position comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PositionSet {
    /// Positions the demonstrations cover.
    #[default]
    Id,
    /// Positions they do not (farther out, or farther to a side), all still reachable.
    Ood,
}

impl PositionSet {
    pub fn as_str(self) -> &'static str {
        match self {
            PositionSet::Id => "id",
            PositionSet::Ood => "ood",
        }
    }
}

impl fmt::Display for PositionSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for PositionSet {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s {
            "id" => Ok(PositionSet::Id),
            "ood" => Ok(PositionSet::Ood),
            _ => Err(SimError::bad(
                "positions",
                format!("{s:?} is not one of id, ood"),
            )),
        }
    }
}

/// The ID region of the bottle's centre on the table, m: x (forward) and y (left) ranges.
pub const ID_X_M: [f64; 2] = [0.40, 0.50];
pub const ID_Y_M: [f64; 2] = [-0.10, 0.10];
/// The OOD band: beyond the ID region forward, or to either side of it.
pub const OOD_FAR_X_M: [f64; 2] = [0.52, 0.56];
pub const OOD_SIDE_ABS_Y_M: [f64; 2] = [0.12, 0.15];
/// Basket centres: x forward, |y| to either side.
pub const BASKET_X_M: f64 = 0.45;
pub const BASKET_ABS_Y_M: f64 = 0.30;

/// The scene's looks, varied within bounds per episode.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Look {
    /// Key light diffuse colour, each channel in [0.45, 0.9].
    pub light_diffuse: [f32; 3],
    /// Key light position, m.
    pub lamp_pos_m: [f64; 3],
    /// Index of the table-top material (texture), `< TABLE_MATERIALS`.
    pub table_material: u32,
}

/// Everything an episode's seed decides.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EpisodeSpec {
    pub seed: u64,
    pub condition: Condition,
    pub positions: PositionSet,
    /// The bottle's centre on the table, m.
    pub bottle_xy_m: [f64; 2],
    /// Rotation of the bottle about its axis, rad (visual only: it is a cylinder).
    pub bottle_yaw_rad: f64,
    /// The red basket is on the robot's left (+y) side; the blue one then on its right.
    pub red_on_left: bool,
    pub look: Look,
    /// Phase offset of the head-motion disturbance, rad.
    pub gait_phase_rad: f64,
}

impl EpisodeSpec {
    /// The episode of `seed` (the same scene for the same arguments, always).
    pub fn sample(seed: u64, condition: Condition, positions: PositionSet) -> Self {
        // The scene depends on the seed and the position set, not on the condition: the same
        // seed shows the same table in every condition.
        let mut r = SplitMix64::new(seed ^ 0x005E_ED0F_EA72_0000);
        let bottle_xy_m = match positions {
            PositionSet::Id => [r.range(ID_X_M[0], ID_X_M[1]), r.range(ID_Y_M[0], ID_Y_M[1])],
            PositionSet::Ood => {
                if r.coin() {
                    [
                        r.range(OOD_FAR_X_M[0], OOD_FAR_X_M[1]),
                        r.range(ID_Y_M[0], ID_Y_M[1]),
                    ]
                } else {
                    let side = if r.coin() { 1.0 } else { -1.0 };
                    [
                        r.range(ID_X_M[0], OOD_FAR_X_M[1]),
                        side * r.range(OOD_SIDE_ABS_Y_M[0], OOD_SIDE_ABS_Y_M[1]),
                    ]
                }
            }
        };
        let bottle_yaw_rad = r.range(-std::f64::consts::PI, std::f64::consts::PI);
        let red_on_left = r.coin();
        let base = r.range(0.55, 0.85);
        let light_diffuse = [
            (base * r.range(0.9, 1.06)).clamp(0.45, 0.9) as f32,
            (base * r.range(0.9, 1.06)).clamp(0.45, 0.9) as f32,
            (base * r.range(0.9, 1.06)).clamp(0.45, 0.9) as f32,
        ];
        let lamp_pos_m = [r.range(-0.2, 0.9), r.range(-0.9, 0.9), r.range(2.2, 3.0)];
        let table_material = (r.next_u64() % TABLE_MATERIALS as u64) as u32;
        let gait_phase_rad = r.range(0.0, std::f64::consts::TAU);
        EpisodeSpec {
            seed,
            condition,
            positions,
            bottle_xy_m,
            bottle_yaw_rad,
            red_on_left,
            look: Look {
                light_diffuse,
                lamp_pos_m,
                table_material,
            },
            gait_phase_rad,
        }
    }

    /// Centre of the basket of `colour` on the table top, m.
    pub fn basket_xyz_m(&self, colour: BasketColour) -> [f64; 3] {
        let left = matches!(
            (colour, self.red_on_left),
            (BasketColour::Red, true) | (BasketColour::Blue, false)
        );
        [
            BASKET_X_M,
            if left {
                BASKET_ABS_Y_M
            } else {
                -BASKET_ABS_Y_M
            },
            TABLE_TOP_Z_M,
        ]
    }

    /// The colour of the basket on `side`.
    pub fn colour_on(&self, side: Side) -> BasketColour {
        match (side, self.red_on_left) {
            (Side::Left, true) | (Side::Right, false) => BasketColour::Red,
            _ => BasketColour::Blue,
        }
    }
}

/// A basket, by colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BasketColour {
    Red,
    Blue,
}

impl BasketColour {
    pub fn as_str(self) -> &'static str {
        match self {
            BasketColour::Red => "red",
            BasketColour::Blue => "blue",
        }
    }
}

/// The robot's left or right.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Left,
    Right,
}

/// The gait-like disturbance of the head-motion condition, added to the commanded targets of
/// head_yaw, head_pitch, waist_yaw and waist_pitch, rad: a stride at 0.9 Hz (yaw sways once per
/// stride), steps at 1.8 Hz (pitch bobs twice).
pub fn gait_offsets_rad(t_s: f64, phase_rad: f64) -> [f64; 4] {
    let stride = std::f64::consts::TAU * 0.9 * t_s + phase_rad;
    let step = 2.0 * stride;
    [
        0.08 * stride.sin(),
        0.05 * step.sin(),
        0.03 * (stride + 0.6).sin(),
        0.015 * (step + 0.3).sin(),
    ]
}

/// How far outside the ID region (m) a bottle still counts as in it: the bottle is knocked
/// by a few mm before the hand is chosen.
const ID_REGION_MARGIN_M: f64 = 0.01;

/// The hand that grasps a bottle at `bottle_xy_m` (robot x forward, y left) when neither the
/// instruction nor a named basket decides it: the right one inside the ID region (the right
/// arm reaches all of it), the one on the bottle's side beyond it, where a cross-body reach
/// is at the edge of the arm's range.
pub fn unnamed_hand(bottle_xy_m: [f64; 2]) -> Side {
    let [x, y] = bottle_xy_m;
    let within = |v: f64, [lo, hi]: [f64; 2]| {
        (lo - ID_REGION_MARGIN_M..=hi + ID_REGION_MARGIN_M).contains(&v)
    };
    if (within(x, ID_X_M) && within(y, ID_Y_M)) || y < 0.0 {
        Side::Right
    } else {
        Side::Left
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seed_gives_one_scene_and_the_sets_are_disjoint() {
        for seed in 0..500 {
            let a = EpisodeSpec::sample(seed, Condition::Clean, PositionSet::Id);
            assert_eq!(
                a,
                EpisodeSpec::sample(seed, Condition::Clean, PositionSet::Id)
            );
            let [x, y] = a.bottle_xy_m;
            assert!((ID_X_M[0]..ID_X_M[1]).contains(&x) && (ID_Y_M[0]..ID_Y_M[1]).contains(&y));
            let [x, y] = EpisodeSpec::sample(seed, Condition::Clean, PositionSet::Ood).bottle_xy_m;
            let inside_id =
                (ID_X_M[0]..ID_X_M[1]).contains(&x) && (ID_Y_M[0]..ID_Y_M[1]).contains(&y);
            assert!(
                !inside_id,
                "seed {seed}: OOD position {x},{y} inside the ID region"
            );
            assert!(a.look.table_material < TABLE_MATERIALS as u32);
            // Same scene under another condition.
            let occluded = EpisodeSpec::sample(seed, Condition::Occluded, PositionSet::Id);
            assert_eq!(occluded.bottle_xy_m, a.bottle_xy_m);
        }
    }

    #[test]
    fn baskets_swap_sides_across_seeds() {
        let lefts = (0..200)
            .filter(|&s| EpisodeSpec::sample(s, Condition::Clean, PositionSet::Id).red_on_left)
            .count();
        assert!(
            (60..140).contains(&lefts),
            "{lefts} of 200 with red on the left"
        );
        let spec = EpisodeSpec::sample(3, Condition::Clean, PositionSet::Id);
        let red = spec.basket_xyz_m(BasketColour::Red);
        let blue = spec.basket_xyz_m(BasketColour::Blue);
        assert_eq!(red[1], -blue[1]);
        assert_eq!(
            spec.colour_on(Side::Left) == BasketColour::Red,
            spec.red_on_left
        );
    }

    #[test]
    fn names_parse_and_bad_ones_are_named() {
        assert_eq!(
            "head-motion".parse::<Condition>().unwrap(),
            Condition::HeadMotion
        );
        assert_eq!("ood".parse::<PositionSet>().unwrap(), PositionSet::Ood);
        let e = "foggy".parse::<Condition>().unwrap_err().to_string();
        assert!(e.contains("foggy") && e.contains("occluded"), "{e}");
    }
}
