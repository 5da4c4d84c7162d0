//! `task`: the task sequencer on the runtime. Each cycle: **read** `task/progress` requests
//! (from a completion monitor or `eatrctl task`), the newest `task/instruction` and
//! `executor/state`; **update** the pure [`Sequencer`] and, when due, ask the executor to put
//! the current subtask's instruction in force (through `eatr/control`, so every switch bumps
//! the epoch); **write** `task/state`. Not real-time: it runs at `task.rate_hz` (10 Hz) with
//! normal scheduling.

use eatr_executor::sequencer::{Sequencer, Signal};
use eatr_shm_schema::control_port::ControlClient;
use eatr_shm_schema::ipc::{monotonic_ns, Publisher, Subscriber};
use eatr_shm_schema::services::{ExecutorStateTopic, TaskInstructionTopic, TaskStateTopic};
use eatr_shm_schema::task_port::{TaskAnswer, TaskServer};
use eatr_shm_schema::{
    ControlKind, ExecutorState, RoleState, TaskInstruction, TaskPhase, TaskProgressKind, TaskState,
};
use std::time::Duration;

use crate::runtime::{self, Cycle, Outputs, Pace, Role, RoleContext, RoleError};
use eatr_shm_schema::health::TaskHealth;

/// Longest wait for the executor's answer to an instruction; the loop serves nothing else
/// meanwhile, so it is short (the executor answers within one tick, 100 ms).
const INSTRUCTION_ANSWER_TIMEOUT: Duration = Duration::from_millis(300);

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let config = &ctx.config;
    let Some((task, origin)) = config.task().map_err(|e| RoleError::Setup(e.to_string()))? else {
        return Err(RoleError::Setup(
            "no task file: set task.file in the config or run `eatrd task --task FILE` \
             (an example is config/tasks/bottle-to-basket.toml)"
                .into(),
        ));
    };
    ctx.apply_rt();
    tracing::info!(
        task = %task.name,
        subtasks = task.subtask.len(),
        file = %origin,
        "task: sequencer ready"
    );
    let mut role = TaskRole {
        sequencer: Sequencer::new(task, config.task.retry_ms * 1_000_000),
        server: TaskServer::new(&ctx.ipc)?,
        executor: ControlClient::new(&ctx.ipc)?,
        instructions: ctx.ipc.subscriber::<TaskInstructionTopic>()?,
        executor_state: ctx.ipc.subscriber::<ExecutorStateTopic>()?,
        state_out: ctx.ipc.publisher::<TaskStateTopic>()?,
        counts: Counts::default(),
        last_problem: String::new(),
    };
    let pace = Pace::Periodic {
        rate_hz: config.task.rate_hz,
    };
    runtime::run(&ctx, pace, &mut role)
}

#[derive(Debug, Default, Clone, Copy)]
struct Counts {
    requests: u64,
    refused_requests: u64,
    instruction_requests: u64,
    instruction_refusals: u64,
    receive_errors: u64,
}

struct TaskRole {
    sequencer: Sequencer,
    server: TaskServer,
    executor: ControlClient,
    instructions: Subscriber<TaskInstruction>,
    executor_state: Subscriber<ExecutorState>,
    state_out: Publisher<TaskState>,
    counts: Counts,
    /// Why the executor did not take the current instruction (empty: it did).
    last_problem: String,
}

impl TaskRole {
    /// Asks the executor to put the current subtask's instruction in force, when due.
    fn put_instruction_in_force(&mut self, now_ns: u64) {
        if !self.executor.has_server() {
            return;
        }
        let Some(text) = self.sequencer.instruction_due(now_ns).map(str::to_string) else {
            return;
        };
        self.counts.instruction_requests += 1;
        match self.executor.request(
            ControlKind::SetInstruction,
            &text,
            INSTRUCTION_ANSWER_TIMEOUT,
        ) {
            Ok(answer) if answer.accepted == 1 => {
                self.sequencer
                    .instruction_accepted(answer.epoch, monotonic_ns());
                self.last_problem.clear();
                tracing::info!(
                    subtask = self.sequencer.current(),
                    name = self.sequencer.subtask_name(),
                    epoch = answer.epoch,
                    "task: instruction {text:?} in force"
                );
            }
            Ok(answer) => {
                self.counts.instruction_refusals += 1;
                self.last_problem = format!(
                    "executor refused the instruction: {}",
                    answer.message().unwrap_or("<unreadable>")
                );
                tracing::warn!("task: {}", self.last_problem);
            }
            Err(e) => {
                self.counts.instruction_refusals += 1;
                self.last_problem = format!("executor did not take the instruction: {e}");
                tracing::warn!("task: {}", self.last_problem);
            }
        }
    }

