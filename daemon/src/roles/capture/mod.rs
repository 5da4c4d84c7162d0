//! `capture`: stereo pairs straight into loaned frame samples on `<prefix>/camera/stereo`,
//! from one of the [`StereoSource`]s: the MuJoCo world's head cameras rendered at
//! `simrobot.render_rate_hz` ([`mujoco`]), the ray-cast scene of the first-order simulation at
//! `camera.rate_hz` ([`sim`]), V4L2 devices at their own rate ([`v4l2`]), or a recording or PNG folder at its
//! recorded pace ([`replay`]). One loop for all of them: the runtime paces it (the schedule,
//! or the source's own wait), the source fills the views, the role publishes and counts.

use eatr_rt_config::{CameraSource, SimEngine};
use eatr_shm_schema::ipc::{monotonic_ns, Publisher};
use eatr_shm_schema::services::StereoFrameTopic;
use eatr_shm_schema::{RoleState, StereoFrame};

use crate::runtime::{
    self, report_latency, Cycle, Outputs, Pace, Role, RoleContext, RoleError, StopFlag,
};
use crate::timing::LatencyStats;
use eatr_shm_schema::health::CaptureHealth;

mod mujoco;
mod replay;
mod sim;
mod v4l2;

/// Where a pair came from, in time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PairStamps {
    /// The sample's stamp, ns.
    pub t_ns: u64,
    pub left_t_ns: u64,
    pub right_t_ns: u64,
    /// Frames the source lost before this pair.
    pub dropped_frames: u64,
    /// Where the role's latency counts from: the start of the render or decode, or the
    /// driver's end-of-exposure stamp, ns.
    pub latency_from_ns: u64,
}

/// Why no pair was published this cycle.
#[derive(Debug, thiserror::Error)]
pub enum PairError {
    /// This pair is lost (it does not decode): counted, the next one may be fine.
    #[error("{0}")]
    Skipped(String),
    /// The source is gone (a device pulled): it reopens by itself; the role goes on.
    #[error("{0}")]
    Lost(String),
}

/// A source of stereo pairs.
pub trait StereoSource {
    /// How the loop is paced: the camera rate, or the source's own [`Self::wait`].
    fn pace(&self) -> Pace;

    /// A driven source waits here for its next pair (at most until `until_ns`); `true` when
    /// one can be captured now.
    fn wait(&mut self, until_ns: u64, stop: &StopFlag) -> bool {
        let _ = (until_ns, stop);
        true
    }

    /// Whether a pair is to be captured this cycle.
    fn ready(&self) -> bool {
        true
    }

    /// Fills `left` and `right` (RGB, the configured size) with the next pair; counts a
    /// skipped pair itself.
    fn capture(
        &mut self,
        now_ns: u64,
        left: &mut [u8],
        right: &mut [u8],
    ) -> Result<PairStamps, PairError>;

    /// The source's fields of the health sample and how it is.
    fn report(&self, now_ns: u64, h: &mut CaptureHealth) -> RoleState;

    /// The latency this source reports (render, decode, or exposure to publish), ms.
    fn latency_kind(&self) -> &'static str;
}

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    let camera = &ctx.config.camera;
    let source: Box<dyn StereoSource> = match camera.source {
        CameraSource::Replay => Box::new(replay::ReplaySource::open(&ctx)?),
        CameraSource::V4l2 => Box::new(v4l2::V4l2Source::new(camera)),
        CameraSource::Sim => match ctx.config.simrobot.engine {
            SimEngine::Mujoco => Box::new(mujoco::MujocoSource::new(&ctx)?),
            SimEngine::FirstOrder => Box::new(sim::SimSource::new(&ctx)?),
        },
    };
    ctx.apply_rt();
    let mut role = Capture {
        pace: source.pace(),
        source,
        publisher: ctx.ipc.publisher::<StereoFrameTopic>()?,
        size_px: (camera.width_px, camera.height_px),
        latency: LatencyStats::default(),
        send_failures: 0,
    };
    tracing::info!(
        width = camera.width_px,
        height = camera.height_px,
        source = ?camera.source,
        latency = role.source.latency_kind(),
        "capture: started"
    );
    let pace = role.pace;
    runtime::run(&ctx, pace, &mut role)
}

struct Capture {
    source: Box<dyn StereoSource>,
    pace: Pace,
    publisher: Publisher<StereoFrame>,
    size_px: (u32, u32),
    /// From the start of the capture to the published sample.
    latency: LatencyStats,
    send_failures: u64,
}

impl Role for Capture {
    type Health = CaptureHealth;

    fn name(&self) -> &'static str {
        "capture"
    }

    fn wait(&mut self, until_ns: u64, stop: &StopFlag) -> bool {
        self.source.wait(until_ns, stop)
    }

    fn write(&mut self, cycle: &Cycle, out: &mut Outputs) {
        if cycle.idle || !self.source.ready() {
            return;
        }
        let (width, height) = self.size_px;
        let start = cycle.now_ns;
        let (source, send_failures) = (&mut self.source, self.send_failures);
        let mut latency_from = start;
        let sent = self.publisher.send_if(start, |frame| {
            frame
                .set_size(width, height)
                .expect("validated against the capacity");
            let (left, right) = frame.views_mut();
            let stamps = source.capture(start, left, right)?;
            frame.header.t_ns = stamps.t_ns;
            frame.left_t_ns = stamps.left_t_ns;
            frame.right_t_ns = stamps.right_t_ns;
            frame.dropped_frames = stamps.dropped_frames.max(send_failures);
            latency_from = stamps.latency_from_ns;
            Ok::<(), PairError>(())
        });
        let done = monotonic_ns();
        match sent {
            Ok(Ok(_)) => {
                out.sent(done);
                self.latency.record_ns(done.saturating_sub(latency_from));
            }
            // The source counts its lost pairs.
            Ok(Err(PairError::Skipped(e))) => tracing::warn!("capture: {e}"),
            // The source logged it and reopens by itself.
            Ok(Err(PairError::Lost(_))) => {}
            Err(e) => {
                self.send_failures += 1;
                tracing::warn!("capture: {e}");
            }
        }
    }

    fn report(&self, h: &mut CaptureHealth) -> RoleState {
        report_latency(&mut h.common, &self.latency);
        h.counters.frames_sent = self.publisher.next_seq() - 1;
        h.counters.send_failures = self.send_failures;
        self.source.report(monotonic_ns(), h)
    }
}
