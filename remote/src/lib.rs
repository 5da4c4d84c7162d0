//! What crosses between the robot and a policy host when the policy runs on another machine
//! (issue 18, docs/remote.md), as pure logic with no I/O:
//!
//! - [`wire`]: the typed, versioned messages — the newest stereo pair, proprioception, the
//!   executor's state and the instruction one way, action chunks the other, and the clock's
//!   round trips — each encoded into bytes and decoded, with every length and count checked,
//!   straight into a (loaned) sample.
//! - [`views`]: how the stereo views travel (JPEG at a quality, lossless PNG, or raw).
//! - [`clock`]: the offset between the two hosts' `CLOCK_MONOTONIC`s, estimated from round
//!   trips on the link, and the restamping of received times into the local clock.
//! - [`link`]: the counters a link reports (sequence gaps, stale messages, bytes per second).
//! - [`peer`]: when to ping, whether the peer answers, its clock.
//!
//! The `eatrd remote` role moves these bytes over Zenoh; everything it decides is here and is
//! tested without processes or sockets.
//!
//! ```
//! use eatr_remote::clock::ClockMap;
//! use eatr_remote::wire::{self, Message};
//! use eatr_shm_schema::{ExecutorState, Mode, SampleHeader, ZeroValid};
//!
//! let mut state = ExecutorState::zeroed_box();
//! state.header = SampleHeader::new(7, 1_000_000);
//! state.tick = 42;
//! state.tick_period_ns = 100_000_000;
//! state.mode = Mode::Running.into();
//! let mut bytes = Vec::new();
//! wire::encode_executor(&state, 1, &mut bytes);
//!
//! // On the policy host, whose clock reads 400 µs more than the robot's (the peer).
//! let clock = ClockMap::from_offset_ns(-400_000);
//! let mut received = ExecutorState::zeroed_box();
//! let message = wire::peek(&bytes).unwrap();
//! assert_eq!(message, Message::Executor);
//! wire::decode_executor(&bytes, &clock, &mut received).unwrap();
//! assert_eq!((received.tick, received.header.t_ns), (42, 1_400_000));
//! ```

pub mod clock;
pub mod link;
pub mod peer;
pub mod views;
pub mod wire;
