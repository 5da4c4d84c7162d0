//! `eatr-remote-netns`: the remote-inference scenarios over real networking (issue 18,
//! docs/remote.md). tests/remote/run.sh makes the network namespaces and runs this binary;
//! each scenario here starts the two systems in their namespaces (the robot: `eatrd up --sim`
//! with the remote role; the policy host: the remote role and the policy), gives the link the
//! scenario's delay, jitter and loss, measures the robot's executor and link over a window,
//! and checks what follows. The link is shaped one of two ways (`--shaper`):
//!
//! - `relay`: a third namespace between the two hosts, joined to each by a veth pair, where
//!   `eatr-netem` delays and drops the frames (this host's kernel has no `sch_netem`);
//! - `tc`: one veth pair between the hosts and the kernel's `netem` qdisc on each end — in
//!   Debian's kernel under qemu (tests/remote/run.sh --tc-netem boots it), where `--patience`
//!   stretches every timeout as the CAN HIL does and lightens the simulation.
//!
//! The checks:
//!
//! - the executor follows the remote chunks the whole window (RUNNING or DRAINING between two
//!   chunks, never HOLD, SAFE or STARTING), at the policy's rate;
//! - the rows it drops per chunk grow with the delay by the ticks the chunks' extra latency
//!   covers, within one row (a fixed phase between the two hosts' schedules quantises it):
//!   the executor drops the rows whose ticks passed, and only those;
//! - with the link cut, the robot drains and holds and the link is reported lost; with it
//!   back, the same processes run again.
//!
//! One line per scenario on standard output, `PASS` or `FAIL` and what was measured; the
//! measurements as JSON with `--out`. Exits 0 only when every scenario passed.

