//! With the `mujoco` feature: checks that MUJOCO_DYNAMIC_LINK_DIR holds libmujoco.so (with a
//! message that says how to get it), and links the library into OUT_DIR so that `cargo run` and
//! `cargo test` of every crate that uses eatr-sim find it at run time (cargo puts build-script
//! search paths on the dynamic-library path only when they lie inside the target directory).
//! It also passes the directory on (`DEP_EATR_MUJOCO_LIB_DIR`) so that binaries that use
//! eatr-sim can carry it as their run path. Without the feature it does nothing.

use std::path::{Path, PathBuf};

const HOW: &str = "run `export MUJOCO_DYNAMIC_LINK_DIR=\"$(tools/fetch-mujoco.sh)\"` \
                   (MuJoCo 3.17.0 from the PyPI wheel) and build again";

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_none() {
        return;
    }
    let dir = match std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        Ok(dir) if !dir.is_empty() => PathBuf::from(dir),
        _ => fail(&format!(
            "eatr-sim's `mujoco` feature needs libmujoco, and MUJOCO_DYNAMIC_LINK_DIR is not set: {HOW}"
        )),
    };
    let link = dir.join("libmujoco.so");
    let real = match std::fs::canonicalize(&link) {
        Ok(real) => real,
        Err(e) => fail(&format!("{} is missing ({e}): {HOW}", link.display())),
    };
    println!("cargo::rerun-if-changed={}", real.display());
    let out =
        PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR")).join("mujoco-lib");
    std::fs::create_dir_all(&out).unwrap_or_else(|e| fail(&format!("{}: {e}", out.display())));
    let file_name = real.file_name().expect("a canonical file path has a name");
    symlink(&real, &out.join(file_name));
    symlink(&real, &out.join("libmujoco.so"));
    println!("cargo::rustc-link-search=native={}", out.display());
    // This crate's tests and examples find the library wherever they are started from; the
    // binaries of crates that use eatr-sim add the same run path from DEP_EATR_MUJOCO_LIB_DIR.
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
    println!("cargo::metadata=lib_dir={}", dir.display());
}

fn symlink(target: &Path, at: &Path) {
    let _ = std::fs::remove_file(at);
    std::os::unix::fs::symlink(target, at).unwrap_or_else(|e| {
        fail(&format!(
            "cannot link {} to {}: {e}",
            at.display(),
            target.display()
        ))
    });
}

fn fail(message: &str) -> ! {
    eprintln!("eatr-sim: error: {message}");
    panic!("eatr-sim: {message}");
}
