//! The synthetic stereo scene: a checkered floor, a bottle, a red and a blue basket, and an
//! optional hand-sized occluder in front of the primary (left) camera, ray-cast by two pinhole
//! cameras `baseline_m` apart.
//!
//! Both views are rendered from their own optical centre, so disparity is real: a point at
//! depth `Z` appears `fx * baseline / Z` pixels further right in the left view than in the
//! right one. The renderer writes RGB8 rows straight into the caller's buffers (the loaned
//! shared-memory sample) and allocates nothing per frame.
//!
//! ```
//! use eatr_drivers::camera::SimStereoScene;
//! let config = eatr_rt_config::Config::load(None).unwrap().camera;
//! let mut scene = SimStereoScene::new(&config);
//! let n = scene.view_bytes();
//! let (mut left, mut right) = (vec![0u8; n], vec![0u8; n]);
//! scene.render(&mut left, &mut right);
//! assert!(left.iter().any(|&b| b != 0));
//! ```

use eatr_rt_config::CameraConfig;

/// A 3-vector of f64 (world frame: x forward, y left, z up, metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vec3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Vec3 {
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z }
    }
    fn add(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
    fn sub(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
    fn scale(self, s: f64) -> Vec3 {
        Vec3::new(self.x * s, self.y * s, self.z * s)
    }
    fn dot(self, o: Vec3) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    fn normalized(self) -> Vec3 {
        self.scale(1.0 / self.dot(self).sqrt())
    }
}

/// Pose of the stereo rig: the midpoint between the optical centres and the viewing angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigPose {
    pub position_m: Vec3,
    /// Rotation about the world z axis (positive turns left), in rad.
    pub yaw_rad: f64,
    /// Downward tilt of the optical axes, in rad.
    pub pitch_down_rad: f64,
}

/// The joint angles head motion follows, in rad. Positive yaw turns left, positive pitch
/// looks down (head) or leans forward (waist).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeadJoints {
    pub head_yaw_rad: f64,
    pub head_pitch_rad: f64,
    pub waist_yaw_rad: f64,
    pub waist_pitch_rad: f64,
}

/// Height of the head above the waist joint, in m (the torso the rig leans on).
pub const TORSO_LENGTH_M: f64 = 0.55;

impl RigPose {
    /// The rig carried by the head: `upright` is its pose with every joint at zero; the waist
    /// turns and leans the torso (the rig moves with it, about a waist joint
    /// [`TORSO_LENGTH_M`] below), the head turns and tilts the rig on top.
    pub fn following(upright: &RigPose, joints: &HeadJoints) -> RigPose {
        let waist = upright.position_m.sub(Vec3::new(0.0, 0.0, TORSO_LENGTH_M));
        let (sy, cy) = (upright.yaw_rad + joints.waist_yaw_rad).sin_cos();
        let (sp, cp) = joints.waist_pitch_rad.sin_cos();
        let lean = Vec3::new(
            TORSO_LENGTH_M * sp * cy,
            TORSO_LENGTH_M * sp * sy,
            TORSO_LENGTH_M * cp,
        );
        RigPose {
            position_m: waist.add(lean),
            yaw_rad: upright.yaw_rad + joints.waist_yaw_rad + joints.head_yaw_rad,
            pitch_down_rad: upright.pitch_down_rad + joints.waist_pitch_rad + joints.head_pitch_rad,
        }
    }
}

/// Where the occluder sits relative to the primary camera's line of sight to the bottle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OccluderPlacement {
    /// Along the line of sight, in m.
    pub distance_m: f64,
    pub radius_m: f64,
    /// Off the line of sight, `[right, down]` in the primary camera's frame, in m.
    pub offset_m: [f64; 2],
}

impl Default for OccluderPlacement {
    /// A hand 14 cm in front of the primary camera, right on its line of sight to the bottle.
    fn default() -> Self {
        Self {
            distance_m: 0.14,
            radius_m: 0.035,
            offset_m: [0.0, 0.0],
        }
    }
}

