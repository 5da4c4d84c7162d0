//! POLICY-SPEC parity of the network in this process — on the kernels `auto` picks here:
//! NEON on aarch64 (run under qemu-aarch64 by `tests/aarch64.sh` in CI), AVX-512 or AVX2 on
//! x86-64 — against the numpy reference (`tools/reference/eatr_ref.py`, float64) on the
//! same seeded `tiny` weights and random inputs, every variant, batch 2. The same check as
//! `tools/tests/model_parity.rs` without `eatrctl`, so it runs wherever this crate builds.
//!
//! The reference is the host's `python3` with numpy (under qemu-user, a host binary started
//! by the emulated test runs natively).

use candle_core::{DType, Device, Tensor};
use eatr_policy::net::file::write_tensors;
use eatr_policy::net::{
    init_weights, kernels, BackboneConfig, EatrStereo, KernelPath, NetConfig, Normalisation,
    Observation, Preset, Scope, Variant, WeightsFile,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn reference() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/reference/eatr_ref.py")
}

fn python(args: &[&str]) -> String {
    let out = Command::new("python3")
        .arg(reference())
        .args(args)
        .output()
        .expect("python3 (with numpy) runs the reference");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "eatr_ref.py {args:?} failed:\n{text}");
    text
}

/// What `eatrctl model eval` writes: C, r, h, C_routed (where the variant has them), v, chunk.
fn evaluate(config: &NetConfig, weights: &Path, inputs: &Path, out: &Path) {
    let device = Device::Cpu;
    let file = WeightsFile::read(weights, &device).unwrap();
    let net = EatrStereo::load(config, &Scope::from_tensors(file.tensors, &device)).unwrap();
    let inputs = WeightsFile::read(inputs, &device).unwrap().tensors;
    let get = |name: &str| -> &Tensor { &inputs[name] };
    let obs = Observation {
        m: get("M"),
        a: get("A"),
        l: get("L"),
        s: get("S"),
    };
    net.check(&obs).unwrap();
    let ctx = net.step_context(&obs).unwrap();
    let mut outputs = BTreeMap::new();
    for (name, tensor) in [
        ("C", &ctx.c),
        ("r", &ctx.r),
        ("h", &ctx.h),
        ("C_routed", &ctx.c_routed),
    ] {
        if let Some(t) = tensor {
            outputs.insert(name.to_string(), t.clone());
        }
    }
    let tau = get("tau").to_dtype(DType::I64).unwrap();
    outputs.insert("v".into(), net.velocity(&ctx, get("x"), &tau).unwrap());
    outputs.insert("chunk".into(), net.sample(&ctx, get("noise")).unwrap());
    write_tensors(out, &outputs, &BTreeMap::new()).unwrap();
}

#[test]
fn the_network_on_this_cpus_kernels_matches_the_numpy_reference() {
    let path = kernels::selected().expect("EATR_POLICY_KERNELS usable");
    if std::env::var_os(kernels::KERNELS_ENV).is_none() {
        assert_eq!(path, KernelPath::best_here());
        #[cfg(target_arch = "aarch64")]
        assert_eq!(path, KernelPath::Neon);
    }
    let dir = std::env::temp_dir().join(format!("eatr-policy-parity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = |name: String| dir.join(name).to_str().unwrap().to_string();
    // (tokens per view, text tokens, seed): odd counts off every lane grid, and the 15 x 20
    // grid of the stereo fusion's RoPE.
    let input_sets = [(12, 5, 1), (300, 9, 2), (7, 1, 3)];
    for (tokens, text, seed) in input_sets {
        python(&[
            "inputs",
            "--out",
            &file(format!("in-{tokens}.safetensors")),
            "--batch",
            "2",
            "--tokens",
            &tokens.to_string(),
            "--text-tokens",
            &text.to_string(),
            "--seed",
            &seed.to_string(),
        ]);
    }
    for (v, name) in eatr_rt_config::MODEL_VARIANTS.iter().enumerate() {
        let variant: Variant = name.parse().unwrap();
        let config = NetConfig::preset(variant, Preset::Tiny);
        let weights = dir.join(format!("{name}.safetensors"));
        let init = init_weights(
            &config,
            &BackboneConfig::seeded(0),
            &Normalisation::identity(config.state_dim, config.action_dim),
            21 + v as u64,
        )
        .unwrap();
        WeightsFile::write(&weights, &init.tensors, &init.metadata).unwrap();
        for (tokens, _, _) in input_sets {
            let inputs = dir.join(format!("in-{tokens}.safetensors"));
            let ours = file(format!("{name}-{tokens}-{path}.safetensors"));
            let theirs = file(format!("{name}-{tokens}-numpy.safetensors"));
            evaluate(&config, &weights, &inputs, Path::new(&ours));
            python(&[
                "eval",
                "--weights",
                weights.to_str().unwrap(),
                "--inputs",
                inputs.to_str().unwrap(),
                "--out",
                &theirs,
            ]);
            let report = python(&[
                "compare",
                "--reference",
                &theirs,
                "--candidate",
                &ours,
                "--tolerance",
                "1e-4",
            ]);
            assert!(report.lines().any(|l| l.starts_with("chunk:")), "{report}");
            println!(
                "{name} N={tokens} ({path}): {}",
                report.lines().last().unwrap_or("")
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
