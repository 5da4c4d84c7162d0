//! The robot and deployment glue around the network: a robot config's network shape and
//! normalisation, where a config's weights and the pretrained encoders live, and the state
//! vector of joint readings. It uses `net`; `net` never uses it (the network builds from a
//! `NetConfig` and files alone).

use std::path::{Path, PathBuf};

use crate::net::backbone::BackboneConfig;
use crate::net::config::NetConfig;
use crate::net::file::{FileError, Normalisation, WeightsFile};
use crate::net::policy::{init_weights, PolicyError};
use eatr_rt_config::cache::cache_dir;

/// The preset's widths with the robot's body groups, state width and action width.
pub fn robot_net_config(
    variant: crate::net::config::Variant,
    preset: crate::net::config::Preset,
    robot: &eatr_rt_config::RobotConfig,
) -> NetConfig {
    let mut config = NetConfig::preset(variant, preset);
    config.state_dim = robot.state_dim();
    config.action_dim = robot.dof();
    config.groups = robot
        .body_groups()
        .into_iter()
        .map(|g| crate::net::config::BodyGroup {
            name: g.name,
            state_indices: g.state_indices,
        })
        .collect();
    config
}

/// Whether a network of `net` can run on the robot of `config`: its action and state widths
/// are the robot's and its chunk fits the executor's buffer. The policy role checks it when
/// it loads the weights, `eatrd check-config` and `eatrd up` before anything starts.
pub fn check_network_fits(net: &NetConfig, config: &eatr_rt_config::Config) -> Result<(), String> {
    if net.action_dim != config.robot.dof() || net.state_dim != config.robot.state_dim() {
        return Err(format!(
            "made for {} actions and a {}-D state, this robot has {} joints and a {}-D state",
            net.action_dim,
            net.state_dim,
            config.robot.dof(),
            config.robot.state_dim()
        ));
    }
    if net.horizon > config.executor.horizon {
        return Err(format!(
            "predicts {} steps, the executor buffers at most executor.horizon = {}",
            net.horizon, config.executor.horizon
        ));
    }
    Ok(())
}

/// Statistics for a network that has seen no data: states and actions centred on the home
/// pose. State joints are scaled by half their range, the quaternion by 1; actions by a
/// tenth of the half range, so an untrained network moves gently around home (the executor
/// still clamps everything to the limits).
pub fn robot_normalisation(robot: &eatr_rt_config::RobotConfig) -> Normalisation {
    let mut norm = Normalisation::identity(robot.state_dim(), robot.dof());
    for (j, joint) in robot.joints.iter().enumerate() {
        let half_range = ((joint.limits.pos_max_rad - joint.limits.pos_min_rad) / 2.0).max(1e-3);
        norm.state_mean[joint.state_index] = joint.home_rad as f32;
        norm.state_std[joint.state_index] = half_range as f32;
        norm.action_mean[j] = joint.home_rad as f32;
        norm.action_std[j] = (0.1 * half_range) as f32;
    }
    let [w, ..] = robot.pose.state_index_wxyz;
    norm.state_mean[w] = 1.0;
    norm
}

/// The key of a seeded network's cache file: a digest of everything its content depends on
/// (the network's shape, which the robot's joints, groups and state give it; the backbone; the
/// normalisation, from the joints' limits and home pose; the seed; and this crate's version,
/// whose initialisation made it), so a changed robot config never reuses a stale file.
pub fn seeded_cache_key(
    net: &NetConfig,
    backbone: &BackboneConfig,
    norm: &Normalisation,
    seed: u64,
) -> String {
    use sha2::Digest;
    let content = serde_json::json!({
        "net": net,
        "backbone": backbone,
        "norm": [&norm.state_mean, &norm.state_std, &norm.action_mean, &norm.action_std],
        "seed": seed,
        "eatr_policy": env!("CARGO_PKG_VERSION"),
    });
    let digest = sha2::Sha256::digest(content.to_string().as_bytes());
    digest[..6].iter().map(|b| format!("{b:02x}")).collect()
}

/// Where a config's network lives: `policy.model.weights`, or a cached file initialised from
/// `policy.model.seed` (written on first use, so every run with that seed uses the same
/// network), named `<variant>-<preset>[-pretrained<stride>]-seed<seed>-<key>.safetensors`
/// with the [`seeded_cache_key`] of its content. Returns the path and whether it was just
/// written.
pub fn weights_for_config(config: &eatr_rt_config::Config) -> Result<(PathBuf, bool), PolicyError> {
    let model = &config.policy.model;
    if let Some(path) = &model.weights {
        return Ok((path.clone(), false));
    }
    let variant: crate::net::config::Variant = model
        .variant
        .parse()
        .map_err(|e| PolicyError::Observation(format!("policy.model.variant: {e}")))?;
    let preset: crate::net::config::Preset = model
        .preset
        .parse()
        .map_err(|e| PolicyError::Observation(format!("policy.model.preset: {e}")))?;
    let (backbone, backbone_tag) = match model.backbone {
        eatr_rt_config::BackboneKind::Seeded => (BackboneConfig::seeded(model.seed), String::new()),
        eatr_rt_config::BackboneKind::Pretrained => (
            BackboneConfig::Pretrained {
                stride: model.feature_stride,
                max_text_tokens: 32,
            },
            format!("-pretrained{}", model.feature_stride),
        ),
    };
    let net = robot_net_config(variant, preset, &config.robot);
    let norm = robot_normalisation(&config.robot);
    let key = seeded_cache_key(&net, &backbone, &norm, model.seed);
    let dir = cache_dir(model.cache_dir.as_deref()).join("models");
    let path = dir.join(format!(
        "{variant}-{preset}{backbone_tag}-seed{}-{key}.safetensors",
        model.seed
    ));
    if path.exists() {
        return Ok((path, false));
    }
    std::fs::create_dir_all(&dir).map_err(|source| {
        PolicyError::File(FileError::Write {
            path: dir.clone(),
            source,
        })
    })?;
    let weights = init_weights(&net, &backbone, &norm, model.seed)?;
    WeightsFile::write(&path, &weights.tensors, &weights.metadata)?;
    Ok((path, true))
}