impl OccluderPlacement {
    /// The placement `sim` configures: `[camera.sim.occlusion]`'s, else the default.
    pub fn configured(sim: &eatr_rt_config::SimSceneConfig) -> Self {
        sim.occlusion
            .as_ref()
            .map_or_else(Self::default, |o| OccluderPlacement {
                distance_m: o.distance_m,
                radius_m: o.radius_m,
                offset_m: o.offset_m,
            })
    }
}

/// Orientation and optical centre of one pinhole camera.
#[derive(Debug, Clone, Copy)]
struct Camera {
    centre: Vec3,
    forward: Vec3,
    right: Vec3,
    down: Vec3,
}

impl Camera {
    fn of_rig(pose: &RigPose, lateral_offset_m: f64) -> Camera {
        let (sy, cy) = pose.yaw_rad.sin_cos();
        let (sp, cp) = pose.pitch_down_rad.sin_cos();
        let forward = Vec3::new(cp * cy, cp * sy, -sp);
        let right = Vec3::new(sy, -cy, 0.0);
        let down = Vec3::new(-sp * cy, -sp * sy, -cp);
        // The left camera sits at +lateral (towards -right).
        let centre = pose.position_m.sub(right.scale(lateral_offset_m));
        Camera {
            centre,
            forward,
            right,
            down,
        }
    }

    /// Pixel coordinates of world point `p`, or `None` behind the camera.
    fn project(&self, p: Vec3, intrinsics: &Intrinsics) -> Option<(f64, f64)> {
        let rel = p.sub(self.centre);
        let z = rel.dot(self.forward);
        if z <= 1e-6 {
            return None;
        }
        Some((
            intrinsics.cx + intrinsics.f_px * rel.dot(self.right) / z,
            intrinsics.cy + intrinsics.f_px * rel.dot(self.down) / z,
        ))
    }
}

#[derive(Debug, Clone, Copy)]
struct Intrinsics {
    f_px: f64,
    cx: f64,
    cy: f64,
}

/// Bottle: an upright cylinder with a white cap.
#[derive(Debug, Clone, Copy)]
struct Bottle {
    base: Vec3,
    radius_m: f64,
    height_m: f64,
}

/// An axis-aligned box (basket).
#[derive(Debug, Clone, Copy)]
struct Block {
    min: Vec3,
    max: Vec3,
    colour: [f64; 3],
}

/// A sphere (the occluding hand).
#[derive(Debug, Clone, Copy)]
struct Sphere {
    centre: Vec3,
    radius_m: f64,
}

const BOTTLE_RGB: [f64; 3] = [40.0, 170.0, 90.0];
const CAP_RGB: [f64; 3] = [235.0, 235.0, 230.0];
const SKIN_RGB: [f64; 3] = [215.0, 160.0, 130.0];
const RED_BASKET_RGB: [f64; 3] = [200.0, 40.0, 35.0];
const BLUE_BASKET_RGB: [f64; 3] = [35.0, 70.0, 200.0];
const SKY_RGB: [f64; 3] = [150.0, 170.0, 190.0];
const CAP_HEIGHT_M: f64 = 0.03;

/// Rectangle of pixels `[u0, u1) x [v0, v1)` an object can cover in one view.
#[derive(Debug, Clone, Copy, Default)]
struct ScreenRect {
    u0: usize,
    u1: usize,
    v0: usize,
    v1: usize,
}

impl ScreenRect {
    fn contains(&self, u: usize, v: usize) -> bool {
        u >= self.u0 && u < self.u1 && v >= self.v0 && v < self.v1
    }
}

/// The synthetic stereo scene and its two cameras.
#[derive(Debug, Clone)]
pub struct SimStereoScene {
    width_px: usize,
    height_px: usize,
    baseline_m: f64,
    intrinsics: Intrinsics,
    pose: RigPose,
    bottle: Bottle,
    baskets: [Block; 2],
    occluder: Option<Sphere>,
    placement: Option<OccluderPlacement>,
    light: Vec3,
    noise_amplitude: f64,
    rng_state: u64,
}

