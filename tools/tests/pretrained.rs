//! The pretrained backbone on the real fetched weights (`tools/fetch-encoders.sh`, which
//! `tests/run-all.sh` runs first): EfficientNet-Lite0 features of one image at both strides
//! and the all-MiniLM-L6-v2 hidden state of an instruction equal the independent numpy
//! reference (`tools/reference/encoders_ref.py`), a network on this backbone runs a full
//! policy step, and its adapters train from demonstrations.

mod common;

use common::{compare, eatrctl, run, temp_dir, tool};
use std::path::PathBuf;
use std::process::Command;

/// Where `tools/fetch-encoders.sh` put the encoders: the same lookup as the policy's.
fn encoders() -> PathBuf {
    let dir = eatr_policy::robot::encoders_dir(None);
    assert!(
        dir.join("efficientnet-lite0.safetensors").exists()
            && dir.join("all-minilm-l6-v2/model.safetensors").exists(),
        "the pretrained encoders are not in {}: run tools/fetch-encoders.sh first (tests/run-all.sh does)",
        dir.display()
    );
    dir
}

#[test]
fn pretrained_encoders_match_the_numpy_reference() {
    let encoders = encoders();
    let dir = temp_dir("pretrained");
    let d = &dir.0;
    let image = d.join("image.safetensors");
    run(Command::new("python3")
        .arg(tool("reference/encoders_ref.py"))
        .args(["image", "--out", image.to_str().unwrap(), "--seed", "3"]));
    for stride in ["16", "32"] {
        let ours = d.join(format!("candle-{stride}.safetensors"));
        let theirs = d.join(format!("numpy-{stride}.safetensors"));
        let shown = run(eatrctl()
            .args(["model", "features", "--encoders"])
            .arg(&encoders)
            .args([
                "--image",
                image.to_str().unwrap(),
                "--stride",
                stride,
                "--out",
            ])
            .arg(&ours));
        let expected = if stride == "16" {
            "[1, 112, 15, 20]"
        } else {
            "[1, 1280, 8, 10]"
        };
        assert!(shown.contains(expected), "{shown}");
        run(Command::new("python3")
            .arg(tool("reference/encoders_ref.py"))
            .args(["vision", "--weights"])
            .arg(encoders.join("efficientnet-lite0.safetensors"))
            .args([
                "--image",
                image.to_str().unwrap(),
                "--stride",
                stride,
                "--out",
            ])
            .arg(&theirs));
        // Feature values reach |x| ~ 30; 1e-3 is a relative error around 1e-5.
        println!(
            "stride {stride}: {}",
            compare(&theirs, &ours, "1e-3").lines().last().unwrap()
        );
    }
    let text = "search for the bottle and put it in the red basket";
    let ours = d.join("candle-text.safetensors");
    let theirs = d.join("numpy-text.safetensors");
    run(eatrctl()
        .args(["model", "features", "--encoders"])
        .arg(&encoders)
        .args(["--text", text, "--out"])
        .arg(&ours));
    run(Command::new("python3")
        .arg(tool("reference/encoders_ref.py"))
        .args(["text", "--model"])
        .arg(encoders.join("all-minilm-l6-v2"))
        .args(["--text", text, "--out"])
        .arg(&theirs));
    let report = compare(&theirs, &ours, "1e-4");
    assert!(
        report.contains("ids: shape [13] max|diff| 0.000e+00"),
        "{report}"
    );
    println!("text: {}", report.lines().last().unwrap());
}

#[test]
fn a_network_on_the_pretrained_backbone_runs_a_policy_step() {
    let encoders = encoders();
    let out = run(eatrctl()
        .args([
            "model",
            "bench",
            "--preset",
            "tiny",
            "--backbone",
            "pretrained",
            "--steps",
            "3",
            "--warmup",
            "1",
            "--json",
            "--encoders",
        ])
        .arg(&encoders));
    let line = out.lines().last().unwrap();
    let report: serde_json::Value =
        serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert_eq!(report["visual_tokens_per_view"], 300, "{report}");
    assert!(
        report["backbone"]
            .as_str()
            .unwrap()
            .starts_with("pretrained(efficientnet-lite0/16"),
        "{report}"
    );
    assert!(report["p50_ms"].as_f64().unwrap() > 0.0);
}

