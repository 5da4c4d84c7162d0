//! What a watch reads from shared memory: the status (through [`Monitor`], so the watch sees
//! what `eatrctl status` sees) and the executor's and proprio's topics, fed to the model.

use super::model::{ExecutorSnapshot, WatchModel};
use crate::status::{Monitor, SystemState};
use eatr_rt_config::Config;
use eatr_shm_schema::ipc::{monotonic_ns, Subscriber};
use eatr_shm_schema::services::{ExecutorStateTopic, JointCommandTopic, ProprioStateTopic};
use eatr_shm_schema::{ExecutorState, JointCommand, ProprioState, Role, MAX_DOF};
use std::time::Duration;

/// The subscribers of a watch: the status monitor and the three topics, each opened once,
/// when its writer runs (so a watch never creates a service before its writer), and dropped
/// when the system stops.
pub(super) struct Source {
    monitor: Monitor,
    state: Option<Subscriber<ExecutorState>>,
    commands: Option<Subscriber<JointCommand>>,
    proprio: Option<Subscriber<ProprioState>>,
    polled_once: bool,
}

impl Source {
    pub(super) fn new(config: &Config) -> Self {
        Self {
            monitor: Monitor::new(config),
            state: None,
            commands: None,
            proprio: None,
            polled_once: false,
        }
    }

    /// Polls the status (and opens the topics of roles that came up).
    /// What one frame needs: the status, then the samples of the topics it opened (they give
    /// their newest sample at once).
    pub(super) fn poll_frame(&mut self, model: &mut WatchModel) -> Result<(), String> {
        self.poll_status(model)?;
        self.poll_samples(model)
    }

    fn poll_status(&mut self, model: &mut WatchModel) -> Result<(), String> {
        // The first poll waits for each live role's first health sample (history gives it at
        // once); later ones do not wait, so a silent role cannot slow the refresh.
        let timeout = if self.polled_once {
            Duration::ZERO
        } else {
            Duration::from_millis(500)
        };
        self.polled_once = true;
        let status = self.monitor.poll(timeout)?;
        let (executor_alive, proprio_alive) =
            (status.alive(Role::Executor), status.alive(Role::Proprio));
        let mut notes = Vec::new();
        if status.state == SystemState::Stopped {
            notes.push(format!(
                "no eatr process runs with service prefix {:?}; start one with `eatrd up --sim`",
                status.service_prefix
            ));
        }
        match self.monitor.ipc() {
            None => {
                if self.state.is_some() || self.commands.is_some() || self.proprio.is_some() {
                    self.state = None;
                    self.commands = None;
                    self.proprio = None;
                    self.monitor.release_domain();
                }
            }
            Some(ipc) => {
                if executor_alive && self.state.is_none() {
                    match ipc.subscriber::<ExecutorStateTopic>() {
                        Ok(s) => self.state = Some(s),
                        Err(e) => notes.push(e.to_string()),
                    }
                }
                if executor_alive && self.commands.is_none() {
                    match ipc.subscriber::<JointCommandTopic>() {
                        Ok(s) => self.commands = Some(s),
                        Err(e) => notes.push(e.to_string()),
                    }
                }
                if proprio_alive && self.proprio.is_none() {
                    match ipc.subscriber::<ProprioStateTopic>() {
                        Ok(s) => self.proprio = Some(s),
                        Err(e) => notes.push(e.to_string()),
                    }
                }
            }
        }
        model.set_note((!notes.is_empty()).then(|| notes.join("; ")));
        model.ingest_status(monotonic_ns(), status);
        Ok(())
    }

    /// Reads every waiting command and the newest state and proprioception.
    pub(super) fn poll_samples(&mut self, model: &mut WatchModel) -> Result<(), String> {
        if let Some(sub) = &mut self.commands {
            sub.for_each(|c| {
                let n = (c.n_joints as usize).min(MAX_DOF);
                model.ingest_command(c.header.t_ns, c.header.seq, &c.q_target_rad[..n]);
            })
            .map_err(|e| e.to_string())?;
        }
        if let Some(sub) = &mut self.state {
            if let Some(s) = sub.latest().map_err(|e| e.to_string())? {
                model.ingest_executor_state(ExecutorSnapshot {
                    t_ns: s.header.t_ns,
                    seq: s.header.seq,
                    tick: s.tick,
                    epoch: s.epoch,
                    mode: s.mode().ok(),
                    buffer_depth_ticks: s.buffer_depth_ticks,
                    tick_period_ns: s.tick_period_ns,
                    last_chunk_obs_tick: s.last_chunk_obs_tick,
                });
            }
        }
        if let Some(sub) = &mut self.proprio {
            let joint = model.joint;
            sub.with_latest(|p| {
                let n = (p.n_joints as usize).min(MAX_DOF);
                model.ingest_measured(
                    p.header.t_ns,
                    p.header.seq,
                    &p.q_rad[..n],
                    p.joint_valid(joint),
                );
            })
            .map_err(|e| e.to_string())?;
        }
        Ok(())
    }
}
