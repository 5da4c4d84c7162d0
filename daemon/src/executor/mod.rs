//! The executor: a pure [`core`] and the real-time shell in [`crate::roles::executor`].

pub mod core;
