//! `[camera.sim]` and `[camera.sim.occlusion]`: the synthetic scene the `sim` camera source
//! renders, and the occluder of the method's occlusion evaluation.

use serde::{Deserialize, Serialize};

use crate::validate::Problems;

/// The synthetic scene rendered by the `sim` camera source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSceneConfig {
    /// Height of the camera rig above the floor, in m.
    #[serde(default = "default_cam_height")]
    pub camera_height_m: f64,
    /// Downward pitch of the camera rig, in degrees.
    #[serde(default = "default_cam_pitch")]
    pub camera_pitch_deg: f64,
    /// Bottle position on the floor (forward, left of the rig), in m.
    #[serde(default = "default_bottle_xy")]
    pub bottle_xy_m: [f64; 2],
    /// Show an occluder (a hand-sized sphere) in front of the primary (left) camera only, all
    /// the time. For an occlusion at a given time and place, use `occlusion`.
    #[serde(default)]
    pub occluder: bool,
    /// Asymmetric occlusion of the method's evaluation: the occluder appears at `start_s` for
    /// `duration_s`, where `offset_m` puts it (`[camera.sim.occlusion]`; absent = none).
    #[serde(default)]
    pub occlusion: Option<OcclusionConfig>,
    /// Head motion: the rig turns and tilts with the measured `head_yaw`, `head_pitch`,
    /// `waist_yaw` and `waist_pitch` joints (capture then subscribes to proprio).
    #[serde(default)]
    pub head_motion: bool,
    /// Standard deviation of per-pixel sensor noise, in 8-bit intensity levels (0 = none).
    #[serde(default = "default_noise")]
    pub noise_std: f64,
}

impl Default for SimSceneConfig {
    fn default() -> Self {
        Self {
            camera_height_m: default_cam_height(),
            camera_pitch_deg: default_cam_pitch(),
            bottle_xy_m: default_bottle_xy(),
            occluder: false,
            occlusion: None,
            head_motion: false,
            noise_std: default_noise(),
        }
    }
}

/// The joints `camera.sim.head_motion` follows, in the order of `RigPose::following`.
pub const HEAD_MOTION_JOINTS: [&str; 4] = ["head_yaw", "head_pitch", "waist_yaw", "waist_pitch"];

/// An occluder (a hand-sized sphere) in front of the primary camera for a while.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OcclusionConfig {
    /// When it appears, in s after capture starts.
    pub start_s: f64,
    /// How long it stays, in s; 0 = until capture stops.
    #[serde(default)]
    pub duration_s: f64,
    /// Its distance from the primary camera along the line of sight to the bottle, in m.
    #[serde(default = "default_occluder_distance")]
    pub distance_m: f64,
    /// Its radius, in m.
    #[serde(default = "default_occluder_radius")]
    pub radius_m: f64,
    /// Where it sits off that line of sight, `[right, down]` in the primary camera's frame, in
    /// m (`[0, 0]`: right on it, hiding the bottle in the primary view and not in the other).
    #[serde(default)]
    pub offset_m: [f64; 2],
}

impl SimSceneConfig {
    /// Whether the occluder is shown `t_s` seconds after capture started: always with
    /// `occluder`, else while `occlusion` is active.
    pub fn occluder_at(&self, t_s: f64) -> bool {
        self.occluder || self.occlusion.as_ref().is_some_and(|o| o.active(t_s))
    }
}

impl OcclusionConfig {
    /// Whether the occluder is there `t_s` seconds after capture started.
    pub fn active(&self, t_s: f64) -> bool {
        t_s >= self.start_s && (self.duration_s <= 0.0 || t_s < self.start_s + self.duration_s)
    }
}

fn default_occluder_distance() -> f64 {
    0.14
}
fn default_occluder_radius() -> f64 {
    0.035
}
fn default_cam_height() -> f64 {
    1.25
}
fn default_cam_pitch() -> f64 {
    40.0
}
fn default_bottle_xy() -> [f64; 2] {
    [0.9, 0.05]
}
fn default_noise() -> f64 {
    2.0
}

impl SimSceneConfig {
    /// Problems of `[camera.sim]` itself (its occlusion is checked on its own).
    pub(crate) fn validate(&self, p: &mut Problems) {
        let sim = self;
        p.positive("camera.sim.camera_height_m", sim.camera_height_m);
        if !(sim.camera_pitch_deg.is_finite() && (0.0..90.0).contains(&sim.camera_pitch_deg)) {
            p.push(
                "camera.sim.camera_pitch_deg",
                format!("must be in [0, 90), got {}", sim.camera_pitch_deg),
            );
        }
        p.finite("camera.sim.bottle_xy_m[0]", sim.bottle_xy_m[0]);
        p.finite("camera.sim.bottle_xy_m[1]", sim.bottle_xy_m[1]);
        p.non_negative("camera.sim.noise_std", sim.noise_std);
    }
}

impl OcclusionConfig {
    /// Problems of `[camera.sim.occlusion]`.
    pub(crate) fn validate(&self, p: &mut Problems) {
        let o = self;
        p.delay_s("camera.sim.occlusion.start_s", o.start_s);
        if !(o.duration_s.is_finite() && o.duration_s >= 0.0) {
            p.push(
                "camera.sim.occlusion.duration_s",
                format!(
                    "must be >= 0 (0 = until capture stops), got {}",
                    o.duration_s
                ),
            );
        }
        p.positive("camera.sim.occlusion.distance_m", o.distance_m);
        p.positive("camera.sim.occlusion.radius_m", o.radius_m);
        if o.offset_m.iter().any(|v| !v.is_finite()) {
            p.push(
                "camera.sim.occlusion.offset_m",
                format!("must be finite, got {:?}", o.offset_m),
            );
        }
    }
}
