//! What must hold before a role starts, beyond the config's own validation: the files and
//! devices the roles will open and what is in them (a task file that parses, weights made for
//! this robot, encoders present, CAN interfaces and a camera device that exist, recordings to
//! replay). One path: `eatrd check-config`, `eatrd up` (before it spawns anything) and every
//! role at its start run [`check`], so what `check-config` accepts starts and what cannot
//! start is named by its field before anything runs.
//!
//! ```
//! let mut config = eatr_rt_config::Config::load(None).unwrap();
//! config.simrobot.engine = eatr_rt_config::SimEngine::FirstOrder;
//! config.use_simulation();
//! let roles = eatr_daemon::supervisor::start_order(&config, false);
//! assert!(eatr_daemon::preflight::check(&config, &roles).is_empty());
//! ```

use eatr_rt_config::{
    BackboneKind, BusTransport, CameraSource, Config, PolicyKind, Problem, SimEngine,
};
use eatr_shm_schema::Role;
use std::path::Path;

fn problem(path: impl Into<String>, message: impl Into<String>) -> Problem {
    Problem {
        path: path.into(),
        message: message.into(),
    }
}

/// The problems that would stop `roles` of `config` at their start, by config field.
pub fn check(config: &Config, roles: &[Role]) -> Vec<Problem> {
    let mut problems = Vec::new();
    for role in roles {
        match role {
            Role::Proprio => {
                can_layout(config, &mut problems);
                if config.proprio.replay.is_none() {
                    can_interfaces(config, &mut problems);
                }
                if let Some(recording) = &config.proprio.replay {
                    readable(recording, "proprio.replay", &mut problems);
                }
            }
            Role::Simrobot => {
                can_layout(config, &mut problems);
                mujoco_engine(config, &mut problems);
            }
            Role::Capture => camera(config, &mut problems),
            Role::Policy => policy(config, &mut problems),
            Role::Task => task(config, &mut problems),
            Role::Remote => remote(config, &mut problems),
            Role::Executor | Role::Supervisor => {}
        }
    }
    problems.dedup();
    problems
}

/// The bridge's and the simulated robot's mapping of joints to buses and motor ids.
fn can_layout(config: &Config, problems: &mut Vec<Problem>) {
    if let Err(e) = eatr_drivers::can::CanLayout::from_config(config) {
        problems.push(problem("proprio.buses", e.to_string()));
    }
}

/// Every SocketCAN bus's interface exists (it need not be up: the bridge waits for that).
fn can_interfaces(config: &Config, problems: &mut Vec<Problem>) {
    for (index, bus) in config.proprio.buses.iter().enumerate() {
        if bus.transport != BusTransport::Socketcan {
            continue;
        }
        let name_ok = !bus.interface.is_empty()
            && bus.interface.len() < 16
            && !bus.interface.contains(['/', '\0'])
            && bus.interface != "."
            && bus.interface != "..";
        if !name_ok {
            problems.push(problem(
                format!("proprio.buses[{index}].interface"),
                format!(
                    "{:?} is not a network interface name (at most 15 bytes, no '/')",
                    bus.interface
                ),
            ));
        } else if !Path::new("/sys/class/net").join(&bus.interface).exists() {
            problems.push(problem(
                format!("proprio.buses[{index}].interface"),
                format!(
                    "no network interface {:?} on this machine: create it (`ip link add {0} type vcan` on a bench, \
                     the CAN adapter's driver on the robot) or run with --sim",
                    bus.interface
                ),
            ));
        }
    }
}

fn camera(config: &Config, problems: &mut Vec<Problem>) {
    match config.camera.source {
        CameraSource::Sim => mujoco_engine(config, problems),
        CameraSource::V4l2 => {
            let device = &config.camera.v4l2.device;
            if !device.exists() {
                problems.push(problem(
                    "camera.v4l2.device",
                    format!(
                        "{} does not exist: plug the stereo camera in (`v4l2-ctl --list-devices` lists them) \
                         or run with --sim",
                        device.display()
                    ),
                ));
            }
        }
        CameraSource::Replay => match &config.camera.replay.file {
            None => problems.push(problem(
                "camera.replay.file",
                "is not set: give the recording (or folder of PNG pairs) to replay",
            )),
            Some(path) => readable(path, "camera.replay.file", problems),
        },
    }
}

