//! `eatr-hil can | camera`: the hardware-in-the-loop runs over real kernel drivers, inside the
//! VM of `tests/hil/vm.sh` (or on a host that has them).
//!
//! `camera` (V4L2 through the `vivid` virtual capture driver, two devices): the capture role
//! side by side on /dev/video0 and paired on /dev/video0 + /dev/video1 for
//! `EATR_HIL_CAMERA_S` (10) seconds each — frames of the configured size, increasing
//! timestamps, pairs within the sync tolerance — then a device removal (the driver unbound in
//! sysfs, as a cable pull) gives an error state in health, and the device's return a
//! recovery, without restarting the role. Then the same pull in the running system: the other
//! roles go on, the policy refuses stale frames, the executor drains, and RUNNING returns with
//! the camera. Writes `camera-report.json`.
//!
//! `can`: the CAN run over real kernel SocketCAN (vcan0..vcan3 up):
//!
//! 1. the CAN scenario of `eatr_tests::can_scenario` on vcan0..vcan3 (nominal run, corrupt
//!    frames, a dead motor, a simulated bus-off);
//! 2. an interface outage: `ip link set vcan2 down` → that bus reports down, the others go on;
//!    `up` → it recovers;
//! 3. can-utils: `candump -L` records our traffic, `cansend` injects an IMU frame and a corrupt
//!    reply; the bridge counts the corrupt one, and `eatrctl can-decode` decodes the log.
//!
//! Prints `PASS`/`FAIL` per check, writes `can-report.json` (and the candump log and its
//! decoding) to `$EATR_HIL_OUT` (default: the current directory), exits 0 only if every check
//! passed.
//!
//! Options (environment): `EATR_HIL_NOMINAL_S` (default 30), `EATR_HIL_BUS_RATE_HZ` (default
//! 100: under emulation a 200 Hz bridge misses about 3 % of its cycles), `EATR_HIL_PATIENCE`
//! (multiplier on waits and staleness timeouts, default 8: emulation stalls ~100 ms at times).

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use eatr_tests::can_scenario::{self, CanSystem, Report, Settings, Transport};
use eatr_tests::{bin_path, wait_for};
use serde_json::Value;

const INTERFACES: [&str; 4] = ["vcan0", "vcan1", "vcan2", "vcan3"];

fn env_f64(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn run(cmd: &str, args: &[&str]) -> (bool, String) {
    match Command::new(cmd).args(args).output() {
        Ok(out) => (
            out.status.success(),
            format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout).trim(),
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        ),
        Err(e) => (false, format!("cannot run {cmd}: {e}")),
    }
}

fn counter(json: &Value, name: &str) -> Option<u64> {
    can_scenario::counter(json, "proprio", name)
}

fn interface_outage(system: &CanSystem, report: &mut Report) {
    let (ok, out) = run("ip", &["link", "set", "vcan2", "down"]);
    report.check(
        "outage.link_down",
        ok,
        format!("ip link set vcan2 down {out}"),
    );
    let down = system.wait_status(20.0, |j| counter(j, "can2.bus_state") == Some(3));
    let before: Vec<Option<u64>> = down
        .as_ref()
        .map(|j| {
            [0, 1, 3]
                .iter()
                .map(|b| counter(j, &format!("can{b}.frames_rx")))
                .collect()
        })
        .unwrap_or_default();
    report.check(
        "outage.reported",
        down.is_some(),
        format!(
            "can2.bus_state {:?}",
            counter(&system.status(), "can2.bus_state")
        ),
    );
    let others = system.wait_status(20.0, |j| {
        [0, 1, 3]
            .iter()
            .zip(&before)
            .all(|(b, was)| counter(j, &format!("can{b}.frames_rx")) > *was)
    });
    report.check(
        "outage.other_buses_go_on",
        others.is_some(),
        "can0, can1 and can3 received frames while vcan2 was down",
    );
    let (ok, out) = run("ip", &["link", "set", "vcan2", "up"]);
    report.check("outage.link_up", ok, format!("ip link set vcan2 up {out}"));
    let back = system.wait_status(30.0, |j| {
        counter(j, "can2.bus_state") == Some(0) && counter(j, "valid_joints") == Some(33)
    });
    report.check(
        "outage.recovers",
        back.is_some(),
        format!(
            "can2.bus_state {:?}, recoveries {:?}, valid joints {:?}",
            counter(&system.status(), "can2.bus_state"),
            counter(&system.status(), "can2.recoveries"),
            counter(&system.status(), "valid_joints")
        ),
    );
}

