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
            let requester = active.payload().requester_pid;
            // SAFETY: geteuid has no preconditions.
            let own_uid = unsafe { libc::geteuid() };
            let answer = if !active.payload().header.is_current() {
                ControlAnswer {
                    accepted: false,
                    epoch: 0,
                    mode: Mode::Starting,
                    message: "refused: request of another eatr schema version".into(),
                }
            } else if process_uid(requester) != Some(own_uid) {
                // Shared memory is owner-only already; this also refuses a request whose
                // sender lied about its pid or is gone.
                ControlAnswer {
                    accepted: false,
                    epoch: 0,
                    mode: Mode::Starting,
                    message: format!(
                        "refused: control is accepted only from uid {own_uid} (the eatr user); the requester (pid {requester}) is not"
                    ),
                }
            } else {
                handle(active.payload())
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
        self.request_as(std::process::id(), kind, text, timeout)
    }

    fn request_as(
        &mut self,
        requester_pid: u32,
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
        payload.requester_pid = requester_pid;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::{cleanup_domain, IpcOptions};

    /// Sends one e-stop claiming `pid` from a thread of its own (ports stay in their thread)
    /// while this thread serves it.
    fn ask(options: &IpcOptions, server: &mut ControlServer, pid: u32) -> (ControlResponse, u32) {
        let mut handled = 0;
        let asking = {
            let options = options.clone();
            std::thread::spawn(move || {
                let ipc = Ipc::with_node_name(&options, "control-uid.client").unwrap();
                let mut client = ControlClient::new(&ipc).unwrap();
                client
                    .request_as(pid, ControlKind::Estop, "", Duration::from_secs(5))
                    .unwrap()
            })
        };
        while !asking.is_finished() {
            server
                .serve(|_| {
                    handled += 1;
                    ControlAnswer {
                        accepted: true,
                        epoch: 1,
                        mode: Mode::Running,
                        message: "ok".into(),
                    }
                })
                .unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
        (asking.join().unwrap(), handled)
    }

    #[test]
    fn requests_from_another_user_or_an_unknown_process_are_refused() {
        let options = IpcOptions::isolated_for_test("control-uid");
        {
            let ipc = Ipc::with_node_name(&options, "control-uid.server").unwrap();
            let mut server = ControlServer::new(&ipc).unwrap();
            let (own, handled) = ask(&options, &mut server, std::process::id());
            assert_eq!((own.accepted, handled), (1, 1), "{:?}", own.message());
            // No such process: its uid cannot be the eatr user's; the handler never runs.
            let (unknown, handled) = ask(&options, &mut server, 0x7FFF_FFF0);
            assert_eq!((unknown.accepted, handled), (0, 0));
            assert!(
                unknown.message().unwrap().contains("only from uid"),
                "{:?}",
                unknown.message()
            );
        }
        cleanup_domain(&options).unwrap();
    }
}
