//! Helpers of eatr's multi-process tests: an isolated system per test (its own service and
//! iceoryx2 prefixes, so parallel tests never meet), the built binaries, and polling with a
//! deadline on observable state.

pub mod bus_tap;
pub mod can_scenario;
pub mod certs;
mod machine;
pub mod netem;

use machine::Slot;

use eatr_shm_schema::ipc::{cleanup_domain, list_nodes, shm_entries, IpcOptions};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// Path of a binary of this workspace built by the same `cargo test` run: next to the
/// calling binary (a binary of this package), or next to the `deps/` directory of a test
/// executable.
pub fn bin_path(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let beside = exe.parent().map(|d| d.join(name));
    if let Some(path) = beside.filter(|p| p.exists()) {
        return path;
    }
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps/<test>");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: run the tests with `cargo test --workspace --release`, which builds every binary",
        path.display()
    );
    path
}

/// Polls `probe` every 20 ms until it returns `Some` or `timeout` passes.
pub fn wait_for<T>(timeout: Duration, mut probe: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(value) = probe() {
            return Some(value);
        }
        if Instant::now() > deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

static NEXT_ID: AtomicU32 = AtomicU32::new(0);

/// An eatr system of its own: a temporary directory with a config whose prefixes no other test
/// uses. Dropping it kills what it started and removes its shared memory.
pub struct TestSystem {
    pub dir: PathBuf,
    pub config_path: PathBuf,
    pub options: IpcOptions,
    children: Vec<Child>,
    /// The network namespace `eatrd` runs in (`ip netns exec`), if not this process's.
    netns: Option<String>,
    /// Last: released after the children are stopped (fields drop after `Drop::drop`).
    _slot: Slot,
}

impl TestSystem {
    /// A system on the built-in config with unique prefixes; `edit` may change the TOML text.
    /// It shares the machine with the other systems of this test binary.
    pub fn new(tag: &str, edit: impl FnOnce(String) -> String) -> Self {
        Self::with_slot(tag, edit, Slot::shared())
    }

    /// [`TestSystem::new`] with the machine to itself: it waits until no other system of this
    /// test binary runs, and none starts until it is dropped (`machine.rs` says which need it).
    pub fn alone(tag: &str, edit: impl FnOnce(String) -> String) -> Self {
        Self::with_slot(tag, edit, Slot::alone())
    }

    fn with_slot(tag: &str, edit: impl FnOnce(String) -> String, slot: Slot) -> Self {
        let id = NEXT_ID.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let service_prefix = format!("eatrtest-{tag}-{pid}-{id}");
        let iceoryx2_prefix = format!("eatrt{pid}x{id}_");
        let dir = std::env::temp_dir().join(&service_prefix);
        std::fs::create_dir_all(&dir).expect("temp dir");
        let text = eatr_rt_config::BUILTIN_CONFIG
            .replacen(
                "service_prefix = \"eatr\"",
                &format!("service_prefix = \"{service_prefix}\""),
                1,
            )
            .replacen(
                "iceoryx2_prefix = \"iox2_\"",
                &format!("iceoryx2_prefix = \"{iceoryx2_prefix}\""),
                1,
            );
        // The system tests drive the robot with the scripted policy (its motion is known); the
        // ones about the network switch back to `model` in `edit`.
        let text = text.replacen(
            "kind = \"model\"           # the EATR-Stereo network",
            "kind = \"scripted\"          # the EATR-Stereo network",
            1,
        );
        // They run the light simulated robot (first-order joints, the ray-cast camera scene):
        // the MuJoCo world has tests of its own (`sim_world.rs`), which switch back in `edit`.
        let text = text.replacen("engine = \"mujoco\"", "engine = \"first-order\"", 1);
        let config_path = dir.join("eatr.toml");
        std::fs::write(&config_path, edit(text)).expect("write config");
        Self {
            dir,
            config_path,
            options: IpcOptions::new(&service_prefix, &iceoryx2_prefix),
            children: Vec::new(),
            netns: None,
            _slot: slot,
        }
    }

    /// Runs this system's `eatrd` in the network namespace `name` (which must exist): its
    /// sockets are that namespace's, its shared memory still this machine's, so `status`
    /// and `eatrctl` work from here. `ip netns exec` replaces itself with `eatrd`, so the
    /// child's pid is eatrd's and signals reach it.
    pub fn in_netns(&mut self, name: &str) {
        self.netns = Some(name.to_string());
    }

    fn eatrd_command(&self) -> Command {
        match &self.netns {
            Some(ns) => {
                let mut command = Command::new("ip");
                command.args(["netns", "exec", ns]).arg(bin_path("eatrd"));
                command
            }
            None => Command::new(bin_path("eatrd")),
        }
    }

    /// Starts `eatrd ARGS --config <this system's config>` with output captured.
    pub fn spawn_eatrd(&mut self, args: &[&str]) -> &mut Child {
        let child = self
            .eatrd_command()
            .args(args)
            .arg("--config")
            .arg(&self.config_path)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start eatrd");
        self.children.push(child);
        self.children.last_mut().expect("pushed")
    }

    /// Starts `eatrd ARGS --config <this system's config>` with its output (and its roles')
    /// appended to `<dir>/eatrd.log`, for [`TestSystem::log_tail`].
    pub fn spawn_eatrd_logged(&mut self, args: &[&str]) -> &mut Child {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join("eatrd.log"))
            .expect("log file");
        let child = self
            .eatrd_command()
            .args(args)
            .arg("--config")
            .arg(&self.config_path)
            .stdout(log.try_clone().expect("log file"))
            .stderr(log)
            .spawn()
            .expect("start eatrd");
        self.children.push(child);
        self.children.last_mut().expect("pushed")
    }

    /// The last `lines` lines of `<dir>/eatrd.log` (see [`TestSystem::spawn_eatrd_logged`]).
    pub fn log_tail(&self, lines: usize) -> String {
        let text = std::fs::read_to_string(self.dir.join("eatrd.log")).unwrap_or_default();
        let all: Vec<&str> = text.lines().collect();
        all[all.len().saturating_sub(lines)..].join("\n")
    }

    /// Starts `eatrd ARGS --config <config>` and hands the child to the caller.
    pub fn take_child_of(&mut self, args: &[&str]) -> Child {
        self.spawn_eatrd(args);
        self.take_child()
    }

    /// Takes the child started last out of the system's care.
    pub fn take_child(&mut self) -> Child {
        self.children.pop().expect("a child")
    }

    /// Runs `eatrctl ARGS --config <config>`.
    pub fn eatrctl(&self, args: &[&str]) -> Output {
        Command::new(bin_path("eatrctl"))
            .args(args)
            .arg("--config")
            .arg(&self.config_path)
            .output()
            .expect("run eatrctl")
    }

    /// `eatrctl status --json`, parsed, with its exit code.
    pub fn status(&self) -> (i32, serde_json::Value) {
        let out = self.eatrctl(&["status", "--json"]);
        let json = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
            panic!(
                "status output is not JSON ({e}): {}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            )
        });
        (out.status.code().unwrap_or(-1), json)
    }

    /// Live iceoryx2 nodes of this system.
    pub fn alive_nodes(&self) -> Vec<String> {
        list_nodes(&self.options)
            .expect("list nodes")
            .into_iter()
            .filter(|n| n.alive)
            .map(|n| n.name)
            .collect()
    }

    /// This system's entries in /dev/shm.
    pub fn shm_entries(&self) -> Vec<String> {
        shm_entries(&self.options)
    }

    /// Files of this system's prefix under iceoryx2's root path.
    pub fn root_files(&self) -> Vec<PathBuf> {
        fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
            if let Ok(entries) = std::fs::read_dir(dir) {
                for e in entries.flatten() {
                    let path = e.path();
                    if path.is_dir() {
                        walk(&path, prefix, out);
                    } else if e.file_name().to_string_lossy().starts_with(prefix) {
                        out.push(path);
                    }
                }
            }
        }
        let mut out = Vec::new();
        walk(
            Path::new("/tmp/iceoryx2"),
            &self.options.iceoryx2_prefix,
            &mut out,
        );
        out
    }
}

impl TestSystem {
    /// Stops what this system started (SIGTERM first, so roles release their shared memory
    /// themselves; SIGKILL stragglers) and cleans its shared memory; its directory stays.
    pub fn stop_all(&mut self) {
        for child in &self.children {
            // SAFETY: signalling our own child.
            unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        }
        for child in &mut self.children {
            let exited = wait_for(Duration::from_secs(5), || child.try_wait().ok().flatten());
            if exited.is_none() {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        self.children.clear();
        let _ = cleanup_domain(&self.options);
    }
}

impl Drop for TestSystem {
    fn drop(&mut self) {
        self.stop_all();
        // `EATR_TEST_KEEP=1` keeps the config and logs for a look after the test.
        if std::env::var_os("EATR_TEST_KEEP").is_some_and(|v| v == "1") {
            eprintln!("kept {}", self.dir.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Whether a process with `pid` exists (zombies of our own children included until reaped).
pub fn process_exists(pid: i32) -> bool {
    // SAFETY: signal 0 only checks for existence and permission.
    unsafe { libc::kill(pid, 0) == 0 }
}
