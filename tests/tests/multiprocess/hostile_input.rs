//! The hostile-input suite (issue 21): a corpus of bad inputs, one or more per class, each
//! given to `eatrd` or `eatrctl` as a user would, with the exit code and the words of the error
//! it must give. None may panic, hang or start anything. The deeper tests of each class are
//! named in docs/hostile-input.md; this is the one place that runs them all as commands.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use eatr_tests::{bin_path, wait_for};

/// One bad input.
struct Case {
    class: &'static str,
    what: &'static str,
    /// `eatrd` or `eatrctl`.
    binary: &'static str,
    /// Arguments; `{input}` is replaced by the input file's path, `{dir}` by a scratch
    /// directory.
    args: &'static [&'static str],
    /// The input file's bytes (`None`: no file).
    input: Option<Vec<u8>>,
    exit_code: i32,
    /// Words the output (stdout and stderr) must contain.
    says: &'static str,
}

fn builtin_config() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/humanoid-33dof.toml"
    ))
    .unwrap()
}

fn config_with(from: &str, to: &str) -> Option<Vec<u8>> {
    let text = builtin_config();
    assert!(text.contains(from), "the config has no {from:?}");
    Some(text.replacen(from, to, 1).into_bytes())
}

fn stitch_example_with(edit: impl FnOnce(&mut serde_json::Value)) -> Option<Vec<u8>> {
    let mut case: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../docs/stitch-example.json"
        ))
        .unwrap(),
    )
    .unwrap();
    edit(&mut case);
    Some(case.to_string().into_bytes())
}

fn cases() -> Vec<Case> {
    vec![
        Case {
            class: "2 numbers",
            what: "executor.waypoints in the tens of millions (an 80 GB allocation)",
            binary: "eatrd",
            args: &["check-config", "--sim", "{input}"],
            input: config_with("waypoints = 8", "waypoints = 30000000"),
            exit_code: 1,
            says: "executor.waypoints: must be in 2..=64, got 30000000",
        },
        Case {
            class: "2 numbers",
            what: "a rate of 1e-300 Hz",
            binary: "eatrd",
            args: &["check-config", "--sim", "{input}"],
            input: config_with("rate_hz = 10.0", "rate_hz = 1e-300"),
            exit_code: 1,
            says: "must be in 0.01..=100000 Hz",
        },
        Case {
            class: "2 numbers",
            what: "a restart window of 1e300 s",
            binary: "eatrd",
            args: &["check-config", "--sim", "{input}"],
            input: config_with("restart_window_s = 60.0", "restart_window_s = 1e300"),
            exit_code: 1,
            says: "supervisor.restart_window_s: must be in 0.000001..=86400 s",
        },
        Case {
            class: "2 numbers",
            what: "a stitch case with blend_steps in the tens of millions",
            binary: "eatrctl",
            args: &["stitch", "--input", "{input}"],
            input: stitch_example_with(|c| c["blend_steps"] = serde_json::json!(30_000_000)),
            exit_code: 2,
            says: "blend_steps",
        },
        Case {
            class: "2 numbers",
            what: "a stitch case tick near u64::MAX",
            binary: "eatrctl",
            args: &["stitch", "--input", "{input}"],
            input: stitch_example_with(|c| c["now_tick"] = serde_json::json!(u64::MAX - 3)),
            exit_code: 2,
            says: "now_tick",
        },
        Case {
            class: "2 numbers",
            what: "a recording that never ends (--duration 1e300)",
            binary: "eatrctl",
            args: &["record", "--out", "{dir}/x.mcap", "--duration", "1e300"],
            input: None,
            exit_code: 2,
            says: "must be more than 0 and at most 86400 s, got 1e300",
        },
        Case {
            class: "2 numbers",
            what: "a wait of 2^64 ms",
            binary: "eatrctl",
            args: &["status", "--timeout-ms", "18446744073709551615"],
            input: None,
            exit_code: 2,
            says: "must be in 1..=600000 ms",
        },
        Case {
            class: "2 numbers",
            what: "a fault probability of 1.5",
            binary: "eatrctl",
            args: &["sim-fault", "--drop", "1.5"],
            input: None,
            exit_code: 2,
            says: "must be in 0..=1",
        },
        Case {
            class: "2 numbers",
            what: "a bench of zero steps",
            binary: "eatrctl",
            args: &["model", "bench", "--preset", "tiny", "--steps", "0"],
            input: None,
            exit_code: 2,
            says: "must be in 1..=1000000",
        },
        Case {
            class: "3 check-config",
            what: "a task file that does not parse",
            binary: "eatrd",
            args: &["check-config", "--sim", "{input}"],
            input: Some(
                format!(
                    "{}\n[task]\nfile = \"/nonexistent/eatr-task.toml\"\n",
                    builtin_config()
                )
                .into_bytes(),
            ),
            exit_code: 1,
            says: "task.file: cannot read",
        },
        Case {
            class: "3 check-config",
            what: "the robot config on a machine without its camera (as `up` would run it)",
            binary: "eatrd",
            args: &["check-config", "{input}"],
            input: config_with(
                "device = \"/dev/video0\"",
                "device = \"/nonexistent/video9\"",
            ),
            exit_code: 1,
            says: "camera.v4l2.device: /nonexistent/video9 does not exist",
        },
        Case {
            class: "4 files",
            what: "a config field that does not exist",
            binary: "eatrd",
            args: &["check-config", "--sim", "{input}"],
            input: config_with("[camera]", "[camera]\nfps = 30"),
            exit_code: 1,
            says: "unknown field",
        },
        Case {
            class: "4 files",
            what: "17 bytes of MCAP whose record claims 2^64 - 1 bytes (panicked the reader)",
            binary: "eatrctl",
            args: &["plot", "{input}", "--joint", "0", "--out", "{dir}/p.svg"],
            input: Some(
                std::fs::read(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/../fuzz/regressions/mcap_reader/record-length-2e64"
                ))
                .unwrap(),
            ),
            exit_code: 2,
            says: "the recording has neither commands nor proprio states",
        },
        Case {
            class: "4 files",
            what: "a text file given as a recording",
            binary: "eatrctl",
            args: &["plot", "{input}", "--joint", "0", "--out", "{dir}/p.svg"],
            input: Some(b"hello".to_vec()),
            exit_code: 2,
            says: "does not start with the MCAP magic bytes",
        },
        Case {
            class: "4 files",
            what: "a text file given as weights",
            binary: "eatrctl",
            args: &["model", "info", "{input}"],
            input: Some(b"not weights at all".to_vec()),
            exit_code: 2,
            says: "is not a safetensors file",
        },
        Case {
            class: "4 files",
            what: "a candump line with a non-ASCII byte in the data (panicked the decoder)",
            binary: "eatrctl",
            args: &["can-decode", "{input}"],
            input: Some("(1700000000.000100) can0 001#7C\u{e9}D7FF4CD999800\n".into()),
            exit_code: 0,
            says: "\"kind\":\"error\"",
        },
        Case {
            class: "4 files",
            what: "a directory given as a CAN log (looped for ever)",
            binary: "eatrctl",
            args: &["can-decode", "{dir}"],
            input: None,
            exit_code: 2,
            says: "is a directory",
        },
        Case {
            class: "5 recordings",
            what: "--recover of a file that is no recording",
            binary: "eatrctl",
            args: &["record", "--recover", "{input}"],
            input: Some(b"garbage".to_vec()),
            exit_code: 2,
            says: "does not start with the MCAP magic bytes",
        },
        Case {
            class: "5 recordings",
            what: "--recover together with --out",
            binary: "eatrctl",
            args: &["record", "--recover", "{input}", "--out", "{dir}/y.mcap"],
            input: Some(b"garbage".to_vec()),
            exit_code: 2,
            says: "cannot be used with",
        },
    ]
}

