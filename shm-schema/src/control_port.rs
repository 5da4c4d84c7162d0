//! Request-response ports of `<prefix>/control` (the executor serves, tools call) and of the
//! other control-style services that share its payloads (`<prefix>/sim/robot/faults`), built on
//! [`crate::request_port`].
//!
//! ```no_run
//! use eatr_shm_schema::control_port::ControlClient;
//! use eatr_shm_schema::ipc::{Ipc, IpcOptions};
//! use eatr_shm_schema::ControlKind;
//! use std::time::Duration;
//! let ipc = Ipc::observer(&IpcOptions::new("eatr", "eatr_"), "eatr.example").unwrap();
//! let mut client = ControlClient::new(&ipc).unwrap();
//! let answer = client.request(ControlKind::Estop, "", Duration::from_secs(1)).unwrap();
//! println!("accepted: {}", answer.accepted == 1);
//! ```

use std::time::Duration;

use crate::ipc::{ConnectError, Ipc};
pub use crate::request_port::ControlError;
use crate::request_port::{RequestClient, RequestServer, ResponsePayload};
use crate::services::{control_service_name, estop_alarm_service_name};
use crate::{ControlKind, ControlRequest, ControlResponse, Mode, SampleHeader};

/// The executor's answer to one request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControlAnswer {
    pub accepted: bool,
    pub epoch: u32,
    pub mode: Mode,
    pub message: String,
}

impl ResponsePayload for ControlResponse {
    type Answer = ControlAnswer;
    fn refusal(message: String) -> ControlAnswer {
        ControlAnswer {
            accepted: false,
            epoch: 0,
            mode: Mode::Starting,
            message,
        }
    }
    fn fill(&mut self, header: SampleHeader, answer: &ControlAnswer) {
        self.header = header;
        self.accepted = u32::from(answer.accepted);
        self.epoch = answer.epoch;
        self.mode = answer.mode.into();
        self.set_message(&answer.message);
    }
}

/// The executor's side (and simrobot's, for faults).
pub type ControlServer = RequestServer<ControlRequest, ControlResponse>;
/// A tool's side.
pub type ControlClient = RequestClient<ControlRequest, ControlResponse>;

impl RequestServer<ControlRequest, ControlResponse> {
    /// The server of `<prefix>/control`.
    pub fn new(ipc: &Ipc) -> Result<Self, ConnectError> {
        Self::on_service(ipc, &control_service_name(&ipc.options().service_prefix))
    }
}

impl RequestClient<ControlRequest, ControlResponse> {
    /// A client of `<prefix>/control`. It also fires `<prefix>/control/estop` before every
    /// e-stop request, so the CAN bridge damps at its next cycle (best effort: without that
    /// port the e-stop still goes through the executor, at its next tick).
    pub fn new(ipc: &Ipc) -> Result<Self, ConnectError> {
        let prefix = &ipc.options().service_prefix;
        let mut client = Self::on_service(ipc, &control_service_name(prefix))?;
        client.estop_alarm = ipc.notifier_on(&estop_alarm_service_name(prefix)).ok();
        Ok(client)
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
        if kind == ControlKind::Estop {
            if let Some(alarm) = &self.estop_alarm {
                let _ = alarm.notify();
            }
        }
        self.request_with(
            requester_pid,
            |request| {
                request.kind = kind.into();
                request.set_text(text);
            },
            timeout,
        )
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
