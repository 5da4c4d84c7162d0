//! The executor: pure parts ([`stitch`], [`safety`], [`trajectory`], [`core`]) and the
//! real-time shell in [`crate::roles::executor`].

pub mod case;
pub mod core;
pub mod safety;
pub mod stitch;
pub mod trajectory;