impl SimStereoScene {
    /// The scene of `config.sim`, seen by the rig at its configured height and pitch.
    pub fn new(config: &CameraConfig) -> Self {
        let width_px = config.width_px as usize;
        let height_px = config.height_px as usize;
        let f_px = (width_px as f64 / 2.0) / (config.hfov_deg.to_radians() / 2.0).tan();
        let sim = &config.sim;
        let pose = RigPose {
            position_m: Vec3::new(0.0, 0.0, sim.camera_height_m),
            yaw_rad: 0.0,
            pitch_down_rad: sim.camera_pitch_deg.to_radians(),
        };
        let bottle = Bottle {
            base: Vec3::new(sim.bottle_xy_m[0], sim.bottle_xy_m[1], 0.0),
            radius_m: 0.035,
            height_m: 0.24,
        };
        let basket = |x: f64, y: f64, colour| Block {
            min: Vec3::new(x - 0.15, y - 0.13, 0.0),
            max: Vec3::new(x + 0.15, y + 0.13, 0.14),
            colour,
        };
        let mut scene = SimStereoScene {
            width_px,
            height_px,
            baseline_m: config.baseline_m,
            intrinsics: Intrinsics {
                f_px,
                cx: width_px as f64 / 2.0,
                cy: height_px as f64 / 2.0,
            },
            pose,
            bottle,
            baskets: [
                basket(0.95, 0.45, RED_BASKET_RGB),
                basket(0.95, -0.45, BLUE_BASKET_RGB),
            ],
            occluder: None,
            placement: None,
            light: Vec3::new(0.4, 0.3, 1.0).normalized(),
            // Uniform noise of amplitude a has standard deviation a / sqrt(3).
            noise_amplitude: sim.noise_std * 3f64.sqrt(),
            rng_state: 0x9E37_79B9_7F4A_7C15,
        };
        scene.place_occluder(sim.occluder.then(|| OccluderPlacement::configured(sim)));
        scene
    }

    /// Bytes of one RGB8 view.
    pub fn view_bytes(&self) -> usize {
        self.width_px * self.height_px * 3
    }

    /// Focal length, in pixels.
    pub fn focal_px(&self) -> f64 {
        self.intrinsics.f_px
    }

    /// Moves the rig (head motion); an occluder moves with the camera, like a hand held in
    /// front of it.
    pub fn set_pose(&mut self, pose: RigPose) {
        self.pose = pose;
        self.place_occluder(self.placement);
    }

    pub fn pose(&self) -> RigPose {
        self.pose
    }

    /// Shows or hides the occluder at its default place: a hand-sized sphere 14 cm in front
    /// of the left camera on its line of sight to the bottle, which hides the bottle in the
    /// primary view only.
    pub fn set_occluder(&mut self, enabled: bool) {
        self.place_occluder(enabled.then(OccluderPlacement::default));
    }

    /// Shows the occluder at `placement`, or hides it (`None`).
    pub fn place_occluder(&mut self, placement: Option<OccluderPlacement>) {
        self.placement = placement;
        self.occluder = placement.map(|p| {
            let left = Camera::of_rig(&self.pose, self.baseline_m / 2.0);
            let towards = self.bottle_centre().sub(left.centre).normalized();
            // The camera's right and down axes, re-derived for the line of sight.
            let right = Vec3::new(towards.y, -towards.x, 0.0).normalized();
            let down = Vec3::new(
                right.y * towards.z - right.z * towards.y,
                right.z * towards.x - right.x * towards.z,
                right.x * towards.y - right.y * towards.x,
            );
            let down = if down.z > 0.0 { down.scale(-1.0) } else { down };
            Sphere {
                centre: left
                    .centre
                    .add(towards.scale(p.distance_m))
                    .add(right.scale(p.offset_m[0]))
                    .add(down.scale(p.offset_m[1])),
                radius_m: p.radius_m,
            }
        });
    }

    /// Whether the occluder is shown.
    pub fn occluded(&self) -> bool {
        self.occluder.is_some()
    }

    /// Centre of the bottle, in world coordinates.
    pub fn bottle_centre(&self) -> Vec3 {
        self.bottle
            .base
            .add(Vec3::new(0.0, 0.0, self.bottle.height_m / 2.0))
    }