fn can_utils(system: &CanSystem, out_dir: &std::path::Path, report: &mut Report) {
    // candump writes to tmpfs, not to the (slow, 9p) results share, and gets a 4 MiB socket
    // buffer: under emulation it otherwise drops frames it cannot keep up with.
    let log_path = std::env::temp_dir().join("candump-vcan0-vcan3.log");
    let log = match std::fs::File::create(&log_path) {
        Ok(f) => f,
        Err(e) => {
            report.check(
                "can_utils.log",
                false,
                format!("{}: {e}", log_path.display()),
            );
            return;
        }
    };
    let mut candump = match Command::new("candump")
        .args(["-L", "-r", "4194304", "vcan0", "vcan3"])
        .stdout(log)
        .stderr(Stdio::null())
        .spawn()
    {
        Ok(child) => child,
        Err(e) => {
            report.check(
                "can_utils.candump",
                false,
                format!("cannot run candump: {e}"),
            );
            return;
        }
    };
    let errors_before = counter(&system.status(), "can0.decode_errors").unwrap_or(0);
    // candump is listening once our own traffic shows up in its log.
    let listening = wait_for(Duration::from_secs(20), || {
        std::fs::metadata(&log_path)
            .ok()
            .filter(|m| m.len() > 0)
            .map(|_| ())
    });
    report.check(
        "can_utils.candump_records",
        listening.is_some(),
        format!("candump -L -r 4194304 vcan0 vcan3 > {}", log_path.display()),
    );
    // Then an IMU frame (identity quaternion) and a 2-byte frame on the reply id, which no
    // actuator sends.
    let (imu_ok, imu_out) = run("cansend", &["vcan3", "07A#7FFF000000000000"]);
    let (bad_ok, bad_out) = run("cansend", &["vcan0", "000#0102"]);
    report.check(
        "can_utils.cansend",
        imu_ok && bad_ok,
        format!("cansend vcan3 07A#7FFF000000000000 {imu_out}; cansend vcan0 000#0102 {bad_out}"),
    );
    let counted = system.wait_status(10.0, |j| {
        counter(j, "can0.decode_errors").unwrap_or(0) > errors_before
    });
    report.check(
        "can_utils.corrupt_frame_counted",
        counted.is_some(),
        format!(
            "can0.decode_errors {errors_before} -> {:?}",
            counter(&system.status(), "can0.decode_errors")
        ),
    );
    let recorded = wait_for(Duration::from_secs(20), || {
        std::fs::read_to_string(&log_path)
            .ok()
            .filter(|t| t.contains("vcan3 07A#7FFF000000000000") && t.contains("vcan0 000#0102"))
            .map(|_| ())
    });
    report.check(
        "can_utils.candump_saw_cansend",
        recorded.is_some(),
        "both cansent frames are in the candump log",
    );
    let _ = candump.kill();
    let _ = candump.wait();
    let _ = std::fs::copy(&log_path, out_dir.join("candump-vcan0-vcan3.log"));

    check_can_decode(system, out_dir, &log_path, report);
}

/// `eatrctl can-decode` reads candump's log of the live buses: commands, replies, the IMU
/// (and the cansent frame among them) and exactly one error, the cansent malformed frame.
fn check_can_decode(
    system: &CanSystem,
    out_dir: &std::path::Path,
    log_path: &std::path::Path,
    report: &mut Report,
) {
    let decoded = Command::new(bin_path("eatrctl"))
        .args(["can-decode", "--config"])
        .arg(&system.sys.config_path)
        .args(["--iface", "vcan0=can0,vcan1=can1,vcan2=can2,vcan3=can3"])
        .arg(log_path)
        .output();
    let Ok(decoded) = decoded else {
        report.check(
            "can_utils.can_decode",
            false,
            "cannot run eatrctl can-decode",
        );
        return;
    };
    let text = String::from_utf8_lossy(&decoded.stdout).to_string();
    let _ = std::fs::write(out_dir.join("can-decode.jsonl"), &text);
    let lines: Vec<Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let kind = |k: &str| lines.iter().filter(|v| v["kind"] == k).count();
    let injected_imu = lines.iter().any(|v| {
        v["kind"] == "imu"
            && v["bus"] == "can3"
            && v["quat"][0]
                .as_f64()
                .is_some_and(|w| (w - 1.0).abs() < 1e-3)
            && v["quat"][1].as_f64() == Some(0.0)
    });
    let errors: Vec<&Value> = lines.iter().filter(|v| v["kind"] == "error").collect();
    // The one error expected is our own 2-byte frame on the reply id.
    report.check(
        "can_utils.can_decode",
        decoded.status.success()
            && kind("joint_command") > 0
            && kind("joint_reply") > 0
            && kind("imu") > 0
            && injected_imu
            && errors.len() == 1,
        format!(
            "{} lines: {} joint_command, {} joint_reply, {} imu (cansent one found: {injected_imu}), {} special, {} error {:?}",
            lines.len(),
            kind("joint_command"),
            kind("joint_reply"),
            kind("imu"),
            kind("special"),
            errors.len(),
            errors.first()
        ),
    );
}

