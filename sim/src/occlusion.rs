//! The occluded condition: where the occluder goes so that the bottle is fully hidden in the
//! primary (left) view and at least partly visible in the auxiliary (right) one.
//!
//! The occluder is a hand-sized plate held a short distance in front of the left camera, across
//! its line of sight to the bottle. Seen from the left camera the plate must cover the bottle's
//! whole silhouette; seen from the right camera, `baseline` to the side, the same plate's shadow
//! is shifted by `baseline (1 - d / D)` at the plate (d: plate distance, D: bottle distance).
//! The plate is pushed toward the side away from the right camera until its edge just clears
//! the left silhouette, so the right camera sees past it. Both conditions are computed from the
//! two camera frusta here and checked by ray casting per episode (`World` and the tests).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::camera;
use crate::mjcf::{BOTTLE_HEIGHT_M, BOTTLE_RADIUS_M};
use crate::state::Pose;

/// Half-sizes of the occluder plate (its thickness along the line of sight, width, height), m:
/// must equal the `occluder` geom's size in the MJCF.
pub const OCCLUDER_HALF_M: [f64; 3] = [0.004, 0.045, 0.06];
/// Distance of the plate in front of the left camera, m (at most 40% of the way to the bottle).
pub const OCCLUDER_DISTANCE_M: f64 = 0.16;
/// Margin around the left silhouette the plate covers, m at the plate.
pub const COVER_MARGIN_M: f64 = 0.004;

/// Where the plate goes, or why it cannot be placed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub pose: Pose,
    /// Lateral room (m at the plate) by which the right camera's rays to the bottle's nearest
    /// edge pass the plate: > 0 means the right view sees part of the bottle.
    pub right_clearance_m: f64,
}

/// The plate's pose for the left (`cameras[0]`) and right (`cameras[1]`) cameras and the bottle,
/// or `None` when no plate of this size hides it from the left only (bottle too close, too
/// large in the view, or the cameras too close together).
pub fn place_occluder(cameras: &[Pose; 2], bottle: &Pose) -> Option<Placement> {
    let left = cameras[0].position();
    let right = cameras[1].position();
    let centre = bottle.position();
    let to_bottle = centre - left;
    let distance = to_bottle.norm();
    if distance < 0.2 {
        return None;
    }
    let dir = to_bottle / distance;
    // Lateral axis of the plate: the left camera's image-right axis, made perpendicular to the
    // line of sight; vertical: completes the frame.
    let cam_x = camera::rotation(&cameras[0]).column(0).into_owned();
    let lateral = (cam_x - dir * cam_x.dot(&dir)).try_normalize(1e-9)?;
    let vertical = dir.cross(&lateral);
    let d = OCCLUDER_DISTANCE_M.min(0.4 * distance);
    let scale = d / distance;
    // The bottle's extent across the line of sight, along the plate's two axes.
    let axis = bottle.rotation() * Vector3::z();
    let half_h = BOTTLE_HEIGHT_M / 2.0;
    let extent_lat = BOTTLE_RADIUS_M + half_h * axis.dot(&lateral).abs();
    let extent_ver = BOTTLE_RADIUS_M + half_h * axis.dot(&vertical).abs();
    let cover_lat = extent_lat * scale + COVER_MARGIN_M;
    let cover_ver = extent_ver * scale + COVER_MARGIN_M;
    let [_, half_w, half_v] = OCCLUDER_HALF_M;
    if cover_lat > half_w || cover_ver > half_v {
        return None;
    }
    // Right camera's offset along the plate's lateral axis; push the plate the other way.
    let side = (right - left).dot(&lateral);
    let sign = if side >= 0.0 { 1.0 } else { -1.0 };
    let shift = -sign * (half_w - cover_lat);
    // Where the right camera's ray to the bottle's centre crosses the plate's plane, relative
    // to the left ray's crossing: side (1 - d / D). Its nearest silhouette edge is extent_lat
    // (scaled) closer; the plate's near edge is at +cover_lat.
    let right_offset = side.abs() * (1.0 - scale);
    let right_clearance_m = right_offset + extent_lat * scale - cover_lat;
    if right_clearance_m <= 0.0 {
        return None;
    }
    let pos = left + dir * d + lateral * shift;
    let frame = Matrix3::from_columns(&[dir, lateral, vertical]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(frame));
    let q = rotation.quaternion();
    Some(Placement {
        pose: Pose {
            pos_m: [pos.x, pos.y, pos.z],
            quat_wxyz: [q.w, q.i, q.j, q.k],
        },
        right_clearance_m,
    })
}

