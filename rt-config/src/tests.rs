use super::*;
use proptest::prelude::*;

fn builtin() -> Config {
    Config::load(None).expect("built-in config must be valid")
}

fn problems_of(text: &str) -> Vec<String> {
    match Config::from_toml_str(text, "test.toml") {
        Err(ConfigError::Invalid { problems, .. }) => {
            problems.iter().map(ToString::to_string).collect()
        }
        other => panic!("expected validation problems, got {other:?}"),
    }
}

#[test]
fn builtin_describes_the_33_dof_humanoid() {
    let config = builtin();
    assert_eq!(config.robot.dof(), 33);
    assert_eq!(config.robot.state_dim(), 37);
    let groups = config.robot.body_groups();
    let names: Vec<&str> = groups.iter().map(|g| g.name.as_str()).collect();
    assert_eq!(names, ["legs", "arms", "head", "waist", "pose"]);
    let expected: [Vec<usize>; 5] = [
        (0..12).collect(),
        (12..28).collect(),
        vec![28, 29],
        vec![30, 31, 32],
        vec![33, 34, 35, 36],
    ];
    for (group, indices) in groups.iter().zip(expected) {
        assert_eq!(group.state_indices, indices, "group {}", group.name);
    }
    assert_eq!(config.executor.horizon, 30);
    assert_eq!(config.executor.blend_steps, 8);
    assert_eq!(config.executor.waypoints, 8);
    assert_eq!(config.executor.commit_ticks, 1);
    assert_eq!(config.executor.rate_hz, 10.0);
    assert_eq!(config.camera.width_px, 320);
    assert_eq!(config.camera.height_px, 240);
    assert!(!config.is_simulation());
}

#[test]
fn use_simulation_switches_every_source() {
    let mut config = builtin();
    config.use_simulation();
    assert!(config.is_simulation());
    assert_eq!(config.camera.source, CameraSource::Sim);
}

#[test]
fn the_policy_starts_on_the_tasks_first_instruction_when_a_task_runs() {
    let mut config = builtin();
    assert!(!config.runs_task());
    assert_eq!(config.initial_instruction(), config.policy.instruction);
    // The MuJoCo world runs the bottle-to-basket task: its search comes first, and the
    // config's instruction (another basket) never reaches the policy.
    config.use_simulation();
    assert!(config.runs_task());
    assert_eq!(config.initial_instruction(), "look around for the bottle");
    assert_ne!(config.initial_instruction(), config.policy.instruction);
}

#[test]
fn negative_velocity_limit_names_the_field() {
    let mut config = builtin();
    config.robot.joints[4].limits.vel_rad_s = -1.0;
    let problems: Vec<String> = validate(&config).iter().map(ToString::to_string).collect();
    assert_eq!(
        problems,
        ["robot.joints[4].limits.vel_rad_s: must be finite and > 0, got -1"]
    );
}

#[test]
fn nan_limit_from_toml_is_rejected() {
    let text = BUILTIN_CONFIG.replacen("pos_max_rad = 2.4", "pos_max_rad = nan", 1);
    let problems = problems_of(&text);
    assert!(
        problems
            .iter()
            .any(|p| p == "robot.joints[0].limits.pos_max_rad: must be finite, got NaN"),
        "{problems:?}"
    );
}

#[test]
fn every_problem_is_listed_not_just_the_first() {
    let mut config = builtin();
    config.robot.joints[1].limits.pos_min_rad = 3.0;
    config.robot.joints[2].name = config.robot.joints[0].name.clone();
    config.executor.rate_hz = 0.0;
    config.proprio.buses[2].bitrate_bps = 0;
    let problems: Vec<String> = validate(&config).iter().map(ToString::to_string).collect();
    let expect = [
        "robot.joints[1].limits.pos_min_rad: must be < pos_max_rad",
        "robot.joints[2].name: duplicate joint name",
        "executor.rate_hz: must be in 0.01..=100000 Hz, got 0",
        "proprio.buses[2].bitrate_bps: must be in 1..=1000000",
    ];
    for e in expect {
        assert!(
            problems.iter().any(|p| p.starts_with(e)),
            "missing {e:?} in {problems:?}"
        );
    }
}

