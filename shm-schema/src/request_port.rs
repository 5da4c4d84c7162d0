//! Request-response ports shared by every eatr request service: `<prefix>/control` (the
//! executor serves), `<prefix>/sim/robot/faults` (simrobot) and `<prefix>/task/progress` (the
//! task sequencer). Each service names its request and response payloads through
//! [`RequestPayload`] and [`ResponsePayload`]; the checks every server does (schema version, the
//! requester's uid) and the wait for a server every client does live here once.
//!
//! iceoryx2 drops a request sent while no server exists, so [`RequestClient::request_with`]
//! first waits for a server to be connected and reports `NoServer` otherwise.

use iceoryx2::port::client::Client;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::request_response::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;
use std::fmt::Debug;
use std::time::{Duration, Instant};

use crate::ipc::{
    connect_error, monotonic_ns, schema_verifier, valid_service_name, ConnectError, Ipc,
    ReceiveError,
};
use crate::{SampleHeader, ZeroValid};

/// A request payload: a [`SampleHeader`] and the pid of the process that sent it.
pub trait RequestPayload: Debug + Copy + ZeroCopySend + ZeroValid + 'static {
    fn header(&self) -> &SampleHeader;
    fn requester_pid(&self) -> u32;
    /// Stamps a zeroed request before the client's `fill` runs.
    fn stamp(&mut self, header: SampleHeader, requester_pid: u32);
}

/// Implements [`RequestPayload`] for request payloads with `header` and `requester_pid` fields.
macro_rules! request_payload {
    ($($ty:ty),+) => {$(
        impl $crate::request_port::RequestPayload for $ty {
            fn header(&self) -> &$crate::SampleHeader {
                &self.header
            }
            fn requester_pid(&self) -> u32 {
                self.requester_pid
            }
            fn stamp(&mut self, header: $crate::SampleHeader, requester_pid: u32) {
                self.header = header;
                self.requester_pid = requester_pid;
            }
        }
    )+};
}

request_payload!(crate::ControlRequest, crate::TaskProgressRequest);

/// A response payload, written by the server from an `Answer`.
pub trait ResponsePayload: Debug + Copy + ZeroCopySend + ZeroValid + 'static {
    /// What a handler decides; written into the loaned response by [`ResponsePayload::fill`].
    type Answer;
    /// The answer to a request the server refuses before its handler sees it.
    fn refusal(message: String) -> Self::Answer;
    fn fill(&mut self, header: SampleHeader, answer: &Self::Answer);
}

/// Why a request got no answer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ControlError {
    #[error("nothing serves {0}: is the role that serves it (the executor for eatr/control, simrobot for sim/robot/faults, the task sequencer for task/progress) running with this config?")]
    NoServer(String),
    #[error("no answer within {0:?}")]
    Timeout(Duration),
    #[error("cannot send the request: {0}")]
    Send(String),
    #[error("cannot receive the answer: {0}")]
    Receive(String),
}

type Factory<Req, Resp> = PortFactory<ipc::Service, Req, (), Resp, ()>;

fn open<Req: RequestPayload, Resp: ResponsePayload>(
    ipc: &Ipc,
    service: &str,
) -> Result<Factory<Req, Resp>, ConnectError> {
    let name = valid_service_name(service)?;
    ipc.node()
        .service_builder(&name)
        .request_response::<Req, Resp>()
        .max_servers(1)
        .max_clients(8)
        .max_nodes(16)
        .max_active_requests_per_client(2)
        .max_response_buffer_size(2)
        .open_or_create_with_attributes(&schema_verifier())
        .map_err(|e| connect_error(service, format!("{e:?}")))
}

/// The serving side of a request service.
pub struct RequestServer<Req: RequestPayload, Resp: ResponsePayload> {
    port: Server<ipc::Service, Req, (), Resp, ()>,
    service: String,
    _factory: Factory<Req, Resp>,
}

impl<Req: RequestPayload, Resp: ResponsePayload> RequestServer<Req, Resp> {
    /// The server of `service` (a full service name).
    pub fn on_service(ipc: &Ipc, service: &str) -> Result<Self, ConnectError> {
        let factory = open::<Req, Resp>(ipc, service)?;
        let service = service.to_string();
        let port = factory
            .server_builder()
            .create()
            .map_err(|e| connect_error(&service, format!("{e:?}")))?;
        Ok(Self {
            port,
            service,
            _factory: factory,
        })
    }