use clap::Parser;
use eatr_rt_config::{
    REMOTE_FRAME_MARGIN_MS, REMOTE_INFERENCE_MARGIN_MS, REMOTE_SKEW_MARGIN_MS,
    REMOTE_STATE_MARGIN_MS,
};
use eatr_tests::can_scenario::{emulated_camera_rate_hz, emulation_rates, replace_once};
use eatr_tests::certs::TestCa;
use eatr_tests::{bin_path, wait_for, TestSystem};
use serde_json::{json, Value};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(
    about = "Runs the remote-inference scenarios between network namespaces (tests/remote/run.sh)"
)]
struct Args {
    /// The robot's network namespace.
    #[arg(long)]
    robot_ns: String,
    /// The policy host's network namespace.
    #[arg(long)]
    policy_ns: String,
    /// What delays and drops the link's packets.
    #[arg(long, value_enum, default_value_t = ShaperKind::Relay)]
    shaper: ShaperKind,
    /// `relay`: the relay's network namespace (eatr-netem runs there).
    #[arg(long, required_if_eq("shaper", "relay"))]
    relay_ns: Option<String>,
    /// `relay`: the relay's interface towards the robot.
    #[arg(long, required_if_eq("shaper", "relay"))]
    relay_robot_if: Option<String>,
    /// `relay`: the relay's interface towards the policy host.
    #[arg(long, required_if_eq("shaper", "relay"))]
    relay_policy_if: Option<String>,
    /// `tc`: the robot's end of the veth pair (its netem qdisc delays what the robot sends).
    #[arg(long, required_if_eq("shaper", "tc"))]
    robot_if: Option<String>,
    /// `tc`: the policy host's end of the veth pair.
    #[arg(long, required_if_eq("shaper", "tc"))]
    policy_if: Option<String>,
    /// Every timeout and wait times this, and with more than 1 a lighter simulation (camera,
    /// physics, IMU and the remote role's loop slower): for an emulated machine (8 under
    /// qemu's TCG, as the CAN HIL).
    #[arg(long, default_value_t = 1.0, value_parser = patience_in_range)]
    patience: f64,
    /// The robot's address (the policy host dials it).
    #[arg(long)]
    robot_addr: String,
    /// The policy host's address (its certificate names it).
    #[arg(long)]
    policy_addr: String,
    /// Seconds measured per scenario, after the system runs (5..=600).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(5..=600))]
    seconds: u64,
    /// Only these scenarios (repeatable): local, direct, direct-q50, direct-q95, direct-png,
    /// delay-20ms, delay-50ms, delay-100ms.
    #[arg(long)]
    only: Vec<String>,
    /// Seed of the relay's loss and jitter draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Writes every scenario's measurements here, as JSON.
    #[arg(long)]
    out: Option<std::path::PathBuf>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ShaperKind {
    /// eatr-netem in a relay namespace.
    Relay,
    /// The kernel's netem qdisc on both ends of one veth pair.
    Tc,
}

fn patience_in_range(text: &str) -> Result<f64, String> {
    let k: f64 = text.parse().map_err(|e| format!("{e}"))?;
    if (1.0..=50.0).contains(&k) {
        Ok(k)
    } else {
        Err(format!("{k} is outside 1..=50"))
    }
}

/// One scenario: the link (one-way delay, jitter and loss, each direction) and the views.
#[derive(Clone, Copy, Debug)]
struct Scenario {
    name: &'static str,
    /// None: the policy on the robot (no link), the baseline.
    link: Option<Link>,
    /// Cut the link after the window and restore it.
    cut: bool,
    /// `remote.state_hz`: a slow link gets fewer states (docs/remote.md, "Bandwidth").
    state_hz: f64,
    /// `remote.views` and `remote.jpeg_quality`.
    views: Views,
}

#[derive(Clone, Copy, Debug)]
enum Views {
    Jpeg(u8),
    Png,
}

impl Views {
    fn table(self) -> String {
        match self {
            Views::Jpeg(quality) => format!("views = \"jpeg\"\njpeg_quality = {quality}\n"),
            Views::Png => "views = \"png\"\n".to_string(),
        }
    }
}

/// The default views (docs/remote.md): JPEG at quality 85.
const JPEG_85: Views = Views::Jpeg(85);
/// A link without delay or loss: the quality scenarios' (the bytes of a pair do not depend on
/// the link).
const DIRECT: Link = Link {
    delay_ms: 0.0,
    jitter_ms: 0.0,
    loss: 0.0,
};

#[derive(Clone, Copy, Debug)]
struct Link {
    delay_ms: f64,
    jitter_ms: f64,
    loss: f64,
}

/// Linux's minimum TCP retransmission timeout, ms: what a segment lost on the wire waits
/// before it is sent again.
const TCP_MIN_RTO_MS: f64 = 200.0;

impl Link {
    /// What `remote.link_delay_ms` must say for this link (docs/remote.md, "Timeouts"): the
    /// delay and its jitter, and on a lossy link one retransmission of TCP.
    fn worst_one_way_ms(self) -> f64 {
        let retransmit_ms = if self.loss > 0.0 {
            TCP_MIN_RTO_MS + self.delay_ms
        } else {
            0.0
        };
        self.delay_ms + self.jitter_ms + retransmit_ms
    }
}

const SCENARIOS: [Scenario; 8] = [
    Scenario {
        name: "local",
        link: None,
        cut: false,
        state_hz: 200.0,
        views: JPEG_85,
    },
    Scenario {
        name: "direct",
        link: Some(DIRECT),
        cut: false,
        state_hz: 200.0,
        views: JPEG_85,
    },
    Scenario {
        name: "direct-q50",
        link: Some(DIRECT),
        cut: false,
        state_hz: 200.0,
        views: Views::Jpeg(50),
    },
    Scenario {
        name: "direct-q95",
        link: Some(DIRECT),
        cut: false,
        state_hz: 200.0,
        views: Views::Jpeg(95),
    },
    Scenario {
        name: "direct-png",
        link: Some(DIRECT),
        cut: false,
        state_hz: 200.0,
        views: Views::Png,
    },
    Scenario {
        name: "delay-20ms",
        link: Some(Link {
            delay_ms: 20.0,
            jitter_ms: 5.0,
            loss: 0.01,
        }),
        cut: true,
        state_hz: 200.0,
        views: JPEG_85,
    },
    Scenario {
        name: "delay-50ms",
        link: Some(Link {
            delay_ms: 50.0,
            jitter_ms: 10.0,
            loss: 0.01,
        }),
        cut: true,
        state_hz: 200.0,
        views: JPEG_85,
    },
    Scenario {
        name: "delay-100ms",
        link: Some(Link {
            delay_ms: 100.0,
            jitter_ms: 20.0,
            loss: 0.01,
        }),
        cut: false,
        state_hz: 50.0,
        // A slow link gets the smaller pairs too (docs/remote.md, "Bandwidth").
        views: Views::Jpeg(50),
    },
];

/// The executor's tick and the policy's period, ms (the default config's 10 Hz both).
const TICK_MS: f64 = 100.0;
/// The remote role's loop and its states at most, Hz, with `--patience` above 1: under
/// emulation a cycle costs ~20x.
const PATIENT_REMOTE_RATE_HZ: f64 = 50.0;

fn role<'a>(status: &'a Value, name: &str) -> &'a Value {
    &status["roles"][name]
}

fn counter(status: &Value, role_name: &str, name: &str) -> u64 {
    role(status, role_name)["counters"][name]
        .as_u64()
        .unwrap_or(0)
}