/// Edits of the built-in config's `[camera.v4l2]` for a capture on vivid: each `(from, to)`
/// replaces one line (the table exists in the config, so keys are edited, not appended).
fn v4l2_edits(text: String, edits: &[(&str, &str)]) -> String {
    // These edits tune V4L2 capture: the config must capture from V4L2 in the first place.
    assert!(
        text.contains("source = \"v4l2\""),
        "the config's camera is not V4L2: update the camera HIL's config edits"
    );
    edits.iter().fold(text, |t, (from, to)| {
        can_scenario::replace_once(&t, from, to)
    })
}

/// The capture role alone on V4L2.
fn camera_system(
    tag: &str,
    edits: &'static [(&'static str, &'static str)],
) -> eatr_tests::TestSystem {
    let mut sys = eatr_tests::TestSystem::new(tag, |t| v4l2_edits(t, edits));
    sys.spawn_eatrd_logged(&["capture"]);
    sys
}

/// Frames over `seconds`: (count, sizes ok, stamps increasing, worst |left - right| ns).
fn watch_frames(sys: &eatr_tests::TestSystem, seconds: f64) -> (u64, bool, bool, u64) {
    use eatr_shm_schema::services::StereoFrameTopic;
    let ipc = eatr_shm_schema::ipc::Ipc::with_node_name(
        &sys.options,
        &format!("{}.hil", sys.options.service_prefix),
    )
    .expect("node");
    let mut frames = ipc.subscriber::<StereoFrameTopic>().expect("frames");
    let (mut count, mut sizes, mut increasing, mut skew) = (0u64, true, true, 0u64);
    let mut last_t = 0u64;
    let deadline = std::time::Instant::now() + Duration::from_secs_f64(seconds);
    while std::time::Instant::now() < deadline {
        let _ = frames.for_each(|f| {
            count += 1;
            sizes &= (f.width_px, f.height_px) == (320, 240) && f.left().iter().any(|&b| b != 0);
            increasing &= f.header.t_ns > last_t;
            last_t = f.header.t_ns;
            skew = skew.max(f.left_t_ns.abs_diff(f.right_t_ns));
        });
        std::thread::sleep(Duration::from_millis(5));
    }
    (count, sizes, increasing, skew)
}

/// Frames flow: ok, or degraded after a drop (the emulated machine is slow at times).
fn flowing(h: &Value) -> bool {
    (h["state"] == "ok" || h["state"] == "degraded") && h["outputs"].as_u64() > Some(0)
}

fn capture_health(sys: &eatr_tests::TestSystem) -> Value {
    let (_, status) = sys.status();
    status["roles"]["capture"].clone()
}

fn sysfs_write(path: &str, value: &str) -> (bool, String) {
    match std::fs::write(path, value) {
        Ok(()) => (true, format!("{value} > {path}")),
        Err(e) => (false, format!("{value} > {path}: {e}")),
    }
}

