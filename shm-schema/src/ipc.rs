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

use iceoryx2::config::Config as Iox2Config;
use iceoryx2::port::publisher::Publisher as Iox2Publisher;
use iceoryx2::port::subscriber::Subscriber as Iox2Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use std::fmt;

use crate::services::{node_name, Qos, Topic};
use crate::{Role, SampleHeader, ZeroValid, SCHEMA_VERSION};

/// Service attribute holding the schema version the service was created with.
pub const SCHEMA_VERSION_ATTRIBUTE: &str = "eatr.schema_version";

/// `CLOCK_MONOTONIC` now, in ns: the time base of every eatr timestamp.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Where an eatr system lives in shared memory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcOptions {
    /// First component of every service name (`<prefix>/camera/stereo`).
    pub service_prefix: String,
    /// Prefix of iceoryx2's files in `/dev/shm` and its root path (iceoryx2 default `iox2_`).
    pub iceoryx2_prefix: String,
}

impl IpcOptions {
    /// Options with eatr's defaults for `service_prefix`.
    pub fn new(service_prefix: &str, iceoryx2_prefix: &str) -> Self {
        Self {
            service_prefix: service_prefix.to_string(),
            iceoryx2_prefix: iceoryx2_prefix.to_string(),
        }
    }

    /// Options no other test or system uses: service and file prefixes carry `tag` and the
    /// process id, so parallel tests never see each other's samples or files.
    pub fn isolated_for_test(tag: &str) -> Self {
        let pid = std::process::id();
        // FNV-1a of the tag keeps the file prefix short and distinct per test.
        let tag_hash = tag.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
        });
        Self {
            iceoryx2_prefix: format!("eatrt{pid}x{:08x}_", tag_hash as u32),
            service_prefix: format!("{tag}-{pid}"),
        }
    }

    /// The iceoryx2 configuration for these options.
    pub fn iceoryx2_config(&self) -> Result<Iox2Config, NodeCreateError> {
        let mut config = Iox2Config::default();
        config.global.prefix = FileName::new(self.iceoryx2_prefix.as_bytes()).map_err(|_| {
            NodeCreateError::InvalidName(format!(
                "iceoryx2 prefix {:?} is not a valid file name",
                self.iceoryx2_prefix
            ))
        })?;
        Ok(config)
    }
}

/// Why a role's node could not be created.
#[derive(Debug, thiserror::Error)]
pub enum NodeCreateError {
    #[error("invalid name: {0}")]
    InvalidName(String),
    #[error("cannot create iceoryx2 node {name}: {reason} (is /dev/shm writable and /tmp/iceoryx2 owned by this user?)")]
    Iceoryx2 { name: String, reason: String },
}

/// Why a publisher or subscriber could not be connected to its service.
#[derive(Debug, thiserror::Error)]
pub struct ConnectError {
    pub service: String,
    pub kind: ConnectErrorKind,
}

/// What went wrong connecting to a service.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ConnectErrorKind {
    /// The service exists with another eatr schema version.
    SchemaMismatch { found: Option<String> },
    /// The service exists with another payload type or layout.
    IncompatibleTypes,
    /// The service exists with other QoS settings.
    IncompatibleQos(String),
    /// The service is full (too many publishers, subscribers or nodes).
    Full(String),
    /// The service name is not valid.
    InvalidName,
    /// Any other iceoryx2 failure.
    Iceoryx2(String),
}

impl fmt::Display for ConnectError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let service = &self.service;
        match &self.kind {
            ConnectErrorKind::SchemaMismatch { found } => write!(
                f,
                "service {service} was created by an eatr build with schema_version {}, this binary speaks {SCHEMA_VERSION}: \
                 every eatr process must come from one build; stop the other eatr processes and start them all from the same build",
                found.as_deref().unwrap_or("<none>")
            ),
            ConnectErrorKind::IncompatibleTypes => write!(
                f,
                "service {service} carries another payload type or layout than this binary expects: \
                 every eatr process must come from one build; stop the other eatr processes and start them all from the same build"
            ),
            ConnectErrorKind::IncompatibleQos(what) => write!(
                f,
                "service {service} exists with other settings ({what}): another eatr build or tool created it; stop it and retry"
            ),
            ConnectErrorKind::Full(what) => write!(
                f,
                "service {service} is full ({what}): too many eatr processes are attached; is a second instance running?"
            ),
            ConnectErrorKind::InvalidName => write!(f, "{service:?} is not a valid iceoryx2 service name"),
            ConnectErrorKind::Iceoryx2(reason) => write!(f, "cannot connect to service {service}: {reason}"),
        }
    }
}

