//! Helpers of the tests that drive `eatrctl model` and the python references.

#![allow(dead_code)] // each test file uses its own subset

/// One `#[test]` per network variant, `$test` calling `$check(variant, args...)`, and the test
/// `$every` that the list is exactly `MODEL_VARIANTS` (a new or renamed variant fails it). One
/// test per variant, so that libtest runs the slow per-variant checks two at a time.
#[allow(unused_macros)] // only the per-variant files use it
macro_rules! per_variant_tests {
    ($check:ident, $every:ident; $($test:ident: $variant:literal $(, $arg:expr)*;)*) => {
        $(
            #[test]
            fn $test() {
                $check($variant $(, $arg)*);
            }
        )*

        #[test]
        fn $every() {
            let tested = [$($variant),*];
            assert_eq!(
                tested,
                eatr_rt_config::MODEL_VARIANTS,
                "a variant without its test in this file, or one renamed"
            );
        }
    };
}

use std::path::{Path, PathBuf};
use std::process::Command;

/// A file under `tools/` (`reference/eatr_ref.py`, ...).
pub fn tool(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(name)
}

/// The built-in config with its own service prefix (and iceoryx2 prefix, when given), written
/// to a temporary file: a system nobody runs.
pub fn config_with_prefixes(service_prefix: &str, iceoryx2_prefix: Option<&str>) -> PathBuf {
    let mut text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/humanoid-33dof.toml"
    ))
    .unwrap()
    .replacen(
        "service_prefix = \"eatr\"",
        &format!("service_prefix = \"{service_prefix}\""),
        1,
    );
    if let Some(iceoryx2_prefix) = iceoryx2_prefix {
        text = text.replacen(
            "iceoryx2_prefix = \"iox2_\"",
            &format!("iceoryx2_prefix = \"{iceoryx2_prefix}\""),
            1,
        );
    }
    let path = std::env::temp_dir().join(format!("{service_prefix}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// `tools/reference/eatr_ref.py`.
pub fn reference() -> PathBuf {
    tool("reference/eatr_ref.py")
}

pub fn eatrctl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_eatrctl"))
}

/// Runs `cmd`, panics with its output unless it succeeds, returns stdout + stderr.
pub fn run(cmd: &mut Command) -> String {
    let out = cmd.output().expect("spawn");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{cmd:?} failed:\n{text}");
    text
}

/// `eatrctl model init --variant VARIANT --preset tiny [--seed SEED] --out OUT`.
pub fn init_tiny(variant: &str, seed: Option<u64>, out: &Path) {
    let seed = seed.map(|s| s.to_string());
    run(eatrctl()
        .args(["model", "init", "--variant", variant, "--preset", "tiny"])
        .args(seed.iter().flat_map(|s| ["--seed", s.as_str()]))
        .arg("--out")
        .arg(out));
}

/// A temporary directory removed when dropped.
pub struct Dir(pub PathBuf);

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub fn temp_dir(tag: &str) -> Dir {
    let dir = std::env::temp_dir().join(format!("eatr-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    Dir(dir)
}

/// `eatr_ref.py compare`: every tensor of `reference` within `tolerance` of `candidate`.
pub fn compare(reference_file: &Path, candidate: &Path, tolerance: &str) -> String {
    run(Command::new("python3")
        .arg(reference())
        .arg("compare")
        .arg("--reference")
        .arg(reference_file)
        .arg("--candidate")
        .arg(candidate)
        .args(["--tolerance", tolerance]))
}