/// Where the plate waits when the episode has no occlusion: under the floor, out of every view.
pub const PARKED: Pose = Pose {
    pos_m: [0.0, 0.0, -5.0],
    quat_wxyz: [1.0, 0.0, 0.0, 0.0],
};

#[cfg(test)]
mod tests {
    use super::*;

    /// Cameras at the head looking forward and down at a bottle on the table.
    fn rig(yaw: f64) -> [Pose; 2] {
        // Camera frame: x = image right = -y_world (rotated by yaw), y = up-ish, z = backward.
        let pitch: f64 = 0.6;
        let fwd = Vector3::new(
            yaw.cos() * pitch.cos(),
            yaw.sin() * pitch.cos(),
            -pitch.sin(),
        );
        let right = Vector3::new(yaw.sin(), -yaw.cos(), 0.0);
        let up = right.cross(&fwd);
        let r = Matrix3::from_columns(&[right, up, -fwd]);
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        let q = q.quaternion();
        let mid = Vector3::new(0.11, 0.0, 1.53);
        [0.03, -0.03].map(|o| {
            let p = mid - right * o;
            Pose {
                pos_m: [p.x, p.y, p.z],
                quat_wxyz: [q.w, q.i, q.j, q.k],
            }
        })
    }

    /// Whether any of the bottle's silhouette points are visible from `cam` past the plate
    /// (sampled points on the cylinder's surface facing the camera).
    fn visible_points(cam: &Pose, plate: &Pose, bottle: &Pose) -> (usize, usize) {
        let inv = plate.rotation().inverse();
        let c = cam.position();
        let (mut seen, mut total) = (0, 0);
        for i in 0..24 {
            let a = std::f64::consts::TAU * i as f64 / 24.0;
            for k in 0..9 {
                let z = -BOTTLE_HEIGHT_M / 2.0 + BOTTLE_HEIGHT_M * k as f64 / 8.0;
                let p = bottle.position()
                    + Vector3::new(BOTTLE_RADIUS_M * a.cos(), BOTTLE_RADIUS_M * a.sin(), z);
                // Only the side facing the camera.
                let n = Vector3::new(a.cos(), a.sin(), 0.0);
                if n.dot(&(c - p)) <= 0.0 {
                    continue;
                }
                total += 1;
                // Does the segment c -> p cross the plate (a box)?
                let o = inv * (c - plate.position());
                let dvec = inv * (p - c);
                let t = -o.x / dvec.x;
                let hit = (0.0..1.0).contains(&t) && {
                    let q = o + dvec * t;
                    q.y.abs() <= OCCLUDER_HALF_M[1] && q.z.abs() <= OCCLUDER_HALF_M[2]
                };
                seen += usize::from(!hit);
            }
        }
        (seen, total)
    }

    #[test]
    fn hidden_on_the_left_visible_on_the_right_over_the_table() {
        for yaw in [-0.4, 0.0, 0.3] {
            let cams = rig(yaw);
            for x in [0.40, 0.45, 0.5, 0.56] {
                for y in [-0.15, -0.05, 0.0, 0.1, 0.15] {
                    let bottle = Pose {
                        pos_m: [x, y, 0.9],
                        ..Pose::IDENTITY
                    };
                    let p = place_occluder(&cams, &bottle).expect("placeable");
                    let (seen_left, _) = visible_points(&cams[0], &p.pose, &bottle);
                    let (seen_right, total) = visible_points(&cams[1], &p.pose, &bottle);
                    assert_eq!(seen_left, 0, "left sees the bottle at {x},{y} yaw {yaw}");
                    assert!(seen_right > 0 && total > 0, "right sees nothing at {x},{y}");
                    // The plate is in front of the left camera, closer than the bottle.
                    let depth = -camera::to_camera_frame(&cams[0], &p.pose.position()).z;
                    assert!(
                        depth > 0.05
                            && depth < 0.5 * (bottle.position() - cams[0].position()).norm()
                    );
                }
            }
        }
    }

    #[test]
    fn too_close_is_refused() {
        let cams = rig(0.0);
        let bottle = Pose {
            pos_m: [0.2, 0.0, 1.45],
            ..Pose::IDENTITY
        };
        assert!(place_occluder(&cams, &bottle).is_none());
    }
}
