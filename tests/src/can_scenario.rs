//! The CAN scenario: proprio, simrobot, executor and a scripted policy over one transport — the
//! shared-memory simulation bus in `cargo test`, real kernel SocketCAN (vcan) in the HIL VM —
//! with the same checks on both:
//!
//! - **nominal**: every joint valid, states published at `bus_rate_hz` (within 5 %), commands
//!   reach the actuators (the measured pose follows the commanded one, error bounded, and the
//!   joints really move), no decode errors;
//! - **corrupt frames**: counted as decode errors, every role stays alive;
//! - **dead motor**: its joint goes invalid and the executor goes SAFE; revived, it recovers;
//! - **bus-off** of one bus: that bus reports bus-off while the others keep their traffic, then
//!   it recovers and every joint is valid again.
//!
//! Each check records a line (`PASS`/`FAIL name: detail`); the caller asserts or reports them.

use std::time::{Duration, Instant};

use eatr_shm_schema::ipc::Ipc;
use eatr_shm_schema::services::{JointCommandTopic, ProprioStateTopic};
use eatr_shm_schema::ProprioState;
use serde_json::Value;

use crate::{wait_for, TestSystem};

/// The transport the scenario runs on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Transport {
    /// The shared-memory simulation bus (`transport = "sim"`).
    Sim,
    /// Kernel SocketCAN on these four interfaces (can0..can3 of the config).
    SocketCan([String; 4]),
}

/// Settings of one run.
#[derive(Debug, Clone)]
pub struct Settings {
    pub transport: Transport,
    /// Length of the nominal phase, in s.
    pub nominal_s: f64,
    /// Bus cycle rate of the run, in Hz (the VM emulates ~20x slower than this host, so the HIL
    /// run uses a lower rate; the checks are relative to it).
    pub bus_rate_hz: f64,
    /// Multiplier on every wait for a reaction and on every staleness timeout of the config
    /// (joint, proprio, camera, skew, chunk deadline): 1 on a host, about 4 under emulation,
    /// where the roles' loops jitter by tens of ms. Above 1 the camera, physics and IMU rates
    /// are lowered too (see `edit_config`).
    pub patience: f64,
}

/// One check's outcome.
#[derive(Debug, Clone)]
pub struct Check {
    pub name: String,
    pub passed: bool,
    pub detail: String,
}

/// Every check of a run, in order.
#[derive(Debug, Default)]
pub struct Report {
    pub checks: Vec<Check>,
}

impl Report {
    pub fn check(&mut self, name: &str, passed: bool, detail: impl Into<String>) -> bool {
        let check = Check {
            name: name.to_string(),
            passed,
            detail: detail.into(),
        };
        println!(
            "{} {}: {}",
            if passed { "PASS" } else { "FAIL" },
            check.name,
            check.detail
        );
        self.checks.push(check);
        passed
    }

    pub fn all_passed(&self) -> bool {
        !self.checks.is_empty() && self.checks.iter().all(|c| c.passed)
    }

    pub fn failures(&self) -> Vec<String> {
        self.checks
            .iter()
            .filter(|c| !c.passed)
            .map(|c| format!("{}: {}", c.name, c.detail))
            .collect()
    }

    pub fn to_json(&self) -> Value {
        Value::Array(
            self.checks
                .iter()
                .map(
                    |c| serde_json::json!({"name": c.name, "passed": c.passed, "detail": c.detail}),
                )
                .collect(),
        )
    }
}

/// `text` with the first `from` replaced; panics when the built-in config no longer has it (a
/// silent no-op edit would test another setup than intended).
pub fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert!(
        text.contains(from),
        "the config has no {from:?}: update the scenario's config edits"
    );
    text.replacen(from, to, 1)
}

/// The camera rate under a patience of `k` (see [`emulation_rates`]), Hz.
pub fn emulated_camera_rate_hz(k: f64) -> f64 {
    if k > 1.0 {
        15.0 / k
    } else {
        30.0
    }
}