    /// Expected disparity of the bottle centre between the views, in pixels.
    pub fn bottle_disparity_px(&self) -> f64 {
        let left = Camera::of_rig(&self.pose, self.baseline_m / 2.0);
        let depth = self.bottle_centre().sub(left.centre).dot(left.forward);
        self.intrinsics.f_px * self.baseline_m / depth
    }

    /// Renders the left (primary) and right (auxiliary) views into RGB8 buffers of
    /// [`Self::view_bytes`] bytes each.
    ///
    /// # Panics
    /// When a buffer is shorter than [`Self::view_bytes`].
    pub fn render(&mut self, left: &mut [u8], right: &mut [u8]) {
        let half = self.baseline_m / 2.0;
        let left_camera = Camera::of_rig(&self.pose, half);
        let right_camera = Camera::of_rig(&self.pose, -half);
        self.render_view(&left_camera, left);
        self.render_view(&right_camera, right);
    }

    fn render_view(&mut self, camera: &Camera, out: &mut [u8]) {
        let n = self.view_bytes();
        assert!(
            out.len() >= n,
            "view buffer of {} bytes, need {n}",
            out.len()
        );
        let bottle_rect = self.rect_of(
            camera,
            self.bottle
                .base
                .sub(Vec3::new(self.bottle.radius_m, self.bottle.radius_m, 0.0)),
            self.bottle.base.add(Vec3::new(
                self.bottle.radius_m,
                self.bottle.radius_m,
                self.bottle.height_m,
            )),
        );
        let basket_rects = [
            self.rect_of(camera, self.baskets[0].min, self.baskets[0].max),
            self.rect_of(camera, self.baskets[1].min, self.baskets[1].max),
        ];
        let occluder_rect = self.occluder.map(|s| {
            let r = Vec3::new(s.radius_m, s.radius_m, s.radius_m);
            self.rect_of(camera, s.centre.sub(r), s.centre.add(r))
        });

        let Intrinsics { f_px, cx, cy } = self.intrinsics;
        for v in 0..self.height_px {
            let dv = (v as f64 + 0.5 - cy) / f_px;
            let row_dir = camera.forward.add(camera.down.scale(dv));
            let row = &mut out[v * self.width_px * 3..(v + 1) * self.width_px * 3];
            for u in 0..self.width_px {
                let du = (u as f64 + 0.5 - cx) / f_px;
                let dir = row_dir.add(camera.right.scale(du));
                let mut hit = self.floor(camera.centre, dir);
                if bottle_rect.contains(u, v) {
                    closer(&mut hit, self.hit_bottle(camera.centre, dir));
                }
                for (basket, rect) in self.baskets.iter().zip(&basket_rects) {
                    if rect.contains(u, v) {
                        closer(&mut hit, hit_block(basket, camera.centre, dir, self.light));
                    }
                }
                if let (Some(sphere), Some(rect)) = (&self.occluder, &occluder_rect) {
                    if rect.contains(u, v) {
                        closer(&mut hit, hit_sphere(sphere, camera.centre, dir, self.light));
                    }
                }
                let rgb = hit.map_or(SKY_RGB, |(_, rgb)| rgb);
                let px = &mut row[u * 3..u * 3 + 3];
                for (channel, value) in px.iter_mut().zip(rgb) {
                    *channel = (value + self.noise()).clamp(0.0, 255.0) as u8;
                }
            }
        }
    }

