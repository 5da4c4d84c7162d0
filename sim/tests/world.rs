//! The MuJoCo world: the model against the config, bad MJCF, the actuator law inside the
//! physics, settling, the occluded condition per seed, rendering and lockstep episodes.
#![cfg(feature = "mujoco")]

use eatr_rt_config::Config;
use eatr_sim::mjcf::{self, BaseMount, MjcfOptions};
use eatr_sim::model::{compile, ModelMap};
use eatr_sim::state::contact;
use eatr_sim::{
    task_truth, BasketColour, Condition, EpisodeSpec, Instructions, Lockstep, LockstepSettings,
    MitCommand, PositionSet, Renderer, SimError, TaskParams, World,
};
use mujoco_rs::prelude::*;

fn config() -> Config {
    Config::load(None).unwrap()
}

/// The config index of joint `name`.
fn joint_index(config: &Config, name: &str) -> usize {
    config
        .robot
        .joints
        .iter()
        .position(|j| j.name == name)
        .unwrap_or_else(|| panic!("no joint {name}"))
}

fn text(config: &Config) -> String {
    mjcf::scene_mjcf(config, MjcfOptions::default()).unwrap()
}

#[test]
fn the_compiled_model_matches_the_config_joint_for_joint() {
    let config = config();
    let model = compile(&text(&config), "test").unwrap();
    assert_eq!(model.ffi().nu as usize, config.robot.joints.len());
    let trn = model.actuator_trnid();
    for (i, j) in config.robot.joints.iter().enumerate() {
        // Actuator i (config order) drives the joint of config joint i's name.
        let jid = trn[i][0] as usize;
        assert_eq!(
            model.id_to_name(MjtObjBase::mjOBJ_JOINT, jid),
            Some(j.name.as_str()),
            "actuator {i}"
        );
        assert_eq!(
            model.id_to_name(MjtObjBase::mjOBJ_ACTUATOR, i),
            Some(j.name.as_str())
        );
        assert_eq!(model.jnt_type()[jid], MjtJoint::mjJNT_HINGE, "{}", j.name);
        assert_eq!(
            model.jnt_range()[jid],
            [j.limits.pos_min_rad, j.limits.pos_max_rad],
            "{}",
            j.name
        );
        assert_eq!(
            model.actuator_ctrlrange()[i],
            [-j.limits.effort_nm, j.limits.effort_nm],
            "{}",
            j.name
        );
        let axis = model.jnt_axis()[jid];
        assert!((axis[0].powi(2) + axis[1].powi(2) + axis[2].powi(2) - 1.0).abs() < 1e-9);
    }
    // Cameras: fovy from hfov at the view's aspect, baseline apart, on the head.
    let cam = &config.camera;
    let left = model
        .name_to_id(MjtObjBase::mjOBJ_CAMERA, mjcf::CAMERA_LEFT)
        .unwrap();
    let right = model
        .name_to_id(MjtObjBase::mjOBJ_CAMERA, mjcf::CAMERA_RIGHT)
        .unwrap();
    let fovy = mjcf::fovy_deg(cam.hfov_deg, cam.width_px, cam.height_px);
    assert!((model.cam_fovy()[left] - fovy).abs() < 1e-9);
    let (pl, pr) = (model.cam_pos()[left], model.cam_pos()[right]);
    assert!(
        (pl[1] - pr[1] - cam.baseline_m).abs() < 1e-12,
        "left is +y of right by the baseline"
    );
    let head = model.name_to_id(MjtObjBase::mjOBJ_BODY, "head").unwrap();
    assert_eq!(model.cam_bodyid()[left] as usize, head);
    assert_eq!(
        model.cam_resolution()[left],
        [cam.width_px as i32, cam.height_px as i32]
    );
    assert!(model
        .name_to_id(MjtObjBase::mjOBJ_SITE, mjcf::IMU_SITE)
        .is_some());
    ModelMap::check(&model, &config, "test").unwrap();
    // Fixed mount: no free joint on the robot; the free base adds one in front of the rest.
    assert!(model
        .name_to_id(MjtObjBase::mjOBJ_JOINT, mjcf::BASE_JOINT)
        .is_none());
    let free = compile(
        &mjcf::scene_mjcf(
            &config,
            MjcfOptions {
                base: BaseMount::Free,
            },
        )
        .unwrap(),
        "free",
    )
    .unwrap();
    let base = free
        .name_to_id(MjtObjBase::mjOBJ_JOINT, mjcf::BASE_JOINT)
        .unwrap();
    assert_eq!(free.jnt_type()[base], MjtJoint::mjJNT_FREE);
    assert_eq!(free.ffi().nq, model.ffi().nq + 7);
}

