//! When eatr-sim is built with MuJoCo (`--features eatr-sim/mujoco`), eatrd links
//! libmujoco.so.3.17.0: give the binary its directory as their run path, so they start from
//! anywhere (tests spawn them; the HIL VM runs them without LD_LIBRARY_PATH). Without the
//! feature eatr-sim passes nothing and this does nothing.
fn main() {
    println!("cargo::rerun-if-env-changed=DEP_EATR_MUJOCO_LIB_DIR");
    if let Ok(dir) = std::env::var("DEP_EATR_MUJOCO_LIB_DIR") {
        println!("cargo::rustc-link-arg-bins=-Wl,-rpath,{dir}");
    }
}
