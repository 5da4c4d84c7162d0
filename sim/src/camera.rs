//! Pinhole geometry of the head cameras (MuJoCo's convention: a camera looks along its -z, the
//! image's up is its +y, right its +x), shared by the task truth, the occluder placement and
//! the visibility rays.

use nalgebra::{Matrix3, Vector3};

use crate::state::Pose;

/// Intrinsics of one view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub width_px: u32,
    pub height_px: u32,
    /// Focal length in pixels (square pixels).
    pub focal_px: f64,
}

impl Intrinsics {
    pub fn from_hfov(hfov_deg: f64, width_px: u32, height_px: u32) -> Self {
        Intrinsics {
            width_px,
            height_px,
            focal_px: f64::from(width_px) / 2.0 / (hfov_deg.to_radians() / 2.0).tan(),
        }
    }

    pub fn from_config(camera: &eatr_rt_config::CameraConfig) -> Self {
        Self::from_hfov(camera.hfov_deg, camera.width_px, camera.height_px)
    }

    /// Pixel (u right, v down; pixel centres at +0.5) of a point given in the camera frame, or
    /// `None` behind the camera.
    pub fn project_camera_frame(&self, p: &Vector3<f64>) -> Option<[f64; 2]> {
        let depth = -p.z;
        if depth <= 1e-6 {
            return None;
        }
        Some([
            f64::from(self.width_px) / 2.0 + self.focal_px * p.x / depth,
            f64::from(self.height_px) / 2.0 - self.focal_px * p.y / depth,
        ])
    }

    /// Direction (camera frame, not normalised) of the ray through pixel (u, v).
    pub fn ray_camera_frame(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new(
            (u - f64::from(self.width_px) / 2.0) / self.focal_px,
            -(v - f64::from(self.height_px) / 2.0) / self.focal_px,
            -1.0,
        )
    }

    pub fn inside(&self, px: [f64; 2]) -> bool {
        px[0] >= 0.0
            && px[1] >= 0.0
            && px[0] < f64::from(self.width_px)
            && px[1] < f64::from(self.height_px)
    }
}

/// The camera's rotation (columns: camera x, y, z in the world).
pub fn rotation(camera: &Pose) -> Matrix3<f64> {
    camera.rotation().to_rotation_matrix().into_inner()
}

/// A world point in the camera frame.
pub fn to_camera_frame(camera: &Pose, p_world: &Vector3<f64>) -> Vector3<f64> {
    rotation(camera).transpose() * (p_world - camera.position())
}

/// Pixel of a world point in the view, `None` behind the camera.
pub fn project(camera: &Pose, k: &Intrinsics, p_world: &Vector3<f64>) -> Option<[f64; 2]> {
    k.project_camera_frame(&to_camera_frame(camera, p_world))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_on_the_axis_lands_in_the_centre_and_disparity_is_f_b_over_z() {
        let k = Intrinsics::from_hfov(90.0, 320, 240);
        assert!((k.focal_px - 160.0).abs() < 1e-9);
        let cam = Pose::IDENTITY;
        assert_eq!(
            project(&cam, &k, &Vector3::new(0.0, 0.0, -2.0)),
            Some([160.0, 120.0])
        );
        assert_eq!(project(&cam, &k, &Vector3::new(0.0, 0.0, 1.0)), None);
        // Two cameras 6 cm apart along x: a point 1 m away differs by f b / Z = 9.6 px.
        let right = Pose {
            pos_m: [0.06, 0.0, 0.0],
            ..Pose::IDENTITY
        };
        let p = Vector3::new(0.03, 0.0, -1.0);
        let ul = project(&cam, &k, &p).unwrap()[0];
        let ur = project(&right, &k, &p).unwrap()[0];
        assert!((ul - ur - 9.6).abs() < 1e-9);
        let ray = k.ray_camera_frame(ul, 120.0);
        assert!((ray.x - 0.03).abs() < 1e-12);
    }
}

/// What the two views show of the bottle.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct BottleView {
    /// Pixel of the bottle's centre per view (left, right) when any of it is visible.
    pub bottle_px: [Option<[f64; 2]>; 2],
    /// Visible fraction of the bottle's silhouette per view, 0..=1 (0 when out of view).
    pub visible_fraction: [f64; 2],
    /// Silhouette pixels (rays) per view.
    pub silhouette_px: [usize; 2],
}