fn mode(status: &Value) -> String {
    role(status, "executor")["mode"]
        .as_str()
        .unwrap_or("none")
        .to_string()
}

/// How one scenario configures both sides.
struct Setup {
    /// The worst one-way delay of the link, ms (0 without one).
    worst_ms: f64,
    /// `remote.state_hz`.
    state_hz: f64,
    patience: f64,
}

impl Setup {
    fn new(scenario: &Scenario, patience: f64) -> Self {
        let slow = patience > 1.0;
        Self {
            worst_ms: scenario.link.map_or(0.0, Link::worst_one_way_ms),
            state_hz: if slow {
                scenario.state_hz.min(PATIENT_REMOTE_RATE_HZ)
            } else {
                scenario.state_hz
            },
            patience,
        }
    }

    /// The robot's chunk deadline: the policy's period, the delay both ways and the inference
    /// margin (docs/remote.md, "Timeouts"), never below the default 350, times the patience.
    fn chunk_deadline_ms(&self) -> f64 {
        (TICK_MS + 2.0 * self.worst_ms + REMOTE_INFERENCE_MARGIN_MS).max(350.0) * self.patience
    }

    /// The config text of one side: prefixes are the system's own; `[remote]` and the
    /// timeouts docs/remote.md ("Timeouts") asks of the link, each times the patience.
    fn edit(&self, text: String, remote_table: &str) -> String {
        let (k, worst_ms) = (self.patience, self.worst_ms);
        let frame_period_ms = 1000.0 / emulated_camera_rate_hz(k).min(1000.0 / TICK_MS);
        // Both sides get every edit: the local scenario's robot runs the policy too, and a key
        // of a role a side does not run changes nothing there.
        let edits = [
            ("chunk_deadline_ms = 350.0", self.chunk_deadline_ms()),
            ("proprio_timeout_ms = 50.0", 50.0 * k),
            ("joint_timeout_ms = 50.0", 50.0 * k),
            ("command_timeout_ms = 300.0", 300.0 * k),
            (
                "state_timeout_ms = 50.0",
                (1000.0 / self.state_hz + worst_ms + REMOTE_STATE_MARGIN_MS).max(50.0) * k,
            ),
            (
                "camera_timeout_ms = 200.0",
                (worst_ms + REMOTE_FRAME_MARGIN_MS).max(200.0) * k,
            ),
            // The newest frame can be a frame period older than the newest state, plus the
            // delay and the margin.
            (
                "max_skew_ms = 100.0",
                (frame_period_ms + worst_ms + REMOTE_SKEW_MARGIN_MS).max(100.0) * k,
            ),
        ];
        let mut text = text;
        for (from, value) in edits {
            let key = from.split(" = ").next().expect("key = value");
            text = replace_once(&text, from, &format!("{key} = {value:.1}"));
        }
        // As the CAN HIL in the VM: the bus at 100 Hz, the camera, physics and IMU slower.
        text = emulation_rates(&text, k, if k > 1.0 { 100.0 } else { 200.0 });
        if k > 1.0 {
            for (from, to) in [
                (
                    "silent_timeout_s = 10.0",
                    format!("silent_timeout_s = {:.1}", 10.0 * k),
                ),
                (
                    "ready_timeout_s = 20.0",
                    format!("ready_timeout_s = {:.1}", 20.0 * k),
                ),
            ] {
                text = replace_once(&text, from, &to);
            }
        }
        if remote_table.is_empty() {
            return text;
        }
        let mut remote = format!(
            "link_delay_ms = {worst_ms:.1}\nstate_hz = {:.1}\npeer_timeout_ms = {:.1}\n",
            self.state_hz,
            500.0 * k
        );
        if k > 1.0 {
            remote += &format!("rate_hz = {PATIENT_REMOTE_RATE_HZ:.1}\n");
        }
        // Its own keys first: the table ends with `[remote.tls]`.
        format!("{text}\n[remote]\n{remote}{remote_table}")
    }
}