/// Why a sample could not be sent.
#[derive(Debug, thiserror::Error)]
#[error("cannot send on {service}: {reason}")]
pub struct SendError {
    pub service: String,
    pub reason: String,
}

/// Why samples could not be received.
#[derive(Debug, Clone, thiserror::Error)]
#[error("cannot receive on {service}: {reason}")]
pub struct ReceiveError {
    pub service: String,
    pub reason: String,
}

/// One role's connection to shared memory: an iceoryx2 node named `<prefix>.<role>`.
pub struct Ipc {
    node: Node<ipc::Service>,
    options: IpcOptions,
    config: Iox2Config,
}

impl fmt::Debug for Ipc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Ipc")
            .field("node", &self.node.name())
            .field("options", &self.options)
            .finish()
    }
}

impl Ipc {
    /// Creates the node of `role`. Signal handling stays with the caller (iceoryx2 installs no
    /// handler), so roles decide themselves what SIGINT and SIGTERM do.
    pub fn new(options: &IpcOptions, role: Role) -> Result<Self, NodeCreateError> {
        Self::with_node_name(options, &node_name(&options.service_prefix, role))
    }

    /// Creates a node with an explicit name (tools, benchmarks).
    pub fn with_node_name(options: &IpcOptions, name: &str) -> Result<Self, NodeCreateError> {
        Self::create(options, name, options.iceoryx2_config()?)
    }

    /// A node for observing tools (`eatrctl status`): it never removes the resources of dead
    /// nodes, so looking at a system does not change it.
    pub fn observer(options: &IpcOptions, name: &str) -> Result<Self, NodeCreateError> {
        let mut config = options.iceoryx2_config()?;
        config.global.node.cleanup_dead_nodes_on_creation = false;
        config.global.node.cleanup_dead_nodes_on_destruction = false;
        config.global.service.cleanup_dead_nodes_on_open = false;
        Self::create(options, name, config)
    }

