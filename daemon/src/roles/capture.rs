//! `capture`: renders (or, later, grabs) stereo pairs straight into loaned frame samples on
//! `<prefix>/camera/stereo` at `camera.rate_hz`.

use eatr_drivers::camera::SimStereoScene;
use eatr_rt_config::CameraSource;
use eatr_shm_schema::ipc::monotonic_ns;
use eatr_shm_schema::services::StereoFrameTopic;
use eatr_shm_schema::RoleState;

use crate::runtime::{report_latency, report_loop_timing, RoleContext, RoleError};
use crate::timing::{LatencyStats, PeriodicTimer};

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let camera = &ctx.config.camera;
    if camera.source != CameraSource::Sim {
        return Err(RoleError::Setup(format!(
            "camera.source = {:?} is not available in this build yet (V4L2 and replay capture are \
             tracked separately); run with --sim for the synthetic scene",
            camera.source
        )));
    }
    ctx.apply_rt();
    let mut scene = SimStereoScene::new(camera);
    let mut publisher = ctx.ipc.publisher::<StereoFrameTopic>()?;
    let mut health = ctx.health()?;
    let mut timer = PeriodicTimer::new(camera.rate_hz);
    let mut jitter = LatencyStats::default();
    let mut render_time = LatencyStats::default();
    let mut send_failures = 0u64;
    let (width, height) = (camera.width_px, camera.height_px);
    tracing::info!(
        width,
        height,
        rate_hz = camera.rate_hz,
        "capture: synthetic stereo scene"
    );

    while !ctx.stop.is_raised() {
        let wake = timer.wait();
        jitter.record_ns(wake.lateness_ns);
        health.loop_iteration();
        let capture_ns = monotonic_ns();
        let sent = publisher.send_with(capture_ns, |frame| {
            frame
                .set_size(width, height)
                .expect("validated against the capacity");
            let (left, right) = frame.views_mut();
            scene.render(left, right);
            frame.left_t_ns = capture_ns;
            frame.right_t_ns = capture_ns;
            frame.dropped_frames = send_failures;
        });
        let done = monotonic_ns();
        match sent {
            Ok(_) => {
                health.output(done);
                render_time.record_ns(done - capture_ns);
            }
            Err(e) => {
                send_failures += 1;
                tracing::warn!("capture: {e}");
            }
        }
        timer.finished();
        let schedule = timer.schedule();
        health.maybe_publish(done, RoleState::Ok, |h| {
            report_loop_timing(h, schedule, &jitter);
            report_latency(h, &render_time);
            h.push_counter("frames_sent", publisher.next_seq() - 1);
            h.push_counter("send_failures", send_failures);
        });
    }
    health.publish_stopping();
    Ok(())
}
