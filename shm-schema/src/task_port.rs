//! `<prefix>/task/progress`: the task sequencer's request-response service. A completion
//! monitor (a VLM judging the camera, a script, an operator through `eatrctl task`) tells the
//! sequencer that the current subtask is done, skipped, or that the task starts over.
//!
//! ```no_run
//! use eatr_shm_schema::ipc::{Ipc, IpcOptions};
//! use eatr_shm_schema::task_port::TaskClient;
//! use eatr_shm_schema::TaskProgressKind;
//! use std::time::Duration;
//! let ipc = Ipc::observer(&IpcOptions::new("eatr", "eatr_"), "eatr.my-monitor").unwrap();
//! let mut client = TaskClient::new(&ipc).unwrap();
//! // Subtask 2 was judged complete; refused if the sequencer is no longer on subtask 2.
//! let answer = client
//!     .request(TaskProgressKind::Done, 2, "bottle is in the gripper", Duration::from_secs(1))
//!     .unwrap();
//! println!("{}: {:?}", answer.accepted == 1, answer.message());
//! ```

use std::time::Duration;

use crate::ipc::{ConnectError, Ipc};
use crate::request_port::{ControlError, RequestClient, RequestServer, ResponsePayload};
use crate::services::task_progress_service_name;
use crate::{SampleHeader, TaskPhase, TaskProgressKind, TaskProgressRequest, TaskProgressResponse};

/// The sequencer's answer to one request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TaskAnswer {
    pub accepted: bool,
    pub subtask: u32,
    pub subtask_count: u32,
    pub phase: TaskPhase,
    pub epoch: u32,
    pub message: String,
}

impl ResponsePayload for TaskProgressResponse {
    type Answer = TaskAnswer;
    fn refusal(message: String) -> TaskAnswer {
        TaskAnswer {
            accepted: false,
            subtask: 0,
            subtask_count: 0,
            phase: TaskPhase::Pending,
            epoch: 0,
            message,
        }
    }
    fn fill(&mut self, header: SampleHeader, answer: &TaskAnswer) {
        self.header = header;
        self.accepted = u32::from(answer.accepted);
        self.subtask = answer.subtask;
        self.subtask_count = answer.subtask_count;
        self.phase = answer.phase.into();
        self.epoch = answer.epoch;
        self.set_message(&answer.message);
    }
}

/// The sequencer's side.
pub type TaskServer = RequestServer<TaskProgressRequest, TaskProgressResponse>;
/// A monitor's or tool's side.
pub type TaskClient = RequestClient<TaskProgressRequest, TaskProgressResponse>;

impl RequestServer<TaskProgressRequest, TaskProgressResponse> {
    /// The server of `<prefix>/task/progress`.
    pub fn new(ipc: &Ipc) -> Result<Self, ConnectError> {
        Self::on_service(
            ipc,
            &task_progress_service_name(&ipc.options().service_prefix),
        )
    }
}

impl RequestClient<TaskProgressRequest, TaskProgressResponse> {
    /// A client of `<prefix>/task/progress`.
    pub fn new(ipc: &Ipc) -> Result<Self, ConnectError> {
        Self::on_service(
            ipc,
            &task_progress_service_name(&ipc.options().service_prefix),
        )
    }

    /// Sends `kind` about `subtask` (or [`crate::CURRENT_SUBTASK`]) with a `note` for the log,
    /// and waits up to `timeout` for the answer.
    pub fn request(
        &mut self,
        kind: TaskProgressKind,
        subtask: u32,
        note: &str,
        timeout: Duration,
    ) -> Result<TaskProgressResponse, ControlError> {
        self.request_with(
            std::process::id(),
            |request| {
                request.kind = kind.into();
                request.subtask = subtask;
                request.set_note(note);
            },
            timeout,
        )
    }
}
