//! One cycle of the CAN bridge, free of I/O: the executor's newest command through the
//! [`CommandGuard`], which frames each bus gets (its motors entered after a start or a
//! recovery, then every joint's target — or a damping hold while the executor is silent),
//! what the received items do to the buses and the state, and the state to publish.
//!
//! The proprio role owns the transports, the receive threads and the clock; each cycle it
//! calls, in order: [`BridgeCycle::take_command`] for every new command,
//! [`BridgeCycle::begin`], [`BridgeCycle::may_transmit`], [`BridgeCycle::plan_bus`] and
//! [`BridgeCycle::sent`] per bus,
//! [`BridgeCycle::end_transmit`], [`BridgeCycle::received`] per item until the replies are
//! in, and [`BridgeCycle::fill_state`].
//!
//! ```
//! use eatr_drivers::can::{BridgeCycle, BusPlan};
//! let config = eatr_rt_config::Config::load(None).unwrap();
//! let mut cycle = BridgeCycle::new(&config, 0).unwrap();
//! // No command yet: every bus gets its enter frames and a damping hold for each joint.
//! let fresh = cycle.begin(1_000_000);
//! assert!(!fresh);
//! let mut frames = Vec::new();
//! assert!(cycle.may_transmit(0, 1_000_000));
//! let plan = cycle.plan_bus(0, fresh, &mut frames);
//! assert_eq!(plan.expected_replies, frames.len() - plan.enter_frames);
//! ```

use std::sync::Arc;

use eatr_rt_config::Config;
use eatr_shm_schema::{BusCounters, JointCommand, ProprioState, ZeroValid};

use super::assembler::StateAssembler;
use super::bridge::{CanLayout, Decoded, LayoutError};
use super::frame::CanFrame;
use super::guard::{CommandGuard, GuardLimits};
use super::mit::SpecialFrame;
use super::monitor::{BusMonitor, BusState, BusTransition};
use super::transport::TxError;

/// Counters of the bridge, cumulative.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeCounters {
    pub commands_received: u64,
    pub commands_wrong_dof: u64,
    /// Cycles that sent the damping hold because no fresh command was there.
    pub hold_cycles: u64,
    /// Command fields outside the actuator's encodable range (saturated on the wire).
    pub out_of_range_fields: u64,
    /// Joints damped because their command was not finite.
    pub non_finite_holds: u64,
    /// E-stop alarms taken (`<prefix>/control/estop`): every joint damped from the next cycle.
    pub estop_alarms: u64,
    /// Cycles damped by an e-stop alarm the executor had not yet taken over.
    pub estop_hold_cycles: u64,
}

/// What one bus sends this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BusPlan {
    /// Frames at the front of the batch that enter motor mode.
    pub enter_frames: usize,
    /// Replies to expect (one per command frame).
    pub expected_replies: usize,
}

/// The bridge's state between cycles.
#[derive(Debug)]
pub struct BridgeCycle {
    layout: Arc<CanLayout>,
    monitors: Vec<BusMonitor>,
    /// Per bus: its motors must be (re-)entered into motor mode before the next commands.
    needs_enter: Vec<bool>,
    assembler: StateAssembler,
    guard: CommandGuard,
    command: Box<JointCommand>,
    /// When the newest executor command arrived (0 = never).
    command_rx_ns: u64,
    command_timeout_ns: u64,
    hold_kd: f64,
    /// Joints sent a damping hold this cycle (accumulated over the buses), the last cycle's,
    /// and since when the current hold lasts (0 = none).
    holding: u64,
    held_mask: u64,
    hold_since_ns: u64,
    /// An e-stop alarm came at this time and no executor command in ESTOP was taken since.
    estop_latched_since_ns: Option<u64>,
    counters: BridgeCounters,
}

impl BridgeCycle {
    pub fn new(config: &Config, now_ns: u64) -> Result<Self, LayoutError> {
        let layout = Arc::new(CanLayout::from_config(config)?);
        Ok(Self::with_layout(config, layout, now_ns))
    }