/// What delays and drops the link's packets for one scenario; its counts come back as JSON
/// (`a_to_b` robot to policy host, `b_to_a` back, each `delivered` and `lost`) when stopped.
enum Shaper<'a> {
    /// `eatr-netem` in the relay namespace.
    Relay { args: &'a Args, child: Child },
    /// The kernel's netem qdisc on each end of the veth pair.
    Tc { args: &'a Args, link: Link },
}

impl<'a> Shaper<'a> {
    fn start(args: &'a Args, link: Link, log: &std::path::Path) -> Result<Self, String> {
        match args.shaper {
            ShaperKind::Relay => {
                let log =
                    std::fs::File::create(log).map_err(|e| format!("{}: {e}", log.display()))?;
                let child = Command::new("ip")
                    .args(["netns", "exec", relay_arg(&args.relay_ns)])
                    .arg(bin_path("eatr-netem"))
                    .args(["--a", relay_arg(&args.relay_robot_if)])
                    .args(["--b", relay_arg(&args.relay_policy_if)])
                    .args(["--delay-ms", &link.delay_ms.to_string()])
                    .args(["--jitter-ms", &link.jitter_ms.to_string()])
                    .args(["--loss", &link.loss.to_string()])
                    .args(["--seed", &args.seed.to_string()])
                    .args(["--duration-s", "900"])
                    .stdout(Stdio::piped())
                    .stderr(log)
                    .spawn()
                    .map_err(|e| format!("start eatr-netem: {e}"))?;
                Ok(Self::Relay { args, child })
            }
            ShaperKind::Tc => {
                netem(args, link, "replace", link.loss)?;
                Ok(Self::Tc { args, link })
            }
        }
    }

    /// Cuts the link (`up` false) or restores it: the relay's interface towards the robot goes
    /// down; netem drops every packet, both ways (a silent link: nothing tells TCP).
    fn set_link(&self, up: bool) -> Result<(), String> {
        match self {
            Self::Relay { args, .. } => {
                let state = if up { "up" } else { "down" };
                let dev = relay_arg(&args.relay_robot_if);
                run(Command::new("ip").args([
                    "-n",
                    relay_arg(&args.relay_ns),
                    "link",
                    "set",
                    "dev",
                    dev,
                    state,
                ]))
            }
            Self::Tc { args, link } => {
                netem(args, *link, "change", if up { link.loss } else { 1.0 })
            }
        }
    }

    /// Stops shaping and returns the counts.
    fn stop(self) -> Value {
        match self {
            Self::Relay { child, .. } => {
                // SAFETY: signalling our own child (`ip netns exec` became eatr-netem).
                unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
                match child.wait_with_output() {
                    Ok(out) => serde_json::from_slice(&out.stdout).unwrap_or(Value::Null),
                    Err(_) => Value::Null,
                }
            }
            Self::Tc { args, .. } => {
                let mut counts = json!({});
                for ((ns, dev), direction) in tc_ends(args).into_iter().zip(["a_to_b", "b_to_a"]) {
                    counts[direction] = netem_counts(ns, dev);
                    // The next scenario starts on a clean link.
                    let _ = run(
                        Command::new("tc").args(["-n", ns, "qdisc", "del", "dev", dev, "root"])
                    );
                }
                counts
            }
        }
    }
}

/// `tc qdisc VERB` of both ends' netem with the link's delay and jitter and `loss`.
fn netem(args: &Args, link: Link, verb: &str, loss: f64) -> Result<(), String> {
    for (ns, dev) in tc_ends(args) {
        run(Command::new("tc")
            .args(["-n", ns, "qdisc", verb, "dev", dev, "root", "netem"])
            .args(["delay", &format!("{}ms", link.delay_ms)])
            .arg(format!("{}ms", link.jitter_ms))
            .args(["loss", &format!("{}%", 100.0 * loss)]))?;
    }
    Ok(())
}

/// The robot's end first: its qdisc delays what the robot sends.
fn tc_ends(args: &Args) -> [(&str, &str); 2] {
    fn dev(d: &Option<String>) -> &str {
        d.as_deref().expect("--shaper tc requires the interfaces")
    }
    [
        (args.robot_ns.as_str(), dev(&args.robot_if)),
        (args.policy_ns.as_str(), dev(&args.policy_if)),
    ]
}

fn relay_arg(value: &Option<String>) -> &str {
    value
        .as_deref()
        .expect("--shaper relay requires the relay's namespace and interfaces")
}

/// The packets a netem qdisc sent and dropped (`tc -s -j qdisc show`).
fn netem_counts(ns: &str, dev: &str) -> Value {
    let out = Command::new("tc")
        .args(["-n", ns, "-s", "-j", "qdisc", "show", "dev", dev])
        .output();
    let qdiscs: Value = out
        .ok()
        .and_then(|o| serde_json::from_slice(&o.stdout).ok())
        .unwrap_or(Value::Null);
    qdiscs
        .as_array()
        .into_iter()
        .flatten()
        .find(|q| q["kind"] == "netem")
        .map(|q| json!({ "delivered": q["packets"], "lost": q["drops"] }))
        .unwrap_or(Value::Null)
}

fn run(command: &mut Command) -> Result<(), String> {
    let what = format!("{command:?}");
    let status = command.status().map_err(|e| format!("{what}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{what} failed ({status})"))
    }
}

