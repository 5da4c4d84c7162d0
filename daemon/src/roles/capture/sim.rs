//! The synthetic scene as a stereo source, rendered at `camera.rate_hz`: the evaluation
//! conditions follow the config — the head's pose from proprioception
//! (`camera.sim.head_motion`) and a scheduled occluder (`camera.sim.occlusion`).

use eatr_drivers::camera::{HeadJoints, OccluderPlacement, RigPose, SimStereoScene};
use eatr_rt_config::CameraConfig;
use eatr_shm_schema::ipc::Subscriber;
use eatr_shm_schema::services::ProprioStateTopic;
use eatr_shm_schema::{ProprioState, RoleState};

use super::{PairError, PairStamps, StereoSource};
use crate::runtime::{Pace, RoleContext, RoleError};
use eatr_shm_schema::health::{CaptureHealth, CaptureSourceKind};

pub struct SimSource {
    camera: CameraConfig,
    scene: SimStereoScene,
    upright: RigPose,
    head: Option<HeadMotion>,
    placement: OccluderPlacement,
    started_ns: Option<u64>,
}

impl SimSource {
    pub fn new(ctx: &RoleContext) -> Result<Self, RoleError> {
        let camera = ctx.config.camera.clone();
        let scene = SimStereoScene::new(&camera);
        Ok(Self {
            upright: scene.pose(),
            placement: OccluderPlacement::configured(&camera.sim),
            scene,
            head: HeadMotion::new(ctx)?,
            camera,
            started_ns: None,
        })
    }
}

impl StereoSource for SimSource {
    fn pace(&self) -> Pace {
        Pace::Periodic {
            rate_hz: self.camera.rate_hz,
        }
    }

    fn capture(
        &mut self,
        now_ns: u64,
        left: &mut [u8],
        right: &mut [u8],
    ) -> Result<PairStamps, PairError> {
        let started_ns = *self.started_ns.get_or_insert(now_ns);
        if let Some(joints) = self.head.as_mut().and_then(HeadMotion::joints) {
            self.scene
                .set_pose(RigPose::following(&self.upright, &joints));
        }
        // Without a schedule the occluder stays as the scene was made (always or never).
        if self.camera.sim.occlusion.is_some() {
            let t_s = (now_ns - started_ns) as f64 / 1e9;
            let active = self.camera.sim.occluder_at(t_s);
            if active != self.scene.occluded() {
                tracing::info!(
                    t_s,
                    "capture: occluder {}",
                    if active { "in" } else { "out" }
                );
            }
            self.scene.place_occluder(active.then_some(self.placement));
        }
        self.scene.render(left, right);
        Ok(PairStamps {
            t_ns: now_ns,
            left_t_ns: now_ns,
            right_t_ns: now_ns,
            dropped_frames: 0,
            latency_from_ns: now_ns,
        })
    }

    fn report(&self, _now_ns: u64, h: &mut CaptureHealth) -> RoleState {
        h.counters.source = CaptureSourceKind::Sim as u64;
        h.counters.occluded = u64::from(self.scene.occluded());
        RoleState::Ok
    }

    fn latency_kind(&self) -> &'static str {
        "render"
    }
}

/// `camera.sim.head_motion`: the newest measured head and waist angles.
struct HeadMotion {
    states: Subscriber<ProprioState>,
    /// Indices of `HEAD_MOTION_JOINTS` in the state.
    indices: [usize; 4],
    last: Option<HeadJoints>,
}

impl HeadMotion {
    fn new(ctx: &RoleContext) -> Result<Option<Self>, RoleError> {
        if !ctx.config.camera.sim.head_motion {
            return Ok(None);
        }
        let joints = &ctx.config.robot.joints;
        let mut indices = [0; 4];
        for (slot, name) in indices.iter_mut().zip(eatr_rt_config::HEAD_MOTION_JOINTS) {
            // Validated: every name is a joint.
            *slot = joints.iter().position(|j| j.name == name).ok_or_else(|| {
                RoleError::Setup(format!("camera.sim.head_motion: no joint {name:?}"))
            })?;
        }
        Ok(Some(Self {
            states: ctx.ipc.subscriber::<ProprioStateTopic>()?,
            indices,
            last: None,
        }))
    }

    /// The newest angles; the last known ones while a joint is invalid or no state came.
    fn joints(&mut self) -> Option<HeadJoints> {
        let indices = self.indices;
        if let Ok(Some(joints)) = self.states.with_latest(|s| {
            indices.iter().all(|&i| s.joint_valid(i)).then(|| {
                let q = |k: usize| f64::from(s.q_rad[indices[k]]);
                HeadJoints {
                    head_yaw_rad: q(0),
                    head_pitch_rad: q(1),
                    waist_yaw_rad: q(2),
                    waist_pitch_rad: q(3),
                }
            })
        }) {
            if joints.is_some() {
                self.last = joints;
            }
        }
        self.last
    }
}
