//! Security of a running simulated system: its shared memory is owner-only, no role holds a
//! network (IP or packet) socket, and a user other than the system's cannot e-stop it.

use std::collections::HashSet;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::process::CommandExt;
use std::process::Command;
use std::time::Duration;

use eatr_tests::{bin_path, wait_for, TestSystem};
use serde_json::Value;

const ROLES: [&str; 5] = ["capture", "proprio", "policy", "executor", "simrobot"];

fn running(sys: &TestSystem) -> Value {
    wait_for(Duration::from_secs(30), || {
        let (_, json) = sys.status();
        (json["roles"]["executor"]["mode"] == "running").then_some(json)
    })
    .unwrap_or_else(|| panic!("not running: {:?}", sys.status()))
}

/// Socket inodes of IP and packet sockets of this network namespace.
fn network_socket_inodes() -> HashSet<u64> {
    let mut inodes = HashSet::new();
    for table in [
        "tcp", "tcp6", "udp", "udp6", "raw", "raw6", "udplite", "udplite6",
    ] {
        let Ok(text) = std::fs::read_to_string(format!("/proc/net/{table}")) else {
            continue;
        };
        for line in text.lines().skip(1) {
            // Column 10 is the inode.
            if let Some(inode) = line.split_whitespace().nth(9).and_then(|v| v.parse().ok()) {
                inodes.insert(inode);
            }
        }
    }
    if let Ok(text) = std::fs::read_to_string("/proc/net/packet") {
        for line in text.lines().skip(1) {
            if let Some(inode) = line.split_whitespace().last().and_then(|v| v.parse().ok()) {
                inodes.insert(inode);
            }
        }
    }
    inodes
}

/// Socket inodes a process holds.
fn socket_inodes(pid: i64) -> Vec<u64> {
    let Ok(fds) = std::fs::read_dir(format!("/proc/{pid}/fd")) else {
        return Vec::new();
    };
    fds.filter_map(|fd| std::fs::read_link(fd.ok()?.path()).ok())
        .filter_map(|target| {
            let t = target.to_string_lossy().to_string();
            t.strip_prefix("socket:[")?.strip_suffix(']')?.parse().ok()
        })
        .collect()
}

#[test]
fn shared_memory_is_owner_only_and_no_role_holds_a_network_socket() {
    let mut sys = TestSystem::new("security", |t| t);
    sys.spawn_eatrd(&["up", "--sim"]);
    let json = running(&sys);

    let mut loose = Vec::new();
    let shm: Vec<std::path::PathBuf> = sys
        .shm_entries()
        .into_iter()
        .map(|n| std::path::Path::new("/dev/shm").join(n))
        .chain(sys.root_files())
        .collect();
    assert!(shm.len() > 20, "{shm:?}");
    for path in &shm {
        // A port of a short-lived process (the status query) may be gone already.
        let Ok(meta) = std::fs::metadata(path) else {
            continue;
        };
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            loose.push(format!("{} {mode:o}", path.display()));
        }
    }
    assert!(
        loose.is_empty(),
        "readable or writable by others: {loose:?}"
    );

    let network = network_socket_inodes();
    let mut held = 0;
    for role in ROLES {
        let pid = json["roles"][role]["pid"].as_i64().expect("pid");
        let sockets = socket_inodes(pid);
        held += sockets.len();
        let inet: Vec<&u64> = sockets.iter().filter(|s| network.contains(s)).collect();
        assert!(inet.is_empty(), "{role} holds network sockets {inet:?}");
    }
    // The roles do hold sockets (iceoryx2's event services are Unix datagram sockets), so the
    // check above looked at something.
    assert!(held > 0);
}

#[test]
fn another_user_cannot_estop_the_system() {
    // SAFETY: getuid has no preconditions.
    if unsafe { libc::getuid() } != 0 {
        eprintln!("skipped: switching to another user needs root (CI runs as root)");
        return;
    }
    let mut sys = TestSystem::new("otheruser", |t| t);
    sys.spawn_eatrd(&["up", "--sim"]);
    running(&sys);
    let out = unsafe {
        Command::new(bin_path("eatrctl"))
            .args(["estop", "--timeout-ms", "1000", "--config"])
            .arg(&sys.config_path)
            .pre_exec(|| {
                // nobody:nogroup
                if libc::setgid(65534) != 0 || libc::setuid(65534) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            })
            .output()
            .unwrap()
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "nobody's e-stop went through: {stderr}"
    );
    // The executor never saw an e-stop.
    let json = sys.status().1;
    assert_eq!(json["roles"]["executor"]["mode"], "running", "{stderr}");
    assert_eq!(
        json["roles"]["executor"]["counters"]["control_requests"], 0,
        "{stderr}"
    );
}