    fn waiting_for_executor(&self) -> bool {
        self.sequencer.phase() == TaskPhase::Pending && !self.last_problem.is_empty()
    }
}

impl Role for TaskRole {
    type Health = TaskHealth;

    fn name(&self) -> &'static str {
        "task"
    }

    fn read(&mut self, _cycle: &Cycle) -> Result<(), RoleError> {
        let (sequencer, counts) = (&mut self.sequencer, &mut self.counts);
        let served = self.server.serve(|request| {
            counts.requests += 1;
            let answer = match request.kind() {
                Err(e) => refusal(sequencer, format!("refused: {e}")),
                Ok(TaskProgressKind::Query) => sequencer.query(),
                Ok(kind) => {
                    let signal = match kind {
                        TaskProgressKind::Done => Signal::Done,
                        TaskProgressKind::Skip => Signal::Skip,
                        _ => Signal::Restart,
                    };
                    let answer = sequencer.signal(signal, request.subtask);
                    tracing::info!(
                        signal = ?signal,
                        accepted = answer.accepted,
                        pid = request.requester_pid,
                        note = request.note().unwrap_or("<unreadable>"),
                        "task: {}",
                        answer.message
                    );
                    answer
                }
            };
            if !answer.accepted {
                counts.refused_requests += 1;
            }
            answer
        });
        let state = self.executor_state.latest();
        let published = self.instructions.for_each(|i| {
            if let Some(text) = i.text() {
                sequencer.instruction_published(i.epoch, i.id, text);
            }
        });
        // A receive error is a broken sample or port, not a reason to stop sequencing: count
        // it and go on with what arrived.
        for error in [served.err(), state.as_ref().err().cloned(), published.err()]
            .into_iter()
            .flatten()
        {
            counts.receive_errors += 1;
            tracing::warn!("task: {error}");
        }
        if let Ok(Some(state)) = state {
            sequencer.executor_epoch(state.epoch);
        }
        Ok(())
    }

    fn update(&mut self, cycle: &Cycle) {
        let phase_before = self.sequencer.phase();
        self.put_instruction_in_force(cycle.now_ns);
        if self.sequencer.phase() != phase_before && self.sequencer.phase() == TaskPhase::Overridden
        {
            tracing::warn!(
                "task: another instruction was set (eatrctl instruct?); waiting for done, skip \
                 or restart before setting the next subtask's instruction"
            );
        }
    }

    fn write(&mut self, _cycle: &Cycle, out: &mut Outputs) {
        let done_ns = monotonic_ns();
        let sequencer = &self.sequencer;
        let sent = self.state_out.send_with(done_ns, |s| {
            s.subtask = sequencer.current();
            s.subtask_count = sequencer.subtask_count();
            s.phase = sequencer.phase().into();
            s.epoch = sequencer.epoch();
            s.instruction_id = sequencer.instruction_id();
            s.subtask_started_ns = sequencer.subtask_started_ns();
            s.switches = sequencer.switches();
            s.set_names(&sequencer.task().name, sequencer.subtask_name());
        });
        if sent.is_ok() {
            out.sent(done_ns);
        }
    }

    fn report(&self, h: &mut TaskHealth) -> RoleState {
        let sequencer = &self.sequencer;
        let now_ns = monotonic_ns();
        let running_s = if sequencer.subtask_started_ns() > 0 {
            now_ns.saturating_sub(sequencer.subtask_started_ns()) as f64 / 1e9
        } else {
            0.0
        };
        let mut detail = format!(
            "{}: {}/{} {} {} {:.1} s",
            sequencer.task().name,
            sequencer.current(),
            sequencer.subtask_count(),
            sequencer.subtask_name(),
            sequencer.phase(),
            running_s
        );
        if self.waiting_for_executor() {
            detail = format!("{detail}; {}", self.last_problem);
        }
        h.common.set_detail(&detail);
        let c = self.counts;
        h.counters.subtask = u64::from(sequencer.current());
        h.counters.switches = sequencer.switches();
        h.counters.progress_requests = c.requests;
        h.counters.progress_refused = c.refused_requests;
        h.counters.instruction_requests = c.instruction_requests;
        h.counters.instruction_refusals = c.instruction_refusals;
        h.counters.receive_errors = c.receive_errors;
        // Degraded while the executor does not take the current instruction.
        if self.waiting_for_executor() {
            RoleState::Degraded
        } else {
            RoleState::Ok
        }
    }
}

fn refusal(sequencer: &Sequencer, message: String) -> TaskAnswer {
    TaskAnswer {
        accepted: false,
        message,
        ..sequencer.query()
    }
}
