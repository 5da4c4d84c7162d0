//! `eatr-remote-netns`: the remote-inference scenarios over real networking (issue 18,
//! docs/remote.md). tests/remote/run.sh makes three network namespaces — the robot, a relay
//! and the policy host, the relay joined to each by a veth pair on link-local addresses — and
//! runs this binary; each scenario here starts the two systems in their namespaces (the robot:
//! `eatrd up --sim` with the remote role; the policy host: the remote role and the policy),
//! puts `eatr-netem` in the relay with the scenario's delay, jitter and loss, measures the
//! robot's executor and link over a window, and checks:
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
    /// The relay's network namespace (eatr-netem runs there).
    #[arg(long)]
    relay_ns: String,
    /// The relay's interface towards the robot.
    #[arg(long)]
    relay_robot_if: String,
    /// The relay's interface towards the policy host.
    #[arg(long)]
    relay_policy_if: String,
    /// The robot's address (the policy host dials it).
    #[arg(long)]
    robot_addr: String,
    /// The policy host's address (its certificate names it).
    #[arg(long)]
    policy_addr: String,
    /// Seconds measured per scenario, after the system runs (5..=600).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(5..=600))]
    seconds: u64,
    /// Only these scenarios (repeatable): local, direct, delay-20ms, delay-50ms, delay-100ms.
    #[arg(long)]
    only: Vec<String>,
    /// Seed of the relay's loss and jitter draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Writes every scenario's measurements here, as JSON.
    #[arg(long)]
    out: Option<std::path::PathBuf>,
}

/// One link: the relay's one-way delay, jitter and loss, each direction.
#[derive(Clone, Copy, Debug)]
struct Scenario {
    name: &'static str,
    /// None: the policy on the robot (no link), the baseline.
    link: Option<Link>,
    /// Cut the link after the window and restore it.
    cut: bool,
    /// `remote.state_hz`: a slow link gets fewer states (docs/remote.md, "Bandwidth").
    state_hz: f64,
}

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

const SCENARIOS: [Scenario; 5] = [
    Scenario {
        name: "local",
        link: None,
        cut: false,
        state_hz: 200.0,
    },
    Scenario {
        name: "direct",
        link: Some(Link {
            delay_ms: 0.0,
            jitter_ms: 0.0,
            loss: 0.0,
        }),
        cut: false,
        state_hz: 200.0,
    },
    Scenario {
        name: "delay-20ms",
        link: Some(Link {
            delay_ms: 20.0,
            jitter_ms: 5.0,
            loss: 0.01,
        }),
        cut: false,
        state_hz: 200.0,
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
    },
];

/// The executor's tick and the policy's period, ms (the default config's 10 Hz both).
const TICK_MS: f64 = 100.0;
/// The camera's period, ms (the default config's 30 Hz).
const CAMERA_PERIOD_MS: f64 = 1000.0 / 30.0;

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

/// The config text of one side: prefixes are the system's own; `[remote]` and the timeouts
/// docs/remote.md ("Timeouts") asks of a link whose worst one-way delay is `worst_ms`.
fn edit_config(
    text: String,
    remote_table: &str,
    worst_ms: f64,
    state_hz: f64,
    policy_host: bool,
) -> String {
    let text = if policy_host {
        text.replacen(
            "state_timeout_ms = 50.0",
            &format!(
                "state_timeout_ms = {:.1}",
                (1000.0 / state_hz + worst_ms + REMOTE_STATE_MARGIN_MS).max(50.0)
            ),
            1,
        )
        .replacen(
            "camera_timeout_ms = 200.0",
            &format!(
                "camera_timeout_ms = {:.1}",
                (worst_ms + REMOTE_FRAME_MARGIN_MS).max(200.0)
            ),
            1,
        )
        .replacen(
            "max_skew_ms = 100.0",
            // The longer of the camera's and the policy's periods, the delay, the margin.
            &format!(
                "max_skew_ms = {:.1}",
                CAMERA_PERIOD_MS.max(TICK_MS) + worst_ms + REMOTE_SKEW_MARGIN_MS
            ),
            1,
        )
    } else {
        text.replacen(
            "chunk_deadline_ms = 350.0",
            &format!("chunk_deadline_ms = {:.1}", chunk_deadline_ms(worst_ms)),
            1,
        )
    };
    if remote_table.is_empty() {
        return text;
    }
    // `link_delay_ms` first: the table ends with `[remote.tls]`.
    format!(
        "{text}\n[remote]\nlink_delay_ms = {worst_ms:.1}\nstate_hz = {state_hz:.1}\n{remote_table}"
    )
}