fn policy(config: &Config, problems: &mut Vec<Problem>) {
    match config.policy.kind {
        PolicyKind::Expert => {
            if !config.is_mujoco_world() {
                problems.push(problem(
                    "policy.kind",
                    "\"expert\" plans on the MuJoCo world's privileged state: it runs only in simulation \
                     (--sim) with simrobot.engine = \"mujoco\"",
                ));
            } else {
                mujoco_engine(config, problems);
            }
        }
        PolicyKind::Scripted => {
            if let Err(e) = eatr_policy::scripted::ScriptedPolicy::from_config(config) {
                problems.push(problem("policy.scripted", e.to_string()));
            }
        }
        PolicyKind::Model => {
            let model = &config.policy.model;
            // Without a weights file the role draws them from the seed (nothing to check).
            if let Some(weights) = &model.weights {
                match eatr_policy::net::file::WeightsFile::read_network(weights) {
                    Ok(Some(net)) => {
                        if let Err(e) = eatr_policy::robot::check_network_fits(&net, config) {
                            problems.push(problem(
                                "policy.model.weights",
                                format!("{}: {e}", weights.display()),
                            ));
                        }
                    }
                    Ok(None) => problems.push(problem(
                        "policy.model.weights",
                        format!(
                            "{} carries no network configuration (`eatr.network`): not an eatr weights file \
                             (`eatrctl model init` writes one)",
                            weights.display()
                        ),
                    )),
                    Err(e) => problems.push(problem("policy.model.weights", e.to_string())),
                }
            }
            if model.backbone == BackboneKind::Pretrained {
                let dir = eatr_policy::robot::encoders_dir(model.encoders_dir.as_deref());
                let missing = eatr_policy::net::pretrained::missing_encoder_files(&dir);
                if !missing.is_empty() {
                    let names: Vec<String> =
                        missing.iter().map(|p| p.display().to_string()).collect();
                    problems.push(problem(
                        "policy.model.encoders_dir",
                        format!(
                            "the pretrained encoders are missing ({}): run tools/fetch-encoders.sh {}",
                            names.join(", "),
                            dir.display()
                        ),
                    ));
                }
            }
        }
    }
}

fn task(config: &Config, problems: &mut Vec<Problem>) {
    match config.task() {
        Ok(None) => problems.push(problem(
            "task.file",
            "is not set: the task sequencer needs a task file: set task.file or run `eatrd task --task FILE` \
             (an example is config/tasks/bottle-to-basket.toml)",
        )),
        Ok(Some(_)) => {}
        Err(e) => problems.push(problem("task.file", e.to_string())),
    }
}

/// The MuJoCo world needs a build with MuJoCo: named before anything starts.
fn mujoco_engine(config: &Config, problems: &mut Vec<Problem>) {
    if config.simrobot.engine == SimEngine::Mujoco && !eatr_sim::mujoco_available() {
        problems.push(problem(
            "simrobot.engine",
            format!(
                "\"mujoco\": {} (tools/run-sim.sh does both), or set simrobot.engine = \"first-order\" \
                 for the light simulated robot",
                eatr_sim::SimError::NoMujoco
            ),
        ));
    }
}

/// `path` exists and can be opened for reading.
/// The remote link has a side and its certificates can be read.
fn remote(config: &Config, problems: &mut Vec<Problem>) {
    let remote = &config.remote;
    if remote.side == eatr_rt_config::RemoteSide::Off {
        problems.push(problem(
            "remote.side",
            "is \"off\": the remote role needs \"robot\" or \"policy\" (docs/remote.md)",
        ));
    }
    if let Some(tls) = &remote.tls {
        readable(
            &tls.root_ca_certificate,
            "remote.tls.root_ca_certificate",
            problems,
        );
        readable(&tls.certificate, "remote.tls.certificate", problems);
        readable(&tls.private_key, "remote.tls.private_key", problems);
    }
}

