//! Camera sources.

mod sim_scene;

pub use sim_scene::{RigPose, SimStereoScene, Vec3};