    /// The cycle of `config` on an already built layout (shared with the receive threads).
    pub fn with_layout(config: &Config, layout: Arc<CanLayout>, now_ns: u64) -> Self {
        let monitors = layout
            .buses
            .iter()
            .map(|b| BusMonitor::new(b.bitrate_bps, config.proprio.bus_retry_ms, now_ns))
            .collect();
        Self {
            needs_enter: vec![true; layout.buses.len()],
            assembler: StateAssembler::new(layout.dof, config.proprio.joint_timeout_ms),
            guard: CommandGuard::new(GuardLimits::from_config(config)),
            monitors,
            layout,
            command: JointCommand::zeroed_box(),
            command_rx_ns: 0,
            command_timeout_ns: (config.proprio.command_timeout_ms * 1e6) as u64,
            hold_kd: config.executor.safe_damping_nm_s_per_rad,
            holding: 0,
            held_mask: 0,
            hold_since_ns: 0,
            estop_latched_since_ns: None,
            counters: BridgeCounters::default(),
        }
    }

    /// An e-stop was requested (the alarm of `<prefix>/control/estop`, sent by the requester
    /// along with its request to the executor): every joint gets the damping hold from this
    /// cycle on, without waiting for the executor's next tick, until an executor command in
    /// ESTOP mode taken after the alarm shows the executor has taken over. If none ever
    /// comes (the executor missed the request), the robot stays damped: e-stop again (the
    /// executor then takes over) and resume.
    pub fn estop_alarm(&mut self, now_ns: u64) {
        self.counters.estop_alarms += 1;
        self.estop_latched_since_ns.get_or_insert(now_ns);
    }

    /// Whether an e-stop alarm holds the robot now (the executor has not taken over yet).
    pub fn estop_latched(&self) -> bool {
        self.estop_latched_since_ns.is_some()
    }

    pub fn layout(&self) -> &Arc<CanLayout> {
        &self.layout
    }

    pub fn counters(&self) -> BridgeCounters {
        self.counters
    }

    pub fn guard(&self) -> &CommandGuard {
        &self.guard
    }

    pub fn monitors(&self) -> &[BusMonitor] {
        &self.monitors
    }

    /// An executor command arrived at `now_ns`: it passes the guard (in the order commands
    /// were sent, so two in one cycle are each measured from the one before) and becomes the
    /// target. A command for another number of joints is refused and counted.
    pub fn take_command(&mut self, command: &JointCommand, now_ns: u64) {
        self.counters.commands_received += 1;
        let dof = self.layout.dof;
        if command.n_joints as usize != dof {
            self.counters.commands_wrong_dof += 1;
            return;
        }
        // The first ESTOP command taken after the alarm: the requester fires the alarm before
        // it sends its request, so the executor's answer to it comes after the alarm in this
        // order (its stamp may be earlier: the executor stamps the tick it was scheduled at).
        if self.estop_latched() && command.mode() == Ok(eatr_shm_schema::Mode::Estop) {
            self.estop_latched_since_ns = None;
        }
        *self.command = *command;
        for j in 0..dof {
            let limited = self.guard.limit(
                j,
                f64::from(self.command.q_target_rad[j]),
                f64::from(self.command.kp_nm_per_rad[j]),
                self.assembler.q_rad(j),
            );
            // A joint the guard cannot check gets a non-finite target, which is damped.
            self.command.q_target_rad[j] = limited.map_or(f32::NAN, |q| q as f32);
        }
        self.command_rx_ns = now_ns;
    }

    /// Starts the cycle's transmission at `now_ns`: whether the executor's command is fresh
    /// (otherwise every joint gets the damping hold, counted).
    pub fn begin(&mut self, now_ns: u64) -> bool {
        let mut fresh = self.command_rx_ns != 0
            && now_ns.saturating_sub(self.command_rx_ns) <= self.command_timeout_ns;
        if fresh && self.estop_latched() {
            self.counters.estop_hold_cycles += 1;
            fresh = false;
        }
        if !fresh {
            self.counters.hold_cycles += 1;
        }
        self.holding = 0;
        fresh
    }

    /// Whether bus `bus` transmits this cycle: always while it works, once per retry period
    /// after a failure (the probe that finds out whether it is back).
    pub fn may_transmit(&mut self, bus: usize, now_ns: u64) -> bool {
        self.monitors[bus].should_transmit(now_ns)
    }

