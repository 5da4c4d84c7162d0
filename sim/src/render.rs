//! Offscreen rendering of the two head cameras through EGL (Mesa's software rasteriser works
//! headless), from a published world state, with the renderer's own copy of the model: the
//! capture process needs nothing of the physics but [`SimState`].
//!
//! Also the bottle's visibility per view, by ray casting from each camera through every pixel
//! of the bottle's projected bounding box: the silhouette (rays that meet the bottle when only
//! the bottle's geom group is cast against) and the visible part (rays whose first hit, against
//! everything, is the bottle).

use eatr_rt_config::Config;
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::{MjRenderer, RendererError};
use nalgebra::Vector3;

use crate::camera::{self, Intrinsics};
use crate::mjcf::{MjcfOptions, BOTTLE_GEOM_GROUP, BOTTLE_HEIGHT_M, BOTTLE_RADIUS_M};
use crate::model::{self, ModelMap};
use crate::state::SimState;
use crate::world::apply_look;
use crate::SimError;

pub use crate::camera::BottleView;

/// Renders both head views from world states.
pub struct Renderer {
    data: MjData<Box<MjModel>>,
    map: ModelMap,
    gl: Option<MjRenderer>,
    k: Intrinsics,
    look: Option<([f32; 3], u32)>,
}

impl Renderer {
    /// A renderer with its own copy of the task world of `config`; opens the EGL context.
    pub fn new(config: &Config) -> Result<Self, SimError> {
        let mut r = Self::without_gl(config, MjcfOptions::default())?;
        r.open_gl()?;
        Ok(r)
    }

    /// Only the ray-cast visibility (no GL context): what tests and the expert's checks need.
    pub fn without_gl(config: &Config, options: MjcfOptions) -> Result<Self, SimError> {
        let (model, map) = model::load(config, options)?;
        Ok(Renderer {
            data: MjData::new(Box::new(model)),
            map,
            gl: None,
            k: Intrinsics::from_config(&config.camera),
            look: None,
        })
    }

    fn open_gl(&mut self) -> Result<(), SimError> {
        let r = MjRenderer::builder()
            .width(self.k.width_px)
            .height(self.k.height_px)
            .rgb(true)
            .depth(false)
            .build(self.data.model())
            .map_err(|e| SimError::Render(describe(&e)))?;
        self.gl = Some(r);
        Ok(())
    }

    pub fn intrinsics(&self) -> Intrinsics {
        self.k
    }

    /// Bytes of one RGB view.
    pub fn view_bytes(&self) -> usize {
        self.k.width_px as usize * self.k.height_px as usize * 3
    }

    /// Puts the renderer's model copy into `state`.
    fn apply(&mut self, state: &SimState) -> Result<(), SimError> {
        if state.nq as usize != self.map.nq {
            return Err(SimError::State(format!(
                "the state has {} qpos, the renderer's model {} (a world of another MJCF or base mount?)",
                state.nq, self.map.nq
            )));
        }
        let look = (state.light_diffuse, state.table_material);
        if self.look != Some(look) {
            // SAFETY: only the light's colour and a geom's material id (a valid id of this model)
            // change; no size, count or address of the model.
            let model = unsafe { self.data.model_mut() };
            apply_look(model, &self.map, look.0, look.1);
            self.look = Some(look);
        }
        self.data
            .qpos_mut()
            .copy_from_slice(&state.qpos[..self.map.nq]);
        for (k, &m) in self.map.mocap_id.iter().enumerate() {
            self.data.mocap_pos_mut()[m] = state.mocap[k].pos_m;
            self.data.mocap_quat_mut()[m] = state.mocap[k].quat_wxyz;
        }
        self.data.forward_kinematics();
        Ok(())
    }

