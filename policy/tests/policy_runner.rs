//! The observation → chunk path of `EatrPolicy` on a seeded `tiny` network of the default
//! robot: deterministic for a noise seed, instruction tokenised once per change, outputs in
//! the robot's units around the home pose, bad observations refused with a reason.

use eatr_policy::net::policy::{init_weights, EatrPolicy};
use eatr_policy::net::{BackboneConfig, Image, Preset, Variant, WeightsFile};
use eatr_policy::robot::{robot_net_config, robot_normalisation, state_vector};
use eatr_rt_config::Config;
use std::path::PathBuf;

fn weights(tag: &str) -> (PathBuf, Config) {
    let config = Config::load(None).unwrap();
    let net = robot_net_config(Variant::Eatr, Preset::Tiny, &config.robot);
    let init = init_weights(
        &net,
        &BackboneConfig::seeded(4),
        &robot_normalisation(&config.robot),
        4,
    )
    .unwrap();
    let path = std::env::temp_dir().join(format!(
        "eatr-runner-{tag}-{}.safetensors",
        std::process::id()
    ));
    WeightsFile::write(&path, &init.tensors, &init.metadata).unwrap();
    (path, config)
}

fn view(phase: u8) -> Vec<u8> {
    (0..320 * 240 * 3)
        .map(|i| (i as u8).wrapping_mul(7).wrapping_add(phase))
        .collect()
}

#[test]
fn a_chunk_is_deterministic_denormalised_and_cached_per_instruction() {
    let (path, config) = weights("chunk");
    let nowhere = std::path::Path::new("/nonexistent");
    let mut a = EatrPolicy::load(&path, 7, nowhere).unwrap();
    let mut b = EatrPolicy::load(&path, 7, nowhere).unwrap();
    let _ = std::fs::remove_file(&path);
    assert_eq!(a.model_id(), "eatr-tiny");
    assert!(a.set_instruction("pick up the bottle").unwrap());
    assert!(
        !a.set_instruction("pick up the bottle").unwrap(),
        "re-tokenised an unchanged instruction"
    );
    assert!(b.set_instruction("pick up the bottle").unwrap());

    let home: Vec<f32> = config
        .robot
        .joints
        .iter()
        .map(|j| j.home_rad as f32)
        .collect();
    let mut state = vec![0f32; config.robot.state_dim()];
    state_vector(&config.robot, &home, [1.0, 0.0, 0.0, 0.0], &mut state);
    let history = vec![state; 6];
    let (left, right) = (view(0), view(9));
    let primary = Image::new(320, 240, &left).unwrap();
    let auxiliary = Image::new(320, 240, &right).unwrap();
    let (mut first, mut second) = (vec![0f32; 30 * 33], vec![0f32; 30 * 33]);
    a.infer(&primary, &auxiliary, &history, &mut first).unwrap();
    b.infer(&primary, &auxiliary, &history, &mut second)
        .unwrap();
    assert_eq!(first, second, "the same noise seed gave different chunks");
    let mut third = vec![0f32; 30 * 33];
    a.infer(&primary, &auxiliary, &history, &mut third).unwrap();
    assert_ne!(first, third, "the sampler drew the same noise twice");

    // Denormalised: every target is mean + std * x with std a tenth of the half range, so
    // it stays within a few half-ranges of home, in rad.
    for (k, row) in first.chunks_exact(33).enumerate() {
        for (j, (target, joint)) in row.iter().zip(&config.robot.joints).enumerate() {
            let half = (joint.limits.pos_max_rad - joint.limits.pos_min_rad) / 2.0;
            assert!(target.is_finite());
            assert!(
                (f64::from(*target) - joint.home_rad).abs() < 2.0 * half,
                "step {k} joint {j}: {target} far from home {}",
                joint.home_rad
            );
        }
    }
}

#[test]
fn a_bad_observation_is_refused_with_the_reason() {
    let (path, config) = weights("bad");
    let mut policy = EatrPolicy::load(&path, 0, std::path::Path::new("/nonexistent")).unwrap();
    let _ = std::fs::remove_file(&path);
    let left = view(0);
    let image = Image::new(320, 240, &left).unwrap();
    let mut out = vec![0f32; 30 * 33];
    let history = vec![vec![0f32; config.robot.state_dim()]; 6];
    let err = policy
        .infer(&image, &image, &history, &mut out)
        .unwrap_err();
    assert!(err.to_string().contains("no instruction set"), "{err}");
    policy.set_instruction("go").unwrap();
    let short = vec![vec![0f32; config.robot.state_dim()]; 5];
    let err = policy.infer(&image, &image, &short, &mut out).unwrap_err();
    assert!(
        err.to_string()
            .contains("history must be 6 states of 37 values"),
        "{err}"
    );
    let err = policy
        .infer(&image, &image, &history, &mut out[..10])
        .unwrap_err();
    assert!(err.to_string().contains("the chunk has 990"), "{err}");
}

#[test]
fn a_pretrained_network_without_encoders_says_how_to_fetch_them() {
    let config = Config::load(None).unwrap();
    let net = robot_net_config(Variant::Eatr, Preset::Tiny, &config.robot);
    let backbone = BackboneConfig::Pretrained {
        stride: 16,
        max_text_tokens: 32,
    };
    let init = init_weights(&net, &backbone, &robot_normalisation(&config.robot), 1).unwrap();
    assert!(init.tensors.contains_key("backbone.adapter.vision.weight"));
    assert_eq!(
        init.tensors["backbone.adapter.vision.weight"].dims(),
        &[64, 112]
    );
    assert_eq!(
        init.tensors["backbone.adapter.text.weight"].dims(),
        &[64, 384]
    );
    let path = std::env::temp_dir().join(format!(
        "eatr-runner-pre-{}.safetensors",
        std::process::id()
    ));
    WeightsFile::write(&path, &init.tensors, &init.metadata).unwrap();
    let err = EatrPolicy::load(&path, 0, std::path::Path::new("/nonexistent/encoders"))
        .err()
        .expect("loaded without encoders");
    let _ = std::fs::remove_file(&path);
    let message = err.to_string();
    assert!(
        message.contains("/nonexistent/encoders/efficientnet-lite0.safetensors is missing")
            && message.contains("tools/fetch-encoders.sh"),
        "{message}"
    );
}