/// The robot's chunk deadline for a link: the policy's period, the delay both ways and the
/// inference margin (docs/remote.md, "Timeouts"), never below the default 350.
fn chunk_deadline_ms(worst_ms: f64) -> f64 {
    (TICK_MS + 2.0 * worst_ms + REMOTE_INFERENCE_MARGIN_MS).max(350.0)
}

/// `eatr-netem` in the relay namespace; its counts come back as JSON when it is stopped.
struct Relay {
    child: Child,
}

impl Relay {
    fn start(args: &Args, link: Link, log: &std::path::Path) -> Result<Self, String> {
        let log = std::fs::File::create(log).map_err(|e| format!("{}: {e}", log.display()))?;
        let child = Command::new("ip")
            .args(["netns", "exec", &args.relay_ns])
            .arg(bin_path("eatr-netem"))
            .args(["--a", &args.relay_robot_if, "--b", &args.relay_policy_if])
            .args(["--delay-ms", &link.delay_ms.to_string()])
            .args(["--jitter-ms", &link.jitter_ms.to_string()])
            .args(["--loss", &link.loss.to_string()])
            .args(["--seed", &args.seed.to_string()])
            .args(["--duration-s", "900"])
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .map_err(|e| format!("start eatr-netem: {e}"))?;
        Ok(Self { child })
    }

    /// Stops the relay and returns its counts.
    fn stop(self) -> Value {
        // SAFETY: signalling our own child (`ip netns exec` became eatr-netem).
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        match self.child.wait_with_output() {
            Ok(out) => serde_json::from_slice(&out.stdout).unwrap_or(Value::Null),
            Err(_) => Value::Null,
        }
    }
}

fn set_link(args: &Args, up: bool) -> Result<(), String> {
    let state = if up { "up" } else { "down" };
    let status = Command::new("ip")
        .args(["-n", &args.relay_ns, "link", "set", "dev"])
        .arg(&args.relay_robot_if)
        .arg(state)
        .status()
        .map_err(|e| format!("ip link set {state}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip link set {} {state} failed",
            args.relay_robot_if
        ))
    }
}