fn readable(path: &Path, field: &str, problems: &mut Vec<Problem>) {
    let opened = if path.is_dir() {
        std::fs::read_dir(path).map(|_| ())
    } else {
        std::fs::File::open(path).map(|_| ())
    };
    if let Err(e) = opened {
        problems.push(problem(
            field,
            format!("cannot read {}: {e}", path.display()),
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim_config() -> Config {
        let mut config = Config::load(None).unwrap();
        config.use_simulation();
        config
    }

    #[test]
    fn what_cannot_start_is_named_by_its_field() {
        let roles = [Role::Proprio, Role::Capture, Role::Policy, Role::Task];
        let dir = std::env::temp_dir().join(format!("eatr-preflight-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let not_weights = dir.join("weights.safetensors");
        std::fs::write(&not_weights, b"\x13\0\0\0\0\0\0\0{\"__metadata__\":{}}").unwrap();
        let bad_task = dir.join("task.toml");
        std::fs::write(&bad_task, "name = 3\n").unwrap();

        let mut config = sim_config();
        config.proprio.buses[1].transport = BusTransport::Socketcan;
        config.proprio.buses[1].interface = "eatrnosuch0".into();
        config.camera.source = CameraSource::V4l2;
        config.camera.v4l2.device = dir.join("video-missing");
        config.policy.kind = PolicyKind::Model;
        config.policy.model.weights = Some(not_weights);
        config.task.file = Some(bad_task);
        let found: Vec<String> = check(&config, &roles)
            .iter()
            .map(ToString::to_string)
            .collect();
        let expect = [
            "proprio.buses[1].interface: no network interface \"eatrnosuch0\"",
            "camera.v4l2.device: ",
            "policy.model.weights: ",
            "task.file: ",
        ];
        for prefix in expect {
            assert!(
                found.iter().any(|p| p.starts_with(prefix)),
                "{prefix:?} not in {found:#?}"
            );
        }
        assert!(
            found
                .iter()
                .any(|p| p.contains("carries no network configuration")),
            "{found:#?}"
        );
        // Only the roles asked about are checked.
        assert!(check(&config, &[Role::Executor]).is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_simulated_default_config_has_nothing_to_refuse() {
        let config = sim_config();
        let roles = crate::supervisor::start_order(&config, false);
        let found = check(&config, &roles);
        if eatr_sim::mujoco_available() {
            assert_eq!(found, Vec::new());
        } else {
            // The default --sim is the MuJoCo world: a build without MuJoCo says so, once.
            assert_eq!(found.len(), 1, "{found:#?}");
            assert_eq!(found[0].path, "simrobot.engine");
            assert!(found[0].message.contains("first-order"), "{found:#?}");
        }
        let mut light = sim_config();
        light.simrobot.engine = SimEngine::FirstOrder;
        let roles = crate::supervisor::start_order(&light, false);
        assert_eq!(check(&light, &roles), Vec::new());
    }

    #[test]
    fn the_expert_runs_only_in_the_mujoco_world() {
        let mut config = sim_config();
        config.policy.kind = PolicyKind::Expert;
        config.simrobot.engine = SimEngine::FirstOrder;
        let found = check(&config, &[Role::Policy]);
        assert_eq!(found.len(), 1, "{found:#?}");
        assert_eq!(found[0].path, "policy.kind");
        let mut robot = Config::load(None).unwrap();
        robot.policy.kind = PolicyKind::Expert;
        assert_eq!(check(&robot, &[Role::Policy])[0].path, "policy.kind");
    }

    #[test]
    fn the_mujoco_world_runs_the_built_in_task() {
        let config = sim_config();
        assert!(config.runs_task());
        assert!(crate::supervisor::start_order(&config, false).contains(&Role::Task));
        let (task, origin) = config.task().unwrap().unwrap();
        assert_eq!(task.name, "bottle-to-basket");
        assert!(origin.contains("built-in"));
        let mut light = sim_config();
        light.simrobot.engine = SimEngine::FirstOrder;
        assert!(!crate::supervisor::start_order(&light, false).contains(&Role::Task));
    }
}