#[test]
fn missing_encoders_are_named_with_the_command_that_fetches_them() {
    let out = eatrctl()
        .args([
            "model",
            "features",
            "--encoders",
            "/nonexistent/encoders",
            "--text",
            "hi",
            "--out",
            "/tmp/unused.safetensors",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("tools/fetch-encoders.sh"), "{stderr}");
}

/// `eatrctl train --backbone pretrained`: the encoders run once per frame, the adapters
/// `backbone.adapter.{vision,text}` train with the network, the loss falls, and the weights
/// load and drive a lockstep episode.
#[test]
fn the_pretrained_backbones_adapters_train_from_demonstrations() {
    let encoders = encoders();
    let dir = temp_dir("pretrained-train");
    let d = &dir.0;
    let (data, init, weights, log) = (
        d.join("demo"),
        d.join("init.safetensors"),
        d.join("trained.safetensors"),
        d.join("train.jsonl"),
    );
    let arg = |p: &PathBuf| p.to_str().expect("UTF-8 temporary paths").to_string();
    if !eatr_sim::mujoco_available() {
        eprintln!("built without MuJoCo: no demonstrations to train on");
        return;
    }
    run(eatrctl().args([
        "demo",
        "--episodes",
        "1",
        "--seed",
        "1",
        "--out",
        &arg(&data),
    ]));
    run(eatrctl().args([
        "model",
        "init",
        "--preset",
        "tiny",
        "--backbone",
        "pretrained",
        "--stride",
        "32",
        "--seed",
        "3",
        "--out",
        &arg(&init),
    ]));
    let said = run(eatrctl()
        .args([
            "train",
            "--dataset",
            &arg(&data),
            "--preset",
            "tiny",
            "--init",
            &arg(&init),
            "--steps",
            "100",
            "--batch",
            "8",
            "--lr",
            "1e-3",
            "--seed",
            "0",
            "--log",
            &arg(&log),
            "--out",
            &arg(&weights),
            "--encoders",
        ])
        .arg(&encoders));
    println!("{said}");
    let losses: Vec<f64> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|line| {
            let json: serde_json::Value = serde_json::from_str(line).unwrap();
            json["loss"].as_f64().unwrap()
        })
        .collect();
    assert_eq!(losses.len(), 100, "one log line per step");
    // As the seeded backbone's smoke run: 100 steps lower the loss clearly.
    let first = losses[..10].iter().sum::<f64>() / 10.0;
    let last = losses[90..].iter().sum::<f64>() / 10.0;
    assert!(last < 0.9 * first, "loss {first:.4} -> {last:.4}");
    // The adapters are in the file and moved; the backbone is the one they belong to.
    let device = candle_core::Device::Cpu;
    let before = eatr_policy::net::WeightsFile::read(&init, &device).unwrap();
    let after = eatr_policy::net::WeightsFile::read(&weights, &device).unwrap();
    for name in [
        "backbone.adapter.vision.weight",
        "backbone.adapter.vision.bias",
        "backbone.adapter.text.weight",
        "backbone.adapter.text.bias",
    ] {
        let values = |file: &eatr_policy::net::WeightsFile| {
            file.tensors[name]
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        assert_ne!(values(&before), values(&after), "{name} trained");
    }
    let backbone = &after.metadata[eatr_policy::net::file::BACKBONE_KEY];
    assert!(
        backbone.contains("pretrained") && backbone.contains("32"),
        "{backbone}"
    );
    let out = run(eatrctl()
        .args([
            "sim",
            "episode",
            "--policy",
            "model",
            "--weights",
            &arg(&weights),
            "--seed",
            "1",
            "--timeout-s",
            "1",
            "--json",
            "--encoders",
        ])
        .arg(&encoders));
    let json: serde_json::Value = out
        .lines()
        .find(|line| line.starts_with('{'))
        .map(|line| serde_json::from_str(line).unwrap())
        .unwrap_or_else(|| panic!("no episode: {out}"));
    assert!(
        json["chunks_accepted"].as_u64().unwrap() > 0,
        "the trained network drives the executor: {json}"
    );
}