    fn create(
        options: &IpcOptions,
        name: &str,
        config: Iox2Config,
    ) -> Result<Self, NodeCreateError> {
        let node_name: NodeName = name
            .try_into()
            .map_err(|_| NodeCreateError::InvalidName(format!("node name {name:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .config(&config)
            .create::<ipc::Service>()
            .map_err(|e| NodeCreateError::Iceoryx2 {
                name: name.to_string(),
                reason: format!("{e:?}"),
            })?;
        restrict_global_segment(options);
        Ok(Self {
            node,
            options: options.clone(),
            config,
        })
    }

    pub fn options(&self) -> &IpcOptions {
        &self.options
    }

    /// The iceoryx2 configuration the node uses.
    pub fn iceoryx2_config(&self) -> &Iox2Config {
        &self.config
    }

    /// The underlying node, for request-response and discovery.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// A publisher of topic `T`.
    pub fn publisher<T: Topic>(&self) -> Result<Publisher<T::Payload>, ConnectError> {
        self.publisher_on(&T::service_name(&self.options.service_prefix), T::QOS)
    }

    /// A subscriber of topic `T`.
    pub fn subscriber<T: Topic>(&self) -> Result<Subscriber<T::Payload>, ConnectError> {
        self.subscriber_on(&T::service_name(&self.options.service_prefix), T::QOS)
    }

    /// A publisher on an explicitly named service (health services are named per role).
    pub fn publisher_on<P>(&self, service: &str, qos: Qos) -> Result<Publisher<P>, ConnectError>
    where
        P: fmt::Debug + ZeroCopySend + ZeroValid + 'static,
    {
        let factory = self.open::<P>(service, qos)?;
        let port = factory
            .publisher_builder()
            .create()
            .map_err(|e| connect_error(service, format!("{e:?}")))?;
        Ok(Publisher {
            port,
            service: service.to_string(),
            next_seq: 1,
            send_failures: 0,
            _factory: factory,
        })
    }

    /// A subscriber on an explicitly named service.
    pub fn subscriber_on<P>(&self, service: &str, qos: Qos) -> Result<Subscriber<P>, ConnectError>
    where
        P: fmt::Debug + ZeroCopySend + 'static,
    {
        let factory = self.open::<P>(service, qos)?;
        let port = factory
            .subscriber_builder()
            .create()
            .map_err(|e| connect_error(service, format!("{e:?}")))?;
        Ok(Subscriber {
            port,
            service: service.to_string(),
            foreign_schema: 0,
            _factory: factory,
        })
    }

    fn open<P>(
        &self,
        service: &str,
        qos: Qos,
    ) -> Result<PortFactory<ipc::Service, P, ()>, ConnectError>
    where
        P: fmt::Debug + ZeroCopySend + 'static,
    {
        let name = valid_service_name(service)?;
        with_qos(
            self.node.service_builder(&name).publish_subscribe::<P>(),
            qos,
        )
        .open_or_create_with_attributes(&schema_verifier())
        .map_err(|e| self.open_failed(service, &name, e))
    }

    /// The error of a failed open-or-create, with the found schema version on a mismatch.
    fn open_failed(
        &self,
        service: &str,
        name: &ServiceName,
        error: PublishSubscribeOpenOrCreateError,
    ) -> ConnectError {
        let kind = match error {
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(open) => {
                open_error_kind(open, || self.schema_version_of(name))
            }
            other => ConnectErrorKind::Iceoryx2(format!("{other:?}")),
        };
        ConnectError {
            service: service.to_string(),
            kind,
        }
    }

    /// The schema version an existing service was created with.
    fn schema_version_of(&self, name: &ServiceName) -> Option<String> {
        let details = ipc::Service::details(name, &self.config, MessagingPattern::PublishSubscribe)
            .ok()??;
        let value = details
            .static_details
            .attributes()
            .key_value(&schema_key(), 0)?
            .to_string();
        Some(value)
    }
}

pub(crate) fn valid_service_name(service: &str) -> Result<ServiceName, ConnectError> {
    service.try_into().map_err(|_| ConnectError {
        service: service.to_string(),
        kind: ConnectErrorKind::InvalidName,
    })
}

/// Applies eatr's QoS to a publish-subscribe service builder.
fn with_qos<P, H>(
    builder: iceoryx2::service::builder::publish_subscribe::Builder<P, H, ipc::Service>,
    qos: Qos,
) -> iceoryx2::service::builder::publish_subscribe::Builder<P, H, ipc::Service>
where
    P: fmt::Debug + iceoryx2::prelude::IceoryxSend + ?Sized,
    H: fmt::Debug + ZeroCopySend,
{
    builder
        .enable_safe_overflow(qos.safe_overflow)
        .history_size(qos.history_size)
        .subscriber_max_buffer_size(qos.subscriber_buffer)
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes)
}

/// The attribute verifier every eatr service is opened with (its schema version).
pub(crate) fn schema_verifier() -> AttributeVerifier {
    AttributeVerifier::new()
        .require(&schema_key(), &schema_value())
        .expect("one attribute fits")
}

fn schema_key() -> AttributeKey {
    SCHEMA_VERSION_ATTRIBUTE
        .try_into()
        .expect("attribute key is a valid fixed string")
}

fn schema_value() -> AttributeValue {
    SCHEMA_VERSION
        .to_string()
        .as_str()
        .try_into()
        .expect("a u32 fits an attribute value")
}

pub(crate) fn connect_error(service: &str, reason: String) -> ConnectError {
    ConnectError {
        service: service.to_string(),
        kind: ConnectErrorKind::Iceoryx2(reason),
    }
}

fn open_error_kind(
    error: PublishSubscribeOpenError,
    found_schema: impl FnOnce() -> Option<String>,
) -> ConnectErrorKind {
    use PublishSubscribeOpenError as E;
    match error {
        E::IncompatibleAttributes => ConnectErrorKind::SchemaMismatch {
            found: found_schema(),
        },
        E::IncompatibleTypes | E::IncompatibleMessagingPattern => {
            ConnectErrorKind::IncompatibleTypes
        }
        E::DoesNotSupportRequestedMinBufferSize
        | E::DoesNotSupportRequestedMinHistorySize
        | E::DoesNotSupportRequestedMinSubscriberBorrowedSamples
        | E::DoesNotSupportRequestedAmountOfPublishers
        | E::DoesNotSupportRequestedAmountOfSubscribers
        | E::DoesNotSupportRequestedAmountOfNodes
        | E::IncompatibleOverflowBehavior => {
            ConnectErrorKind::IncompatibleQos(format!("{error:?}"))
        }
        E::ExceedsMaxNumberOfNodes => ConnectErrorKind::Full(format!("{error:?}")),
        other => ConnectErrorKind::Iceoryx2(format!("{other:?}")),
    }
}

/// A typed publisher that stamps every sample's [`SampleHeader`] and counts failed sends.
pub struct Publisher<P: fmt::Debug + ZeroCopySend + 'static> {
    port: Iox2Publisher<ipc::Service, P, ()>,
    service: String,
    next_seq: u64,
    send_failures: u64,
    // Keeps the service open as long as the port lives.
    _factory: PortFactory<ipc::Service, P, ()>,
}

/// Payloads whose first field is a [`SampleHeader`].
pub trait HasHeader {
    fn header(&self) -> &SampleHeader;
    fn header_mut(&mut self) -> &mut SampleHeader;
}

macro_rules! has_header {
    ($($ty:ty),+) => {$(
        impl HasHeader for $ty {
            fn header(&self) -> &SampleHeader { &self.header }
            fn header_mut(&mut self) -> &mut SampleHeader { &mut self.header }
        }
    )+};
}

has_header!(
    crate::StereoFrame,
    crate::ProprioState,
    crate::ActionChunk,
    crate::JointCommand,
    crate::ExecutorState,
    crate::TaskInstruction,
    crate::ControlRequest,
    crate::ControlResponse,
    crate::TaskState,
    crate::SimCanBatch
);

impl<P> Publisher<P>
where
    P: fmt::Debug + ZeroCopySend + ZeroValid + HasHeader + 'static,
{
    /// Loans a sample, zeroes it in place, stamps the header (`seq`, `t_ns`, schema version),
    /// lets `fill` write the payload and sends it. Returns the sequence number sent.
    ///
    /// The sample is built in shared memory: nothing of the payload's size touches the stack.
    pub fn send_with(&mut self, t_ns: u64, fill: impl FnOnce(&mut P)) -> Result<u64, SendError> {
        match self.send_if(t_ns, |p| {
            fill(p);
            Ok::<(), std::convert::Infallible>(())
        }) {
            Ok(Ok(seq)) => Ok(seq),
            Ok(Err(never)) => match never {},
            Err(e) => Err(e),
        }
    }

    /// Like [`Publisher::send_with`], but `fill` may refuse (bad input data): then nothing is
    /// sent, the loan goes back to the pool and its error is returned as `Ok(Err(_))`.
    pub fn send_if<E>(
        &mut self,
        t_ns: u64,
        fill: impl FnOnce(&mut P) -> Result<(), E>,
    ) -> Result<Result<u64, E>, SendError> {
        let seq = self.next_seq;
        let mut refused = None;
        let result = (|| {
            let mut sample = self
                .port
                .loan_uninit()
                .map_err(|e| format!("loan: {e:?}"))?;
            let payload = P::zero_in_place(sample.payload_mut());
            *payload.header_mut() = SampleHeader::new(seq, t_ns);
            if let Err(e) = fill(payload) {
                refused = Some(e);
                return Ok(0);
            }
            // The header is the writer's: `fill` may not fake another schema or sequence.
            *payload.header_mut() = SampleHeader::new(seq, payload.header().t_ns);
            // SAFETY: zero_in_place initialised every byte of the payload.
            let sample = unsafe { sample.assume_init() };
            sample.send().map_err(|e| format!("send: {e:?}"))
        })();
        match (result, refused) {
            (Ok(_), Some(e)) => Ok(Err(e)),
            (Ok(_), None) => {
                self.next_seq += 1;
                Ok(Ok(seq))
            }
            (Err(reason), _) => {
                self.send_failures += 1;
                Err(SendError {
                    service: self.service.clone(),
                    reason,
                })
            }
        }
    }

    /// Connects subscribers that appeared since the last send and hands them the history
    /// (the last sample). iceoryx2 does this only inside `send`, so a publisher that sends
    /// rarely (instructions) must call this every cycle or late joiners — a restarted policy,
    /// a recorder — see nothing until the next send. Cheap when nothing changed.
    pub fn update_connections(&self) -> Result<(), SendError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.port.update_connections().map_err(|e| SendError {
            service: self.service.clone(),
            reason: format!("update connections: {e:?}"),
        })
    }