/// The policy's state vector from joint positions (config joint order) and the base
/// quaternion.
pub fn state_vector(
    robot: &eatr_rt_config::RobotConfig,
    q_rad: &[f32],
    quat_wxyz: [f32; 4],
    out: &mut [f32],
) {
    for (joint, q) in robot.joints.iter().zip(q_rad) {
        out[joint.state_index] = *q;
    }
    for (index, v) in robot.pose.state_index_wxyz.iter().zip(quat_wxyz) {
        out[*index] = v;
    }
}

/// The network's state history: the last K states at the policy rate, oldest first (what
/// the policy role assembles and the training samples hold: POLICY-SPEC's
/// s_{t-K+1} ... s_t). Before K states have come, the first stands in for the missing ones.
#[derive(Debug, Clone)]
pub struct StateHistory {
    states: std::collections::VecDeque<Vec<f32>>,
    len: usize,
}

impl StateHistory {
    /// An empty history of `len` states (`len >= 1`).
    pub fn new(len: usize) -> Self {
        let len = len.max(1);
        Self {
            states: std::collections::VecDeque::with_capacity(len + 1),
            len,
        }
    }

    /// Appends the state of this policy tick.
    pub fn push(&mut self, state: Vec<f32>) {
        if self.states.is_empty() {
            self.states
                .extend(std::iter::repeat_n(state.clone(), self.len - 1));
        }
        self.states.push_back(state);
        while self.states.len() > self.len {
            self.states.pop_front();
        }
    }

    /// The states, oldest first: empty before the first push, `len` long after it.
    pub fn states(&mut self) -> &[Vec<f32>] {
        self.states.make_contiguous()
    }

    /// Forgets every state (a new episode).
    pub fn clear(&mut self) {
        self.states.clear();
    }
}

/// Where the encoders live: `configured`, else `$EATR_ENCODERS_DIR`, else
/// `<cache>/encoders`.
pub fn encoders_dir(configured: Option<&Path>) -> PathBuf {
    if let Some(dir) = configured {
        return dir.to_path_buf();
    }
    match std::env::var_os("EATR_ENCODERS_DIR").filter(|v| !v.is_empty()) {
        Some(dir) => dir.into(),
        None => cache_dir(None).join("encoders"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn history_fills_with_the_first_state_then_slides() {
        let mut history = StateHistory::new(3);
        assert!(history.states().is_empty());
        history.push(vec![1.0]);
        assert_eq!(history.states(), [vec![1.0], vec![1.0], vec![1.0]]);
        history.push(vec![2.0]);
        history.push(vec![3.0]);
        history.push(vec![4.0]);
        assert_eq!(history.states(), [vec![2.0], vec![3.0], vec![4.0]]);
        history.clear();
        history.push(vec![5.0]);
        assert_eq!(history.states(), [vec![5.0], vec![5.0], vec![5.0]]);
    }

    fn key_of(config: &eatr_rt_config::Config) -> String {
        let net = robot_net_config(
            crate::net::config::Variant::Eatr,
            crate::net::config::Preset::Tiny,
            &config.robot,
        );
        seeded_cache_key(
            &net,
            &BackboneConfig::seeded(7),
            &robot_normalisation(&config.robot),
            7,
        )
    }

    #[test]
    fn the_seeded_cache_key_changes_with_everything_the_network_depends_on() {
        let config = eatr_rt_config::Config::load(None).unwrap();
        let key = key_of(&config);
        assert_eq!(key, key_of(&config), "the same config, the same file");
        assert_eq!(key.len(), 12);
        let mut limits = config.clone();
        limits.robot.joints[3].limits.pos_max_rad += 0.1;
        let mut home = config.clone();
        home.robot.joints[5].home_rad += 0.05;
        let mut fewer = config.clone();
        fewer.robot.joints.pop();
        for (what, changed) in [
            ("a limit", limits),
            ("a home pose", home),
            ("a joint", fewer),
        ] {
            assert_ne!(key_of(&changed), key, "{what} changed, the key did not");
        }
        let net = robot_net_config(
            crate::net::config::Variant::Eatr,
            crate::net::config::Preset::Tiny,
            &config.robot,
        );
        let norm = robot_normalisation(&config.robot);
        assert_ne!(
            seeded_cache_key(&net, &BackboneConfig::seeded(7), &norm, 8),
            key,
            "the seed"
        );
    }
}
