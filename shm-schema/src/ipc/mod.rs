//! Connecting to eatr services over iceoryx2: one node per role, typed publishers and
//! subscribers whose settings come from [`crate::services`], and a schema-version check at
//! connect time.
//!
//! ```
//! use eatr_shm_schema::ipc::{Ipc, IpcOptions};
//! use eatr_shm_schema::services::ExecutorStateTopic;
//! use eatr_shm_schema::Role;
//!
//! let options = IpcOptions::isolated_for_test("doc-ipc");
//! let ipc = Ipc::new(&options, Role::Executor).unwrap();
//! let mut publisher = ipc.publisher::<ExecutorStateTopic>().unwrap();
//! let mut subscriber = ipc.subscriber::<ExecutorStateTopic>().unwrap();
//! publisher.send_with(1_000, |state| state.tick = 42).unwrap();
//! let state = subscriber.latest().unwrap().expect("one sample");
//! assert_eq!(state.tick, 42);
//! assert_eq!(state.header.seq, 1);
//! drop((publisher, subscriber, ipc));
//! // Nothing of the domain is left in /dev/shm once every port and node is gone.
//! eatr_shm_schema::ipc::cleanup_domain(&options).unwrap();
//! assert!(eatr_shm_schema::ipc::shm_entries(&options).is_empty());
//! ```
//!
//! One concept per file: the clock every timestamp uses (`clock`), the prefixes naming a
//! domain (`options`), a role's node (`node`), how a service is opened with its QoS and schema
//! check (`open`), the typed `publisher` and `subscriber`, variable-length `bytes` messages,
//! the domain seen from outside for listing and cleanup (`domain`), the sample `header`
//! contract and the errors of all of them (`error`). Everything is re-exported here, so
//! `eatr_shm_schema::ipc::X` stays the one path to use.

mod bytes;
mod clock;
mod domain;
mod error;
mod header;
mod node;
mod open;
mod options;
mod publisher;
mod subscriber;

pub use bytes::{BytesPublisher, BytesSubscriber};
pub use clock::monotonic_ns;
pub use domain::{cleanup_domain, list_nodes, shm_entries, CleanupReport, NodeInfo};
pub use error::{ConnectError, ConnectErrorKind, NodeCreateError, ReceiveError, SendError};
pub use header::HasHeader;
pub use node::Ipc;
pub use open::SCHEMA_VERSION_ATTRIBUTE;
pub use options::IpcOptions;
pub use publisher::Publisher;
pub use subscriber::Subscriber;

pub(crate) use error::connect_error;
pub(crate) use open::{schema_verifier, valid_service_name};