/// What one scenario measured; `failures` says what did not hold.
struct Outcome {
    measured: Value,
    failures: Vec<String>,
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
    let port = 27_000 + (std::process::id() % 1000) as u16 * 8 + index as u16;
    let endpoint = format!("tls/{}:{port}", args.robot_addr);
    let worst_ms = scenario.link.map_or(0.0, Link::worst_one_way_ms);
    let robot_table = match scenario.link {
        Some(_) => format!(
            "side = \"robot\"\nlisten = [\"{endpoint}\"]\n{}",
            ca.issue(certs, "robot", &args.robot_addr)
        ),
        None => String::new(),
    };
    let relay = match scenario.link {
        Some(link) => match Relay::start(
            args,
            link,
            &certs.join(format!("netem-{}.log", scenario.name)),
        ) {
            Ok(r) => Some(r),
            Err(e) => {
                return Outcome {
                    measured: Value::Null,
                    failures: vec![e],
                }
            }
        },
        None => None,
    };
    // The policy host's table after the robot's: [remote.tls] closes each (TOML tables).
    let host_table = match scenario.link {
        Some(_) => format!(
            "side = \"policy\"\nconnect = [\"{endpoint}\"]\n{}",
            ca.issue(certs, "policy-host", &args.policy_addr)
        ),
        None => String::new(),
    };
    let mut robot = TestSystem::new(&format!("netns-robot-{}", scenario.name), |t| {
        edit_config(t, &robot_table, worst_ms, scenario.state_hz, false)
    });
    robot.in_netns(&args.robot_ns);
    robot.spawn_eatrd_logged(&["up", "--sim"]);
    let mut host = scenario.link.map(|_| {
        let mut host = TestSystem::new(&format!("netns-policy-{}", scenario.name), |t| {
            edit_config(t, &host_table, worst_ms, scenario.state_hz, true)
        });
        host.in_netns(&args.policy_ns);
        host.spawn_eatrd_logged(&["up"]);
        host
    });
    let remote = scenario.link.is_some();
    let ready = wait_for(Duration::from_secs(90), || {
        let (_, s) = robot.status();
        (mode(&s) == "running"
            && counter(&s, "executor", "chunks_accepted") >= 20
            && (!remote || counter(&s, "remote", "peer_up") == 1))
            .then_some(())
    });
    if ready.is_none() {
        failures.push(format!(
            "the robot never ran on {} chunks:\nrobot: {}\npolicy host: {}",
            if remote { "remote" } else { "local" },
            robot.log_tail(20),
            host.as_ref().map(|h| h.log_tail(20)).unwrap_or_default()
        ));
        if let Some(r) = relay {
            r.stop();
        }
        return Outcome {
            measured: Value::Null,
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
    if w.following < w.samples {
        failures.push(format!(
            "the executor left RUNNING/DRAINING for {:?} in {} of {} samples",
            w.other_modes,
            w.samples - w.following,
            w.samples
        ));
    }
    // Fewer than one a chunk deadline and the executor drains away: the link must carry that.
    let deadline_ms = chunk_deadline_ms(worst_ms);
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
        match set_link(args, false) {
            Err(e) => failures.push(e),
            Ok(()) => {
                let held = wait_for(Duration::from_secs(20), || {
                    let (_, s) = robot.status();
                    (mode(&s) == "hold" && counter(&s, "remote", "peer_up") == 0).then_some(())
                });
                let hold_s = cut_at.elapsed().as_secs_f64();
                if held.is_none() {
                    failures.push(format!(
                        "no HOLD 20 s after the link was cut:\n{}",
                        robot.log_tail(20)
                    ));
                }
                let back_at = Instant::now();
                if let Err(e) = set_link(args, true) {
                    failures.push(e);
                }
                let resumed = wait_for(Duration::from_secs(60), || {
                    let (_, s) = robot.status();
                    (mode(&s) == "running"
                        && counter(&s, "remote", "reconnects") >= 1
                        && counter(&s, "executor", "chunks_accepted") > accepted_before)
                        .then_some(s)
                });
                match resumed {
                    None => failures.push(format!(
                        "not RUNNING again 60 s after the link came back:\n{}",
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
    if let Some(relay) = relay {
        let counts = relay.stop();
        if let Some(link) = scenario.link {
            let (lost, oversize) = (
                relay_total(&counts, "lost"),
                relay_total(&counts, "oversize"),
            );
            if counts.is_null() {
                failures.push("eatr-netem printed no counts".into());
            } else if link.loss > 0.0 && lost == 0 {
                failures.push("the relay lost no frame: the loss never happened".into());
            }
            if oversize > 0 {
                failures.push(format!(
                    "{oversize} frames larger than the relay's buffer (segmentation offloads on?)"
                ));
            }
        }
        measured["relay"] = counts;
    }
    Outcome { measured, failures }
}

/// One of eatr-netem's counts, both directions together.
fn relay_total(counts: &Value, name: &str) -> u64 {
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
    if m["relay"].is_object() {
        let lost = relay_total(&m["relay"], "lost");
        line += &format!(
            ", relay lost {lost} of {} frames",
            lost + relay_total(&m["relay"], "delivered")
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
    for (index, scenario) in SCENARIOS
        .iter()
        .enumerate()
        .filter(|(_, s)| args.only.is_empty() || args.only.iter().any(|o| o == s.name))
    {
        let outcome = run_scenario(&args, index, scenario, &certs, &ca, baseline.as_ref());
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
        let text = serde_json::to_string_pretty(&json!({ "scenarios": results }))
            .expect("JSON of the results");
        if let Err(e) = std::fs::write(out, text) {
            eprintln!("eatr-remote-netns: {}: {e}", out.display());
            failed += 1;
        }
    }
    std::process::exit(if failed == 0 { 0 } else { 1 });
}