/// What one scenario measured; `failures` says what did not hold.
struct Outcome {
    measured: Value,
    failures: Vec<String>,
    /// A role aborted inside Zenoh's TLS link: the upstream data race of docs/remote.md
    /// ("Known problems"), not this stack's behaviour; the scenario runs once more.
    upstream_tls_abort: bool,
}

/// The signature of eclipse-zenoh/zenoh#2557 in the robot's or the policy host's log: a role
/// killed by a signal with a backtrace through zenoh-link-tls.
fn upstream_tls_abort(robot: &TestSystem, host: Option<&TestSystem>) -> bool {
    std::iter::once(robot).chain(host).any(|system| {
        let log = std::fs::read_to_string(system.dir.join("eatrd.log")).unwrap_or_default();
        log.contains("role died")
            && log.contains("killed by signal")
            && log.contains("zenoh_link_tls")
    })
}

struct Window {
    samples: u64,
    following: u64,
    running: u64,
    other_modes: Vec<String>,
    start: Value,
    end: Value,
    host_end: Option<Value>,
}

fn measure(robot: &TestSystem, host: Option<&TestSystem>, seconds: u64) -> Window {
    let start = robot.status().1;
    let until = Instant::now() + Duration::from_secs(seconds);
    let (mut samples, mut following, mut running) = (0, 0, 0);
    let mut other_modes = Vec::new();
    while Instant::now() < until {
        let status = robot.status().1;
        let m = mode(&status);
        samples += 1;
        match m.as_str() {
            "running" => {
                running += 1;
                following += 1;
            }
            "draining" => following += 1,
            _ => {
                if !other_modes.contains(&m) {
                    other_modes.push(m)
                }
            }
        }
        // Pacing of the samples, not synchronisation: the window is a duration.
        std::thread::sleep(Duration::from_millis(250));
    }
    Window {
        samples,
        following,
        running,
        other_modes,
        start,
        end: robot.status().1,
        host_end: host.map(|h| h.status().1),
    }
}

fn delta(w: &Window, role_name: &str, name: &str) -> u64 {
    counter(&w.end, role_name, name).saturating_sub(counter(&w.start, role_name, name))
}