    /// Sequence number of the next sample.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Sends that failed since the publisher was created.
    pub fn send_failures(&self) -> u64 {
        self.send_failures
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}

/// A typed subscriber that drops (and counts) samples of another schema version.
pub struct Subscriber<P: fmt::Debug + ZeroCopySend + 'static> {
    port: Iox2Subscriber<ipc::Service, P, ()>,
    service: String,
    foreign_schema: u64,
    _factory: PortFactory<ipc::Service, P, ()>,
}

impl<P> Subscriber<P>
where
    P: fmt::Debug + ZeroCopySend + HasHeader + 'static,
{
    /// Calls `visit` for every waiting sample, oldest first, without copying it out of shared
    /// memory. Returns how many were visited.
    pub fn for_each(&mut self, mut visit: impl FnMut(&P)) -> Result<usize, ReceiveError> {
        let mut visited = 0;
        loop {
            let sample = self.port.receive().map_err(|e| ReceiveError {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })?;
            let Some(sample) = sample else {
                return Ok(visited);
            };
            if !sample.payload().header().is_current() {
                self.foreign_schema += 1;
                continue;
            }
            visit(sample.payload());
            visited += 1;
        }
    }

    /// Calls `visit` with the newest waiting sample in place (no copy), consuming older ones.
    pub fn with_latest<R>(
        &mut self,
        visit: impl FnOnce(&P) -> R,
    ) -> Result<Option<R>, ReceiveError> {
        let mut newest = None;
        loop {
            let sample = self.port.receive().map_err(|e| ReceiveError {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })?;
            match sample {
                Some(sample) if sample.payload().header().is_current() => newest = Some(sample),
                Some(_) => self.foreign_schema += 1,
                None => break,
            }
        }
        Ok(newest.map(|sample| visit(sample.payload())))
    }

    /// Samples dropped because their writer spoke another schema version.
    pub fn foreign_schema_samples(&self) -> u64 {
        self.foreign_schema
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}

impl<P> Subscriber<P>
where
    P: fmt::Debug + ZeroCopySend + HasHeader + Copy + 'static,
{
    /// The newest waiting sample, copied out (older waiting samples are consumed too).
    /// For small payloads; large ones are read in place with [`Self::with_latest`].
    pub fn latest(&mut self) -> Result<Option<P>, ReceiveError> {
        self.with_latest(|p| *p)
    }
}

impl Ipc {
    /// A publisher of byte messages of up to `max_len` bytes, each with a [`SampleHeader`]
    /// (for encoded images, recordings and benchmarks).
    pub fn bytes_publisher(
        &self,
        service: &str,
        max_len: usize,
        qos: Qos,
    ) -> Result<BytesPublisher, ConnectError> {
        let factory = self.open_bytes(service, qos)?;
        let port = factory
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| connect_error(service, format!("{e:?}")))?;
        Ok(BytesPublisher {
            port,
            service: service.to_string(),
            max_len,
            next_seq: 1,
            _factory: factory,
        })
    }

    /// A subscriber of byte messages.
    pub fn bytes_subscriber(
        &self,
        service: &str,
        qos: Qos,
    ) -> Result<BytesSubscriber, ConnectError> {
        let factory = self.open_bytes(service, qos)?;
        let port = factory
            .subscriber_builder()
            .create()
            .map_err(|e| connect_error(service, format!("{e:?}")))?;
        Ok(BytesSubscriber {
            port,
            service: service.to_string(),
            _factory: factory,
        })
    }

    fn open_bytes(
        &self,
        service: &str,
        qos: Qos,
    ) -> Result<PortFactory<ipc::Service, [u8], SampleHeader>, ConnectError> {
        let name = valid_service_name(service)?;
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<SampleHeader>();
        with_qos(builder, qos)
            .open_or_create_with_attributes(&schema_verifier())
            .map_err(|e| self.open_failed(service, &name, e))
    }
}