    /// Renders the primary (left) and auxiliary (right) views of `state` into two RGB8 buffers
    /// of `width_px * height_px * 3` bytes (row-major, top row first), and says what they show
    /// of the bottle.
    pub fn render(
        &mut self,
        state: &SimState,
        left: &mut [u8],
        right: &mut [u8],
    ) -> Result<BottleView, SimError> {
        let n = self.view_bytes();
        if left.len() != n || right.len() != n {
            return Err(SimError::bad(
                "render buffers",
                format!(
                    "need {n} bytes per view, got {} and {}",
                    left.len(),
                    right.len()
                ),
            ));
        }
        if self.gl.is_none() {
            self.open_gl()?;
        }
        self.apply(state)?;
        for (view, out) in [(0usize, left), (1, right)] {
            let cam = MjvCamera::new_fixed(self.map.camera_id[view]);
            let gl = self.gl.as_mut().expect("opened above");
            gl.set_camera(cam);
            gl.sync_data(&mut self.data)
                .map_err(|e| SimError::Render(describe(&e)))?;
            gl.render().map_err(|e| SimError::Render(describe(&e)))?;
            let rgb = gl
                .rgb_flat()
                .ok_or_else(|| SimError::Render("no RGB buffer".into()))?;
            out.copy_from_slice(&rgb[..n]);
        }
        Ok(self.bottle_view_applied(state))
    }

    /// What the two views show of the bottle in `state` (ray casts only, no rendering).
    pub fn bottle_view(&mut self, state: &SimState) -> Result<BottleView, SimError> {
        self.apply(state)?;
        Ok(self.bottle_view_applied(state))
    }

    fn bottle_view_applied(&mut self, state: &SimState) -> BottleView {
        let mut out = BottleView {
            bottle_px: [None; 2],
            visible_fraction: [0.0; 2],
            silhouette_px: [0; 2],
        };
        let centre = state.bottle.position();
        let rotation = state.bottle.rotation();
        // The corners of the bottle's bounding box (cap included), in the world.
        let half = [
            BOTTLE_RADIUS_M,
            BOTTLE_RADIUS_M,
            BOTTLE_HEIGHT_M / 2.0 + 0.025,
        ];
        let corners: Vec<Vector3<f64>> = (0..8)
            .map(|i| {
                let s = |bit: usize| if i & (1 << bit) == 0 { -1.0 } else { 1.0 };
                centre + rotation * Vector3::new(s(0) * half[0], s(1) * half[1], s(2) * half[2])
            })
            .collect();
        for view in 0..2 {
            let cam = state.cameras[view];
            let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
            let mut behind = false;
            for p in &corners {
                match camera::project(&cam, &self.k, p) {
                    Some([u, v]) => {
                        u0 = u0.min(u);
                        v0 = v0.min(v);
                        u1 = u1.max(u);
                        v1 = v1.max(v);
                    }
                    None => behind = true,
                }
            }
            if behind {
                continue;
            }
            let (w, h) = (f64::from(self.k.width_px), f64::from(self.k.height_px));
            let (u0, v0) = (u0.floor().max(0.0) as u32, v0.floor().max(0.0) as u32);
            let (u1, v1) = (u1.ceil().min(w) as u32, v1.ceil().min(h) as u32);
            if u0 >= u1 || v0 >= v1 {
                continue;
            }
            let rot = camera::rotation(&cam);
            let dirs: Vec<[f64; 3]> = (v0..v1)
                .flat_map(|v| (u0..u1).map(move |u| (u, v)))
                .map(|(u, v)| {
                    let d = rot
                        * self
                            .k
                            .ray_camera_frame(f64::from(u) + 0.5, f64::from(v) + 0.5);
                    [d.x, d.y, d.z]
                })
                .collect();
            let mut only_bottle = [0u8; 6];
            only_bottle[BOTTLE_GEOM_GROUP] = 1;
            let pnt = cam.pos_m;
            let (sil, _) =
                self.data
                    .multi_ray(&pnt, &dirs, Some(&only_bottle), true, None, 20.0, None);
            let (hit, _) = self
                .data
                .multi_ray(&pnt, &dirs, None, true, None, 20.0, None);
            let bottle_geom = |g: Option<usize>| {
                g.is_some_and(|g| self.map.geom_class[g] == crate::model::GeomClass::Bottle)
            };
            let silhouette = sil.iter().filter(|&&g| bottle_geom(g)).count();
            let visible = sil
                .iter()
                .zip(&hit)
                .filter(|(s, h)| bottle_geom(**s) && bottle_geom(**h))
                .count();
            out.silhouette_px[view] = silhouette;
            if silhouette > 0 {
                out.visible_fraction[view] = visible as f64 / silhouette as f64;
            }
            if visible > 0 {
                out.bottle_px[view] = camera::project(&cam, &self.k, &centre);
            }
        }
        out
    }
}

fn describe(e: &RendererError) -> String {
    // The Debug form carries glutin's underlying EGL error.
    format!("{e} ({e:?})")
}
