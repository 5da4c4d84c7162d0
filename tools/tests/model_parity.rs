//! POLICY-SPEC parity: `eatrctl model eval` (candle, f32) against the independent numpy
//! reference (`tools/reference/eatr_ref.py`, float64) on the same seeded weights and random
//! inputs, for every variant, batch 2, several token counts (including the 15 x 20 grid the
//! stereo fusion's 2-D RoPE uses), on every kernel path this machine runs (AVX-512, AVX2,
//! candle; NEON is covered under qemu-aarch64 by `policy/tests/numpy_parity.rs`). Every
//! output must agree within 1e-4.

#[macro_use]
mod common;

use common::{compare, eatrctl, init_tiny, reference, run, temp_dir};
use eatr_policy::net::KernelPath;
use eatr_rt_config::MODEL_VARIANTS as VARIANTS;
use std::path::Path;
use std::process::Command;

/// `eatrctl model eval` with `EATR_POLICY_KERNELS=kernels`; returns what it printed.
fn model_eval(weights: &Path, inputs: &Path, out: &Path, kernels: &str) -> String {
    run(eatrctl()
        .env("EATR_POLICY_KERNELS", kernels)
        .args(["model", "eval", "--weights"])
        .arg(weights)
        .arg("--inputs")
        .arg(inputs)
        .arg("--out")
        .arg(out))
}

/// One variant's outputs on three input sets, by the widest kernel path and by every path this
/// CPU runs, against the reference (one test per variant, so CI checks two at a time).
fn parity_of(variant: &str) {
    let v = VARIANTS
        .iter()
        .position(|&known| known == variant)
        .unwrap_or_else(|| panic!("{variant} is not a variant"));
    let dir = temp_dir(&format!("parity-{variant}"));
    let d = &dir.0;
    // (tokens per view, text tokens, seed)
    let input_sets = [(12, 5, 1), (300, 9, 2), (7, 1, 3)];
    for (tokens, text, seed) in input_sets {
        let inputs = d.join(format!("in-{tokens}.safetensors"));
        run(Command::new("python3").arg(reference()).args([
            "inputs",
            "--out",
            inputs.to_str().unwrap(),
            "--batch",
            "2",
            "--tokens",
            &tokens.to_string(),
            "--text-tokens",
            &text.to_string(),
            "--seed",
            &seed.to_string(),
        ]));
    }
    let weights = d.join(format!("{variant}.safetensors"));
    init_tiny(variant, Some(11 + v as u64), &weights);
    for (tokens, _, _) in input_sets {
        let inputs = d.join(format!("in-{tokens}.safetensors"));
        let ours = d.join(format!("{variant}-{tokens}-candle.safetensors"));
        let theirs = d.join(format!("{variant}-{tokens}-numpy.safetensors"));
        run(Command::new("python3").arg(reference()).args([
            "eval",
            "--weights",
            weights.to_str().unwrap(),
            "--inputs",
            inputs.to_str().unwrap(),
            "--out",
            theirs.to_str().unwrap(),
        ]));
        // `auto` names the widest path; every path this CPU runs, forced by name.
        let said = model_eval(&weights, &inputs, &ours, "auto");
        let best = KernelPath::best_here();
        assert!(said.contains(&format!("(kernels: {best})")), "{said}");
        let report = compare(&theirs, &ours, "1e-4");
        let expected: &[&str] = match variant {
            "cvat-flat" | "stereo-route" | "eatr" => {
                &["C:", "r:", "h:", "C_routed:", "v:", "chunk:"]
            }
            "main-xattn" | "cvat" => &["C:", "v:", "chunk:"],
            _ => &["v:", "chunk:"],
        };
        for name in expected {
            assert!(
                report.lines().any(|l| l.starts_with(name)),
                "{variant} N={tokens}: no `{name}` compared:\n{report}"
            );
        }
        println!(
            "{variant} N={tokens}, auto ({best}): {}",
            report.lines().last().unwrap_or("")
        );
        for path in KernelPath::runnable_here() {
            let forced = d.join(format!("{variant}-{tokens}-{path}.safetensors"));
            let said = model_eval(&weights, &inputs, &forced, path.name());
            assert!(said.contains(&format!("(kernels: {path})")), "{said}");
            let report = compare(&theirs, &forced, "1e-4");
            println!(
                "{variant} N={tokens}, EATR_POLICY_KERNELS={path}: {}",
                report.lines().last().unwrap_or("")
            );
        }
    }
}

per_variant_tests! {
    parity_of, every_variant_has_its_parity_test;
    candle_matches_the_numpy_reference_for_mono: "mono";
    candle_matches_the_numpy_reference_for_wide: "wide";
    candle_matches_the_numpy_reference_for_gr00t: "gr00t";
    candle_matches_the_numpy_reference_for_stereopolicy: "stereopolicy";
    candle_matches_the_numpy_reference_for_main_xattn: "main-xattn";
    candle_matches_the_numpy_reference_for_cvat: "cvat";
    candle_matches_the_numpy_reference_for_cvat_flat: "cvat-flat";
    candle_matches_the_numpy_reference_for_stereo_route: "stereo-route";
    candle_matches_the_numpy_reference_for_eatr: "eatr";
}