    /// The frames bus `bus` sends this cycle (after [`Self::may_transmit`] said it may),
    /// appended to `frames`.
    pub fn plan_bus(&mut self, bus: usize, fresh: bool, frames: &mut Vec<CanFrame>) -> BusPlan {
        let layout = &self.layout.buses[bus];
        let mut enter_frames = 0;
        if std::mem::take(&mut self.needs_enter[bus]) {
            for slot in &layout.joints {
                frames.push(CanLayout::special_frame(slot, SpecialFrame::Enter));
                enter_frames += 1;
            }
        }
        let command = fresh.then_some(&*self.command);
        for slot in &layout.joints {
            let (frame, out_of_range, non_finite) = CanLayout::command_frame(
                slot,
                command,
                self.assembler.q_rad(slot.joint_index),
                self.hold_kd,
            );
            self.counters.out_of_range_fields += u64::from(out_of_range);
            self.counters.non_finite_holds += u64::from(non_finite);
            if command.is_none() || non_finite {
                self.guard.held(slot.joint_index);
                self.holding |= 1u64 << slot.joint_index;
            }
            frames.push(frame);
        }
        BusPlan {
            enter_frames,
            expected_replies: layout.joints.len(),
        }
    }

    /// How sending bus `bus`'s frames went: `sent` frames out, then `error` if one failed.
    pub fn sent(
        &mut self,
        bus: usize,
        sent: usize,
        error: Option<&TxError>,
        now_ns: u64,
    ) -> BusTransition {
        for _ in 0..sent {
            self.monitors[bus].sent(8);
        }
        match error {
            Some(e) => self.monitors[bus].send_failed(e, now_ns),
            None => BusTransition::None,
        }
    }

    /// Whether bus `bus` is down (its transmitter should be reopened on the next probe).
    pub fn bus_down(&self, bus: usize) -> bool {
        self.monitors[bus].state == BusState::Down
    }

    /// Ends the cycle's transmission at `now_ns`: which joints were held, and since when.
    pub fn end_transmit(&mut self, now_ns: u64) {
        if self.holding == 0 {
            self.hold_since_ns = 0;
        } else if self.hold_since_ns == 0 {
            self.hold_since_ns = now_ns.max(1);
        }
        self.held_mask = self.holding;
    }

    /// A decoded item received on `bus` at `t_ns`; `true` when it was a joint reply.
    pub fn received(
        &mut self,
        bus: usize,
        decoded: &Decoded,
        data_bytes: usize,
        t_ns: u64,
    ) -> (BusTransition, bool) {
        let transition = self.monitors[bus].received(decoded, data_bytes, t_ns);
        if transition == BusTransition::Recovered {
            self.needs_enter[bus] = true;
        }
        self.assembler.apply(decoded, t_ns);
        (transition, matches!(decoded, Decoded::Reply { .. }))
    }

    /// The receive side of `bus` lost its interface at `t_ns`.
    pub fn receive_failed(&mut self, bus: usize, t_ns: u64) -> BusTransition {
        self.monitors[bus].receive_failed(t_ns)
    }

    /// Writes the state as of `now_ns` into `state` — values, ages, valid bits, the holds
    /// and every bus's counters — counting a reply timeout for each joint of a transmitting
    /// bus that has not answered since `send_ns`. Returns the valid mask.
    pub fn fill_state(&mut self, now_ns: u64, send_ns: u64, state: &mut ProprioState) -> u64 {
        let valid = self.assembler.fill(now_ns, state);
        state.held_mask = self.held_mask;
        state.hold_since_ns = self.hold_since_ns;
        state.n_buses = self.layout.buses.len() as u32;
        for (b, bus) in self.layout.buses.iter().enumerate() {
            let monitor = &mut self.monitors[b];
            let transmitted = matches!(monitor.state, BusState::Active | BusState::ErrorPassive);
            for slot in &bus.joints {
                if transmitted && self.assembler.reply_t_ns(slot.joint_index) < send_ns {
                    monitor.counters.reply_timeouts += 1;
                }
            }
            state.buses[b] = monitor.counters(now_ns);
        }
        valid
    }

