//! `executor`: the 10 Hz loop on the runtime. Each cycle: **read** operator requests, the
//! newest proprioception and (once per tick) the newest chunk; **update** the pure
//! [`ExecutorCore`]; **write** the command to `<prefix>/executor/command` and, at the tick's
//! first command, the tick, epoch and mode to `<prefix>/executor/state`.
//!
//! The loop neither allocates per tick nor logs synchronously: records leave through
//! [`RtLog`], counter names are built once. Operator requests (rare) build their answer text.

use eatr_executor::core::{ChunkRejected, ExecutorCore};
use eatr_executor::ExecutorParams;
use eatr_shm_schema::control_port::ControlServer;
use eatr_shm_schema::health::ExecutorHealth;
use eatr_shm_schema::ipc::{monotonic_ns, Publisher};
use eatr_shm_schema::services::{ExecutorStateTopic, JointCommandTopic, TaskInstructionTopic};
use eatr_shm_schema::{ExecutorState, JointCommand, Mode, RoleState, TaskInstruction};
use std::sync::Arc;

use crate::rt_log::{RtEvent, RtLog};
use crate::runtime::{self, Cycle, Outputs, Pace, Role, RoleContext, RoleError};

mod control;
mod health;
mod inputs;
mod outputs;
use control::handle_control;
use inputs::Inputs;
use outputs::{fill_command, fill_state, Sent};

/// Log records the loop can queue before the log thread catches up.
const LOG_QUEUE_CAPACITY: usize = 256;

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let log = Arc::new(RtLog::new(LOG_QUEUE_CAPACITY));
    let log_thread = log.spawn_writer("executor", ctx.stop.clone());
    ctx.apply_rt();
    let mut role = Executor::new(&ctx, Arc::clone(&log))?;
    tracing::info!(
        rate_hz = ctx.config.executor.rate_hz,
        command_rate_hz = ctx.config.executor.command_rate_hz,
        dof = role.dof,
        "executor: started"
    );
    let pace = Pace::Periodic {
        rate_hz: ctx.config.executor.command_rate_hz,
    };
    let result = runtime::run(&ctx, pace, &mut role);
    let _ = log_thread.join();
    result
}

struct Executor {
    dof: usize,
    substeps: u64,
    tick_period_ns: u64,
    core: ExecutorCore,
    log: Arc<RtLog>,
    inputs: Inputs,
    commands: Publisher<JointCommand>,
    state_out: Publisher<ExecutorState>,
    control: ControlServer,
    instructions: Publisher<TaskInstruction>,
    instruction_id: u32,
    control_requests: u64,
    last_chunk_seq: u64,
    last_mode: Mode,
    last_stepped_tick: Option<u64>,
    send_failures: u64,
    sent: Sent,
}

impl Executor {
    fn new(ctx: &RoleContext, log: Arc<RtLog>) -> Result<Self, RoleError> {
        let config = &ctx.config;
        let dof = config.robot.dof();
        let core = ExecutorCore::new(&ExecutorParams::from_config(config));
        let substeps = u64::from(core.substeps());
        let command_period_ns = (1e9 / config.executor.command_rate_hz).round() as u64;
        Ok(Self {
            dof,
            substeps,
            tick_period_ns: command_period_ns * substeps,
            last_mode: core.mode(),
            core,
            log,
            inputs: Inputs::new(ctx, dof)?,
            commands: ctx.ipc.publisher::<JointCommandTopic>()?,
            state_out: ctx.ipc.publisher::<ExecutorStateTopic>()?,
            control: ControlServer::new(&ctx.ipc)?,
            instructions: ctx.ipc.publisher::<TaskInstructionTopic>()?,
            instruction_id: 0,
            control_requests: 0,
            last_chunk_seq: 0,
            last_stepped_tick: None,
            send_failures: 0,
            sent: Sent::BEFORE_FIRST,
        })
    }

    /// Tick and sub-step of `cycle`: ticks follow the schedule, a skipped period is a skipped
    /// tick.
    fn tick_of(&self, cycle: &Cycle) -> (u64, u32) {
        (
            cycle.index / self.substeps,
            (cycle.index % self.substeps) as u32,
        )
    }

