//! The MuJoCo world's head cameras as a stereo source: at `simrobot.render_rate_hz` the newest
//! world state from `sim/state` is rendered, with the capture process's own model copy,
//! straight into the loaned frame. The pair is stamped with the state's time (when the world
//! looked like that), so the policy's frame age and its skew against proprioception are the
//! rendering's real latency.
//!
//! Two views cost ~48 ms on Mesa's software rasteriser, so the camera runs at 10 Hz, the
//! policy's rate; free-running, a frame would be up to one period plus the render old when the
//! policy observes, past its `max_skew_ms`. So the simulated camera is triggered like a
//! hardware-synchronised one: each render is timed to finish just before the policy's next
//! observation (its phase read from the chunks' `t_obs_ns`), [`RenderSchedule`].

use std::time::Duration;

use eatr_shm_schema::ipc::{monotonic_ns, Subscriber};
use eatr_shm_schema::services::ActionChunkTopic;
use eatr_shm_schema::{ActionChunk, RoleState};
use eatr_sim::live::StereoRenderer;
use eatr_sim::topics::{SimWorldSample, SimWorldTopic};
use eatr_sim::{BottleView, SimState};

use super::{PairError, PairStamps, StereoSource};
use crate::replay::wait_until;
use crate::runtime::{Pace, RoleContext, RoleError, StopFlag};
use eatr_shm_schema::health::{CaptureHealth, CaptureSourceKind};

/// When to render: every `period_ns`, each render finishing `margin` before a policy
/// observation when the policy's phase is known, else free-running.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderSchedule {
    period_ns: u64,
    /// A policy observation time (`t_obs_ns` of its newest chunk).
    anchor_ns: Option<u64>,
    /// Smoothed render time, ns.
    render_ns: u64,
    last_start_ns: Option<u64>,
}

/// How long before the observation a render should be done.
const MARGIN_NS: u64 = 10_000_000;

impl RenderSchedule {
    pub fn new(rate_hz: f64) -> Self {
        Self {
            period_ns: (1e9 / rate_hz).round() as u64,
            anchor_ns: None,
            render_ns: 50_000_000,
            last_start_ns: None,
        }
    }

    /// The policy observed at `t_obs_ns`.
    pub fn observed(&mut self, t_obs_ns: u64) {
        self.anchor_ns = Some(t_obs_ns);
    }

    /// A render started at `start_ns` took `took_ns`.
    pub fn rendered(&mut self, start_ns: u64, took_ns: u64) {
        self.last_start_ns = Some(start_ns);
        // A slow render moves the lead at once; a fast one lets it shrink gently.
        self.render_ns = if took_ns > self.render_ns {
            took_ns
        } else {
            (7 * self.render_ns + took_ns) / 8
        };
    }

    /// How far ahead of an observation a render starts, ns (at most most of a period).
    pub fn lead_ns(&self) -> u64 {
        (self.render_ns + MARGIN_NS).min(self.period_ns * 9 / 10)
    }

    /// The next render start after `now_ns`.
    pub fn next_after(&self, now_ns: u64) -> u64 {
        match self.anchor_ns {
            Some(anchor) => {
                // Starts lie at anchor - lead + k * period; the first one after now.
                let lead = self.lead_ns();
                let phase = (anchor % self.period_ns + self.period_ns - lead % self.period_ns)
                    % self.period_ns;
                let base = now_ns - now_ns % self.period_ns + phase;
                let mut next = if base > now_ns {
                    base
                } else {
                    base + self.period_ns
                };
                // Never two renders closer than half a period (the phase moved).
                if let Some(last) = self.last_start_ns {
                    if next < last + self.period_ns / 2 {
                        next += self.period_ns;
                    }
                }
                next
            }
            None => self
                .last_start_ns
                .map_or(now_ns, |last| (last + self.period_ns).max(now_ns)),
        }
    }
}

pub struct MujocoSource {
    renderer: Box<dyn StereoRenderer>,
    states: Subscriber<SimWorldSample>,
    chunks: Subscriber<ActionChunk>,
    schedule: RenderSchedule,
    due_ns: Option<u64>,
    state: Box<SimState>,
    state_t_ns: u64,
    last_seq: u64,
    rate_hz: f64,
    view_bytes: usize,
    last_view: Option<BottleView>,
    /// Cycles without a new world state (the physics stalled or has not started).
    no_new_state: u64,
    bad_states: u64,
    render_errors: u64,
}

impl MujocoSource {
    pub fn new(ctx: &RoleContext) -> Result<Self, RoleError> {
        let config = &ctx.config;
        let renderer = eatr_sim::live::open_renderer(config)
            .map_err(|e| RoleError::Setup(format!("capture: {e}")))?;
        Ok(Self {
            renderer,
            states: ctx.ipc.subscriber::<SimWorldTopic>()?,
            chunks: ctx.ipc.subscriber::<ActionChunkTopic>()?,
            schedule: RenderSchedule::new(config.simrobot.render_rate_hz),
            due_ns: None,
            state: Box::new(SimState::empty()),
            state_t_ns: 0,
            last_seq: 0,
            rate_hz: config.simrobot.render_rate_hz,
            view_bytes: config.camera.width_px as usize * config.camera.height_px as usize * 3,
            last_view: None,
            no_new_state: 0,
            bad_states: 0,
            render_errors: 0,
        })
    }

