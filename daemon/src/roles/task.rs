//! `task`: the task sequencer. Each cycle, in order: **read** `task/progress` requests (from a
//! completion monitor or `eatrctl task`), the newest `task/instruction` and `executor/state`;
//! **update** the pure [`Sequencer`]; **write** the current subtask's instruction to the
//! executor when it is due (through `eatr/control`, so every switch bumps the epoch) and
//! `task/state`. Not real-time: it runs at `task.rate_hz` (10 Hz) with normal scheduling.

use eatr_rt_config::task::TaskFile;
use eatr_shm_schema::control_port::ControlClient;
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::services::{ExecutorStateTopic, TaskInstructionTopic, TaskStateTopic};
use eatr_shm_schema::task_port::{TaskAnswer, TaskServer};
use eatr_shm_schema::{ControlKind, RoleState, TaskPhase, TaskProgressKind};
use std::time::Duration;

use crate::runtime::{report_loop_timing, RoleContext, RoleError};
use eatr_executor::sequencer::{Sequencer, Signal};
use crate::timing::{LatencyStats, PeriodicTimer};

/// Longest wait for the executor's answer to an instruction; the loop serves nothing else
/// meanwhile, so it is short (the executor answers within one tick, 100 ms).
const INSTRUCTION_ANSWER_TIMEOUT: Duration = Duration::from_millis(300);

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let config = &ctx.config;
    let Some(path) = &config.task.file else {
        return Err(RoleError::Setup(
            "no task file: set task.file in the config or run `eatrd task --task FILE` \
             (an example is config/tasks/bottle-to-basket.toml)"
                .into(),
        ));
    };
    let task = TaskFile::load(path).map_err(|e| RoleError::Setup(e.to_string()))?;
    ctx.apply_rt();
    tracing::info!(
        task = %task.name,
        subtasks = task.subtask.len(),
        file = %path.display(),
        "task: sequencer ready"
    );
    let mut sequencer = Sequencer::new(task, config.task.retry_ms * 1_000_000);
    let mut server = TaskServer::new(&ctx.ipc)?;
    let mut executor = ControlClient::new(&ctx.ipc)?;
    let mut instructions = ctx.ipc.subscriber::<TaskInstructionTopic>()?;
    let mut executor_state = ctx.ipc.subscriber::<ExecutorStateTopic>()?;
    let mut state_out = ctx.ipc.publisher::<TaskStateTopic>()?;
    let mut health = ctx.health()?;
    let mut timer = PeriodicTimer::new(config.task.rate_hz);
    let mut jitter = LatencyStats::default();
    let (mut requests, mut refused_requests) = (0u64, 0u64);
    let (mut instruction_requests, mut instruction_refusals) = (0u64, 0u64);
    let mut last_problem = String::new();
    let mut receive_errors = 0u64;

    while !ctx.stop.is_raised() {
        let wake = timer.wait();
        jitter.record_ns(wake.lateness_ns);
        health.loop_iteration();
        let now_ns = monotonic_ns();

        // Read.
        let served = server.serve(|request| {
            requests += 1;
            let answer = match request.kind() {
                Err(e) => refusal(&sequencer, format!("refused: {e}")),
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
                refused_requests += 1;
            }
            answer
        });
        let state = executor_state.latest();
        let published = instructions.for_each(|i| {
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
            receive_errors += 1;
            tracing::warn!("task: {error}");
        }
        if let Ok(Some(state)) = state {
            sequencer.executor_epoch(state.epoch);
        }
        let phase_before = sequencer.phase();

        // Update and write: the instruction, when due and the executor is there to take it.
        if executor.has_server() {
            if let Some(text) = sequencer.instruction_due(now_ns).map(str::to_string) {
                instruction_requests += 1;
                match executor.request(
                    ControlKind::SetInstruction,
                    &text,
                    INSTRUCTION_ANSWER_TIMEOUT,
                ) {
                    Ok(answer) if answer.accepted == 1 => {
                        sequencer.instruction_accepted(answer.epoch, monotonic_ns());
                        last_problem.clear();
                        tracing::info!(
                            subtask = sequencer.current(),
                            name = sequencer.subtask_name(),
                            epoch = answer.epoch,
                            "task: instruction {text:?} in force"
                        );
                    }
                    Ok(answer) => {
                        instruction_refusals += 1;
                        last_problem = format!(
                            "executor refused the instruction: {}",
                            answer.message().unwrap_or("<unreadable>")
                        );
                        tracing::warn!("task: {last_problem}");
                    }
                    Err(e) => {
                        instruction_refusals += 1;
                        last_problem = format!("executor did not take the instruction: {e}");
                        tracing::warn!("task: {last_problem}");
                    }
                }
            }
        }
        if sequencer.phase() != phase_before && sequencer.phase() == TaskPhase::Overridden {
            tracing::warn!(
                "task: another instruction was set (eatrctl instruct?); waiting for done, skip \
                 or restart before setting the next subtask's instruction"
            );
        }
        let done_ns = monotonic_ns();
        let sent = state_out.send_with(done_ns, |s| {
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
            health.output(done_ns);
        }
        timer.finished();
        let schedule = timer.schedule();
        // Degraded while the executor does not take the current instruction.
        let role_state = if sequencer.phase() == TaskPhase::Pending && !last_problem.is_empty() {
            RoleState::Degraded
        } else {
            RoleState::Ok
        };
        health.maybe_publish(done_ns, role_state, |h| {
            report_loop_timing(h, schedule, &jitter);
            let running_s = if sequencer.subtask_started_ns() > 0 {
                done_ns.saturating_sub(sequencer.subtask_started_ns()) as f64 / 1e9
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
            if sequencer.phase() == TaskPhase::Pending && !last_problem.is_empty() {
                detail = format!("{detail}; {last_problem}");
            }
            h.set_detail(&detail);
            h.push_counter("subtask", u64::from(sequencer.current()));
            h.push_counter("switches", sequencer.switches());
            h.push_counter("progress_requests", requests);
            h.push_counter("progress_refused", refused_requests);
            h.push_counter("instruction_requests", instruction_requests);
            h.push_counter("instruction_refusals", instruction_refusals);
            h.push_counter("receive_errors", receive_errors);
        });
    }
    health.publish_stopping();
    Ok(())
}

fn refusal(sequencer: &Sequencer, message: String) -> TaskAnswer {
    TaskAnswer {
        accepted: false,
        message,
        ..sequencer.query()
    }
}