    fn offer_chunk(&mut self, tick: u64, now_ns: u64) {
        match self.core.on_chunk(tick, now_ns, &self.inputs.chunk) {
            Ok(transition) => {
                self.last_chunk_seq = self.inputs.chunk.header.seq;
                if transition.clamps > 0 {
                    self.log.push(RtEvent::ChunkClamped {
                        tick,
                        clamps: transition.clamps,
                    });
                }
            }
            Err(ChunkRejected::NotAccepting(_)) => {}
            Err(reason) => self.log.push(RtEvent::ChunkDropped { tick, reason }),
        }
    }
}

impl Executor {
    fn extra(&self) -> health::Extra {
        health::Extra {
            tick: self.sent.tick,
            mode: self.sent.mode,
            epoch: self.sent.epoch,
            depth_ticks: self.sent.depth_ticks,
            send_failures: self.send_failures,
            control_requests: self.control_requests,
            instruction_id: self.instruction_id,
            log_records_dropped: self.log.dropped(),
        }
    }
}

impl Role for Executor {
    type Health = ExecutorHealth;

    fn name(&self) -> &'static str {
        "executor"
    }

    fn read(&mut self, cycle: &Cycle) -> Result<(), RoleError> {
        // Operator requests take effect in this very cycle.
        let (core, instructions, instruction_id, log) = (
            &mut self.core,
            &mut self.instructions,
            &mut self.instruction_id,
            &*self.log,
        );
        if let Ok(n) = self.control.serve(|request| {
            handle_control(
                core,
                request,
                instructions,
                instruction_id,
                cycle.now_ns,
                log,
            )
        }) {
            self.control_requests += n as u64;
        }
        // Instructions are sent rarely: hand the one in force to subscribers that joined
        // since (a restarted policy, a recorder). Connecting one opens its shared memory — the
        // same work `send` does for every publisher here, and only when a subscriber appears.
        let _ = self.instructions.update_connections();
        self.inputs.read_proprio();
        let (tick, _) = self.tick_of(cycle);
        if self.last_stepped_tick != Some(tick) {
            self.inputs.read_chunks();
        }
        Ok(())
    }

    fn update(&mut self, cycle: &Cycle) {
        let (tick, sub) = self.tick_of(cycle);
        let new_tick = self.last_stepped_tick != Some(tick);
        if new_tick && self.inputs.new_chunk {
            self.offer_chunk(tick, cycle.now_ns);
        }
        let input = self.inputs.proprio();
        let out = if new_tick {
            self.last_stepped_tick = Some(tick);
            self.core.step_at(tick, sub, cycle.now_ns, input)
        } else {
            self.core.substep(sub, cycle.now_ns, input)
        };
        self.sent = Sent {
            tick,
            sub,
            mode: out.mode,
            epoch: out.epoch,
            depth_ticks: out.buffer_depth_ticks as u32,
            obs_tick: out.last_chunk_obs_tick,
        };
    }

    fn write(&mut self, cycle: &Cycle, outputs: &mut Outputs) {
        let sent = self.sent;
        let (dof, out) = (self.dof, self.core.output());
        let result = self
            .commands
            .send_with(cycle.scheduled_ns, |cmd| fill_command(cmd, &sent, dof, out));
        match result {
            Ok(_) => outputs.sent(monotonic_ns()),
            Err(_) => {
                // The actuator still holds the command before: the next one steps from it.
                self.core.command_not_delivered();
                self.send_failures += 1;
                self.log
                    .push(RtEvent::CommandSendFailed { tick: sent.tick });
            }
        }
        if sent.sub == 0 {
            let (tick_period_ns, last_chunk_seq) = (self.tick_period_ns, self.last_chunk_seq);
            let _ = self.state_out.send_with(cycle.scheduled_ns, |s| {
                fill_state(s, &sent, tick_period_ns, last_chunk_seq)
            });
        }
        if sent.mode != self.last_mode {
            self.log.push(RtEvent::ModeChange {
                tick: sent.tick,
                from: self.last_mode,
                to: sent.mode,
            });
            self.last_mode = sent.mode;
        }
    }

    fn report(&self, h: &mut ExecutorHealth) -> RoleState {
        health::report(h, &self.core, self.dof, &self.extra())
    }

    fn overrun(&mut self, cycle: &Cycle, overruns: u64) {
        let (tick, _) = self.tick_of(cycle);
        self.log.push(RtEvent::Overrun {
            tick,
            missed: cycle.missed,
            overruns,
        });
    }
}
