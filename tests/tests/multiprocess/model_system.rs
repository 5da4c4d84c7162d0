//! The whole simulated system on the EATR-Stereo network (`policy.kind = "model"`, seeded
//! backbone, `tiny` preset so two shared cores keep up): the policy initialises its weights
//! into the cache directory, publishes chunks stamped with the model id and the inputs used,
//! the executor runs on them, and status names the model. A frozen camera (SIGSTOP of
//! `capture`) makes the policy refuse stale frames and the executor drain to HOLD; when the
//! camera resumes, so does the robot.

use eatr_shm_schema::ipc::Ipc;
use eatr_shm_schema::read_name;
use eatr_shm_schema::services::ActionChunkTopic;
use eatr_tests::{wait_for, TestSystem};
use std::time::Duration;

fn counter(json: &serde_json::Value, role: &str, name: &str) -> Option<u64> {
    json["roles"][role]["counters"][name].as_u64()
}

#[test]
fn the_network_drives_the_simulated_robot_and_refuses_a_frozen_camera() {
    let mut sys = TestSystem::alone("model", |t| {
        t.replacen(
            "kind = \"scripted\"          # the EATR-Stereo network",
            "kind = \"model\"           # the EATR-Stereo network",
            1,
        )
        .replacen("preset = \"cpu\"", "preset = \"tiny\"", 1)
        .replacen("noise_seed = 0", "noise_seed = 0\ncache_dir = \"cache\"", 1)
    });
    let ipc = Ipc::with_node_name(
        &sys.options,
        &format!("{}.test", sys.options.service_prefix),
    )
    .unwrap();
    let mut chunks = ipc.subscriber::<ActionChunkTopic>().unwrap();
    sys.spawn_eatrd_logged(&["up", "--sim"]);

    let running = wait_for(Duration::from_secs(60), || {
        let (_, json) = sys.status();
        let accepted = counter(&json, "executor", "chunks_accepted")?;
        (json["roles"]["executor"]["mode"] == "running" && accepted >= 20).then_some(json)
    });
    let Some(json) = running else {
        panic!("no RUNNING on the model's chunks:\n{}", sys.log_tail(40));
    };
    let policy = &json["roles"]["policy"];
    assert!(
        policy["detail"]
            .as_str()
            .unwrap_or("")
            .starts_with("eatr-tiny seeded"),
        "status: {policy}"
    );
    assert!(
        policy["latency_ms_p50"].as_f64().unwrap_or(0.0) > 0.0,
        "{policy}"
    );
    assert_eq!(
        counter(&json, "policy", "inference_errors"),
        Some(0),
        "{policy}"
    );
    // Named by the seed and the key of everything the weights depend on.
    let cached: Vec<String> = std::fs::read_dir(sys.dir.join("cache/models"))
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    assert!(
        cached
            .iter()
            .any(|n| n.starts_with("eatr-tiny-seed0-") && n.ends_with(".safetensors")),
        "the initialised weights were not cached: {cached:?}"
    );

    let chunk = wait_for(Duration::from_secs(5), || chunks.latest().ok().flatten())
        .expect("no chunk on the chunk topic");
    assert_eq!(read_name(&chunk.model_id), "eatr-tiny");
    assert_eq!((chunk.horizon, chunk.dof), (30, 33));
    assert!(chunk.frame_seq > 0 && chunk.state_seq > 0 && chunk.t_ready_ns >= chunk.t_obs_ns);
    let rows = &chunk.targets_rad[..30];
    assert!(rows.iter().all(|r| r[..33].iter().all(|v| v.is_finite())));
    // A network output, not a constant: the targets vary over the horizon.
    assert!(rows.iter().any(|r| (r[0] - rows[0][0]).abs() > 1e-6));

    // Freeze the camera.
    let capture = json["roles"]["capture"]["pid"].as_i64().unwrap() as i32;
    let refused_before = counter(&json, "policy", "refused_stale_frame").unwrap_or(0);
    // SAFETY: signalling a process of this test's system.
    unsafe { libc::kill(capture, libc::SIGSTOP) };
    let held = wait_for(Duration::from_secs(20), || {
        let (_, json) = sys.status();
        (json["roles"]["executor"]["mode"] == "hold"
            && counter(&json, "policy", "refused_stale_frame")? > refused_before)
            .then_some(json)
    });
    unsafe { libc::kill(capture, libc::SIGCONT) };
    let Some(held) = held else {
        panic!("no HOLD with refused stale frames:\n{}", sys.log_tail(40));
    };
    let resumed = wait_for(Duration::from_secs(30), || {
        let (_, json) = sys.status();
        (json["roles"]["executor"]["mode"] == "running").then_some(())
    });
    assert!(
        resumed.is_some(),
        "no RUNNING after the camera came back:\n{}",
        sys.log_tail(40)
    );
    println!(
        "model system: policy {}, refused stale frames {} while the camera was stopped",
        held["roles"]["policy"]["detail"],
        counter(&held, "policy", "refused_stale_frame").unwrap_or(0) - refused_before
    );
}