    /// Screen rectangle covering the box `[min, max]`; the whole view when a corner is behind
    /// the camera.
    fn rect_of(&self, camera: &Camera, min: Vec3, max: Vec3) -> ScreenRect {
        let mut u0 = f64::INFINITY;
        let mut u1 = f64::NEG_INFINITY;
        let mut v0 = f64::INFINITY;
        let mut v1 = f64::NEG_INFINITY;
        for corner in 0..8 {
            let p = Vec3::new(
                if corner & 1 == 0 { min.x } else { max.x },
                if corner & 2 == 0 { min.y } else { max.y },
                if corner & 4 == 0 { min.z } else { max.z },
            );
            match camera.project(p, &self.intrinsics) {
                None => {
                    return ScreenRect {
                        u0: 0,
                        u1: self.width_px,
                        v0: 0,
                        v1: self.height_px,
                    }
                }
                Some((u, v)) => {
                    u0 = u0.min(u);
                    u1 = u1.max(u);
                    v0 = v0.min(v);
                    v1 = v1.max(v);
                }
            }
        }
        let clamp = |x: f64, hi: usize| x.clamp(0.0, hi as f64) as usize;
        ScreenRect {
            u0: clamp(u0.floor() - 1.0, self.width_px),
            u1: clamp(u1.ceil() + 1.0, self.width_px),
            v0: clamp(v0.floor() - 1.0, self.height_px),
            v1: clamp(v1.ceil() + 1.0, self.height_px),
        }
    }

    fn floor(&self, origin: Vec3, dir: Vec3) -> Option<(f64, [f64; 3])> {
        if dir.z >= -1e-9 {
            return None;
        }
        let t = -origin.z / dir.z;
        let p = origin.add(dir.scale(t));
        let checker = ((p.x / 0.25).floor() as i64 + (p.y / 0.25).floor() as i64) & 1;
        let base = if checker == 0 { 120.0 } else { 165.0 };
        // Distance haze so far tiles fade towards the sky colour.
        let haze = (t * dir.dot(dir).sqrt() / 8.0).min(1.0);
        let shade = 0.35 + 0.65 * self.light.z;
        let value = base * shade;
        Some((
            t,
            [
                value + (SKY_RGB[0] - value) * haze,
                value + (SKY_RGB[1] - value) * haze,
                value + (SKY_RGB[2] - value) * haze,
            ],
        ))
    }

    fn hit_bottle(&self, origin: Vec3, dir: Vec3) -> Option<(f64, [f64; 3])> {
        let b = &self.bottle;
        let ox = origin.x - b.base.x;
        let oy = origin.y - b.base.y;
        let a = dir.x * dir.x + dir.y * dir.y;
        if a < 1e-12 {
            return None;
        }
        let half_b = ox * dir.x + oy * dir.y;
        let c = ox * ox + oy * oy - b.radius_m * b.radius_m;
        let disc = half_b * half_b - a * c;
        if disc < 0.0 {
            return None;
        }
        let t = (-half_b - disc.sqrt()) / a;
        if t <= 0.0 {
            return None;
        }
        let z = origin.z + t * dir.z;
        if z < 0.0 || z > b.height_m {
            return None;
        }
        let normal = Vec3::new(ox + t * dir.x, oy + t * dir.y, 0.0).normalized();
        let colour = if z > b.height_m - CAP_HEIGHT_M {
            CAP_RGB
        } else {
            BOTTLE_RGB
        };
        Some((t, shade(colour, normal, self.light)))
    }

    /// Zero-mean sensor noise of the configured amplitude (xorshift; no allocation).
    fn noise(&mut self) -> f64 {
        if self.noise_amplitude == 0.0 {
            return 0.0;
        }
        let mut x = self.rng_state;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.rng_state = x;
        let unit = (x >> 11) as f64 / (1u64 << 53) as f64;
        (2.0 * unit - 1.0) * self.noise_amplitude
    }
}

fn closer(best: &mut Option<(f64, [f64; 3])>, candidate: Option<(f64, [f64; 3])>) {
    if let Some((t, rgb)) = candidate {
        if best.is_none_or(|(bt, _)| t < bt) {
            *best = Some((t, rgb));
        }
    }
}

fn shade(colour: [f64; 3], normal: Vec3, light: Vec3) -> [f64; 3] {
    let lambert = normal.dot(light).max(0.0);
    let k = 0.35 + 0.65 * lambert;
    [colour[0] * k, colour[1] * k, colour[2] * k]
}