fn camera(report: &mut Report) {
    let seconds = env_f64("EATR_HIL_CAMERA_S", 10.0);
    let patience = env_f64("EATR_HIL_PATIENCE", 8.0);
    let devices = ["/dev/video0", "/dev/video1"];
    let missing: Vec<&str> = devices
        .iter()
        .copied()
        .filter(|d| !std::path::Path::new(d).exists())
        .collect();
    if !report.check(
        "camera.setup",
        missing.is_empty(),
        format!("vivid devices present (missing: {missing:?})"),
    ) {
        return;
    }
    let wait = Duration::from_secs_f64(5.0 * patience);
    // Side by side: one 640x360 frame holds both views (each 320x360, cropped to 4:3).
    let sys = camera_system(
        "hilcam-sbs",
        &[("capture_height_px = 240", "capture_height_px = 360")],
    );
    let up = wait_for(wait, || flowing(&capture_health(&sys)).then_some(()));
    report.check(
        "camera.sbs.up",
        up.is_some(),
        format!("capture ok on /dev/video0: {}", capture_health(&sys)),
    );
    let (count, sizes, increasing, skew) = watch_frames(&sys, seconds);
    let rate = count as f64 / seconds;
    let h = capture_health(&sys);
    report.check(
        "camera.sbs.frames",
        count as f64 >= seconds && sizes && increasing && skew == 0,
        format!(
            "{count} frames in {seconds} s ({rate:.1} Hz), 320x240 non-black {sizes}, stamps increasing {increasing}, view skew {skew} ns; driver timestamp -> published p50 {} ms p99 {} ms, dropped {}",
            h["latency_ms_p50"], h["latency_ms_p99"], h["counters"]["frames_dropped"]
        ),
    );
    // Removal: unbind the driver from the first device, like a cable pull.
    let (ok, what) = sysfs_write("/sys/bus/platform/drivers/vivid/unbind", "vivid.0");
    report.check("camera.removal.unbind", ok, what);
    let failed = wait_for(wait, || {
        let h = capture_health(&sys);
        (h["state"] == "failed").then_some(h)
    });
    report.check(
        "camera.removal.error_state",
        failed.as_ref().is_some_and(|h| {
            h["detail"]
                .as_str()
                .is_some_and(|d| d.contains("/dev/video0"))
        }),
        format!(
            "health after removal: {}",
            failed.unwrap_or_else(|| capture_health(&sys))
        ),
    );
    let (ok, what) = sysfs_write("/sys/bus/platform/drivers/vivid/bind", "vivid.0");
    report.check("camera.removal.bind", ok, what);
    let back = wait_for(wait * 2, || {
        let h = capture_health(&sys);
        (flowing(&h) && h["counters"]["outages"].as_u64() >= Some(1)).then_some(h)
    });
    report.check(
        "camera.removal.recovered",
        back.is_some() && watch_frames(&sys, 2.0).0 > 0,
        format!(
            "health after return: {}",
            back.unwrap_or_else(|| capture_health(&sys))
        ),
    );
    drop(sys);
    // Two devices paired by driver timestamp: vivid instances run their own clocks, so the
    // tolerance is half a frame period.
    let sys = camera_system(
        "hilcam-dual",
        &[
            ("layout = \"side_by_side\"", "layout = \"dual\""),
            (
                "# right_device = \"/dev/video2\"",
                "right_device = \"/dev/video1\"",
            ),
            ("capture_height_px = 240", "capture_height_px = 480"),
            ("sync_tolerance_ms = 5.0", "sync_tolerance_ms = 20.0"),
        ],
    );
    let up = wait_for(wait, || {
        (capture_health(&sys)["state"] != "starting").then_some(())
    });
    report.check(
        "camera.dual.up",
        up.is_some(),
        format!("{}", capture_health(&sys)),
    );
    let (count, sizes, increasing, skew) = watch_frames(&sys, seconds);
    let health = capture_health(&sys);
    report.check(
        "camera.dual.pairs",
        count as f64 >= seconds && sizes && increasing && skew <= 20_000_000,
        format!(
            "{count} pairs in {seconds} s, sizes {sizes}, increasing {increasing}, worst skew {:.1} ms, pairing failures {}; driver timestamp -> published p50 {} ms p99 {} ms",
            skew as f64 / 1e6,
            health["counters"]["pairing_failures"],
            health["latency_ms_p50"],
            health["latency_ms_p99"]
        ),
    );
}

