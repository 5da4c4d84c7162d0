//! Soak: the simulated system runs for `EATR_SOAK_S` seconds (default 120; `tools/scripts/soak.sh
//! 3600` for the hour) and must not grow: each role's resident memory grows by less than 1 MiB
//! between the end of the warm-up and the end of the run, no role restarts, nothing trips the
//! safety monitor or latches SAFE, every chunk is valid and the executor ends RUNNING. Loop
//! overruns, the worst wake-up lateness and the chunk deadline misses are printed (and recorded
//! in BENCHMARKS.md from the hour-long run), not asserted: they measure how busy the machine
//! was (one CI run missed one chunk deadline while its two cores were loaded; the executor
//! drained and was back to RUNNING, which is what is asserted).

use std::time::{Duration, Instant};

use eatr_tests::{wait_for, TestSystem};
use serde_json::Value;

const ROLES: [&str; 5] = ["capture", "proprio", "policy", "executor", "simrobot"];

fn rss_kib(pid: i64) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn pids(json: &Value) -> Vec<i64> {
    ROLES
        .iter()
        .map(|r| json["roles"][r]["pid"].as_i64().expect("pid"))
        .collect()
}

#[test]
fn the_system_runs_without_growing_or_restarting() {
    let soak_s: f64 = std::env::var("EATR_SOAK_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(120.0);
    let mut sys = TestSystem::new("soak", |t| t);
    sys.spawn_eatrd(&["up", "--sim"]);
    let start = wait_for(Duration::from_secs(30), || {
        let (_, json) = sys.status();
        (json["roles"]["executor"]["mode"] == "running").then_some(json)
    })
    .unwrap_or_else(|| panic!("not running: {:?}", sys.status()));
    // Warm-up: histograms, queues and caches reach their steady size.
    let warm_up = Instant::now() + Duration::from_secs_f64((soak_s * 0.1).clamp(5.0, 60.0));
    while Instant::now() < warm_up {
        std::thread::sleep(Duration::from_millis(200));
    }
    let before = sys.status().1;
    let rss_before: Vec<Option<u64>> = pids(&before).into_iter().map(rss_kib).collect();
    let end = Instant::now() + Duration::from_secs_f64(soak_s);
    while Instant::now() < end {
        std::thread::sleep(Duration::from_millis(500));
    }
    let after = sys.status().1;
    let rss_after: Vec<Option<u64>> = pids(&after).into_iter().map(rss_kib).collect();

    let mut report = Vec::new();
    let mut grown = Vec::new();
    for (i, role) in ROLES.iter().enumerate() {
        let r = &after["roles"][role];
        let (b, a) = (rss_before[i].unwrap_or(0), rss_after[i].unwrap_or(0));
        let growth = a as i64 - b as i64;
        if growth >= 1024 {
            grown.push(format!("{role}: +{growth} KiB"));
        }
        report.push(format!(
            "{role}: RSS {b} -> {a} KiB ({growth:+} KiB), overruns {}, lateness max {} us",
            r["overruns"], r["jitter_us_max"]
        ));
    }
    println!("soak {soak_s} s: {}", report.join("; "));
    let executor = &after["roles"]["executor"];
    println!(
        "soak {soak_s} s: executor ticks {} -> {}, deadline misses {}, mode {}, mode changes {} -> {}, safety trips {}",
        start["roles"]["executor"]["tick"],
        executor["tick"],
        executor["deadline_misses"],
        executor["mode"],
        start["roles"]["executor"]["counters"]["mode_changes"],
        executor["counters"]["mode_changes"],
        executor["counters"]["safety_trips"]
    );
    assert_eq!(
        pids(&start),
        pids(&after),
        "a role restarted during the soak"
    );
    assert!(
        rss_before.iter().chain(&rss_after).all(Option::is_some),
        "RSS unreadable"
    );
    assert!(
        grown.is_empty(),
        "resident memory grew by 1 MiB or more: {grown:?}"
    );
    let counters = &executor["counters"];
    assert_eq!(counters["safety_trips"], 0, "{executor}");
    assert_eq!(counters["safe_latches"], 0, "{executor}");
    assert_eq!(counters["chunks_invalid"], 0, "{executor}");
    assert!(
        counters["chunks_accepted"].as_u64()
            > before["roles"]["executor"]["counters"]["chunks_accepted"].as_u64(),
        "no chunk accepted during the soak: {executor}"
    );
    assert_eq!(executor["mode"], "running", "{executor}");
}