    /// The counters of bus `bus` as last published.
    pub fn bus_counters(&self, bus: usize) -> &BusCounters {
        &self.monitors[bus].counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::frame::BusItem;
    use crate::can::mit::{MitCommand, MitReply};

    const MS: u64 = 1_000_000;

    fn cycle() -> (Config, BridgeCycle) {
        let config = Config::load(None).unwrap();
        let cycle = BridgeCycle::new(&config, 0).unwrap();
        (config, cycle)
    }

    /// Every joint replies at `q_rad` at `t_ns`.
    fn all_reply(cycle: &mut BridgeCycle, q_rad: f64, t_ns: u64) {
        let layout = Arc::clone(cycle.layout());
        for (b, bus) in layout.buses.iter().enumerate() {
            for slot in &bus.joints {
                let data = MitReply {
                    motor_id: slot.motor_id,
                    q_rad,
                    dq_rad_s: 0.0,
                    tau_nm: 0.0,
                }
                .encode(&slot.ranges);
                let item = BusItem::Frame(CanFrame::new(layout.feedback_id, &data).unwrap());
                let decoded = layout.decode(b, &item);
                let (_, reply) = cycle.received(b, &decoded, 6, t_ns);
                assert!(reply);
            }
        }
    }

    fn transmit(cycle: &mut BridgeCycle, now_ns: u64) -> Vec<Vec<CanFrame>> {
        let fresh = cycle.begin(now_ns);
        let buses = cycle.layout().buses.len();
        let out = (0..buses)
            .map(|b| {
                let mut frames = Vec::new();
                if cycle.may_transmit(b, now_ns) {
                    let plan = cycle.plan_bus(b, fresh, &mut frames);
                    cycle.sent(b, frames.len(), None, now_ns);
                    frames.drain(..plan.enter_frames);
                }
                frames
            })
            .collect();
        cycle.end_transmit(now_ns);
        out
    }

    fn command(config: &Config, q_rad: f32, kp: f32) -> Box<JointCommand> {
        let mut c = JointCommand::zeroed_box();
        c.n_joints = config.robot.dof() as u32;
        for j in 0..config.robot.dof() {
            c.q_target_rad[j] = q_rad;
            c.kp_nm_per_rad[j] = kp;
            c.kd_nm_s_per_rad[j] = 1.0;
        }
        c
    }

    /// The stiffness of bus 0's first joint in the batch transmitted at `now_ns`.
    fn kp_at(cycle: &mut BridgeCycle, now_ns: u64) -> f64 {
        let frames = transmit(cycle, now_ns);
        first_kp(cycle, &frames)
    }

    /// The stiffness of bus 0's first joint in a transmitted batch.
    fn first_kp(cycle: &BridgeCycle, frames: &[Vec<CanFrame>]) -> f64 {
        let slot = &cycle.layout().buses[0].joints[0];
        MitCommand::decode(frames[0][0].data(), &slot.ranges)
            .unwrap()
            .kp
    }

    #[test]
    fn holds_until_a_command_comes_and_after_it_goes_stale_and_says_since_when() {
        let (config, mut cycle) = cycle();
        all_reply(&mut cycle, 0.1, MS);
        let frames = transmit(&mut cycle, 5 * MS);
        assert_eq!(first_kp(&cycle, &frames), 0.0, "damping before any command");
        let mut state = ProprioState::zeroed_box();
        cycle.fill_state(6 * MS, 5 * MS, &mut state);
        assert_eq!(state.hold_since_ns, 5 * MS);
        assert_eq!(state.held_mask.count_ones() as usize, config.robot.dof());

        cycle.take_command(&command(&config, 0.1, 20.0), 10 * MS);
        let frames = transmit(&mut cycle, 10 * MS);
        assert!(first_kp(&cycle, &frames) > 0.0, "the executor's command");
        cycle.fill_state(11 * MS, 10 * MS, &mut state);
        assert_eq!((state.held_mask, state.hold_since_ns), (0, 0));

        // Silent past command_timeout_ms (300 ms): the hold again, from when it began.
        let late = 10 * MS + 301 * MS;
        let frames = transmit(&mut cycle, late);
        assert_eq!(first_kp(&cycle, &frames), 0.0);
        transmit(&mut cycle, late + 5 * MS);
        cycle.fill_state(late + 6 * MS, late + 5 * MS, &mut state);
        assert_eq!(
            state.hold_since_ns, late,
            "the hold's start, not this cycle's"
        );
        assert_eq!(cycle.counters().hold_cycles, 3);
    }

    #[test]
    fn an_estop_alarm_damps_at_once_until_the_executor_commands_estop() {
        let (config, mut cycle) = cycle();
        all_reply(&mut cycle, 0.1, MS);
        cycle.take_command(&command(&config, 0.1, 20.0), 10 * MS);
        assert!(kp_at(&mut cycle, 10 * MS) > 0.0);
        // The alarm between two executor ticks: the next bridge cycle damps every joint,
        // although the executor's (stiff, RUNNING) command is still fresh.
        cycle.estop_alarm(12 * MS);
        assert!(cycle.estop_latched());
        assert_eq!(kp_at(&mut cycle, 15 * MS), 0.0);
        let mut state = ProprioState::zeroed_box();
        cycle.fill_state(16 * MS, 15 * MS, &mut state);
        assert_eq!(state.held_mask.count_ones() as usize, config.robot.dof());
        // A stiff command of the tick before the e-stop took effect changes nothing.
        let mut running = command(&config, 0.1, 20.0);
        running.mode = eatr_shm_schema::Mode::Running.into();
        running.header.t_ns = 20 * MS;
        cycle.take_command(&running, 20 * MS);
        assert_eq!(kp_at(&mut cycle, 20 * MS), 0.0);
        // The executor's ESTOP command after the alarm (stamped with the tick it was
        // scheduled at, which may precede the alarm): it is in charge again (and damps).
        let mut estop = command(&config, 0.1, 0.0);
        estop.mode = eatr_shm_schema::Mode::Estop.into();
        estop.header.t_ns = 11 * MS;
        cycle.take_command(&estop, 30 * MS);
        assert!(!cycle.estop_latched());
        // After a resume its stiff commands go through.
        running.header.t_ns = 500 * MS;
        cycle.take_command(&running, 500 * MS);
        assert!(kp_at(&mut cycle, 500 * MS) > 0.0);
        let c = cycle.counters();
        assert_eq!((c.estop_alarms, c.estop_hold_cycles), (1, 2));
    }

    #[test]
    fn motors_are_entered_first_and_again_after_a_recovery_and_replies_are_expected() {
        let (_, mut cycle) = cycle();
        let fresh = cycle.begin(MS);
        let mut frames = Vec::new();
        assert!(cycle.may_transmit(1, MS));
        let plan = cycle.plan_bus(1, fresh, &mut frames);
        let joints = cycle.layout().buses[1].joints.len();
        assert_eq!((plan.enter_frames, plan.expected_replies), (joints, joints));
        assert_eq!(frames.len(), 2 * joints);
        frames.clear();
        let plan = cycle.plan_bus(1, fresh, &mut frames);
        assert_eq!(plan.enter_frames, 0, "entered once");
        // The bus fails, is skipped until its probe, and recovers on a reply.
        let down = TxError::Down("gone".into());
        assert!(matches!(
            cycle.sent(1, 0, Some(&down), 3 * MS),
            BusTransition::Failed(BusState::Down)
        ));
        assert!(cycle.bus_down(1));
        assert!(!cycle.may_transmit(1, 4 * MS), "between probes");
        all_reply(&mut cycle, 0.0, 5 * MS);
        frames.clear();
        assert!(cycle.may_transmit(1, 6 * MS));
        let plan = cycle.plan_bus(1, fresh, &mut frames);
        assert_eq!(plan.enter_frames, joints, "re-entered after the recovery");
    }

    #[test]
    fn a_command_for_another_robot_is_refused_and_a_jump_is_clamped_by_the_guard() {
        let (config, mut cycle) = cycle();
        all_reply(&mut cycle, 0.0, MS);
        let mut wrong = command(&config, 0.0, 20.0);
        wrong.n_joints = 7;
        cycle.take_command(&wrong, 2 * MS);
        assert_eq!(cycle.counters().commands_wrong_dof, 1);
        assert!(!cycle.begin(3 * MS), "no command taken");
        // 1 rad from the measured pose at once: more than one period of any joint's limit.
        cycle.take_command(&command(&config, 1.0, 20.0), 4 * MS);
        assert!(cycle.guard().total_clamps() > 0);
    }

    #[test]
    fn a_joint_that_did_not_answer_since_the_send_counts_a_reply_timeout() {
        let (_, mut cycle) = cycle();
        transmit(&mut cycle, MS);
        let mut state = ProprioState::zeroed_box();
        let valid = cycle.fill_state(2 * MS, MS, &mut state);
        assert_eq!(valid, 0);
        let joints = cycle.layout().buses[0].joints.len() as u64;
        assert_eq!(state.buses[0].reply_timeouts, joints);
        all_reply(&mut cycle, 0.0, 3 * MS);
        let valid = cycle.fill_state(4 * MS, 3 * MS, &mut state);
        assert_eq!(valid.count_ones() as usize, cycle.layout().dof);
        assert_eq!(state.buses[0].reply_timeouts, joints, "no new timeouts");
    }
}
