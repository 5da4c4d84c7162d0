//! The systemd side: every unit under `daemon/systemd/` passes `systemd-analyze verify` without
//! a warning, and a role pets the watchdog only while its loop runs (READY=1 after its first
//! health sample, WATCHDOG=1 at half of WATCHDOG_USEC, none while the process is stopped,
//! STOPPING=1 on SIGTERM) — observed on a notification socket of the test's own.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn unit_files() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("systemd");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.extension()
                .is_some_and(|e| e == "service" || e == "target")
        })
        .collect();
    files.sort();
    files
}

#[test]
fn every_unit_passes_systemd_analyze_verify() {
    let files = unit_files();
    // Four roles, the optional task sequencer and remote link, the target.
    assert_eq!(files.len(), 7, "{files:?}");
    let dir = std::env::temp_dir().join(format!("eatr-units-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // ExecStart must name an existing binary: point it at the one this build made.
    let copies: Vec<PathBuf> = files
        .iter()
        .map(|f| {
            let text = std::fs::read_to_string(f)
                .unwrap()
                .replace("/usr/bin/eatrd", env!("CARGO_BIN_EXE_eatrd"));
            let copy = dir.join(f.file_name().unwrap());
            std::fs::write(&copy, text).unwrap();
            copy
        })
        .collect();
    let out = Command::new("systemd-analyze")
        .args(["verify", "--man=no"])
        .args(&copies)
        .output()
        .expect("systemd-analyze is missing: run tests/hil/setup.sh (installs systemd)");
    std::fs::remove_dir_all(&dir).unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.trim().is_empty(), "verify warned: {stderr}");
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        if f.extension().is_some_and(|e| e == "service") {
            for key in [
                "Type=notify",
                "WatchdogSec=",
                "Restart=on-failure",
                "RemoveIPC=no",
                "LimitMEMLOCK=infinity",
                "LimitRTPRIO=",
                "CPUAffinity=",
                "NoNewPrivileges=yes",
                "ProtectSystem=strict",
                "ReadWritePaths=/dev/shm /tmp/iceoryx2",
                "User=eatr",
            ] {
                assert!(text.contains(key), "{}: no {key}", f.display());
            }
            for forbidden in ["PrivateTmp=yes", "DynamicUser=yes"] {
                assert!(!text.contains(forbidden), "{}: {forbidden}", f.display());
            }
        }
    }
}

fn receive(socket: &UnixDatagram, timeout: Duration) -> Option<String> {
    socket.set_read_timeout(Some(timeout)).unwrap();
    let mut buf = [0u8; 512];
    match socket.recv(&mut buf) {
        Ok(n) => Some(String::from_utf8_lossy(&buf[..n]).to_string()),
        Err(_) => None,
    }
}

/// Waits up to `timeout` for a message containing `what`.
fn expect(socket: &UnixDatagram, what: &str, timeout: Duration) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(msg) = receive(socket, deadline - Instant::now()) {
            if msg.contains(what) {
                return true;
            }
        }
    }
    false
}

#[test]
fn a_role_pets_the_watchdog_only_while_its_loop_runs() {
    let tag = format!("wd{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("eatr-watchdog-{tag}"));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("eatr.toml");
    let text = eatr_rt_config::BUILTIN_CONFIG
        .replacen("engine = \"mujoco\"", "engine = \"first-order\"", 1)
        .replacen(
            "service_prefix = \"eatr\"",
            &format!("service_prefix = \"{tag}\""),
            1,
        )
        .replacen(
            "iceoryx2_prefix = \"iox2_\"",
            &format!("iceoryx2_prefix = \"{tag}_\""),
            1,
        );
    std::fs::write(&config, text).unwrap();
    let socket_path = dir.join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();

    let mut role = Command::new(env!("CARGO_BIN_EXE_eatrd"))
        .args(["capture", "--sim", "--config"])
        .arg(&config)
        .env("NOTIFY_SOCKET", &socket_path)
        .env("WATCHDOG_USEC", "200000")
        .env_remove("WATCHDOG_PID")
        .spawn()
        .unwrap();
    let pid = role.id() as i32;
    let ready = expect(&socket, "READY=1", Duration::from_secs(20));
    let mut pets = 0;
    let window = Instant::now() + Duration::from_secs(1);
    while Instant::now() < window {
        if receive(&socket, Duration::from_millis(300)).is_some_and(|m| m.contains("WATCHDOG=1")) {
            pets += 1;
        }
    }
    // SAFETY: signalling our own child.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    // Let a pet already in flight arrive, then expect silence while the loop cannot run.
    let _ = receive(&socket, Duration::from_millis(150));
    let while_stopped = receive(&socket, Duration::from_millis(800));
    unsafe { libc::kill(pid, libc::SIGCONT) };
    let resumed = expect(&socket, "WATCHDOG=1", Duration::from_secs(3));
    unsafe { libc::kill(pid, libc::SIGTERM) };
    let stopping = expect(&socket, "STOPPING=1", Duration::from_secs(5));
    let status = role.wait().unwrap();
    let options = eatr_shm_schema::ipc::IpcOptions::new(&tag, &format!("{tag}_"));
    let _ = eatr_shm_schema::ipc::cleanup_domain(&options);
    std::fs::remove_dir_all(&dir).unwrap();

    assert!(ready, "no READY=1");
    assert!(pets >= 4, "{pets} pets in 1 s at a 100 ms pet period");
    assert_eq!(while_stopped, None, "a stopped process cannot pet");
    assert!(resumed, "no pet after SIGCONT");
    assert!(stopping, "no STOPPING=1");
    assert!(status.success(), "{status:?}");
}