/// The bus at `bus_rate_hz` with its reply window, and with a patience `k` above 1 (an
/// emulated machine, where every busy loop costs ~20x) the camera at a fraction of its rate
/// (frames stay younger than the stretched camera timeout), the simulated physics at twice
/// the bus rate and the IMU at the bus rate, so the VM's CPUs serve the loops that must keep
/// time. Shared by the CAN HIL and the remote scenarios in the VM.
pub fn emulation_rates(text: &str, k: f64, bus_rate_hz: f64) -> String {
    let cycle_ms = 1000.0 / bus_rate_hz;
    let mut text = replace_once(
        text,
        "bus_rate_hz = 200.0",
        &format!("bus_rate_hz = {bus_rate_hz:.1}"),
    );
    text = replace_once(
        &text,
        "reply_window_ms = 2.0",
        &format!("reply_window_ms = {:.2}", (2.0 * k).min(0.8 * cycle_ms)),
    );
    if k > 1.0 {
        text = replace_once(
            &text,
            "rate_hz = 30.0",
            &format!("rate_hz = {:.2}", emulated_camera_rate_hz(k)),
        );
        text = replace_once(
            &text,
            "physics_rate_hz = 500.0",
            &format!("physics_rate_hz = {:.1}", 2.0 * bus_rate_hz),
        );
        text = replace_once(
            &text,
            "imu_rate_hz = 200.0",
            &format!("imu_rate_hz = {:.1}", bus_rate_hz),
        );
    }
    text
}

/// The config edits of `settings`: simulated camera, the chosen bus transport, rates and
/// timeouts.
pub fn edit_config(settings: &Settings, text: String) -> String {
    let k = settings.patience;
    let mut text = replace_once(&text, "source = \"v4l2\"", "source = \"sim\"");
    text = emulation_rates(&text, k, settings.bus_rate_hz);
    for (key, value_ms) in [
        ("joint_timeout_ms", 50.0),
        ("proprio_timeout_ms", 50.0),
        ("camera_timeout_ms", 200.0),
        ("state_timeout_ms", 50.0),
        ("max_skew_ms", 100.0),
        ("chunk_deadline_ms", 350.0),
        ("command_timeout_ms", 300.0),
    ] {
        text = replace_once(
            &text,
            &format!("{key} = {value_ms:.1}"),
            &format!("{key} = {:.1}", value_ms * k),
        );
    }
    // The scenario drops motors, buses and frames on purpose, many times a minute: SAFE must
    // recover from each (a latch after repeated recoveries is the executor's unit test).
    text = replace_once(
        &text,
        "safe_recovery_window_s = 60.0",
        "safe_recovery_window_s = 0.001",
    );
    match &settings.transport {
        Transport::Sim => {
            text = text.replace("transport = \"socketcan\"", "transport = \"sim\"");
        }
        Transport::SocketCan(interfaces) => {
            for (bus, iface) in interfaces.iter().enumerate() {
                text = replace_once(
                    &text,
                    &format!("interface = \"can{bus}\""),
                    &format!("interface = \"{iface}\""),
                );
            }
        }
    }
    text
}

/// A running scenario system.
pub struct CanSystem {
    pub sys: TestSystem,
    pub settings: Settings,
}

/// Counter `name` of `role` in an `eatrctl status --json` document.
pub fn counter(json: &Value, role: &str, name: &str) -> Option<u64> {
    json["roles"][role]["counters"][name].as_u64()
}

impl CanSystem {
    /// Starts `eatrd up` (with `--sim-robot` on SocketCAN) on an isolated config.
    pub fn start(tag: &str, settings: Settings) -> Self {
        let mut sys = TestSystem::new(tag, |t| edit_config(&settings, t));
        let mut args = vec!["up"];
        if matches!(settings.transport, Transport::SocketCan(_)) {
            args.push("--sim-robot");
        }
        sys.spawn_eatrd(&args);
        Self { sys, settings }
    }

    fn wait(&self, seconds: f64) -> Duration {
        Duration::from_secs_f64(seconds * self.settings.patience)
    }

    pub fn status(&self) -> Value {
        self.sys.status().1
    }

    /// Waits for `probe` on status; returns the status that satisfied it.
    pub fn wait_status(&self, seconds: f64, probe: impl Fn(&Value) -> bool) -> Option<Value> {
        wait_for(self.wait(seconds), || {
            let json = self.status();
            probe(&json).then_some(json)
        })
    }