/// Publishes byte messages with a [`SampleHeader`] in iceoryx2's user header.
pub struct BytesPublisher {
    port: Iox2Publisher<ipc::Service, [u8], SampleHeader>,
    service: String,
    max_len: usize,
    next_seq: u64,
    _factory: PortFactory<ipc::Service, [u8], SampleHeader>,
}

impl BytesPublisher {
    /// Loans `len` bytes, lets `produce` write them in shared memory (zero-copy: nothing is
    /// copied afterwards), stamps the header with `t_ns()` and sends.
    pub fn send_produced(
        &mut self,
        len: usize,
        produce: impl FnOnce(&mut [u8]),
        t_ns: impl FnOnce() -> u64,
    ) -> Result<u64, SendError> {
        let error = |reason: String| SendError {
            service: self.service.clone(),
            reason,
        };
        if len > self.max_len {
            return Err(error(format!(
                "{len} bytes exceed the publisher's maximum of {}",
                self.max_len
            )));
        }
        let seq = self.next_seq;
        let mut sample = self
            .port
            .loan_slice_uninit(len)
            .map_err(|e| error(format!("loan: {e:?}")))?;
        // SAFETY: the loaned slice is valid for `len` bytes; zeroing initialises every byte.
        let mut sample = unsafe {
            std::ptr::write_bytes(sample.payload_mut().as_mut_ptr(), 0, len);
            sample.assume_init()
        };
        produce(sample.payload_mut());
        *sample.user_header_mut() = SampleHeader::new(seq, t_ns());
        sample.send().map_err(|e| error(format!("send: {e:?}")))?;
        self.next_seq += 1;
        Ok(seq)
    }
}