#[test]
fn unknown_field_is_a_parse_error_with_its_path() {
    let text = BUILTIN_CONFIG.replacen("commit_ticks = 1", "commit_tick = 1", 1);
    match Config::from_toml_str(&text, "x.toml") {
        Err(ConfigError::Parse {
            field,
            message,
            line,
            ..
        }) => {
            assert_eq!(field, "executor.commit_tick");
            assert!(message.contains("unknown field `commit_tick`"), "{message}");
            let expected_line = text
                .lines()
                .position(|l| l.starts_with("commit_tick "))
                .unwrap()
                + 1;
            assert_eq!(line, expected_line);
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
}

#[test]
fn unknown_field_inside_a_joint_names_the_joint() {
    let text = BUILTIN_CONFIG.replacen("home_rad = 0.6", "home_rad = 0.6\nhome_deg = 3", 1);
    let err = Config::from_toml_str(&text, "x.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("robot.joints[3]"), "{err}");
    assert!(err.contains("home_deg"), "{err}");
}

#[test]
fn wrong_type_names_the_field() {
    let text = BUILTIN_CONFIG.replacen("horizon = 30", "horizon = \"thirty\"", 1);
    let err = Config::from_toml_str(&text, "x.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("executor.horizon"), "{err}");
}

#[test]
fn malformed_toml_gives_line_and_column() {
    let text = "[robot\nname = 1";
    match Config::from_toml_str(text, "broken.toml") {
        Err(e @ ConfigError::Parse { line: 1, .. }) => {
            assert!(e.to_string().starts_with("broken.toml:1:"), "{e}");
        }
        other => panic!("expected a parse error on line 1, got {other:?}"),
    }
}

#[test]
fn missing_file_names_the_path() {
    let err = Config::load(Some(Path::new("/nonexistent/eatr.toml"))).unwrap_err();
    assert!(matches!(err, ConfigError::Read { .. }));
    assert!(err.to_string().contains("/nonexistent/eatr.toml"), "{err}");
}

#[test]
fn overloaded_bus_is_rejected() {
    let mut config = builtin();
    config.proprio.bus_rate_hz = 1000.0;
    let problems: Vec<String> = validate(&config).iter().map(ToString::to_string).collect();
    assert!(
        problems
            .iter()
            .any(|p| p.starts_with("proprio.buses[0]: bus \"can0\" would be loaded")),
        "{problems:?}"
    );
    let loads = busload::estimate(&builtin());
    assert!(loads.iter().all(|l| l.load_pct < 80.0), "{loads:?}");
}

#[test]
fn state_index_collisions_are_found() {
    let mut config = builtin();
    config.robot.joints[5].state_index = 3;
    let problems: Vec<String> = validate(&config).iter().map(ToString::to_string).collect();
    assert!(
        problems.iter().any(|p| p
            == "robot.joints[5].state_index: state index 3 is already used by robot.joints[3]"),
        "{problems:?}"
    );
}

#[test]
fn duplicate_motor_id_on_one_bus_is_found() {
    let mut config = builtin();
    config.robot.joints[1].motor_id = config.robot.joints[0].motor_id;
    let problems: Vec<String> = validate(&config).iter().map(ToString::to_string).collect();
    assert!(
        problems.iter().any(|p| p
            .starts_with("robot.joints[1].motor_id: motor id 1 is already used on bus \"can0\"")),
        "{problems:?}"
    );
}

#[test]
fn relative_trajectory_file_resolves_next_to_the_config() {
    let dir = std::env::temp_dir().join(format!("eatr-config-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = BUILTIN_CONFIG.replacen(
        "source = \"reach\"",
        "source = \"file\"\nfile = \"motion.csv\"",
        1,
    );
    let path = dir.join("robot.toml");
    std::fs::write(&path, text).unwrap();
    let config = Config::load(Some(&path)).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(config.policy.scripted.file, Some(dir.join("motion.csv")));
}

#[test]
fn the_scripted_policy_reads_under_its_old_name_too() {
    // Configs written before the rename say `kind = "replay"` and `[policy.replay]`.
    let text = BUILTIN_CONFIG
        .replacen("kind = \"model\"", "kind = \"replay\"", 1)
        .replacen("[policy.scripted]", "[policy.replay]", 1)
        .replacen("reach_period_s = 8.0", "reach_period_s = 5.0", 1);
    let config = Config::from_toml_str(&text, "old-names.toml").unwrap();
    assert_eq!(config.policy.kind, PolicyKind::Scripted);
    assert_eq!(config.policy.scripted.reach_period_s, 5.0);
    // Both names at once is one table given twice: refused, not merged.
    let both = BUILTIN_CONFIG.replacen(
        "[policy.scripted]",
        "[policy.replay]\nsource = \"reach\"\n\n[policy.scripted]",
        1,
    );
    assert!(Config::from_toml_str(&both, "both-names.toml").is_err());
}

proptest! {
    // Any joint's limit or rate set to a non-positive or non-finite value is reported at
    // exactly that joint's field path.
    #[test]
    fn bad_joint_numbers_are_reported_at_their_path(
        joint in 0usize..33,
        field in 0usize..2,
        value in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(0.0), -1e6..0.0f64],
    ) {
        let mut config = builtin();
        let name = ["vel_rad_s", "effort_nm"][field];
        match field {
            0 => config.robot.joints[joint].limits.vel_rad_s = value,
            _ => config.robot.joints[joint].limits.effort_nm = value,
        }
        let path = format!("robot.joints[{joint}].limits.{name}: must be finite and > 0");
        let problems: Vec<String> = validate(&config).iter().map(ToString::to_string).collect();
        prop_assert!(problems.iter().any(|p| p.starts_with(&path)), "{:?}", problems);
    }
}

#[test]
fn unknown_model_variant_preset_or_stride_is_named() {
    let text = BUILTIN_CONFIG
        .replacen("variant = \"eatr\"", "variant = \"eatr-stereo\"", 1)
        .replacen("preset = \"cpu\"", "preset = \"large\"", 1)
        .replacen("noise_seed = 0", "noise_seed = 0\nfeature_stride = 8", 1);
    let problems = problems_of(&text);
    assert!(
        problems.iter().any(|p| p.starts_with(
            "policy.model.variant: unknown variant \"eatr-stereo\"; expected one of mono, wide"
        )),
        "{problems:?}"
    );
    assert!(
        problems
            .iter()
            .any(|p| p.starts_with("policy.model.preset: unknown preset \"large\"")),
        "{problems:?}"
    );
    assert!(
        problems
            .iter()
            .any(|p| p == "policy.model.feature_stride: must be 16 or 32, got 8"),
        "{problems:?}"
    );
}

#[test]
fn model_paths_are_relative_to_the_config_file() {
    let dir = std::env::temp_dir().join(format!("eatr-config-paths-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("robot.toml");
    let text = BUILTIN_CONFIG.replacen(
        "noise_seed = 0",
        "noise_seed = 0\nweights = \"models/w.safetensors\"\ncache_dir = \"/var/cache/x\"",
        1,
    );
    std::fs::write(&path, text).unwrap();
    let config = Config::load(Some(&path)).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(
        config.policy.model.weights,
        Some(dir.join("models/w.safetensors"))
    );
    assert_eq!(
        config.policy.model.cache_dir,
        Some(std::path::PathBuf::from("/var/cache/x"))
    );
}

#[test]
fn camera_settings_of_the_evaluation_and_of_v4l2_are_checked() {
    let problems_of = |text: String| -> Vec<String> {
        match Config::from_toml_str(&text, "t.toml") {
            Err(ConfigError::Invalid { problems, .. }) => {
                problems.iter().map(|p| p.to_string()).collect()
            }
            other => panic!("expected problems, got {other:?}"),
        }
    };
    let dual = BUILTIN_CONFIG.replacen("layout = \"side_by_side\"", "layout = \"dual\"", 1);
    assert!(problems_of(dual)
        .iter()
        .any(|p| p.starts_with("camera.v4l2.right_device: layout = \"dual\" needs")),);
    let occlusion =
        format!("{BUILTIN_CONFIG}\n[camera.sim.occlusion]\nstart_s = -1.0\nradius_m = 0.0\n");
    let problems = problems_of(occlusion);
    assert!(problems
        .iter()
        .any(|p| p.starts_with("camera.sim.occlusion.start_s")));
    assert!(problems
        .iter()
        .any(|p| p.starts_with("camera.sim.occlusion.radius_m")));
    let headless = BUILTIN_CONFIG
        .replacen("head_motion = false", "head_motion = true", 1)
        .replacen("name = \"head_yaw\"", "name = \"neck_yaw\"", 1);
    assert!(problems_of(headless)
        .iter()
        .any(|p| p == "camera.sim.head_motion: needs a joint named \"head_yaw\" in robot.joints"));

    let o = OcclusionConfig {
        start_s: 2.0,
        duration_s: 1.0,
        distance_m: 0.14,
        radius_m: 0.035,
        offset_m: [0.0, 0.0],
    };
    assert!(!o.active(1.9) && o.active(2.0) && o.active(2.9) && !o.active(3.0));
    let forever = OcclusionConfig {
        duration_s: 0.0,
        ..o
    };
    assert!(forever.active(1e6));
}

#[test]
fn waypoints_beyond_what_a_chunk_transition_can_use_are_refused_with_the_range() {
    // 30 million waypoints once meant an 80 GB allocation in the executor's first stitch.
    let text = BUILTIN_CONFIG.replacen("waypoints = 8", "waypoints = 30000000", 1);
    let problems = problems_of(&text);
    assert!(
        problems
            .iter()
            .any(|p| p.contains("executor.waypoints") && p.contains("2..=64")),
        "{problems:?}"
    );
}

#[test]
fn rates_and_times_a_loop_cannot_run_are_refused_with_their_range() {
    // A timer period of 1e300 s, or a restart window no process lives through.
    let mut config = builtin();
    config.executor.rate_hz = 1e-300;
    config.proprio.bus_rate_hz = 1e300;
    config.supervisor.restart_window_s = 1e300;
    config.policy.scripted.compute_ms = 1e300;
    config.proprio.joint_timeout_ms = f64::NAN;
    let problems: Vec<String> = validate(&config).iter().map(ToString::to_string).collect();
    for expected in [
        "executor.rate_hz: must be in 0.01..=100000 Hz, got 0.",
        "proprio.bus_rate_hz: must be in 0.01..=100000 Hz, got 1",
        "supervisor.restart_window_s: must be in 0.000001..=86400 s, got 1",
        "policy.scripted.compute_ms: must be in 0..=86400000 ms, got 1",
        "proprio.joint_timeout_ms: must be in 0.001..=86400000 ms, got NaN",
    ] {
        assert!(
            problems.iter().any(|p| p.starts_with(expected)),
            "{expected} not in {problems:#?}"
        );
    }
}

#[test]
fn the_safe_latch_and_the_silence_timeout_have_ranges() {
    let mut config = builtin();
    config.executor.max_safe_recoveries = 0;
    config.executor.safe_recovery_window_s = -1.0;
    config.supervisor.silent_timeout_s = 0.5;
    let problems: Vec<String> = validate(&config).iter().map(ToString::to_string).collect();
    for expected in [
        "executor.max_safe_recoveries: must be in 1..=64, got 0",
        "executor.safe_recovery_window_s: must be in 0.000001..=86400 s, got -1",
        "supervisor.silent_timeout_s: must be at least 5 health periods (5 x ipc.health_period_ms = 1.0 s), got 0.5",
    ] {
        assert!(
            problems.iter().any(|p| p.starts_with(expected)),
            "{expected} not in {problems:#?}"
        );
    }
    config.executor.max_safe_recoveries = 65;
    let problems: Vec<String> = validate(&config).iter().map(ToString::to_string).collect();
    assert!(problems
        .iter()
        .any(|p| p.starts_with("executor.max_safe_recoveries: must be in 1..=64, got 65")));
}

fn with_remote(table: &str) -> String {
    format!("{}\n[remote]\n{table}\n", crate::BUILTIN_CONFIG)
}

#[test]
fn a_remote_link_is_checked_where_it_is_declared() {
    let ok = with_remote("side = \"robot\"\nlisten = [\"tcp/127.0.0.1:7447\"]");
    let host = with_remote("side = \"policy\"\nconnect = [\"tcp/127.0.0.1:7447\"]").replacen(
        "max_skew_ms = 100.0",
        "max_skew_ms = 150.0",
        1,
    );
    Config::from_toml_str(&host, "test.toml").expect("a policy host with the skew a link needs");
    Config::from_toml_str(&ok, "test.toml").expect("a loopback link is valid");
    let problems = problems_of(&with_remote(
        "side = \"policy\"\nconnect = [\"udp/1.2.3.4:7447\", \"tcp/10.0.0.2\", \"tls/10.0.0.2:7447\", \"tcp/10.0.0.2:99999\"]\njpeg_quality = 0\nrate_hz = 1e9\nlink_delay_ms = 5000.0",
    ));
    for want in [
        "remote.connect[0]: \"udp/1.2.3.4:7447\": protocol \"udp\" is not one eatr builds with (tcp or tls)",
        "remote.connect[1]: \"tcp/10.0.0.2\" has no :PORT",
        "remote.connect[2]: \"tls/10.0.0.2:7447\" needs [remote.tls] (its certificates)",
        "remote.connect[3]: \"tcp/10.0.0.2:99999\": port \"99999\" is not in 0..=65535",
        "remote.jpeg_quality: must be in 1..=100, got 0",
        "remote.rate_hz: must be in 10..=2000 Hz, got 1000000000",
        "remote.link_delay_ms: must be in 0..=1000 ms, got 5000",
    ] {
        assert!(problems.iter().any(|p| p == want), "missing {want:?} in {problems:#?}");
    }
    let problems = problems_of(&with_remote("side = \"robot\""));
    assert!(
        problems
            .iter()
            .any(|p| p.starts_with("remote.side: is \"robot\" but neither")),
        "{problems:?}"
    );
    // Plain TCP leaves the machine only with a warning-free config on loopback.
    let problems = problems_of(&with_remote(
        "side = \"robot\"\nlisten = [\"tcp/0.0.0.0:7447\"]",
    ));
    assert!(
        problems
            .iter()
            .any(|p| p.contains("leaves this machine unauthenticated")),
        "{problems:?}"
    );
}

#[test]
fn the_timeouts_must_cover_the_declared_link_delay() {
    let problems = problems_of(&with_remote(
        "side = \"policy\"\nconnect = [\"tcp/127.0.0.1:7447\"]\nlink_delay_ms = 100.0",
    ));
    assert_eq!(
        problems,
        vec![
            "policy.state_timeout_ms: is 50 ms, less than the 120 ms a state is old when it arrives (remote.state_hz's period, the delay, the loops) with remote.link_delay_ms = 100: raise it to at least 120".to_string(),
            "policy.max_skew_ms: is 100 ms, less than the 230 ms between the newest frame and the newest state with remote.link_delay_ms = 100: raise it to at least 230".to_string(),
        ]
    );
    let problems = problems_of(&with_remote(
        "side = \"robot\"\nlisten = [\"tcp/127.0.0.1:7447\"]\nlink_delay_ms = 100.0",
    ));
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(
        problems[0].starts_with("executor.chunk_deadline_ms: is 350 ms, less than the 450 ms"),
        "{problems:?}"
    );
    // States forwarded at 20 Hz are up to 50 ms old before the link adds its delay.
    let problems = problems_of(
        &with_remote(
            "side = \"policy\"\nconnect = [\"tcp/127.0.0.1:7447\"]\nstate_hz = 20.0\nlink_delay_ms = 0.0",
        )
        .replacen("max_skew_ms = 100.0", "max_skew_ms = 150.0", 1),
    );
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(
        problems[0].starts_with("policy.state_timeout_ms: is 50 ms, less than the 65 ms"),
        "{problems:?}"
    );
    let problems = problems_of(&with_remote(
        "side = \"robot\"\nlisten = [\"tcp/127.0.0.1:7447\"]\nrate_hz = 100.0\nstate_hz = 150.0",
    ));
    assert_eq!(
        problems,
        vec!["remote.state_hz: is 150 Hz, above remote.rate_hz = 100 Hz: the loop forwards at most one state a cycle; lower it or raise remote.rate_hz".to_string()]
    );
    // The expert reads the simulated world on the robot's host.
    let text = with_remote("side = \"policy\"\nconnect = [\"tcp/127.0.0.1:7447\"]").replacen(
        "kind = \"model\"",
        "kind = \"expert\"",
        1,
    );
    assert!(problems_of(&text)
        .iter()
        .any(|p| p.starts_with("policy.kind: \"expert\"")));
}
