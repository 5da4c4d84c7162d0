//! A listener on the robot's CAN buses that checks the command invariant where it matters:
//! on the frames the actuators receive.
//!
//! One receive thread per bus (the simulation transport or SocketCAN, as the config says)
//! decodes every MIT command and every reply. Per joint it keeps the last command frame and
//! the last measured position, and checks each stiff command frame (kp > 0):
//! - inside the position limits minus `executor.limit_margin_rad`;
//! - after a stiff frame: at most one executor command period of the velocity limit away
//!   from it (the bridge repeats a target every cycle, so consecutive frames differ only when
//!   the executor's command changed);
//! - after a damping frame (kp = 0) or none: as close to the joint's measured position (its
//!   last reply) as one period allows — the first command after a gap starts from the pose.
//!
//! The tolerances are the wire's: the MIT position is 16 bits over the actuator's range.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use eatr_drivers::can::{
    open_bus, BusItem, CanFrame, CanLayout, CanRx, MitCommand, MitReply, RxFilter, SpecialFrame,
};
use eatr_rt_config::{Config, JointConfig};
use eatr_shm_schema::ipc::{monotonic_ns, IpcOptions};

/// What the tap found, cumulative.
#[derive(Debug, Default, Clone)]
pub struct TapReport {
    pub command_frames: u64,
    pub stiff_frames: u64,
    pub reply_frames: u64,
    /// Stiff frames that followed a stiff frame with another target.
    pub changed_targets: u64,
    /// Stiff frames that followed a damping frame (or none), per joint summed.
    pub first_after_damping: u64,
    /// Largest distance of such a first frame from the measured position, rad.
    pub first_after_damping_max_rad: f64,
    /// Largest step between consecutive stiff targets over its allowance (1.0 = at the limit).
    pub max_step_ratio: f64,
    pub violations: Vec<String>,
}

#[derive(Debug, Clone, Copy, Default)]
struct JointSeen {
    /// Target and stiffness of the last command frame.
    last_command: Option<(f64, f64)>,
    /// Position, velocity and arrival of the last reply.
    last_reply: Option<(f64, f64, u64)>,
}