    /// Takes the newest world state; `Ok(false)` when none came since the last render.
    fn take_state(&mut self) -> Result<bool, PairError> {
        let state = &mut *self.state;
        let taken = self
            .states
            .with_latest(|s| {
                let checked = s.state.check();
                if checked.is_ok() {
                    *state = s.state;
                }
                (s.header.seq, s.header.t_ns, checked)
            })
            .map_err(|e| PairError::Lost(format!("capture: sim/state: {e}")))?;
        match taken {
            None => Ok(false),
            Some((_, _, Err(e))) => {
                self.bad_states += 1;
                Err(PairError::Skipped(format!(
                    "capture: sim/state refused: {e}"
                )))
            }
            Some((seq, t_ns, Ok(()))) => {
                let new = seq != self.last_seq;
                self.last_seq = seq;
                self.state_t_ns = t_ns;
                Ok(new)
            }
        }
    }
}

impl StereoSource for MujocoSource {
    fn pace(&self) -> Pace {
        // Health and the watchdog go on at least every 50 ms while no render is due.
        Pace::Driven {
            max_wait: Duration::from_millis(50),
        }
    }

    fn wait(&mut self, until_ns: u64, stop: &StopFlag) -> bool {
        if let Ok(Some(t_obs)) = self.chunks.with_latest(|c| c.t_obs_ns) {
            if t_obs > 0 {
                self.schedule.observed(t_obs);
            }
        }
        let due = *self
            .due_ns
            .get_or_insert_with(|| self.schedule.next_after(monotonic_ns()));
        // Not due within this cycle's wait: the loop reports health and comes back.
        let reached = wait_until(due.min(until_ns), stop, |_| {}) && monotonic_ns() >= due;
        if reached {
            self.due_ns = None;
        }
        reached
    }

    fn capture(
        &mut self,
        now_ns: u64,
        left: &mut [u8],
        right: &mut [u8],
    ) -> Result<PairStamps, PairError> {
        if !self.take_state()? {
            self.no_new_state += 1;
            if self.last_seq == 0 {
                return Err(PairError::Lost(
                    "capture: no world state yet (simrobot publishes sim/state)".into(),
                ));
            }
            // The world stands still: the same state again is a duplicate, not a new frame.
            return Err(PairError::Lost(
                "capture: the world state did not change".into(),
            ));
        }
        let n = self.view_bytes;
        let started = monotonic_ns();
        let rendered = self
            .renderer
            .render(&self.state, &mut left[..n], &mut right[..n]);
        self.schedule
            .rendered(started, monotonic_ns().saturating_sub(started));
        match rendered {
            Ok(view) => self.last_view = Some(view),
            Err(e) => {
                self.render_errors += 1;
                return Err(PairError::Skipped(format!("capture: {e}")));
            }
        }
        Ok(PairStamps {
            t_ns: self.state_t_ns,
            left_t_ns: self.state_t_ns,
            right_t_ns: self.state_t_ns,
            dropped_frames: 0,
            latency_from_ns: self.state_t_ns.min(now_ns),
        })
    }

    fn report(&self, _now_ns: u64, h: &mut CaptureHealth) -> RoleState {
        h.counters.source = CaptureSourceKind::Sim as u64;
        h.counters.occluded = u64::from(self.state.occluder_active);
        h.counters.decode_errors = self.render_errors + self.bad_states;
        let mut detail = format!(
            "mujoco render {} Hz lead={:.0}ms{}",
            self.rate_hz,
            self.schedule.lead_ns() as f64 / 1e6,
            if self.schedule.anchor_ns.is_some() {
                " synced"
            } else {
                ""
            }
        );
        if let Some(v) = &self.last_view {
            detail.push_str(&format!(
                " bottle visible L={:.2} R={:.2}",
                v.visible_fraction[0], v.visible_fraction[1]
            ));
        }
        if self.no_new_state > 0 {
            detail.push_str(&format!(" stale_world={}", self.no_new_state));
        }
        h.common.set_detail(&detail);
        if self.last_seq == 0 || self.render_errors > 0 && self.last_view.is_none() {
            RoleState::Degraded
        } else {
            RoleState::Ok
        }
    }

    fn latency_kind(&self) -> &'static str {
        "world state to publish"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn free_running_until_the_policy_observes() {
        let mut s = RenderSchedule::new(10.0);
        assert_eq!(s.next_after(1000 * MS), 1000 * MS);
        s.rendered(1000 * MS, 48 * MS);
        assert_eq!(s.next_after(1020 * MS), 1100 * MS);
    }

    #[test]
    fn renders_finish_just_before_each_observation() {
        let mut s = RenderSchedule::new(10.0);
        s.rendered(1000 * MS, 50 * MS);
        s.observed(1234 * MS);
        // Lead = 50 ms render + 10 ms margin: starts at ...x74 ms.
        assert_eq!(s.lead_ns(), 60 * MS);
        let next = s.next_after(1100 * MS);
        assert_eq!(next, 1174 * MS);
        // Done by 1224 ms, 10 ms before the observation at 1234 ms (and every 100 ms after).
        s.rendered(next, 50 * MS);
        assert_eq!(s.next_after(1225 * MS), 1274 * MS);
    }

    #[test]
    fn a_slow_render_moves_the_start_earlier_at_once() {
        let mut s = RenderSchedule::new(10.0);
        s.observed(2000 * MS);
        s.rendered(1900 * MS, 70 * MS);
        assert_eq!(s.lead_ns(), 80 * MS);
        // The lead never exceeds 90 % of the period.
        s.rendered(2000 * MS, 500 * MS);
        assert_eq!(s.lead_ns(), 90 * MS);
        // Never two renders within half a period, even when the phase jumps.
        s.observed(2040 * MS);
        assert!(s.next_after(2001 * MS) >= 2050 * MS);
    }
}
