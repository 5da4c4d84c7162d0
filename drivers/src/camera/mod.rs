//! Camera sources: the synthetic stereo scene, V4L2 devices, and the pixel conversion and
//! frame bookkeeping they share.

pub mod convert;
mod frame_health;
mod sim_scene;
pub mod v4l2;

pub use frame_health::{pair_step, FrameHealth, FrameVerdict, PairStep};
pub use sim_scene::{HeadJoints, OccluderPlacement, RigPose, SimStereoScene, Vec3, TORSO_LENGTH_M};