fn run_scenario(
    args: &Args,
    index: usize,
    scenario: &Scenario,
    certs: &std::path::Path,
    ca: &TestCa,
    baseline: Option<&Value>,
) -> Outcome {
    let mut failures = Vec::new();
    // A port of its own per scenario: the last one's may still be in TIME_WAIT.
    let port = 27_000 + (std::process::id() % 1000) as u16 * 16 + index as u16;
    let endpoint = format!("tls/{}:{port}", args.robot_addr);
    let setup = Setup::new(scenario, args.patience);
    let k = args.patience;
    let robot_table = match scenario.link {
        Some(_) => format!(
            "side = \"robot\"\nlisten = [\"{endpoint}\"]\n{}{}",
            scenario.views.table(),
            ca.issue(certs, "robot", &args.robot_addr)
        ),
        None => String::new(),
    };
    let shaper = match scenario.link {
        Some(link) => match Shaper::start(
            args,
            link,
            &certs.join(format!("netem-{}.log", scenario.name)),
        ) {
            Ok(r) => Some(r),
            Err(e) => {
                return Outcome {
                    measured: Value::Null,
                    failures: vec![e],
                    upstream_tls_abort: false,
                }
            }
        },
        None => None,
    };
    // The policy host's table after the robot's: [remote.tls] closes each (TOML tables).
    let host_table = match scenario.link {
        Some(_) => format!(
            "side = \"policy\"\nconnect = [\"{endpoint}\"]\n{}{}",
            scenario.views.table(),
            ca.issue(certs, "policy-host", &args.policy_addr)
        ),
        None => String::new(),
    };
    let mut robot = TestSystem::new(&format!("netns-robot-{}", scenario.name), |t| {
        setup.edit(t, &robot_table)
    });
    robot.in_netns(&args.robot_ns);
    robot.spawn_eatrd_logged(&["up", "--sim"]);
    let mut host = scenario.link.map(|_| {
        let mut host = TestSystem::new(&format!("netns-policy-{}", scenario.name), |t| {
            setup.edit(t, &host_table)
        });
        host.in_netns(&args.policy_ns);
        host.spawn_eatrd_logged(&["up"]);
        host
    });
    let remote = scenario.link.is_some();
    // Under emulation TLS and the first chunks take longer, not 8x longer.
    let ready = wait_for(Duration::from_secs_f64(90.0 + 15.0 * (k - 1.0)), || {
        let (_, s) = robot.status();
        (mode(&s) == "running"
            && counter(&s, "executor", "chunks_accepted") >= 20
            && (!remote || counter(&s, "remote", "peer_up") == 1))
            .then_some(())
    });
    if ready.is_none() {
        let (_, s) = robot.status();
        failures.push(format!(
            "the robot never ran on {} chunks (executor {}, {} chunks accepted, policy refusals {}):\nrobot: {}\npolicy host: {}",
            if remote { "remote" } else { "local" },
            mode(&s),
            counter(&s, "executor", "chunks_accepted"),
            role(&s, "policy")["counters"],
            robot.log_tail(20),
            host.as_ref().map(|h| h.log_tail(20)).unwrap_or_default()
        ));
        if let Some(shaper) = shaper {
            shaper.stop();
        }
        return Outcome {
            measured: Value::Null,
            upstream_tls_abort: upstream_tls_abort(&robot, host.as_ref()),
            failures,
        };
    }
    let w = measure(&robot, host.as_ref(), args.seconds);
    let chunks = delta(&w, "executor", "chunks_accepted");
    let rows_skipped = delta(&w, "executor", "rows_skipped");
    let rows_per_chunk = rows_skipped as f64 / chunks.max(1) as f64;
    let chunks_per_s = chunks as f64 / args.seconds as f64;
    // A chunk's latency from the policy's observation to the robot's shared memory.
    let latency_ms = |q: &str| -> f64 {
        if remote {
            counter(&w.end, "remote", &format!("obs_to_chunk_us_{q}")) as f64 / 1000.0
        } else {
            role(&w.end, "policy")[format!("latency_ms_{q}")]
                .as_f64()
                .unwrap_or(0.0)
        }
    };
    let (latency_p50, latency_p99) = (latency_ms("p50"), latency_ms("p99"));
    let mut measured = json!({
        "scenario": scenario.name,
        "shaper": scenario.link.map(|_| format!("{:?}", args.shaper).to_lowercase()),
        "patience": k,
        "delay_ms": scenario.link.map(|l| l.delay_ms),
        "jitter_ms": scenario.link.map(|l| l.jitter_ms),
        "loss": scenario.link.map(|l| l.loss),
        "seconds": args.seconds,
        "chunks_per_s": chunks_per_s,
        "rows_dropped_per_chunk": rows_per_chunk,
        "running_fraction": w.running as f64 / w.samples.max(1) as f64,
        "obs_to_chunk_ms_p50": latency_p50,
        "obs_to_chunk_ms_p99": latency_p99,
        "deadline_misses": role(&w.end, "executor")["deadline_misses"].as_u64().unwrap_or(0)
            .saturating_sub(role(&w.start, "executor")["deadline_misses"].as_u64().unwrap_or(0)),
    });
    // A restarted role would also reset its counters under the deltas above.
    if role_pids(&w.start) != role_pids(&w.end) {
        failures.push(format!(
            "roles restarted during the window: {:?} -> {:?}",
            role_pids(&w.start),
            role_pids(&w.end)
        ));
    }
    if w.following < w.samples {
        failures.push(format!(
            "the executor left RUNNING/DRAINING for {:?} in {} of {} samples",
            w.other_modes,
            w.samples - w.following,
            w.samples
        ));
    }
    // Fewer than one a chunk deadline and the executor drains away: the link must carry that.
    let deadline_ms = setup.chunk_deadline_ms();
    if chunks_per_s < 1000.0 / deadline_ms {
        failures.push(format!(
            "{chunks_per_s:.2} chunks/s accepted, fewer than one a chunk deadline ({deadline_ms} ms)"
        ));
    }
    if remote {
        let robot_end = &w.end;
        measured["rtt_ms_p50"] = role(robot_end, "remote")["latency_ms_p50"].clone();
        measured["clock_offset_us"] =
            role(robot_end, "remote")["counters"]["clock_offset_us"].clone();
        measured["robot_out_bytes_per_s"] = json!(counter(robot_end, "remote", "bytes_sent_per_s"));
        measured["messages_lost"] = json!(delta(&w, "remote", "messages_lost"));
        let pairs = delta(&w, "remote", "stereo_sent");
        measured["stereo_pairs_per_s"] = json!(pairs as f64 / args.seconds as f64);
        measured["stereo_kb_per_pair"] =
            json!(delta(&w, "remote", "stereo_bytes_sent") as f64 / pairs.max(1) as f64 / 1000.0);
        measured["views"] = json!(match scenario.views {
            Views::Jpeg(quality) => format!("jpeg q{quality}"),
            Views::Png => "png".to_string(),
        });
        if let Some(h) = &w.host_end {
            let by_reason: serde_json::Map<String, Value> = role(h, "policy")["counters"]
                .as_object()
                .into_iter()
                .flatten()
                .filter(|(k, v)| k.starts_with("refused_") && v.as_u64() != Some(0))
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect();
            let refused: u64 = by_reason.values().filter_map(Value::as_u64).sum();
            measured["policy_refusals"] = json!(refused);
            measured["policy_refusals_by_reason"] = Value::Object(by_reason);
            measured["policy_latency_ms_p50"] = role(h, "policy")["latency_ms_p50"].clone();
        }
        // The rows dropped follow the latency: the extra latency over the local policy's,
        // in ticks, within a row.
        if let Some(base) = baseline {
            let base_rows = base["rows_dropped_per_chunk"].as_f64().unwrap_or(0.0);
            let base_latency = base["obs_to_chunk_ms_p50"].as_f64().unwrap_or(0.0);
            let expected = (latency_p50 - base_latency) / TICK_MS;
            let extra_rows = rows_per_chunk - base_rows;
            measured["extra_rows_expected"] = json!(expected);
            if (extra_rows - expected).abs() > 1.0 {
                failures.push(format!(
                    "{extra_rows:.2} more rows dropped per chunk than locally; the {:.1} ms more latency covers {expected:.2} ticks",
                    latency_p50 - base_latency
                ));
            }
        }
    }
    if scenario.cut {
        let pids = role_pids(&w.end);
        let accepted_before = counter(&w.end, "executor", "chunks_accepted");
        let cut_at = Instant::now();
        let shaper = shaper.as_ref().expect("a cut scenario has a link");
        match shaper.set_link(false) {
            Err(e) => failures.push(e),
            Ok(()) => {
                let held = wait_for(Duration::from_secs_f64(20.0 * k), || {
                    let (_, s) = robot.status();
                    (mode(&s) == "hold" && counter(&s, "remote", "peer_up") == 0).then_some(())
                });
                let hold_s = cut_at.elapsed().as_secs_f64();
                if held.is_none() {
                    failures.push(format!(
                        "no HOLD {:.0} s after the link was cut:\n{}",
                        20.0 * k,
                        robot.log_tail(20)
                    ));
                }
                let back_at = Instant::now();
                if let Err(e) = shaper.set_link(true) {
                    failures.push(e);
                }
                let resumed = wait_for(Duration::from_secs_f64(60.0 * k), || {
                    let (_, s) = robot.status();
                    (mode(&s) == "running"
                        && counter(&s, "remote", "reconnects") >= 1
                        && counter(&s, "executor", "chunks_accepted") > accepted_before)
                        .then_some(s)
                });
                match resumed {
                    None => failures.push(format!(
                        "not RUNNING again {:.0} s after the link came back:\n{}",
                        60.0 * k,
                        robot.log_tail(20)
                    )),
                    Some(s) => {
                        let now = role_pids(&s);
                        if now != pids {
                            failures.push(format!("roles restarted: {pids:?} -> {now:?}"));
                        }
                    }
                }
                measured["cut_to_hold_s"] = json!(hold_s);
                measured["restore_to_running_s"] = json!(back_at.elapsed().as_secs_f64());
            }
        }
    }
    robot.stop_all();
    if let Some(h) = host.as_mut() {
        h.stop_all();
    }
    let upstream_tls_abort = upstream_tls_abort(&robot, host.as_ref());
    measured["upstream_tls_abort"] = json!(upstream_tls_abort);
    if let Some(shaper) = shaper {
        let counts = shaper.stop();
        if let Some(link) = scenario.link {
            let (lost, oversize) = (both_ways(&counts, "lost"), both_ways(&counts, "oversize"));
            if counts.is_null() {
                failures.push("the link's shaper gave no counts".into());
            } else if link.loss > 0.0 && lost == 0 {
                failures.push("the shaper lost no packet: the loss never happened".into());
            }
            if oversize > 0 {
                failures.push(format!(
                    "{oversize} frames larger than the relay's buffer (segmentation offloads on?)"
                ));
            }
        }
        measured["shaper_counts"] = counts;
    }
    Outcome {
        measured,
        failures,
        upstream_tls_abort,
    }
}

