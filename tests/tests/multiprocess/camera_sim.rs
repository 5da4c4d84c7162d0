//! The capture role's synthetic scene in a process: the scheduled occluder of
//! `[camera.sim.occlusion]` appears and disappears on time, hiding the bottle in the primary
//! view only.

use eatr_shm_schema::ipc::Ipc;
use eatr_shm_schema::services::StereoFrameTopic;
use eatr_tests::{wait_for, TestSystem};
use std::time::Duration;

/// Pixels of the bottle's green (as the scene's own tests count them).
fn bottle_pixels(view: &[u8]) -> usize {
    view.chunks_exact(3)
        .filter(|p| {
            let (r, g, b) = (i32::from(p[0]), i32::from(p[1]), i32::from(p[2]));
            g > r + 40 && g > b + 20
        })
        .count()
}

#[test]
fn the_scheduled_occluder_hides_the_bottle_in_the_primary_view_for_its_duration() {
    let mut sys = TestSystem::new("camera-occlusion", |t| {
        format!("{t}\n[camera.sim.occlusion]\nstart_s = 1.5\nduration_s = 1.5\n")
    });
    let ipc = Ipc::with_node_name(
        &sys.options,
        &format!("{}.test", sys.options.service_prefix),
    )
    .unwrap();
    let mut frames = ipc.subscriber::<StereoFrameTopic>().unwrap();
    sys.spawn_eatrd_logged(&["capture", "--sim"]);
    // (left bottle pixels, right bottle pixels, t_ns) of each frame, in order, until 4.5 s of
    // frames arrived.
    let mut seen: Vec<(usize, usize, u64)> = Vec::new();
    wait_for(Duration::from_secs(30), || {
        let _ = frames.for_each(|f| {
            seen.push((
                bottle_pixels(f.left()),
                bottle_pixels(f.right()),
                f.header.t_ns,
            ))
        });
        let span = seen.last().map_or(0, |l| l.2) - seen.first().map_or(0, |f| f.2);
        (span > 4_500_000_000).then_some(())
    })
    .unwrap_or_else(|| panic!("{} frames:\n{}", seen.len(), sys.log_tail(20)));
    let hidden: Vec<bool> = seen.iter().map(|&(l, _, _)| l == 0).collect();
    let first = hidden
        .iter()
        .position(|&h| h)
        .expect("the occluder never came");
    let last = hidden.iter().rposition(|&h| h).unwrap();
    assert!(
        first > 0 && last + 1 < hidden.len(),
        "visible before and after: {hidden:?}"
    );
    assert!(
        hidden[first..=last].iter().all(|&h| h),
        "one contiguous occlusion: {hidden:?}"
    );
    // Its 1.5 s (loosely: frames are sparse on a loaded machine), and the auxiliary view
    // keeps the bottle meanwhile.
    let hidden_s = (seen[last].2 - seen[first].2) as f64 / 1e9;
    assert!((0.5..2.5).contains(&hidden_s), "occluded for {hidden_s} s");
    assert!(
        seen[first..=last].iter().all(|&(_, r, _)| r > 50),
        "auxiliary lost the bottle"
    );
    assert!(seen[..first].iter().all(|&(l, _, _)| l > 50));
}

/// Mean column of the bottle's pixels in a view, if it shows.
fn bottle_column(view: &[u8], width: usize) -> Option<f64> {
    let (mut n, mut sum) = (0usize, 0.0);
    for (i, p) in view.chunks_exact(3).enumerate() {
        let (r, g, b) = (i32::from(p[0]), i32::from(p[1]), i32::from(p[2]));
        if g > r + 40 && g > b + 20 {
            n += 1;
            sum += (i % width) as f64;
        }
    }
    (n > 50).then(|| sum / n as f64)
}

#[test]
fn with_head_motion_the_cameras_turn_with_the_measured_head() {
    // A trajectory that holds every joint at home and turns the head 0.35 rad to the left.
    let config = eatr_rt_config::Config::load(None).unwrap();
    let names = config.robot.joint_names();
    let row: Vec<String> = config
        .robot
        .joints
        .iter()
        .map(|j| {
            format!(
                "{}",
                if j.name == "head_yaw" {
                    0.35
                } else {
                    j.home_rad
                }
            )
        })
        .collect();
    let mut csv = format!("{}\n", names.join(","));
    for _ in 0..50 {
        csv.push_str(&row.join(","));
        csv.push('\n');
    }
    let mut sys = TestSystem::new("camera-head", |t| {
        t.replacen("head_motion = false", "head_motion = true", 1)
            .replacen(
                "source = \"reach\"",
                "source = \"file\"\nfile = \"head.csv\"",
                1,
            )
    });
    std::fs::write(sys.dir.join("head.csv"), csv).unwrap();
    let ipc = Ipc::with_node_name(
        &sys.options,
        &format!("{}.test", sys.options.service_prefix),
    )
    .unwrap();
    let mut frames = ipc.subscriber::<StereoFrameTopic>().unwrap();
    sys.spawn_eatrd_logged(&["up", "--sim"]);
    let width = config.camera.width_px as usize;
    let column = |frames: &mut eatr_shm_schema::ipc::Subscriber<eatr_shm_schema::StereoFrame>| {
        wait_for(Duration::from_secs(30), || {
            frames
                .with_latest(|f| bottle_column(f.left(), width))
                .unwrap()
                .flatten()
        })
    };
    let ahead = column(&mut frames).unwrap_or_else(|| panic!("no frame:\n{}", sys.log_tail(20)));
    // The executor follows the file, the simulated head turns, the cameras with it: the bottle
    // (ahead) moves right in the image by about f * tan(0.35) * cos(pitch) = 45 px.
    let turned = wait_for(Duration::from_secs(40), || {
        column(&mut frames).filter(|&u| u > ahead + 25.0)
    });
    assert!(
        turned.is_some(),
        "the bottle stayed at column {ahead:.1} (last {:?}):\n{}",
        column(&mut frames),
        sys.log_tail(20)
    );
}