/// The running tap; [`BusTap::finish`] stops it and returns the report.
pub struct BusTap {
    stop: Arc<AtomicBool>,
    report: Arc<Mutex<TapReport>>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl BusTap {
    /// Listens on every bus of `config` (in the system of `options`). Returns once every
    /// receiver is open.
    pub fn start(config: &Config, options: &IpcOptions) -> Self {
        let layout = Arc::new(CanLayout::from_config(config).expect("the config's CAN layout"));
        let stop = Arc::new(AtomicBool::new(false));
        let report = Arc::new(Mutex::new(TapReport::default()));
        let mut threads = Vec::new();
        let (opened_tx, opened_rx) = std::sync::mpsc::channel();
        for b in 0..layout.buses.len() {
            let bus = open_bus(config, options, b);
            let watcher = BusWatcher {
                bus_index: b,
                seen: vec![JointSeen::default(); layout.dof],
                layout: Arc::clone(&layout),
                joints: config.robot.joints.clone(),
                margin_rad: config.executor.limit_margin_rad,
                command_rate_hz: config.executor.command_rate_hz,
                report: Arc::clone(&report),
            };
            let (stop, opened) = (Arc::clone(&stop), opened_tx.clone());
            threads.push(std::thread::spawn(move || {
                let mut rx = bus.open_rx(RxFilter::All).expect("open the bus tap");
                let _ = opened.send(());
                watcher.run(rx.as_mut(), &stop);
            }));
        }
        drop(opened_tx);
        for _ in 0..threads.len() {
            opened_rx
                .recv_timeout(Duration::from_secs(10))
                .expect("a bus tap receiver opens");
        }
        Self {
            stop,
            report,
            threads,
        }
    }

    /// The report so far.
    pub fn report(&self) -> TapReport {
        self.report.lock().unwrap().clone()
    }

    /// Stops the receivers and returns the report.
    pub fn finish(mut self) -> TapReport {
        self.stop_threads();
        self.report()
    }

    fn stop_threads(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

impl Drop for BusTap {
    fn drop(&mut self) {
        self.stop_threads();
    }
}

/// One bus's receive thread: what each joint was last commanded and measured, and the checks.
struct BusWatcher {
    bus_index: usize,
    layout: Arc<CanLayout>,
    joints: Vec<JointConfig>,
    margin_rad: f64,
    command_rate_hz: f64,
    report: Arc<Mutex<TapReport>>,
    seen: Vec<JointSeen>,
}

impl BusWatcher {
    fn run(mut self, rx: &mut dyn CanRx, stop: &AtomicBool) {
        while !stop.load(Ordering::Relaxed) {
            let Ok(Some(received)) = rx.recv(Duration::from_millis(50)) else {
                continue;
            };
            if let BusItem::Frame(frame) = received.item {
                self.on_frame(&frame, monotonic_ns());
            }
        }
    }

    fn on_frame(&mut self, frame: &CanFrame, now: u64) {
        let layout = Arc::clone(&self.layout);
        let bus_layout = &layout.buses[self.bus_index];
        let data = frame.data();
        if frame.id() == layout.feedback_id {
            let Some(slot) = data.first().and_then(|&m| bus_layout.slot(m)) else {
                return;
            };
            if let Ok(reply) = MitReply::decode(data, &slot.ranges) {
                self.seen[slot.joint_index].last_reply = Some((reply.q_rad, reply.dq_rad_s, now));
                self.report.lock().unwrap().reply_frames += 1;
            }
            return;
        }
        let Some(slot) = u8::try_from(frame.id())
            .ok()
            .and_then(|motor| bus_layout.slot(motor))
        else {
            return;
        };
        if SpecialFrame::decode(data).is_some() {
            return;
        }
        if let Ok(command) = MitCommand::decode(data, &slot.ranges) {
            let quantum_rad = 2.0 * slot.ranges.pos_rad / 65535.0;
            self.check_command(slot.joint_index, &command, quantum_rad, now);
        }
    }

    /// The limits, the step from the last stiff target, and the first target after damping.
    fn check_command(&mut self, j: usize, command: &MitCommand, quantum_rad: f64, now: u64) {
        let joint = &self.joints[j];
        let tolerance_rad = 2.0 * quantum_rad + 1e-5;
        let allowance_rad = joint.limits.vel_rad_s / self.command_rate_hz;
        let mut r = self.report.lock().unwrap();
        r.command_frames += 1;
        let previous = self.seen[j].last_command;
        self.seen[j].last_command = Some((command.q_rad, command.kp));
        if command.kp <= 0.0 {
            return;
        }
        r.stiff_frames += 1;
        let (min, max) = (
            joint.limits.pos_min_rad + self.margin_rad,
            joint.limits.pos_max_rad - self.margin_rad,
        );
        if command.q_rad < min - tolerance_rad || command.q_rad > max + tolerance_rad {
            r.violations.push(format!(
                "{}: target {:.4} outside [{min:.4}, {max:.4}]",
                joint.name, command.q_rad
            ));
        }
        match previous {
            Some((q_previous, kp_previous)) if kp_previous > 0.0 => {
                let step = (command.q_rad - q_previous).abs();
                if step > quantum_rad {
                    r.changed_targets += 1;
                    r.max_step_ratio = r.max_step_ratio.max(step / allowance_rad);
                }
                if step > allowance_rad + tolerance_rad {
                    r.violations.push(format!(
                        "{}: consecutive targets {q_previous:.4} -> {:.4}, a step of \
                         {step:.4} rad where {allowance_rad:.4} is allowed",
                        joint.name, command.q_rad
                    ));
                }
            }
            _ => {
                let Some((q_measured, dq_measured, t_reply)) = self.seen[j].last_reply else {
                    return;
                };
                // The joint may still coast between its reply and this frame.
                let coast_rad = dq_measured.abs() * ((now - t_reply) as f64 * 1e-9 + 0.005);
                let distance = (command.q_rad - q_measured.clamp(min, max)).abs();
                r.first_after_damping += 1;
                r.first_after_damping_max_rad = r.first_after_damping_max_rad.max(distance);
                if distance > allowance_rad + tolerance_rad + coast_rad {
                    r.violations.push(format!(
                        "{}: first stiff target after damping {:.4} is {distance:.4} \
                         rad from the measured {q_measured:.4}; {allowance_rad:.4} \
                         allowed",
                        joint.name, command.q_rad
                    ));
                }
            }
        }
    }
}