    /// Answers every waiting request with `handle`, oldest first; returns how many. Requests
    /// of another schema version, or from a process of another user, are answered as refused
    /// without reaching `handle`.
    pub fn serve(
        &mut self,
        mut handle: impl FnMut(&Req) -> Resp::Answer,
    ) -> Result<usize, ReceiveError> {
        let mut served = 0;
        loop {
            let active = self.port.receive().map_err(|e| ReceiveError {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })?;
            let Some(active) = active else {
                return Ok(served);
            };
            let requester = active.payload().requester_pid();
            // SAFETY: geteuid has no preconditions.
            let own_uid = unsafe { libc::geteuid() };
            let answer = if !active.payload().header().is_current() {
                Resp::refusal("refused: request of another eatr schema version".into())
            } else if process_uid(requester) != Some(own_uid) {
                // Shared memory is owner-only already; this also refuses a request whose
                // sender lied about its pid or is gone.
                Resp::refusal(format!(
                    "refused: requests are accepted only from uid {own_uid} (the eatr user); the requester (pid {requester}) is not"
                ))
            } else {
                handle(active.payload())
            };
            served += 1;
            if let Ok(mut response) = active.loan_uninit() {
                let payload = Resp::zero_in_place(response.payload_mut());
                payload.fill(SampleHeader::new(served as u64, monotonic_ns()), &answer);
                // SAFETY: zero_in_place initialised every byte.
                let _ = unsafe { response.assume_init() }.send();
            }
        }
    }
}

/// The real uid of process `pid` (from `/proc/<pid>/status`), if it exists.
fn process_uid(pid: u32) -> Option<u32> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find(|l| l.starts_with("Uid:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// The calling side of a request service.
pub struct RequestClient<Req: RequestPayload, Resp: ResponsePayload> {
    port: Client<ipc::Service, Req, (), Resp, ()>,
    factory: Factory<Req, Resp>,
    service: String,
    next_seq: u64,
    /// `<prefix>/control/estop` (control clients only): fired before an e-stop request.
    pub(crate) estop_alarm: Option<crate::event::Notifier>,
}

impl<Req: RequestPayload, Resp: ResponsePayload> RequestClient<Req, Resp> {
    /// A client of `service` (a full service name).
    pub fn on_service(ipc: &Ipc, service: &str) -> Result<Self, ConnectError> {
        let factory = open::<Req, Resp>(ipc, service)?;
        let service = service.to_string();
        let port = factory
            .client_builder()
            .create()
            .map_err(|e| connect_error(&service, format!("{e:?}")))?;
        Ok(Self {
            port,
            factory,
            service,
            next_seq: 1,
            estop_alarm: None,
        })
    }

    /// Whether a server is connected now.
    pub fn has_server(&self) -> bool {
        self.factory.dynamic_config().number_of_servers() > 0
    }

    /// Sends a request filled by `fill` (after its header and `requester_pid` are stamped) and
    /// waits up to `timeout` for the answer.
    pub fn request_with(
        &mut self,
        requester_pid: u32,
        fill: impl FnOnce(&mut Req),
        timeout: Duration,
    ) -> Result<Resp, ControlError> {
        let deadline = Instant::now() + timeout;
        while !self.has_server() {
            if Instant::now() >= deadline {
                return Err(ControlError::NoServer(self.service.clone()));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let mut request = self
            .port
            .loan_uninit()
            .map_err(|e| ControlError::Send(format!("{e:?}")))?;
        let payload = Req::zero_in_place(request.payload_mut());
        payload.stamp(
            SampleHeader::new(self.next_seq, monotonic_ns()),
            requester_pid,
        );
        fill(payload);
        // SAFETY: zero_in_place initialised every byte.
        let pending = unsafe { request.assume_init() }
            .send()
            .map_err(|e| ControlError::Send(format!("{e:?}")))?;
        self.next_seq += 1;
        loop {
            let response = pending
                .receive()
                .map_err(|e| ControlError::Receive(format!("{e:?}")))?;
            if let Some(response) = response {
                return Ok(*response.payload());
            }
            if Instant::now() >= deadline {
                return Err(ControlError::Timeout(timeout));
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
}