#[test]
fn broken_or_disagreeing_mjcf_is_refused_with_what_to_fix() {
    let config = config();
    let good = text(&config);
    // Not XML MuJoCo can read: its parser's message comes through.
    let broken = good.replacen("</worldbody>", "", 1);
    match compile(&broken, "broken.xml") {
        Err(SimError::Mjcf {
            source_name,
            message,
        }) => {
            assert_eq!(source_name, "broken.xml");
            assert!(!message.is_empty());
        }
        other => panic!("{other:?}"),
    }
    // A limit that disagrees with the config names the joint.
    let knee = &config
        .robot
        .joints
        .iter()
        .find(|j| j.name == "left_knee")
        .unwrap()
        .limits;
    let edited = good.replacen(
        &format!(
            r#"name="left_knee" class="leg" axis="0 1 0" range="{} {}""#,
            knee.pos_min_rad, knee.pos_max_rad
        ),
        r#"name="left_knee" class="leg" axis="0 1 0" range="-0.1 2.0""#,
        1,
    );
    assert_ne!(edited, good);
    let e = ModelMap::check(
        &compile(&edited, "edited.xml").unwrap(),
        &config,
        "edited.xml",
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("left_knee") && e.to_string().contains("edited.xml"),
        "{e}"
    );
    // Actuators out of config order.
    let swapped = good
        .replacen(
            r#"<motor name="left_hip_pitch" joint="left_hip_pitch""#,
            "@@",
            1,
        )
        .replacen(
            r#"<motor name="left_hip_roll" joint="left_hip_roll""#,
            r#"<motor name="left_hip_pitch" joint="left_hip_pitch""#,
            1,
        )
        .replacen(
            "@@",
            r#"<motor name="left_hip_roll" joint="left_hip_roll""#,
            1,
        );
    let e = ModelMap::check(
        &compile(&swapped, "swapped.xml").unwrap(),
        &config,
        "swapped.xml",
    )
    .unwrap_err();
    assert!(e.to_string().contains("order"), "{e}");
    // A file on disk: World::from_file reports the path.
    let dir = std::env::temp_dir().join(format!("eatr-sim-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("broken.xml");
    std::fs::write(&path, &broken).unwrap();
    let spec = EpisodeSpec::sample(0, Condition::Clean, PositionSet::Id);
    let e = World::from_file(&config, spec, &path)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("broken.xml"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_actuator_law_inside_the_physics_matches_a_hand_computation() {
    let config = config();
    let spec = EpisodeSpec::sample(2, Condition::Clean, PositionSet::Id);
    let mut world = World::new(&config, spec).unwrap();
    world.settle_at_home(&config, 0.5);
    let before = world.joint_state();
    let elbow = joint_index(&config, "right_elbow");
    let effort = config.robot.joints[elbow].limits.effort_nm;
    let c = MitCommand {
        q_rad: before.q_rad[elbow] + 0.1,
        dq_rad_s: 0.3,
        kp_nm_per_rad: 40.0,
        kd_nm_s_per_rad: 1.0,
        tau_ff_nm: 0.5,
    };
    // One physics step: the torque comes from the state at its start.
    let dt = world.timestep_s();
    world.step(dt, |j| (j == elbow).then_some(c));
    let tau = world.state().joint_tau_nm[elbow];
    let by_hand = 40.0 * 0.1 + 1.0 * (0.3 - before.dq_rad_s[elbow]) + 0.5;
    assert!((tau - by_hand).abs() < 1e-9, "{tau} vs {by_hand}");
    // Saturation at the effort limit; the other joints are passive (no torque).
    let far = MitCommand { q_rad: 2.0, ..c };
    world.step(dt, |j| (j == elbow).then_some(far));
    let s = world.state();
    assert_eq!(s.joint_tau_nm[elbow], effort);
    assert!(s
        .joint_tau_nm
        .iter()
        .enumerate()
        .all(|(j, &t)| j == elbow || t == 0.0));
    // And the joint accelerates the way the torque says: positive torque, the elbow flexes.
    world.step(0.05, |j| (j == elbow).then_some(far));
    assert!(world.joint_state().q_rad[elbow] > before.q_rad[elbow] + 0.01);
}

#[test]
fn the_robot_settles_at_home_and_the_bottle_stands_on_the_table() {
    let config = config();
    let spec = EpisodeSpec::sample(5, Condition::Clean, PositionSet::Id);
    let mut world = World::new(&config, spec).unwrap();
    world.settle_at_home(&config, 2.0);
    let js = world.joint_state();
    for (i, j) in config.robot.joints.iter().enumerate() {
        // Gravity sag under the PD gains stays small; nothing moves any more.
        assert!(
            (js.q_rad[i] - j.home_rad).abs() < 0.06,
            "{} at {} (home {})",
            j.name,
            js.q_rad[i],
            j.home_rad
        );
        assert!(
            js.dq_rad_s[i].abs() < 0.01,
            "{} moving at {}",
            j.name,
            js.dq_rad_s[i]
        );
    }
    assert_eq!(world.unstable_steps(), 0);
    let s = world.state();
    assert!(s.bottle_contacts & contact::TABLE != 0);
    let truth = task_truth(&s, &TaskParams::from_config(&config));
    assert!(truth.bottle_lift_m.abs() < 0.002 && !truth.grasped && truth.returned);
    assert_eq!(
        truth.bottle_in_view,
        [true, true],
        "the bottle is in both views at home"
    );
    assert!((s.t_s() - 2.0).abs() < 1e-9);
}

#[test]
fn occluded_hides_the_bottle_in_the_left_view_only_for_every_seed() {
    let config = config();
    let mut renderer = Renderer::without_gl(&config, MjcfOptions::default()).unwrap();
    for positions in [PositionSet::Id, PositionSet::Ood] {
        for seed in 0..12 {
            let spec = EpisodeSpec::sample(seed, Condition::Occluded, positions);
            let mut world = World::new(&config, spec).unwrap();
            world.settle_at_home(&config, 0.5);
            let s = world.state();
            assert_eq!(s.occluder_active, 1);
            let v = renderer.bottle_view(&s).unwrap();
            assert_eq!(
                v.visible_fraction[0], 0.0,
                "seed {seed} {positions}: left sees {v:?}"
            );
            assert!(
                v.visible_fraction[1] > 0.05,
                "seed {seed} {positions}: right sees {v:?}"
            );
            assert!(v.bottle_px[0].is_none() && v.bottle_px[1].is_some());
            // The same scene, clean: the bottle is in full view in both.
            let mut clean = World::new(
                &config,
                EpisodeSpec {
                    condition: Condition::Clean,
                    ..spec
                },
            )
            .unwrap();
            clean.settle_at_home(&config, 0.5);
            let v = renderer.bottle_view(&clean.state()).unwrap();
            assert!(
                v.visible_fraction[0] > 0.9 && v.visible_fraction[1] > 0.9,
                "seed {seed}: {v:?}"
            );
        }
    }
}

#[test]
fn both_views_render_and_show_the_bottle_with_disparity() {
    let config = config();
    let spec = EpisodeSpec::sample(4, Condition::Clean, PositionSet::Id);
    let mut world = World::new(&config, spec).unwrap();
    world.settle_at_home(&config, 0.5);
    let mut renderer = Renderer::new(&config).unwrap();
    let n = renderer.view_bytes();
    let (mut left, mut right) = (vec![0u8; n], vec![0u8; n]);
    let s = world.state();
    let v = renderer.render(&s, &mut left, &mut right).unwrap();
    assert_ne!(left, right);
    let distinct: std::collections::HashSet<&[u8]> = left.chunks(3).collect();
    assert!(distinct.len() > 50, "a real image, not a flat fill");
    let (l, r) = (v.bottle_px[0].unwrap(), v.bottle_px[1].unwrap());
    // The primary (left) camera sees the bottle further right than the auxiliary one.
    assert!(l[0] > r[0] + 1.0, "{l:?} {r:?}");
    // The bottle's green is where the pixel says.
    let px = |img: &[u8], [u, v]: [f64; 2]| {
        let i = (v as usize * config.camera.width_px as usize + u as usize) * 3;
        [img[i], img[i + 1], img[i + 2]]
    };
    let [rr, gg, bb] = px(&left, l);
    assert!(gg > rr && gg > bb, "bottle pixel {rr},{gg},{bb}");
    // A state of another model (free base: more qpos) is refused by name.
    let mut other = s;
    other.nq += 7;
    assert!(renderer
        .render(&other, &mut left, &mut right)
        .unwrap_err()
        .to_string()
        .contains("qpos"));
}

#[test]
fn lockstep_episodes_grasp_and_place_in_the_instructed_basket() {
    let config = config();
    for (seed, instruction) in [
        (11u64, "put the bottle in the red basket"),
        (12, "put the bottle in the blue basket"),
        (13, "put the bottle in the left basket"),
    ] {
        let mut settings =
            LockstepSettings::with_instructions(&config, Instructions::One(instruction.into()));
        settings.timeout_s = 60.0;
        let spec = EpisodeSpec::sample(seed, Condition::Clean, PositionSet::Id);
        let r = Lockstep::new(&config, settings)
            .unwrap()
            .run_episode(spec)
            .unwrap();
        let want = match instruction {
            i if i.contains("red") => BasketColour::Red,
            i if i.contains("blue") => BasketColour::Blue,
            _ => spec.colour_on(eatr_sim::Side::Left),
        };
        assert!(r.grasp, "seed {seed}: never grasped: {r:?}");
        assert_eq!(r.placed_in, Some(want), "seed {seed}: {r:?}");
        assert!(r.success && r.returned, "seed {seed}: {r:?}");
        assert!(r.subtasks.iter().all(|s| s.done), "{r:?}");
        let times: Vec<f64> = r.subtasks.iter().map(|s| s.t_s.unwrap()).collect();
        assert!(
            times.windows(2).all(|w| w[0] <= w[1]),
            "subtasks in order: {times:?}"
        );
        assert!(r.t_grasp_s.unwrap() < r.t_total_s.unwrap());
        // The near-miss measures of a policy that fails read the success too: a gripper at
        // the bottle, the bottle lifted over the basket's rim.
        assert!(r.min_hand_to_bottle_m < 0.02, "{r:?}");
        assert!(r.max_bottle_lift_m > 0.1, "{r:?}");
        assert_eq!(r.policy, "expert");
        eprintln!(
            "seed {seed}: success in {:.1} s simulated, {:.2} s wall ({:.1} sim-s per wall-s), {} chunks",
            r.sim_s,
            r.wall_s,
            r.sim_s / r.wall_s,
            r.chunks_accepted
        );
    }
}

#[test]
fn by_default_each_subtask_runs_under_its_own_instruction_as_the_sequencer_gives_them() {
    let config = config();
    let task = eatr_rt_config::task::TaskFile::bottle_to_basket();
    let want: Vec<String> = task.subtask.iter().map(|s| s.instruction.clone()).collect();
    let mut settings = LockstepSettings::from_config(&config).unwrap();
    assert_eq!(
        settings.instructions,
        Instructions::PerSubtask(want.clone())
    );
    settings.timeout_s = 60.0;
    let spec = EpisodeSpec::sample(12, Condition::Clean, PositionSet::Id);
    // Every tick's instruction is the one of the subtask in progress.
    let mut seen: Vec<(Option<&'static str>, String)> = Vec::new();
    let r = Lockstep::new(&config, settings)
        .unwrap()
        .run_episode_observed(spec, |tick| {
            if seen.last().map(|(s, i)| (*s, i.as_str())) != Some((tick.subtask, tick.instruction))
            {
                seen.push((tick.subtask, tick.instruction.to_string()));
            }
            Ok(())
        })
        .unwrap();
    assert!(r.success, "{r:?}");
    assert_eq!(r.instructions, want, "{r:?}");
    // Judged against the basket the place instruction names (the task's blue one).
    assert!(r.instruction.contains("blue"), "{r:?}");
    assert_eq!(r.placed_in, Some(BasketColour::Blue), "{r:?}");
    // The ticks' subtasks in order; a clean scene shows the bottle at once, so the search
    // can be done before the first tick.
    let names: Vec<&str> = seen.iter().filter_map(|(s, _)| *s).collect();
    let all = eatr_sim::lockstep::SUBTASKS;
    assert!(names.len() >= 4 && all.ends_with(&names), "{seen:?}");
    for (subtask, instruction) in &seen {
        let k = task
            .subtask
            .iter()
            .position(|s| Some(s.name.as_str()) == *subtask)
            .unwrap();
        assert_eq!(instruction, &want[k], "{seen:?}");
    }
    // A task file whose subtasks this world does not judge is refused by name.
    let dir = std::env::temp_dir().join(format!("eatr-sim-task-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("other.toml");
    std::fs::write(
        &file,
        "name = \"wave\"\ndescription = \"wave\"\n[[subtask]]\nname = \"wave\"\ninstruction = \"wave hello\"\n",
    )
    .unwrap();
    let mut other = config.clone();
    other.task.file = Some(file);
    let e = LockstepSettings::from_config(&other)
        .unwrap_err()
        .to_string();
    assert!(e.contains("wave") && e.contains("--instruction"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The expert, fed the instruction naming the other basket for the first second (the live
/// policy's first chunks may come before the task's first instruction), then the one the
/// episode is judged on.
struct LateInstruction {
    expert: eatr_sim::Expert,
    first: String,
    until_s: f64,
}

impl eatr_sim::LockstepPolicy for LateInstruction {
    fn name(&self) -> String {
        "expert".into()
    }
    fn chunk(
        &mut self,
        input: &eatr_sim::PolicyInput<'_>,
    ) -> Result<Box<eatr_shm_schema::ActionChunk>, SimError> {
        let mut input = *input;
        if input.t_s < self.until_s {
            input.instruction = &self.first;
        }
        eatr_sim::LockstepPolicy::chunk(&mut self.expert, &input)
    }
    fn hand(&self) -> Option<eatr_sim::Side> {
        eatr_sim::LockstepPolicy::hand(&self.expert)
    }
    fn phase(&self) -> Option<&'static str> {
        eatr_sim::LockstepPolicy::phase(&self.expert)
    }
}

#[test]
fn an_instruction_that_comes_late_still_picks_the_hand_on_its_basket_side() {
    use eatr_sim::Side;
    let config = config();
    let spec = EpisodeSpec::sample(7, Condition::Clean, PositionSet::Id);
    let name = |c: BasketColour| match c {
        BasketColour::Red => "red",
        BasketColour::Blue => "blue",
    };
    let (near, far) = (spec.colour_on(Side::Right), spec.colour_on(Side::Left));
    let mut settings = LockstepSettings::with_instructions(
        &config,
        Instructions::One(format!("put the bottle in the {} basket", name(near))),
    );
    settings.timeout_s = 60.0;
    let mut policy = LateInstruction {
        expert: eatr_sim::Expert::new(&config).unwrap(),
        first: format!("put the bottle in the {} basket", name(far)),
        until_s: 1.0,
    };
    let r = Lockstep::new(&config, settings)
        .unwrap()
        .run_episode_with(spec, &mut policy, None, |_| Ok(()))
        .unwrap();
    assert_eq!(
        eatr_sim::LockstepPolicy::hand(&policy),
        Some(Side::Right),
        "{r:?}"
    );
    assert_eq!(r.placed_in, Some(near), "{r:?}");
    assert!(r.success, "{r:?}");
}

#[test]
fn the_free_base_switch_frees_the_pelvis() {
    let config = config();
    let spec = EpisodeSpec::sample(6, Condition::Clean, PositionSet::Id);
    let fixed = World::new(&config, spec).unwrap();
    let mut free = World::with_options(
        &config,
        spec,
        MjcfOptions {
            base: BaseMount::Free,
        },
    )
    .unwrap();
    assert_eq!(free.state().nq, fixed.state().nq + 7);
    let z0 = free.state().base.pos_m[2];
    // Without a balance controller the robot drops: the base is really free.
    free.step(0.3, |_| None::<MitCommand>);
    let z1 = free.state().base.pos_m[2];
    assert!(z1 < z0 - 0.05, "pelvis {z0} -> {z1}");
    let mut held = fixed;
    held.step(0.3, |_| None::<MitCommand>);
    assert!(
        (held.state().base.pos_m[2] - z0).abs() < 1e-9,
        "the mount holds the pelvis"
    );
}

#[test]
fn the_live_world_holds_its_brakes_until_driven_and_publishes_a_checked_state() {
    use eatr_drivers::sim::{ActuatorCommand, JointPhysics};
    let config = config();
    let mut world = eatr_sim::live::open_world(&config).unwrap();
    let elbow = joint_index(&config, "left_elbow");
    let start = world.joint(elbow).0;
    // No motor has been driven: every joint is held where it settled.
    for _ in 0..500 {
        world.step(0.002, &mut |_| None);
    }
    assert!(
        (world.joint(elbow).0 - start).abs() < 0.01,
        "brakes slipped"
    );
    // Driven once, then released: the motor is passive and the forearm sags under gravity.
    let joints = &config.robot.joints;
    world.step(0.002, &mut |j| {
        Some(ActuatorCommand {
            q_rad: start,
            dq_rad_s: 0.0,
            kp_nm_per_rad: joints[j].kp_nm_per_rad,
            kd_nm_s_per_rad: joints[j].kd_nm_s_per_rad,
            tau_ff_nm: 0.0,
        })
    });
    for _ in 0..500 {
        world.step(0.002, &mut |_| None);
    }
    assert!(
        (world.joint(elbow).0 - start).abs() > 0.05,
        "a passive elbow did not move: {} -> {}",
        start,
        world.joint(elbow).0
    );
    let mut state = eatr_sim::SimState::empty();
    world.state_into(&mut state);
    assert_eq!(state.check(), Ok(()));
    assert_eq!(state.seed, config.simrobot.seed);
    assert!(world.time_s() > eatr_sim::live::SETTLE_S);
}

/// The live world's brakes hold home through the CAN bridge's damping-only commands (sent
/// while the executor is silent) and release at the first stiff command; a joint taken
/// over and then damped sags.
#[test]
fn the_live_world_keeps_home_until_a_motor_holds_a_position() {
    use eatr_drivers::sim::ActuatorCommand;
    let config = config();
    let elbow = joint_index(&config, "left_elbow");
    let mut world = eatr_sim::live::open_world(&config).unwrap();
    let settled_rad = world.joint(elbow).0;
    let damping = |j: usize| {
        Some(ActuatorCommand {
            q_rad: 0.0,
            dq_rad_s: 0.0,
            kp_nm_per_rad: 0.0,
            kd_nm_s_per_rad: config.executor.safe_damping_nm_s_per_rad,
            tau_ff_nm: 0.0,
        })
        .filter(|_| j < config.robot.dof())
    };
    for _ in 0..250 {
        world.step(0.002, &mut |j| damping(j));
    }
    let braked_rad = world.joint(elbow).0;
    assert!(
        (braked_rad - settled_rad).abs() < 0.005,
        "damping alone released the brake: elbow {settled_rad} -> {braked_rad} rad"
    );
    // One stiff command at the settled pose takes every joint over; damping then lets go.
    let q: Vec<f64> = (0..config.robot.dof()).map(|j| world.joint(j).0).collect();
    let stiff = |j: usize| {
        Some(ActuatorCommand {
            q_rad: q[j],
            dq_rad_s: 0.0,
            kp_nm_per_rad: config.robot.joints[j].kp_nm_per_rad,
            kd_nm_s_per_rad: config.robot.joints[j].kd_nm_s_per_rad,
            tau_ff_nm: 0.0,
        })
    };
    world.step(0.002, &mut |j| stiff(j));
    for _ in 0..250 {
        world.step(0.002, &mut |j| damping(j));
    }
    let sagged_rad = world.joint(elbow).0;
    assert!(
        (sagged_rad - braked_rad).abs() > 0.05,
        "a damped joint after a stiff command held its pose: elbow {braked_rad} -> {sagged_rad} rad"
    );
}