/// Runs `binary ARGS` with the placeholders filled, at most 60 s.
fn run(case: &Case, dir: &Path, input: &Path) -> (Option<i32>, String) {
    let args: Vec<String> = case
        .args
        .iter()
        .map(|a| {
            a.replace("{input}", input.to_str().unwrap())
                .replace("{dir}", dir.to_str().unwrap())
        })
        .collect();
    let mut child = Command::new(bin_path(case.binary))
        .args(&args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start");
    let exited = wait_for(Duration::from_secs(60), || child.try_wait().ok().flatten());
    if exited.is_none() {
        let _ = child.kill();
    }
    let out = child.wait_with_output().expect("output");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (exited.and_then(|s| s.code()), text)
}

#[test]
fn every_hostile_input_gets_its_error_and_nothing_panics() {
    let dir = std::env::temp_dir().join(format!("eatr-hostile-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut failures = Vec::new();
    for (index, case) in cases().iter().enumerate() {
        let input: PathBuf = dir.join(format!("input-{index}"));
        if let Some(bytes) = &case.input {
            std::fs::File::create(&input)
                .and_then(|mut f| f.write_all(bytes))
                .unwrap();
        }
        let (code, text) = run(case, &dir, &input);
        let panicked = text.contains("panicked at");
        if code != Some(case.exit_code) || !text.contains(case.says) || panicked {
            failures.push(format!(
                "[{}] {}: exit {code:?} (want {}), want {:?}{}:\n{text}",
                case.class,
                case.what,
                case.exit_code,
                case.says,
                if panicked { ", and it PANICKED" } else { "" }
            ));
        }
        println!("[{}] {}: exit {code:?}", case.class, case.what);
    }
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}
