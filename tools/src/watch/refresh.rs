//! The refresh loop of both outputs: samples are read every [`SAMPLE_PERIOD`], so buffered
//! commands never pile up between frames, and a frame is made every refresh period.

use super::draw::draw;
use super::model::WatchModel;
use super::source::Source;
use super::terminal::{spawn_input, Input, TerminalGuard};
use super::text::render_plain;
use super::WatchArgs;
use eatr_shm_schema::ipc::monotonic_ns;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Shared memory is read at least this often, whatever the refresh period.
const SAMPLE_PERIOD: Duration = Duration::from_millis(50);

/// The refresh schedule shared by both outputs: read samples every [`SAMPLE_PERIOD`] and
/// produce a frame every period, until `frames` frames or `quit` says so.
struct Schedule {
    period_ns: u64,
    start_ns: u64,
    next_frame_ns: u64,
    frames: u64,
    max_frames: Option<u64>,
}

impl Schedule {
    fn new(args: &WatchArgs) -> Self {
        let now = monotonic_ns();
        Self {
            period_ns: args.period_ms * 1_000_000,
            start_ns: now,
            next_frame_ns: now,
            frames: 0,
            max_frames: args.frames,
        }
    }

    fn frame_due(&self, now_ns: u64) -> bool {
        now_ns >= self.next_frame_ns
    }

    /// Counts a frame; `true` when it was the last one.
    fn frame_done(&mut self, now_ns: u64) -> bool {
        self.frames += 1;
        self.next_frame_ns += self.period_ns;
        if self.next_frame_ns <= now_ns {
            // Behind (a slow terminal): skip, do not burst.
            self.next_frame_ns = now_ns + self.period_ns;
        }
        self.max_frames.is_some_and(|n| self.frames >= n)
    }

    /// How long to wait before reading samples again.
    fn wait(&self, now_ns: u64) -> Duration {
        Duration::from_nanos(self.next_frame_ns.saturating_sub(now_ns)).min(SAMPLE_PERIOD)
    }

    fn elapsed_s(&self, now_ns: u64) -> f64 {
        now_ns.saturating_sub(self.start_ns) as f64 / 1e9
    }
}

pub(super) fn run_plain(
    mut source: Source,
    mut model: WatchModel,
    args: &WatchArgs,
    stop: &AtomicBool,
) -> Result<(), String> {
    let mut schedule = Schedule::new(args);
    let stdout = std::io::stdout();
    while !stop.load(Ordering::Relaxed) {
        source.poll_samples(&mut model)?;
        let now = monotonic_ns();
        if schedule.frame_due(now) {
            source.poll_frame(&mut model)?;
            let now = monotonic_ns();
            let text = render_plain(
                &model.view(now),
                schedule.frames + 1,
                schedule.elapsed_s(now),
            );
            let mut out = stdout.lock();
            if writeln!(out, "{text}").and_then(|_| out.flush()).is_err() {
                // The reader went away (`| head`): nothing more to say.
                return Ok(());
            }
            if schedule.frame_done(now) {
                return Ok(());
            }
        }
        std::thread::sleep(schedule.wait(monotonic_ns()));
    }
    Ok(())
}

/// The terminal view, until a quit key, a signal, `--frames` or a terminal error.
pub(super) fn run_terminal(
    mut source: Source,
    mut model: WatchModel,
    args: &WatchArgs,
    stop: &AtomicBool,
) -> Result<(), String> {
    use ratatui::backend::CrosstermBackend;
    use std::sync::mpsc::RecvTimeoutError;

    let io = |e: std::io::Error| format!("terminal: {e}");
    let _guard = TerminalGuard::enter().map_err(io)?;
    let mut terminal =
        ratatui::Terminal::new(CrosstermBackend::new(std::io::stdout())).map_err(io)?;
    let input = spawn_input().map_err(io)?;
    let mut schedule = Schedule::new(args);
    while !stop.load(Ordering::Relaxed) {
        source.poll_samples(&mut model)?;
        let now = monotonic_ns();
        if schedule.frame_due(now) {
            source.poll_frame(&mut model)?;
            let now = monotonic_ns();
            let view = model.view(now);
            terminal
                .draw(|frame| draw(frame, &view, args.period_ms))
                .map_err(io)?;
            if schedule.frame_done(now) {
                return Ok(());
            }
        }
        match input.recv_timeout(schedule.wait(monotonic_ns())) {
            Ok(Input::Quit) => return Ok(()),
            // Redraw at once in the new size.
            Ok(Input::Resize) => schedule.next_frame_ns = monotonic_ns(),
            Ok(Input::Failed(e)) => return Err(format!("terminal: {e}")),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Err("terminal: input closed".into()),
        }
    }
    Ok(())
}