/// Receives byte messages.
pub struct BytesSubscriber {
    port: Iox2Subscriber<ipc::Service, [u8], SampleHeader>,
    service: String,
    _factory: PortFactory<ipc::Service, [u8], SampleHeader>,
}

impl BytesSubscriber {
    /// Calls `visit(header, bytes)` for the next waiting message in place; `Ok(false)` when
    /// none waits. Messages of another schema version are skipped.
    pub fn receive_with(
        &mut self,
        visit: impl FnOnce(&SampleHeader, &[u8]),
    ) -> Result<bool, ReceiveError> {
        loop {
            let sample = self.port.receive().map_err(|e| ReceiveError {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })?;
            match sample {
                None => return Ok(false),
                Some(sample) if sample.user_header().is_current() => {
                    visit(sample.user_header(), sample.payload());
                    return Ok(true);
                }
                Some(_) => continue,
            }
        }
    }
}

/// An iceoryx2 node seen in the domain of an [`IpcOptions`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// Node name (`<prefix>.<role>` for eatr roles); empty when unreadable.
    pub name: String,
    /// Process id, when readable.
    pub pid: Option<i32>,
    /// `false`: the process died and left its resources behind.
    pub alive: bool,
}

/// Every node of the domain, without creating one (so dead nodes stay visible).
pub fn list_nodes(options: &IpcOptions) -> Result<Vec<NodeInfo>, NodeCreateError> {
    use iceoryx2::node::NodeView;
    let config = options.iceoryx2_config()?;
    let mut nodes = Vec::new();
    let listed = Node::<ipc::Service>::list(&config, |state| {
        let info = |details: &Option<iceoryx2::node::NodeDetails>, alive| NodeInfo {
            name: details
                .as_ref()
                .map(|d| d.name().to_string())
                .unwrap_or_default(),
            pid: details.as_ref().map(|d| d.process_id().value()),
            alive,
        };
        match &state {
            NodeState::Alive(view) => nodes.push(info(view.details(), true)),
            NodeState::Dead(view) => nodes.push(info(view.details(), false)),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    });
    listed.map_err(|e| NodeCreateError::Iceoryx2 {
        name: "<list>".into(),
        reason: format!("{e:?}"),
    })?;
    Ok(nodes)
}

/// What [`cleanup_domain`] removed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    pub dead_nodes_removed: usize,
    pub dead_nodes_failed: usize,
    /// The per-prefix management segment iceoryx2 keeps in `/dev/shm`; removed only when no
    /// node of the domain is left.
    pub global_segment_removed: bool,
}

/// Removes the resources of dead nodes of the domain and, when no node is left at all, the
/// domain's last `/dev/shm` entry. Call it after every eatr process of the domain has exited.
pub fn cleanup_domain(options: &IpcOptions) -> Result<CleanupReport, NodeCreateError> {
    let config = options.iceoryx2_config()?;
    let mut report = CleanupReport::default();
    let mut alive = 0usize;
    let listed = Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Dead(view) => match view.try_remove_stale_resources() {
                Ok(()) => report.dead_nodes_removed += 1,
                Err(_) => report.dead_nodes_failed += 1,
            },
            NodeState::Alive(_) => alive += 1,
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => alive += 1,
        }
        CallbackProgression::Continue
    });
    listed.map_err(|e| NodeCreateError::Iceoryx2 {
        name: "<cleanup>".into(),
        reason: format!("{e:?}"),
    })?;
    if alive == 0 && report.dead_nodes_failed == 0 {
        // SAFETY: no node of this domain exists any more (listed above), so no process uses
        // the segment; a process starting right now recreates it.
        report.global_segment_removed =
            unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) }
                .unwrap_or(false);
    }
    Ok(report)
}