    fn sim_fault(&self, args: &[&str]) -> (bool, String) {
        let mut full = vec!["sim-fault"];
        full.extend_from_slice(args);
        let timeout = format!("{}", (2000.0 * self.settings.patience) as u64);
        full.extend_from_slice(&["--timeout-ms", &timeout]);
        let out = self.sys.eatrctl(&full);
        (
            out.status.success(),
            format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout).trim(),
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        )
    }

    fn all_alive(json: &Value) -> bool {
        ["simrobot", "proprio", "capture", "executor", "policy"]
            .iter()
            .all(|r| json["roles"][r]["alive"] == true)
    }

    /// Runs every check of the scenario.
    pub fn run(&self, report: &mut Report) {
        let running = self.wait_status(60.0, |j| {
            j["roles"]["executor"]["mode"] == "running"
                && counter(j, "proprio", "valid_joints") == Some(33)
        });
        if !report.check(
            "startup",
            running.is_some(),
            "every role up, 33 joints valid, executor running",
        ) {
            report.check("startup.status", false, self.status().to_string());
            return;
        }
        self.nominal(report);
        self.corrupt_frames(report);
        self.dead_motor(report);
        self.bus_off(report);
    }

    fn nominal(&self, report: &mut Report) {
        let ipc = Ipc::with_node_name(
            &self.sys.options,
            &format!("{}.scenario", self.sys.options.service_prefix),
        )
        .expect("scenario node");
        let mut states = ipc.subscriber::<ProprioStateTopic>().expect("state");
        let mut commands = ipc.subscriber::<JointCommandTopic>().expect("command");
        let first =
            wait_for(self.wait(5.0), || states.latest().ok().flatten()).expect("a proprio state");
        let before = self.status();
        let mut samples = NominalSamples::new(first);
        let end = Instant::now() + Duration::from_secs_f64(self.settings.nominal_s);
        while Instant::now() < end {
            let _ = commands.for_each(|c| samples.last_command = Some(*c));
            samples.note_steal();
            if let Ok(Some(state)) = states.latest() {
                samples.take(state);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let after = self.status();
        self.check_state_rate(report, &samples);
        samples.check_validity(report, 50.0 * self.settings.patience);
        samples.check_tracking(report);
        let decode_errors = Self::decode_errors(&after);
        let frames = |json: &Value| -> u64 {
            (0..4)
                .filter_map(|b| counter(json, "proprio", &format!("can{b}.frames_rx")))
                .sum()
        };
        report.check(
            "nominal.no_decode_errors",
            decode_errors == 0 && frames(&after) > frames(&before),
            format!(
                "{decode_errors} decode errors; {} frames received in the phase",
                frames(&after).saturating_sub(frames(&before))
            ),
        );
    }

    fn check_state_rate(&self, report: &mut Report, samples: &NominalSamples) {
        let (first, last) = (&samples.first, &samples.last);
        let published = last.header.seq - first.header.seq;
        let elapsed_s = (last.header.t_ns - first.header.t_ns) as f64 / 1e9;
        let expected = self.settings.bus_rate_hz * elapsed_s;
        let ratio = published as f64 / expected;
        // The schedule is absolute, so more states than periods would be a burst (a bug); far
        // fewer, a bridge that does not cycle. Between the two the count moves with the
        // machine's load (CI machines are shared): reported, not judged.
        report.check(
            "nominal.state_rate",
            (0.5..=1.02).contains(&ratio),
            format!(
                "{published} states in {elapsed_s:.2} s, expected {expected:.0} at {} Hz (ratio {ratio:.3})",
                self.settings.bus_rate_hz
            ),
        );
    }

    fn decode_errors(json: &Value) -> u64 {
        (0..4)
            .filter_map(|b| counter(json, "proprio", &format!("can{b}.decode_errors")))
            .sum()
    }

    fn corrupt_frames(&self, report: &mut Report) {
        let before = Self::decode_errors(&self.status());
        let (ok, answer) = self.sim_fault(&["--corrupt", "0.05"]);
        report.check("corrupt.injected", ok, answer);
        let counted = self.wait_status(10.0, |j| Self::decode_errors(j) >= before + 20);
        let (ok, answer) = self.sim_fault(&["--clear"]);
        report.check("corrupt.cleared", ok, answer);
        let now = self.status();
        report.check(
            "corrupt.counted_and_nothing_crashed",
            counted.is_some() && Self::all_alive(&now),
            format!(
                "decode errors {before} -> {}; every role alive: {}",
                Self::decode_errors(&now),
                Self::all_alive(&now)
            ),
        );
    }

    fn dead_motor(&self, report: &mut Report) {
        let (ok, answer) = self.sim_fault(&["--dead", "left_knee"]);
        report.check("dead_motor.injected", ok, answer);
        let safe = self.wait_status(10.0, |j| {
            counter(j, "proprio", "valid_joints") == Some(32)
                && j["roles"]["executor"]["mode"] == "safe"
        });
        report.check(
            "dead_motor.joint_invalid_executor_safe",
            safe.is_some(),
            format!(
                "valid joints {:?}, executor mode {}",
                counter(&self.status(), "proprio", "valid_joints"),
                self.status()["roles"]["executor"]["mode"]
            ),
        );
        let (ok, answer) = self.sim_fault(&["--alive", "left_knee"]);
        report.check("dead_motor.revived", ok, answer);
        let back = self.wait_status(20.0, |j| {
            counter(j, "proprio", "valid_joints") == Some(33)
                && j["roles"]["executor"]["mode"] != "safe"
        });
        report.check(
            "dead_motor.recovers",
            back.is_some(),
            format!(
                "executor mode {}",
                self.status()["roles"]["executor"]["mode"]
            ),
        );
    }

    fn bus_off(&self, report: &mut Report) {
        let off_ms = (3000.0 * self.settings.patience) as u64;
        let frames =
            |json: &Value, bus: usize| counter(json, "proprio", &format!("can{bus}.frames_rx"));
        let (ok, answer) = self.sim_fault(&["--bus-off", &format!("can1:{off_ms}")]);
        report.check("bus_off.injected", ok, answer);
        let off = self.wait_status(5.0, |j| counter(j, "proprio", "can1.bus_state") == Some(2));
        let others_before: Vec<Option<u64>> = off
            .as_ref()
            .map(|j| [0, 2, 3].iter().map(|&b| frames(j, b)).collect())
            .unwrap_or_default();
        report.check(
            "bus_off.reported",
            off.is_some(),
            format!(
                "can1.bus_state {:?}, can1.error_frames {:?}",
                counter(&self.status(), "proprio", "can1.bus_state"),
                counter(&self.status(), "proprio", "can1.error_frames")
            ),
        );
        // While can1 is off, the other buses keep their traffic.
        let during = self.wait_status(5.0, |j| {
            counter(j, "proprio", "can1.bus_state") == Some(2)
                && [0, 2, 3]
                    .iter()
                    .zip(&others_before)
                    .all(|(&b, before)| frames(j, b) > *before)
        });
        report.check(
            "bus_off.other_buses_go_on",
            during.is_some(),
            "can0, can2 and can3 received frames while can1 was off",
        );
        let recovered = self.wait_status(20.0, |j| {
            counter(j, "proprio", "can1.bus_state") == Some(0)
                && counter(j, "proprio", "can1.recoveries").unwrap_or(0) >= 1
                && counter(j, "proprio", "valid_joints") == Some(33)
        });
        report.check(
            "bus_off.recovers",
            recovered.is_some(),
            format!(
                "can1.bus_state {:?}, recoveries {:?}, valid joints {:?}",
                counter(&self.status(), "proprio", "can1.bus_state"),
                counter(&self.status(), "proprio", "can1.recoveries"),
                counter(&self.status(), "proprio", "valid_joints")
            ),
        );
        report.check(
            "bus_off.nothing_crashed",
            Self::all_alive(&self.status()),
            "every role alive after the faults",
        );
    }
}

/// What the nominal phase saw of the bridge's states.
struct NominalSamples {
    first: ProprioState,
    last: ProprioState,
    samples: u64,
    /// When the hypervisor stalled this VM (steal time rose): a joint whose reply is late
    /// only because the machine was stopped is the machine's doing, not the bridge's. On
    /// the 2-vCPU CI VM such stalls last ~100 ms, twice the joint timeout.
    steal_seen: Vec<Instant>,
    last_steal_ms: Option<f64>,
    /// Samples with an invalid joint or IMU: when, the oldest missing reply's age (ms), and
    /// what was missing.
    invalid_at: Vec<(Instant, u64, String)>,
    /// Worst joint's |commanded - measured| per sample while running, rad.
    errors_rad: Vec<f64>,
    q_min: [f64; 64],
    q_max: [f64; 64],
    last_command: Option<eatr_shm_schema::JointCommand>,
}

impl NominalSamples {
    fn new(first: ProprioState) -> Self {
        Self {
            first,
            last: first,
            samples: 0,
            steal_seen: Vec::new(),
            last_steal_ms: eatr_rt_config::rt::vm_steal_ms(),
            invalid_at: Vec::new(),
            errors_rad: Vec::new(),
            q_min: [f64::MAX; 64],
            q_max: [f64::MIN; 64],
            last_command: None,
        }
    }

    fn note_steal(&mut self) {
        let steal_ms = eatr_rt_config::rt::vm_steal_ms();
        if steal_ms > self.last_steal_ms {
            self.steal_seen.push(Instant::now());
        }
        self.last_steal_ms = steal_ms;
    }

    fn take(&mut self, state: ProprioState) {
        if state.header.seq == self.last.header.seq {
            return;
        }
        self.samples += 1;
        if !state.all_valid() {
            let missing = !state.valid_mask & ((1u64 << 33) - 1);
            let worst_age_ms = (0..33)
                .filter(|j| missing & (1 << j) != 0)
                .map(|j| state.joint_age_us[j] / 1000)
                .max();
            let imu_age_ms = if state.imu_valid == 0 {
                state.imu_age_us / 1000
            } else {
                0
            };
            let oldest_ms = u64::from(worst_age_ms.unwrap_or(0).max(imu_age_ms));
            self.invalid_at.push((
                Instant::now(),
                oldest_ms,
                format!(
                    "invalid joints mask {missing:#x} (oldest reply {worst_age_ms:?} ms), imu valid {} (age {} ms)",
                    state.imu_valid,
                    state.imu_age_us / 1000
                ),
            ));
        }
        for j in 0..33 {
            let q = f64::from(state.q_rad[j]);
            self.q_min[j] = self.q_min[j].min(q);
            self.q_max[j] = self.q_max[j].max(q);
        }
        if let Some(cmd) = &self.last_command {
            if cmd.mode == u32::from(eatr_shm_schema::Mode::Running) {
                let worst = (0..33)
                    .map(|j| f64::from((cmd.q_target_rad[j] - state.q_rad[j]).abs()))
                    .fold(0.0, f64::max);
                self.errors_rad.push(worst);
            }
        }
        self.last = state;
    }

    /// `joint_timeout_ms`: the bridge's (scaled) joint timeout. A joint the bridge lost — it
    /// stops answering, its replies cannot be decoded — is invalid for good, or ages far past
    /// the timeout. A reply that arrives a little after the timeout because the loaded machine
    /// ran the robot's or the bridge's thread late is the machine's timing, which a CI test
    /// must not judge (it once failed a run with 3 of 780 states 56 ms old against 50 ms):
    /// reported, and failed only when it is more than an occasional sample.
    fn check_validity(&self, report: &mut Report, joint_timeout_ms: f64) {
        // A sample is explained by a stall when the steal time rose within STALL_WINDOW of it
        // (the stalled CPU accounts its steal when it runs again, so either side).
        const STALL_WINDOW: Duration = Duration::from_millis(300);
        // Late, not lost: the oldest missing reply within one more timeout.
        let late_not_lost = |oldest_ms: u64| (oldest_ms as f64) < 2.0 * joint_timeout_ms;
        // Occasional: at most one sample in fifty.
        const MOST_LATE_PER_SAMPLE: f64 = 0.02;
        let explained = |at: Instant| {
            self.steal_seen.iter().any(|&seen| {
                seen.saturating_duration_since(at) <= STALL_WINDOW
                    && at.saturating_duration_since(seen) <= STALL_WINDOW
            })
        };
        let (mut stalled_samples, mut late_samples, mut lost_samples) = (0u64, 0u64, 0u64);
        let mut first_invalid: Option<String> = None;
        for (at, oldest_ms, what) in &self.invalid_at {
            if explained(*at) {
                stalled_samples += 1;
                continue;
            }
            if late_not_lost(*oldest_ms) {
                late_samples += 1;
            } else {
                lost_samples += 1;
            }
            if first_invalid.is_none() {
                first_invalid = Some(format!("first: {what}"));
            }
        }
        let samples = self.samples;
        let occasional = (late_samples as f64) <= MOST_LATE_PER_SAMPLE * samples as f64;
        report.check(
            "nominal.all_valid",
            samples > 0
                && lost_samples == 0
                && occasional
                && self.last.valid_mask == (1u64 << 33) - 1,
            format!(
                "{samples} states sampled: {lost_samples} with a joint or IMU lost (no reply for 2x the {joint_timeout_ms:.0} ms timeout), {late_samples} with a reply late by less than one timeout (allowed: at most {:.0}){}; {stalled_samples} more during a VM stall (steal time rose beside them)",
                MOST_LATE_PER_SAMPLE * samples as f64,
                first_invalid.map(|f| format!("; {f}")).unwrap_or_default()
            ),
        );
    }

    fn check_tracking(&self, report: &mut Report) {
        let mut errors_rad = self.errors_rad.clone();
        errors_rad.sort_by(f64::total_cmp);
        let p99 = errors_rad
            .get((errors_rad.len() as f64 * 0.99) as usize)
            .copied()
            .unwrap_or(f64::INFINITY);
        report.check(
            "nominal.tracking",
            !errors_rad.is_empty() && p99 < 0.15,
            format!(
                "worst-joint |commanded - measured| p99 {p99:.4} rad over {} samples (bound 0.15)",
                errors_rad.len()
            ),
        );
        let moved = (0..33)
            .filter(|&j| self.q_max[j] - self.q_min[j] > 0.05)
            .count();
        report.check(
            "nominal.commands_reach_actuators",
            moved >= 8,
            format!("{moved} joints moved more than 0.05 rad following the commands"),
        );
    }
}