fn hit_block(block: &Block, origin: Vec3, dir: Vec3, light: Vec3) -> Option<(f64, [f64; 3])> {
    let mut t_near = f64::NEG_INFINITY;
    let mut t_far = f64::INFINITY;
    let mut normal = Vec3::new(0.0, 0.0, 1.0);
    let axes = [
        (
            origin.x,
            dir.x,
            block.min.x,
            block.max.x,
            Vec3::new(1.0, 0.0, 0.0),
        ),
        (
            origin.y,
            dir.y,
            block.min.y,
            block.max.y,
            Vec3::new(0.0, 1.0, 0.0),
        ),
        (
            origin.z,
            dir.z,
            block.min.z,
            block.max.z,
            Vec3::new(0.0, 0.0, 1.0),
        ),
    ];
    for (o, d, lo, hi, axis) in axes {
        if d.abs() < 1e-12 {
            if o < lo || o > hi {
                return None;
            }
            continue;
        }
        let (mut t0, mut t1) = ((lo - o) / d, (hi - o) / d);
        let mut face = axis.scale(-1.0);
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
            face = axis;
        }
        if t0 > t_near {
            t_near = t0;
            normal = face;
        }
        t_far = t_far.min(t1);
        if t_near > t_far {
            return None;
        }
    }
    (t_near > 0.0).then(|| (t_near, shade(block.colour, normal, light)))
}

