//! Camera sources.

mod sim_scene;

pub use sim_scene::{HeadJoints, OccluderPlacement, RigPose, SimStereoScene, Vec3, TORSO_LENGTH_M};