/// A camera cable pull in the running system (simulated robot on the shared-memory buses, the
/// scripted policy, the executor, capture on vivid): the other roles go on, the policy refuses
/// stale frames and the executor drains; the camera's return brings RUNNING back.
fn camera_in_the_system(report: &mut Report) {
    let patience = env_f64("EATR_HIL_PATIENCE", 8.0);
    let settings = Settings {
        transport: Transport::Sim,
        nominal_s: 0.0,
        bus_rate_hz: env_f64("EATR_HIL_BUS_RATE_HZ", 100.0),
        patience,
    };
    let mut sys = eatr_tests::TestSystem::new("hilcam-sys", |t| {
        let t = can_scenario::edit_config(&settings, t);
        // edit_config simulates the camera: this run uses the real V4L2 path.
        let t = can_scenario::replace_once(&t, "source = \"sim\"", "source = \"v4l2\"");
        v4l2_edits(t, &[("capture_height_px = 240", "capture_height_px = 360")])
    });
    sys.spawn_eatrd_logged(&["up"]);
    let wait = Duration::from_secs_f64(5.0 * patience);
    let status = |sys: &eatr_tests::TestSystem| sys.status().1;
    let running = wait_for(wait, || {
        let s = status(&sys);
        (s["roles"]["executor"]["mode"] == "running").then_some(s)
    });
    if !report.check(
        "camera.system.running",
        running.is_some(),
        format!("executor running on vivid frames: {}", sys.log_tail(20)),
    ) {
        return;
    }
    let refused = |s: &Value| {
        let c = &s["roles"]["policy"]["counters"];
        c["refused_stale_frame"].as_u64().unwrap_or(0) + c["refused_no_frame"].as_u64().unwrap_or(0)
    };
    let before = refused(&running.unwrap());
    let (ok, what) = sysfs_write("/sys/bus/platform/drivers/vivid/unbind", "vivid.0");
    report.check("camera.system.unbind", ok, what);
    let drained = wait_for(wait, || {
        let s = status(&sys);
        let mode = s["roles"]["executor"]["mode"]
            .as_str()
            .unwrap_or("")
            .to_string();
        (refused(&s) > before && (mode == "draining" || mode == "hold")).then_some(s)
    });
    let alive = drained.as_ref().is_some_and(|s| {
        ["capture", "proprio", "policy", "executor", "simrobot"]
            .iter()
            .all(|r| s["roles"][r]["alive"] == true)
    });
    report.check(
        "camera.system.drains",
        drained.is_some() && alive,
        match &drained {
            Some(s) => format!(
                "executor {}, policy refusals +{}, every role alive {alive}, capture: {}",
                s["roles"]["executor"]["mode"],
                refused(s) - before,
                s["roles"]["capture"]["detail"]
            ),
            None => format!("no drain: {}", status(&sys)),
        },
    );
    let (ok, what) = sysfs_write("/sys/bus/platform/drivers/vivid/bind", "vivid.0");
    report.check("camera.system.bind", ok, what);
    let back = wait_for(wait * 2, || {
        let s = status(&sys);
        (s["roles"]["executor"]["mode"] == "running" && s["roles"]["capture"]["state"] != "failed")
            .then_some(())
    });
    report.check(
        "camera.system.running_again",
        back.is_some(),
        format!("{}", status(&sys)["roles"]["executor"]["mode"]),
    );
}

fn main() {
    let mode = std::env::args().nth(1).unwrap_or_default();
    let out_dir = std::env::var_os("EATR_HIL_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."));
    if mode == "camera" {
        let mut report = Report::default();
        camera(&mut report);
        if report.all_passed() {
            camera_in_the_system(&mut report);
        }
        let _ = std::fs::write(
            out_dir.join("camera-report.json"),
            serde_json::to_string_pretty(&report.to_json()).unwrap_or_default(),
        );
        let passed = report.checks.iter().filter(|c| c.passed).count();
        println!(
            "eatr-hil camera: {passed}/{} checks passed",
            report.checks.len()
        );
        std::process::exit(if report.all_passed() { 0 } else { 1 });
    }
    if mode != "can" {
        eprintln!(
            "usage: eatr-hil can | camera   (inside tests/hil/vm.sh, or where vcan / vivid exist)"
        );
        std::process::exit(2);
    }
    let mut report = Report::default();
    let missing: Vec<&str> = INTERFACES
        .iter()
        .copied()
        .filter(|i| !std::path::Path::new(&format!("/sys/class/net/{i}")).exists())
        .collect();
    if report.check(
        "setup.vcan",
        missing.is_empty(),
        format!("vcan0..vcan3 present (missing: {missing:?})"),
    ) {
        let system = CanSystem::start(
            "hil",
            Settings {
                transport: Transport::SocketCan(INTERFACES.map(String::from)),
                nominal_s: env_f64("EATR_HIL_NOMINAL_S", 30.0),
                bus_rate_hz: env_f64("EATR_HIL_BUS_RATE_HZ", 100.0),
                patience: env_f64("EATR_HIL_PATIENCE", 8.0),
            },
        );
        system.run(&mut report);
        if report.all_passed() {
            interface_outage(&system, &mut report);
            can_utils(&system, &out_dir, &mut report);
        }
        let status = system.status();
        let _ = std::fs::write(
            out_dir.join("can-final-status.json"),
            serde_json::to_string_pretty(&status).unwrap_or_default(),
        );
    }
    let _ = std::fs::write(
        out_dir.join("can-report.json"),
        serde_json::to_string_pretty(&report.to_json()).unwrap_or_default(),
    );
    let passed = report.checks.iter().filter(|c| c.passed).count();
    println!(
        "eatr-hil can: {passed}/{} checks passed",
        report.checks.len()
    );
    std::process::exit(if report.all_passed() { 0 } else { 1 });
}