#[test]
fn a_bad_or_unrunnable_kernels_value_is_an_error_before_anything_runs() {
    let dir = temp_dir("kernels-env");
    let d = &dir.0;
    let weights = d.join("w.safetensors");
    init_tiny("eatr", None, &weights);
    let inputs = d.join("in.safetensors");
    run(Command::new("python3")
        .arg(reference())
        .args(["inputs", "--out"])
        .arg(&inputs));
    // One path this CPU cannot run: NEON on x86-64, AVX2 on aarch64.
    let foreign = KernelPath::ALL
        .into_iter()
        .find(|p| !p.runs_here())
        .expect("no CPU runs every ISA");
    for (value, says) in [
        (
            "avx3",
            "EATR_POLICY_KERNELS=\"avx3\" is not one of auto, candle, avx512, avx2, neon",
        ),
        (foreign.name(), "this CPU cannot run the"),
    ] {
        let out = d.join("out.safetensors");
        for args in [
            vec!["model", "eval", "--weights"],
            vec![
                "model",
                "bench",
                "--preset",
                "tiny",
                "--steps",
                "1",
                "--warmup",
                "0",
                "--weights",
            ],
        ] {
            let result = eatrctl()
                .env("EATR_POLICY_KERNELS", value)
                .args(&args)
                .arg(&weights)
                .args(
                    [
                        "--inputs",
                        inputs.to_str().unwrap(),
                        "--out",
                        out.to_str().unwrap(),
                    ]
                    .iter()
                    .take(if args[1] == "eval" { 4 } else { 0 }),
                )
                .output()
                .unwrap();
            let stderr = String::from_utf8_lossy(&result.stderr);
            assert_eq!(result.status.code(), Some(2), "{value} {args:?}: {stderr}");
            assert!(stderr.contains(says), "{value} {args:?}: {stderr}");
            assert!(!out.exists(), "{value}: eval wrote output");
        }
    }
}

#[test]
fn a_weights_file_written_by_another_implementation_evaluates_by_names_and_shapes() {
    // numpy writes the file (its own safetensors writer, no eatr metadata): only POLICY-SPEC's
    // names and shapes connect the two implementations.
    let dir = temp_dir("foreign");
    let d = &dir.0;
    let ours = d.join("eatrctl.safetensors");
    let foreign = d.join("numpy-written.safetensors");
    let inputs = d.join("in.safetensors");
    init_tiny("eatr", None, &ours);
    run(Command::new("python3")
        .arg(reference())
        .args(["rewrite", "--seed", "9", "--weights"])
        .arg(&ours)
        .arg("--out")
        .arg(&foreign));
    run(Command::new("python3")
        .arg(reference())
        .args(["inputs", "--tokens", "20", "--out"])
        .arg(&inputs));
    let (candle, numpy) = (d.join("candle.safetensors"), d.join("numpy.safetensors"));
    // Without --variant/--preset the file says nothing about itself: a clear refusal.
    let out = eatrctl()
        .args(["model", "eval", "--weights"])
        .arg(&foreign)
        .arg("--inputs")
        .arg(&inputs)
        .arg("--out")
        .arg(&candle)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("give --variant and --preset"));
    run(eatrctl()
        .args([
            "model",
            "eval",
            "--variant",
            "eatr",
            "--preset",
            "tiny",
            "--weights",
        ])
        .arg(&foreign)
        .arg("--inputs")
        .arg(&inputs)
        .arg("--out")
        .arg(&candle));
    run(Command::new("python3")
        .arg(reference())
        .args(["eval", "--variant", "eatr", "--preset", "tiny", "--weights"])
        .arg(&foreign)
        .arg("--inputs")
        .arg(&inputs)
        .arg("--out")
        .arg(&numpy));
    let report = compare(&numpy, &candle, "1e-4");
    println!("foreign weights: {}", report.lines().last().unwrap_or(""));
}

#[test]
fn a_wrong_or_missing_tensor_is_named_with_both_shapes() {
    let dir = temp_dir("wrongshape");
    let weights = dir.0.join("tiny.safetensors");
    init_tiny("mono", None, &weights);
    let inputs = dir.0.join("in.safetensors");
    run(Command::new("python3").arg(reference()).args([
        "inputs",
        "--out",
        inputs.to_str().unwrap(),
    ]));
    let eval = |variant: &str, preset: &str| {
        let out = eatrctl()
            .args([
                "model",
                "eval",
                "--variant",
                variant,
                "--preset",
                preset,
                "--weights",
            ])
            .arg(&weights)
            .arg("--inputs")
            .arg(&inputs)
            .arg("--out")
            .arg(dir.0.join("out.safetensors"))
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let (code, stderr) = eval("mono", "cpu");
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("has shape [64], expected [256]") && stderr.contains("ctx.ln.weight"),
        "{stderr}"
    );
    let (code, stderr) = eval("eatr", "tiny");
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("tensor `cvat.ln_q.weight` is missing") && stderr.contains("[64]"),
        "{stderr}"
    );
    assert!(
        !dir.0.join("out.safetensors").exists(),
        "a failed eval wrote output"
    );
}

/// The header as JSON (its key order is not fixed) and the data section.
fn split_safetensors(bytes: &[u8]) -> (serde_json::Value, &[u8]) {
    let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = serde_json::from_slice(&bytes[8..8 + len]).expect("header JSON");
    (header, &bytes[8 + len..])
}

#[test]
fn init_is_reproducible_from_its_seed() {
    let dir = temp_dir("seeded");
    let write = |name: &str, seed: u64| {
        let path = dir.0.join(name);
        init_tiny("eatr", Some(seed), &path);
        std::fs::read(path).unwrap()
    };
    let (a, b, c) = (
        write("a.safetensors", 5),
        write("b.safetensors", 5),
        write("c.safetensors", 6),
    );
    let (header_a, data_a) = split_safetensors(&a);
    let (header_b, data_b) = split_safetensors(&b);
    let (_, data_c) = split_safetensors(&c);
    assert_eq!(header_a, header_b, "the same seed wrote different headers");
    assert!(data_a == data_b, "the same seed wrote different tensors");
    assert!(data_a != data_c, "different seeds wrote the same tensors");
}
