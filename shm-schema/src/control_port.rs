//! Request-response ports of `<prefix>/control` (the executor serves, tools call) and of the
//! other control-style services that share its payloads (`<prefix>/sim/robot/faults`).
//!
//! iceoryx2 drops a request sent while no server exists, so [`ControlClient::request`] first
//! waits for the executor's server to be connected and reports `NoServer` otherwise.

use iceoryx2::port::client::Client;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::request_response::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;
use std::time::{Duration, Instant};

use crate::ipc::{
    connect_error, monotonic_ns, schema_verifier, valid_service_name, ConnectError, Ipc,
    ReceiveError,
};
use crate::services::control_service_name;
use crate::{ControlKind, ControlRequest, ControlResponse, Mode, SampleHeader, ZeroValid};

type Factory = PortFactory<ipc::Service, ControlRequest, (), ControlResponse, ()>;

/// The executor's answer to one request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControlAnswer {
    pub accepted: bool,
    pub epoch: u32,
    pub mode: Mode,
    pub message: String,
}

/// Why a control request got no answer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ControlError {
    #[error("nothing serves {0}: is the role that serves it (the executor for eatr/control, simrobot for sim/robot/faults) running with this config?")]
    NoServer(String),
    #[error("no answer within {0:?}")]
    Timeout(Duration),
    #[error("cannot send the request: {0}")]
    Send(String),
    #[error("cannot receive the answer: {0}")]
    Receive(String),
}

fn open(ipc: &Ipc, service: &str) -> Result<Factory, ConnectError> {
    let name = valid_service_name(service)?;
    ipc.node()
        .service_builder(&name)
        .request_response::<ControlRequest, ControlResponse>()
        .max_servers(1)
        .max_clients(8)
        .max_nodes(16)
        .max_active_requests_per_client(2)
        .max_response_buffer_size(2)
        .open_or_create_with_attributes(&schema_verifier())
        .map_err(|e| connect_error(service, format!("{e:?}")))
}

/// The executor's side.
pub struct ControlServer {
    port: Server<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    service: String,
    _factory: Factory,
}

impl ControlServer {
    /// The server of `<prefix>/control`.
    pub fn new(ipc: &Ipc) -> Result<Self, ConnectError> {
        Self::on_service(ipc, &control_service_name(&ipc.options().service_prefix))
    }

    /// A server on another control-style service.
    pub fn on_service(ipc: &Ipc, service: &str) -> Result<Self, ConnectError> {
        let factory = open(ipc, service)?;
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
    /// of another schema version are answered as refused without reaching `handle`.
    pub fn serve(
        &mut self,
        mut handle: impl FnMut(&ControlRequest) -> ControlAnswer,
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
            let answer = if active.payload().header.is_current() {
                handle(active.payload())
            } else {
                ControlAnswer {
                    accepted: false,
                    epoch: 0,
                    mode: Mode::Starting,
                    message: "refused: request of another eatr schema version".into(),
                }
            };
            served += 1;
            if let Ok(mut response) = active.loan_uninit() {
                let payload = ControlResponse::zero_in_place(response.payload_mut());
                payload.header = SampleHeader::new(served as u64, monotonic_ns());
                payload.accepted = u32::from(answer.accepted);
                payload.epoch = answer.epoch;
                payload.mode = answer.mode.into();
                payload.set_message(&answer.message);
                // SAFETY: zero_in_place initialised every byte.
                let _ = unsafe { response.assume_init() }.send();
            }
        }
    }
}

/// A tool's side.
pub struct ControlClient {
    port: Client<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    factory: Factory,
    service: String,
    next_seq: u64,
}

impl ControlClient {
    /// A client of `<prefix>/control`.
    pub fn new(ipc: &Ipc) -> Result<Self, ConnectError> {
        Self::on_service(ipc, &control_service_name(&ipc.options().service_prefix))
    }

    /// A client of another control-style service.
    pub fn on_service(ipc: &Ipc, service: &str) -> Result<Self, ConnectError> {
        let factory = open(ipc, service)?;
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
        })
    }

    /// Sends `kind` (with `text` for `SetInstruction`) and waits up to `timeout` for the answer.
    pub fn request(
        &mut self,
        kind: ControlKind,
        text: &str,
        timeout: Duration,
    ) -> Result<ControlResponse, ControlError> {
        let deadline = Instant::now() + timeout;
        while self.factory.dynamic_config().number_of_servers() == 0 {
            if Instant::now() >= deadline {
                return Err(ControlError::NoServer(self.service.clone()));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let mut request = self
            .port
            .loan_uninit()
            .map_err(|e| ControlError::Send(format!("{e:?}")))?;
        let payload = ControlRequest::zero_in_place(request.payload_mut());
        payload.header = SampleHeader::new(self.next_seq, monotonic_ns());
        payload.kind = kind.into();
        payload.requester_pid = std::process::id();
        payload.set_text(text);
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