/// iceoryx2 creates the domain's global management segment readable and writable by every
/// user; eatr's roles all run as one user, so the owner narrows it to owner-only (every other
/// segment iceoryx2 creates is owner-only already). Best effort: a segment of another owner is
/// left alone (and cannot be changed).
fn restrict_global_segment(options: &IpcOptions) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    // SAFETY: geteuid has no preconditions.
    let uid = unsafe { libc::geteuid() };
    for name in shm_entries(options) {
        if !name.ends_with(".global_mgmt") {
            continue;
        }
        let path = std::path::Path::new("/dev/shm").join(&name);
        if let Ok(meta) = std::fs::metadata(&path) {
            if meta.uid() == uid && meta.mode() & 0o077 != 0 {
                let _ = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600));
            }
        }
    }
}

/// Names of the entries of the domain in `/dev/shm` (those starting with its iceoryx2 prefix).
pub fn shm_entries(options: &IpcOptions) -> Vec<String> {
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return Vec::new();
    };
    let mut names: Vec<String> = dir
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&options.iceoryx2_prefix))
        .collect();
    names.sort();
    names
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::services::{ExecutorStateTopic, Topic};
    use crate::ExecutorState;

    #[test]
    fn a_service_of_another_schema_version_is_refused_with_both_versions() {
        let options = IpcOptions::isolated_for_test("schema-mismatch");
        {
            let config = options.iceoryx2_config().unwrap();
            let node = NodeBuilder::new()
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .config(&config)
                .create::<ipc::Service>()
                .unwrap();
            let name = ExecutorStateTopic::service_name(&options.service_prefix);
            let qos = ExecutorStateTopic::QOS;
            let _foreign = node
                .service_builder(&name.as_str().try_into().unwrap())
                .publish_subscribe::<ExecutorState>()
                .enable_safe_overflow(qos.safe_overflow)
                .history_size(qos.history_size)
                .subscriber_max_buffer_size(qos.subscriber_buffer)
                .max_publishers(qos.max_publishers)
                .max_subscribers(qos.max_subscribers)
                .max_nodes(qos.max_nodes)
                .create_with_attributes(
                    &AttributeSpecifier::new()
                        .define(&schema_key(), &"999".try_into().unwrap())
                        .unwrap(),
                )
                .unwrap();
            let ipc = Ipc::new(&options, crate::Role::Executor).unwrap();
            let err = match ipc.subscriber::<ExecutorStateTopic>() {
                Err(e) => e,
                Ok(_) => panic!("a foreign schema must be refused"),
            };
            assert_eq!(
                err.kind,
                ConnectErrorKind::SchemaMismatch {
                    found: Some("999".into())
                }
            );
            let message = err.to_string();
            assert!(message.contains("schema_version 999"), "{message}");
            assert!(
                message.contains(&format!("speaks {SCHEMA_VERSION}")),
                "{message}"
            );
        }
        cleanup_domain(&options).unwrap();
    }

    #[test]
    fn samples_of_a_foreign_schema_are_dropped_and_counted() {
        let options = IpcOptions::isolated_for_test("foreign-sample");
        {
            let ipc = Ipc::new(&options, crate::Role::Executor).unwrap();
            let mut publisher = ipc.publisher::<ExecutorStateTopic>().unwrap();
            let mut subscriber = ipc.subscriber::<ExecutorStateTopic>().unwrap();
            // A writer that bypasses the header stamping, as a foreign build would.
            let mut sample = publisher.port.loan_uninit().unwrap();
            let payload = ExecutorState::zero_in_place(sample.payload_mut());
            payload.header.schema_version = SCHEMA_VERSION + 1;
            unsafe { sample.assume_init() }.send().unwrap();
            publisher.send_with(5, |s| s.tick = 7).unwrap();
            let latest = subscriber.latest().unwrap().unwrap();
            assert_eq!(latest.tick, 7);
            assert_eq!(subscriber.foreign_schema_samples(), 1);
        }
        cleanup_domain(&options).unwrap();
    }
}
