//! `eatrctl scene`: renders the configured synthetic stereo scene (`camera.sim`) into two PNG
//! files, as the capture role would at a given time: to check an occlusion or a camera pose
//! before running, or to show one.

use eatr_drivers::camera::{HeadJoints, OccluderPlacement, RigPose, SimStereoScene};
use eatr_rt_config::Config;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct SceneArgs {
    /// The primary (left) view, PNG.
    #[arg(long, value_name = "L.png")]
    left: PathBuf,
    /// The auxiliary (right) view, PNG.
    #[arg(long, value_name = "R.png")]
    right: PathBuf,
    /// Seconds after capture start: `camera.sim.occlusion` applies as it would then.
    #[arg(long, default_value_t = 0.0, value_name = "S", value_parser = eatr_tools::args::delay_s)]
    time_s: f64,
    /// Show the occluder regardless of the schedule (at `camera.sim.occlusion`'s place, or
    /// the default one).
    #[arg(long)]
    occluder: bool,
    /// Head and waist angles for head motion, rad: `HEAD_YAW,HEAD_PITCH,WAIST_YAW,WAIST_PITCH`.
    #[arg(long, value_delimiter = ',', num_args = 4, value_name = "RAD", value_parser = eatr_tools::args::angle_rad)]
    head: Option<Vec<f64>>,
}

pub fn run(config: &Config, args: &SceneArgs) -> Result<String, String> {
    let camera = &config.camera;
    let mut scene = SimStereoScene::new(camera);
    if let Some(h) = &args.head {
        let upright = scene.pose();
        scene.set_pose(RigPose::following(
            &upright,
            &HeadJoints {
                head_yaw_rad: h[0],
                head_pitch_rad: h[1],
                waist_yaw_rad: h[2],
                waist_pitch_rad: h[3],
            },
        ));
    }
    let shown = args.occluder || camera.sim.occluder_at(args.time_s);
    scene.place_occluder(shown.then_some(OccluderPlacement::configured(&camera.sim)));
    let n = scene.view_bytes();
    let (mut left, mut right) = (vec![0u8; n], vec![0u8; n]);
    scene.render(&mut left, &mut right);
    for (path, rgb) in [(&args.left, &left), (&args.right, &right)] {
        let png = eatr_recording::encode_png_rgb(rgb, camera.width_px, camera.height_px)
            .map_err(|e| e.to_string())?;
        eatr_rt_config::files::write_output(path, &png)?;
    }
    Ok(format!(
        "{}x{} per view at t = {} s, occluder {}: {} and {}",
        camera.width_px,
        camera.height_px,
        args.time_s,
        if shown { "shown" } else { "absent" },
        args.left.display(),
        args.right.display()
    ))
}