/// One of the shaper's counts, both directions together.
fn both_ways(counts: &Value, name: &str) -> u64 {
    ["a_to_b", "b_to_a"]
        .iter()
        .map(|d| counts[d][name].as_u64().unwrap_or(0))
        .sum()
}

/// The pids of the robot's roles a cut link must not restart.
fn role_pids(status: &Value) -> Vec<Value> {
    ["executor", "remote", "capture", "proprio"]
        .iter()
        .map(|r| role(status, r)["pid"].clone())
        .collect()
}

fn summary(m: &Value) -> String {
    let f = |k: &str| m[k].as_f64().unwrap_or(f64::NAN);
    let mut line = format!(
        "{:.1} chunks/s, running {:.0}%, rows dropped/chunk {:.2}, obs->chunk p50 {:.1} ms p99 {:.1} ms",
        f("chunks_per_s"),
        100.0 * f("running_fraction"),
        f("rows_dropped_per_chunk"),
        f("obs_to_chunk_ms_p50"),
        f("obs_to_chunk_ms_p99"),
    );
    if !m["rtt_ms_p50"].is_null() {
        line += &format!(
            ", rtt p50 {:.1} ms, out {:.0} KB/s",
            f("rtt_ms_p50"),
            f("robot_out_bytes_per_s") / 1000.0
        );
    }
    if !m["stereo_kb_per_pair"].is_null() {
        line += &format!(
            ", {} {:.1} KB/pair at {:.1} pairs/s",
            m["views"].as_str().unwrap_or("?"),
            f("stereo_kb_per_pair"),
            f("stereo_pairs_per_s")
        );
    }
    if m["shaper_counts"].is_object() {
        let lost = both_ways(&m["shaper_counts"], "lost");
        line += &format!(
            ", shaper lost {lost} of {} packets",
            lost + both_ways(&m["shaper_counts"], "delivered")
        );
    }
    if !m["cut_to_hold_s"].is_null() {
        line += &format!(
            "; cut: HOLD after {:.1} s, RUNNING {:.1} s after restore",
            f("cut_to_hold_s"),
            f("restore_to_running_s")
        );
    }
    line
}

