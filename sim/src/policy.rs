//! What drives a lockstep episode: a policy that turns what the robot sees and feels into
//! chunks of joint targets. The scripted expert (privileged: it reads the task truth) is one;
//! the EATR-Stereo network (`eatrctl sim episode --policy model`) is another, and reads only
//! what the robot has: the two head views, the joints and the base's orientation.
//!
//! The lockstep calls [`LockstepPolicy::sense`] at every policy tick (the state history a
//! network keeps is one state per policy tick, the rate it was trained at) and
//! [`LockstepPolicy::chunk`] at each observation; the chunk's epoch and times are the
//! lockstep's to stamp.
//!
//! ```
//! use eatr_shm_schema::{ActionChunk, ZeroValid};
//! use eatr_sim::policy::{LockstepPolicy, PolicyInput};
//! use eatr_sim::SimError;
//!
//! /// Holds the joints where they were at the first observation.
//! struct Freeze(Option<Vec<f32>>);
//!
//! impl LockstepPolicy for Freeze {
//!     fn name(&self) -> String {
//!         "freeze".into()
//!     }
//!     fn chunk(&mut self, input: &PolicyInput<'_>) -> Result<Box<ActionChunk>, SimError> {
//!         let q = self
//!             .0
//!             .get_or_insert_with(|| input.joints.q_rad.iter().map(|&q| q as f32).collect());
//!         let mut chunk = ActionChunk::zeroed_box();
//!         chunk.obs_tick = input.tick;
//!         chunk.horizon = 30;
//!         chunk.dof = q.len() as u32;
//!         for row in chunk.targets_rad.iter_mut().take(30) {
//!             row[..q.len()].copy_from_slice(q);
//!         }
//!         Ok(chunk)
//!     }
//! }
//! # let _ = Freeze(None);
//! ```

use eatr_shm_schema::ActionChunk;

use crate::episode::Side;
use crate::state::JointState;
use crate::truth::TaskTruth;
use crate::SimError;

/// The two head views of an observation, RGB8, row-major, top row first.
#[derive(Debug, Clone, Copy)]
pub struct Views<'a> {
    /// Primary (left) view.
    pub left_rgb: &'a [u8],
    /// Auxiliary (right) view.
    pub right_rgb: &'a [u8],
    pub width_px: u32,
    pub height_px: u32,
}

/// What a policy is handed at a tick.
#[derive(Debug, Clone, Copy)]
pub struct PolicyInput<'a> {
    /// The executor tick.
    pub tick: u64,
    /// Episode time, s.
    pub t_s: f64,
    /// The joints as measured at the tick, config order (rad, rad/s).
    pub joints: &'a JointState,
    /// The base's orientation, w x y z (the IMU's).
    pub base_quat_wxyz: [f64; 4],
    /// The world's truth: privileged, only the scripted expert reads it.
    pub truth: &'a TaskTruth,
    /// The instruction in force.
    pub instruction: &'a str,
    /// The head views at the tick: given to [`LockstepPolicy::chunk`] when
    /// [`LockstepPolicy::wants_views`] says so, `None` otherwise and in `sense`.
    pub views: Option<Views<'a>>,
}

/// A policy the lockstep runs.
pub trait LockstepPolicy {
    /// What the results call it ("expert", a model id).
    fn name(&self) -> String;

    /// Whether its observations need the rendered head views (rendering costs time, so
    /// the lockstep renders only for a policy that looks).
    fn wants_views(&self) -> bool {
        false
    }

    /// A sample at the policy rate: called at every policy tick, whether or not an
    /// observation follows, before that tick's [`LockstepPolicy::chunk`].
    fn sense(&mut self, input: &PolicyInput<'_>) -> Result<(), SimError> {
        let _ = input;
        Ok(())
    }

    /// The chunk for the observation at `input.tick`: targets in config order, rad.
    fn chunk(&mut self, input: &PolicyInput<'_>) -> Result<Box<ActionChunk>, SimError>;

    /// The hand it grasps with, once it says (the judge's `approach` test then measures
    /// that hand; otherwise the nearer of the two).
    fn hand(&self) -> Option<Side> {
        None
    }

    /// Its phase now, for a policy that has phases (the expert's): the result's timeline.
    fn phase(&self) -> Option<&'static str> {
        None
    }
}
