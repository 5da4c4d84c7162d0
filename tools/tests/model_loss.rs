//! The training objective against the independent numpy reference: `eatrctl model loss`
//! (candle, f32, the differentiable path) gives the loss, `x_t` and `v` of
//! `tools/reference/eatr_ref.py loss` (float64) within 1e-4, and its gradients — one for
//! every trainable tensor of every variant — agree with central finite differences of the
//! reference's objective (`eatr_ref.py gradcheck`: a random direction per tensor and, for the
//! method's variant, the largest entries of each gradient; relative 1e-3 of the gradient's
//! scale).

#[macro_use]
mod common;

use common::{compare, eatrctl, init_tiny, reference, run, temp_dir};
use eatr_rt_config::MODEL_VARIANTS as VARIANTS;
use std::path::Path;
use std::process::Command;

fn python(args: &[&str]) -> String {
    run(Command::new("python3").arg(reference()).args(args))
}

fn path(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

/// `eatrctl model loss` of `weights` on `inputs`, its outputs in `out` and its gradients in
/// `grads`; what it printed.
fn eatrctl_loss(weights: &Path, inputs: &Path, out: &Path, grads: &Path) -> String {
    run(eatrctl().args([
        "model",
        "loss",
        "--weights",
        path(weights),
        "--inputs",
        path(inputs),
        "--out",
        path(out),
        "--grads",
        path(grads),
    ]))
}

/// The finite-difference check of one variant's gradients: every tensor along a random
/// direction, and at the `elements` largest entries of each. The method's variant (`eatr`) is
/// checked at two entries per tensor as well; the others along the direction only, a third of
/// the objective evaluations (one test per variant, so CI checks two at a time).
fn check_variant(variant: &str, elements: usize) {
    let v = VARIANTS
        .iter()
        .position(|&known| known == variant)
        .unwrap_or_else(|| panic!("{variant} is not a variant"));
    let dir = temp_dir(&format!("loss-{variant}"));
    let d = &dir.0;
    let inputs = d.join("in.safetensors");
    python(&[
        "inputs",
        "--objective",
        "--out",
        path(&inputs),
        "--batch",
        "2",
        "--tokens",
        "12",
        "--text-tokens",
        "5",
        "--seed",
        "4",
    ]);
    let weights = d.join(format!("{variant}.safetensors"));
    init_tiny(variant, Some(21 + v as u64), &weights);
    let ours = d.join(format!("{variant}-candle.safetensors"));
    let grads = d.join(format!("{variant}-grads.safetensors"));
    let theirs = d.join(format!("{variant}-numpy.safetensors"));
    let said = eatrctl_loss(&weights, &inputs, &ours, &grads);
    assert!(said.contains("loss "), "{said}");
    python(&[
        "loss",
        "--weights",
        path(&weights),
        "--inputs",
        path(&inputs),
        "--out",
        path(&theirs),
    ]);
    let report = compare(&theirs, &ours, "1e-4");
    for name in ["loss:", "x_t:", "v:"] {
        assert!(
            report.lines().any(|l| l.starts_with(name)),
            "{variant}: no `{name}` compared:\n{report}"
        );
    }
    // gradcheck fails (exit 1) on any disagreement, a trainable tensor without a
    // gradient, or a gradient for a tensor the weights lack.
    let checked = python(&[
        "gradcheck",
        "--weights",
        path(&weights),
        "--inputs",
        path(&inputs),
        "--grads",
        path(&grads),
        "--elements",
        &elements.to_string(),
    ]);
    println!(
        "{variant}: {} | {}",
        report.lines().last().unwrap_or(""),
        checked.trim()
    );
}

per_variant_tests! {
    check_variant, every_variant_has_its_gradient_test;
    loss_and_gradients_of_mono_match_the_reference: "mono", 0;
    loss_and_gradients_of_wide_match_the_reference: "wide", 0;
    loss_and_gradients_of_gr00t_match_the_reference: "gr00t", 0;
    loss_and_gradients_of_stereopolicy_match_the_reference: "stereopolicy", 0;
    loss_and_gradients_of_main_xattn_match_the_reference: "main-xattn", 0;
    loss_and_gradients_of_cvat_match_the_reference: "cvat", 0;
    loss_and_gradients_of_cvat_flat_match_the_reference: "cvat-flat", 0;
    loss_and_gradients_of_stereo_route_match_the_reference: "stereo-route", 0;
    loss_and_gradients_of_eatr_match_the_reference: "eatr", 2;
}

#[test]
fn a_corrupted_gradient_fails_the_check() {
    // The check itself must be able to fail: one gradient entry changed by 1% of the
    // tensor's largest gradient is caught.
    let dir = temp_dir("loss-neg");
    let d = &dir.0;
    let inputs = d.join("in.safetensors");
    python(&["inputs", "--objective", "--out", path(&inputs)]);
    let weights = d.join("w.safetensors");
    init_tiny("eatr", None, &weights);
    let out = d.join("o.safetensors");
    let grads = d.join("g.safetensors");
    eatrctl_loss(&weights, &inputs, &out, &grads);
    let corrupted = d.join("g-bad.safetensors");
    let script = format!(
        "import sys; sys.path.insert(0, {dir:?}); import eatr_ref as r; import numpy as np\n\
         g, _ = r.read_safetensors({src:?}); g = {{k: v.copy() for k, v in g.items()}}\n\
         t = g['router.mlp.fc1.weight']; i = np.argmax(np.abs(t)); \
         t.flat[i] += 0.01 * np.abs(t).max()\n\
         r.write_safetensors({dst:?}, g)\n",
        dir = reference().parent().unwrap().to_str().unwrap(),
        src = path(&grads),
        dst = path(&corrupted),
    );
    run(Command::new("python3").args(["-c", &script]));
    let result = Command::new("python3")
        .arg(reference())
        .args([
            "gradcheck",
            "--weights",
            path(&weights),
            "--inputs",
            path(&inputs),
        ])
        .args(["--grads", path(&corrupted)])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert_eq!(result.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains("router.mlp.fc1.weight") && stdout.contains("FAIL"),
        "{stdout}"
    );
}

#[test]
fn bad_objective_inputs_are_refused_with_the_input_named() {
    let dir = temp_dir("loss-bad");
    let d = &dir.0;
    let weights = d.join("w.safetensors");
    init_tiny("eatr", None, &weights);
    // `eval`'s inputs have no `actions` or `t`.
    let eval_inputs = d.join("eval-in.safetensors");
    python(&["inputs", "--out", path(&eval_inputs)]);
    // t outside [0, 1).
    let out_of_range = d.join("t-out.safetensors");
    let good = d.join("in.safetensors");
    python(&["inputs", "--objective", "--out", path(&good)]);
    let script = format!(
        "import sys; sys.path.insert(0, {dir:?}); import eatr_ref as r; import numpy as np\n\
         x, _ = r.read_safetensors({src:?}); x = {{k: v.copy() for k, v in x.items()}}\n\
         x['t'][1] = 1.5\n\
         r.write_safetensors({dst:?}, x)\n",
        dir = reference().parent().unwrap().to_str().unwrap(),
        src = path(&good),
        dst = path(&out_of_range),
    );
    run(Command::new("python3").args(["-c", &script]));
    for (inputs, says) in [
        (&eval_inputs, "`actions`"),
        (&out_of_range, "input `t`[1] = 1.5 is outside [0, 1)"),
    ] {
        let out = d.join("o.safetensors");
        let result = eatrctl()
            .args(["model", "loss", "--weights", path(&weights), "--inputs"])
            .arg(inputs)
            .args(["--out", path(&out)])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert_eq!(result.status.code(), Some(2), "{stderr}");
        assert!(stderr.contains(says), "{stderr}");
        assert!(!out.exists(), "a refused run wrote output");
    }
}