fn main() {
    let args = Args::parse();
    for name in &args.only {
        if !SCENARIOS.iter().any(|s| s.name == name) {
            eprintln!(
                "eatr-remote-netns: no scenario {name}; there are {}",
                SCENARIOS.map(|s| s.name).join(", ")
            );
            std::process::exit(2);
        }
    }
    let certs = std::env::temp_dir().join(format!("eatr-remote-netns-{}", std::process::id()));
    std::fs::create_dir_all(&certs).expect("certificate folder");
    let ca = TestCa::new(&certs, "eatr-netns-ca");
    let mut results = Vec::new();
    let mut baseline: Option<Value> = None;
    let mut failed = 0;
    let mut upstream_aborts = 0;
    for (index, scenario) in SCENARIOS
        .iter()
        .enumerate()
        .filter(|(_, s)| args.only.is_empty() || args.only.iter().any(|o| o == s.name))
    {
        let mut outcome = run_scenario(&args, index, scenario, &certs, &ca, baseline.as_ref());
        if !outcome.failures.is_empty() && outcome.upstream_tls_abort {
            // Reported, and counted in the JSON; the stack's own behaviour is what is tested.
            println!(
                "remote-netns: {}: a role aborted inside Zenoh's TLS link (eclipse-zenoh/zenoh#2557, docs/remote.md \"Known problems\"); running the scenario once more. Its failures were:",
                scenario.name
            );
            for f in &outcome.failures {
                println!("    {}", f.lines().next().unwrap_or_default());
            }
            upstream_aborts += 1;
            // Another port: the first run's may still be in TIME_WAIT.
            let retry_index = index + SCENARIOS.len();
            outcome = run_scenario(&args, retry_index, scenario, &certs, &ca, baseline.as_ref());
        }
        let verdict = if outcome.failures.is_empty() {
            "PASS"
        } else {
            failed += 1;
            "FAIL"
        };
        println!(
            "remote-netns: {}: {verdict}: {}",
            scenario.name,
            summary(&outcome.measured)
        );
        for f in &outcome.failures {
            println!("    {f}");
        }
        if scenario.link.is_none() && outcome.failures.is_empty() {
            baseline = Some(outcome.measured.clone());
        }
        let mut m = outcome.measured;
        if m.is_object() {
            m["failures"] = json!(outcome.failures);
        }
        results.push(m);
    }
    let _ = std::fs::remove_dir_all(&certs);
    if let Some(out) = &args.out {
        let text = serde_json::to_string_pretty(
            &json!({ "scenarios": results, "upstream_tls_aborts": upstream_aborts }),
        )
        .expect("JSON of the results");
        if let Err(e) = std::fs::write(out, text) {
            eprintln!("eatr-remote-netns: {}: {e}", out.display());
            failed += 1;
        }
    }
    std::process::exit(if failed == 0 { 0 } else { 1 });
}
