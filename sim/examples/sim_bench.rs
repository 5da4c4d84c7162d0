//! Timings of the MuJoCo world on this machine, each with its baseline in the same run:
//! physics steps per second (baseline: the first-order `SimRobot` engine), one 320x240 view
//! through EGL with `offsamples=0 shadowsize=0` (baseline: MuJoCo's default quality), the
//! ray-cast bottle visibility, and one expert chunk.
//!
//! `cargo run --release -p eatr-sim --features mujoco --example sim_bench`

use std::time::Instant;

use eatr_rt_config::Config;
use eatr_sim::mjcf::{self, MjcfOptions};
use eatr_sim::{
    task_truth, Condition, EpisodeSpec, Expert, PositionSet, Renderer, TaskParams, World,
};
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

fn ms(t: Instant, n: u32) -> f64 {
    t.elapsed().as_secs_f64() * 1e3 / f64::from(n)
}

fn main() {
    let config = Config::load(None).unwrap();
    let spec = EpisodeSpec::sample(1, Condition::Clean, PositionSet::Id);
    let mut world = World::new(&config, spec).unwrap();
    world.settle_at_home(&config, 1.0);

    // Physics: holding home with the MIT law, 5 simulated seconds.
    let steps = (5.0 / world.timestep_s()).round() as u32;
    let t = Instant::now();
    world.settle_at_home(&config, 5.0);
    let mujoco_hz = f64::from(steps) / t.elapsed().as_secs_f64();
    let mut robot = eatr_drivers::sim::SimRobot::new(&config);
    let cmd: Vec<_> = config
        .robot
        .joints
        .iter()
        .map(|j| eatr_drivers::sim::ActuatorCommand {
            q_rad: j.home_rad,
            dq_rad_s: 0.0,
            kp_nm_per_rad: j.kp_nm_per_rad,
            kd_nm_s_per_rad: j.kd_nm_s_per_rad,
            tau_ff_nm: 0.0,
        })
        .collect();
    let t = Instant::now();
    for _ in 0..steps {
        robot.step(world.timestep_s(), |j| Some(cmd[j]));
    }
    let first_order_hz = f64::from(steps) / t.elapsed().as_secs_f64();
    println!(
        "physics: MuJoCo {:.0} steps/s ({:.1} simulated s per wall s at {:.0} Hz); first-order SimRobot {:.0} steps/s",
        mujoco_hz,
        mujoco_hz * world.timestep_s(),
        1.0 / world.timestep_s(),
        first_order_hz
    );

    // Rendering: both views, 40 frames after 5 warm-up frames.
    let state = world.state();
    let mut renderer = Renderer::new(&config).unwrap();
    let n = renderer.view_bytes();
    let (mut l, mut r) = (vec![0u8; n], vec![0u8; n]);
    for _ in 0..5 {
        renderer.render(&state, &mut l, &mut r).unwrap();
    }
    let frames = 40;
    let t = Instant::now();
    for _ in 0..frames {
        renderer.render(&state, &mut l, &mut r).unwrap();
    }
    let per_frame = ms(t, frames);
    let t = Instant::now();
    for _ in 0..frames {
        renderer.bottle_view(&state).unwrap();
    }
    let rays = ms(t, frames);
    println!(
        "render: {:.1} ms per stereo frame ({:.1} ms per view incl. {:.1} ms of visibility rays per frame)",
        per_frame,
        (per_frame - rays) / 2.0,
        rays
    );

    // Baseline: the same view with MuJoCo's default offscreen quality (4x MSAA, 4096 shadow map).
    let text = mjcf::scene_mjcf(&config, MjcfOptions::default())
        .unwrap()
        .replace(r#"<quality offsamples="0" shadowsize="0"/>"#, "")
        .replace(r#"castshadow="false""#, r#"castshadow="true""#);
    let model = MjModel::from_xml_string(&text).unwrap();
    let mut data = MjData::new(&model);
    data.qpos_mut()
        .copy_from_slice(&state.qpos[..state.nq as usize]);
    data.forward();
    let cam = model
        .name_to_id(MjtObjBase::mjOBJ_CAMERA, mjcf::CAMERA_LEFT)
        .unwrap();
    let mut gl = MjRenderer::builder()
        .width(config.camera.width_px)
        .height(config.camera.height_px)
        .camera(MjvCamera::new_fixed(cam))
        .build(&model)
        .unwrap();
    let base_frames = 5;
    gl.sync_data(&mut data).unwrap();
    gl.render().unwrap();
    let t = Instant::now();
    for _ in 0..base_frames {
        gl.sync_data(&mut data).unwrap();
        gl.render().unwrap();
    }
    println!(
        "render baseline (MuJoCo default quality, shadows on): {:.1} ms per view",
        ms(t, base_frames)
    );

    // One expert chunk (30 rows of IK and gravity offsets).
    let params = TaskParams::from_config(&config);
    let truth = task_truth(&state, &params);
    let joints = world.joint_state();
    let mut expert = Expert::new(&config).unwrap();
    let chunks = 20;
    let t = Instant::now();
    for k in 0..chunks {
        let _ = expert.chunk(
            u64::from(k),
            &truth,
            &joints,
            "put the bottle in the red basket",
        );
    }
    println!("expert: {:.2} ms per chunk", ms(t, chunks));
}