fn hit_sphere(sphere: &Sphere, origin: Vec3, dir: Vec3, light: Vec3) -> Option<(f64, [f64; 3])> {
    let oc = origin.sub(sphere.centre);
    let a = dir.dot(dir);
    let half_b = oc.dot(dir);
    let c = oc.dot(oc) - sphere.radius_m * sphere.radius_m;
    let disc = half_b * half_b - a * c;
    if disc < 0.0 {
        return None;
    }
    let t = (-half_b - disc.sqrt()) / a;
    if t <= 0.0 {
        return None;
    }
    let normal = origin.add(dir.scale(t)).sub(sphere.centre).normalized();
    Some((t, shade(SKIN_RGB, normal, light)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(occluder: bool) -> CameraConfig {
        let mut camera = eatr_rt_config::Config::load(None).unwrap().camera;
        camera.sim.occluder = occluder;
        camera.sim.noise_std = 0.0;
        camera
    }

    fn render(config: &CameraConfig) -> (SimStereoScene, Vec<u8>, Vec<u8>) {
        let mut scene = SimStereoScene::new(config);
        let n = scene.view_bytes();
        let (mut left, mut right) = (vec![0u8; n], vec![0u8; n]);
        scene.render(&mut left, &mut right);
        (scene, left, right)
    }

    /// Pixels of the bottle's body colour (green dominant), with their mean column.
    fn bottle_pixels(view: &[u8], width: usize) -> (usize, f64) {
        let mut count = 0;
        let mut sum_u = 0.0;
        for (i, px) in view.chunks_exact(3).enumerate() {
            let (r, g, b) = (px[0] as i32, px[1] as i32, px[2] as i32);
            if g > r + 40 && g > b + 20 {
                count += 1;
                sum_u += (i % width) as f64;
            }
        }
        (count, sum_u / count.max(1) as f64)
    }

    #[test]
    fn the_bottle_shows_real_disparity() {
        let config = config(false);
        let (scene, left, right) = render(&config);
        let width = config.width_px as usize;
        let (n_left, u_left) = bottle_pixels(&left, width);
        let (n_right, u_right) = bottle_pixels(&right, width);
        assert!(
            n_left > 50 && n_right > 50,
            "bottle visible: {n_left} {n_right}"
        );
        let expected = scene.bottle_disparity_px();
        assert!(expected > 5.0, "disparity {expected}");
        let measured = u_left - u_right;
        assert!(
            (measured - expected).abs() < 1.5,
            "measured {measured:.2} px, expected {expected:.2} px"
        );
    }

    #[test]
    fn the_occluder_hides_the_bottle_in_the_primary_view_only() {
        let width = config(false).width_px as usize;
        let (_, _, right_clear) = render(&config(false));
        let (_, left, right) = render(&config(true));
        let (n_left, _) = bottle_pixels(&left, width);
        let (n_right, _) = bottle_pixels(&right, width);
        let (n_clear, _) = bottle_pixels(&right_clear, width);
        assert_eq!(n_left, 0, "bottle must be hidden in the primary view");
        assert!(
            n_right * 2 > n_clear,
            "auxiliary keeps most of the bottle: {n_right}/{n_clear}"
        );
    }

    #[test]
    fn an_occluder_moved_off_the_line_of_sight_uncovers_the_bottle() {
        let config = config(false);
        let width = config.width_px as usize;
        let mut scene = SimStereoScene::new(&config);
        let n = scene.view_bytes();
        let (mut left, mut right) = (vec![0u8; n], vec![0u8; n]);
        scene.place_occluder(Some(OccluderPlacement {
            offset_m: [0.0, 0.0],
            ..OccluderPlacement::default()
        }));
        scene.render(&mut left, &mut right);
        assert_eq!(bottle_pixels(&left, width).0, 0);
        scene.place_occluder(Some(OccluderPlacement {
            offset_m: [0.12, 0.0],
            ..OccluderPlacement::default()
        }));
        scene.render(&mut left, &mut right);
        assert!(bottle_pixels(&left, width).0 > 50, "still hidden");
        assert!(scene.occluded());
    }

    #[test]
    fn head_yaw_moves_the_bottle_across_the_view_and_waist_lean_brings_the_head_forward() {
        let config = config(false);
        let width = config.width_px as usize;
        let mut scene = SimStereoScene::new(&config);
        let upright = scene.pose();
        let n = scene.view_bytes();
        let (mut left, mut right) = (vec![0u8; n], vec![0u8; n]);
        scene.render(&mut left, &mut right);
        let (_, u_ahead) = bottle_pixels(&left, width);
        // Turning left puts the bottle (ahead, slightly left) further right in the image.
        scene.set_pose(RigPose::following(
            &upright,
            &HeadJoints {
                head_yaw_rad: 0.15,
                ..HeadJoints::default()
            },
        ));
        scene.render(&mut left, &mut right);
        let (count, u_turned) = bottle_pixels(&left, width);
        // About f * yaw * cos(pitch) pixels: ~18 px for 0.15 rad at 40 degrees of pitch.
        assert!(
            count > 50 && u_turned > u_ahead + 10.0,
            "{u_ahead} -> {u_turned}"
        );
        let leaning = RigPose::following(
            &upright,
            &HeadJoints {
                waist_pitch_rad: 0.3,
                ..HeadJoints::default()
            },
        );
        assert!(leaning.position_m.x > 0.15 && leaning.position_m.z < upright.position_m.z);
        assert!((leaning.pitch_down_rad - upright.pitch_down_rad - 0.3).abs() < 1e-12);
        let zero = RigPose::following(&upright, &HeadJoints::default());
        assert!((zero.position_m.z - upright.position_m.z).abs() < 1e-12);
    }

    #[test]
    fn both_baskets_are_in_view() {
        let (_, left, _) = render(&config(false));
        let red = left
            .chunks_exact(3)
            .filter(|p| p[0] as i32 > p[1] as i32 + 60 && p[0] as i32 > p[2] as i32 + 60)
            .count();
        let blue = left
            .chunks_exact(3)
            .filter(|p| p[2] as i32 > p[0] as i32 + 60 && p[2] as i32 > p[1] as i32 + 40)
            .count();
        assert!(red > 200 && blue > 200, "red {red}, blue {blue}");
    }

    #[test]
    fn noise_changes_frames_but_not_the_scene() {
        let mut config = config(false);
        config.sim.noise_std = 2.0;
        let mut scene = SimStereoScene::new(&config);
        let n = scene.view_bytes();
        let (mut a, mut b, mut r) = (vec![0u8; n], vec![0u8; n], vec![0u8; n]);
        scene.render(&mut a, &mut r);
        scene.render(&mut b, &mut r);
        assert_ne!(a, b);
        let mean_abs_diff = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (*x as f64 - *y as f64).abs())
            .sum::<f64>()
            / n as f64;
        assert!(mean_abs_diff < 4.0, "{mean_abs_diff}");
    }
}
