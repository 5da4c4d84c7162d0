//! `eatrctl plot F.mcap --joint NAME --out F.svg`: one joint's commanded and measured position
//! over a recording, with chunk arrivals and executor mode changes marked.

use eatr_recording::messages::{Chunk, Command, Executor, Proprio};
use eatr_recording::{channel, Reader};
use plotters::prelude::*;
use std::path::Path;

/// Largest joint position plotted, rad: beyond it (or not finite) a value is no position,
/// and an axis stretched to it would have no readable ticks (an infinite one never ends).
pub const MAX_PLOT_RAD: f64 = 1.0e4;

/// Whether `q_rad` can be drawn as a joint position.
fn plottable(q_rad: f64) -> bool {
    q_rad.is_finite() && q_rad.abs() <= MAX_PLOT_RAD
}

/// What the plot shows, extracted from a recording (times in s from the first sample).
#[derive(Debug, Default)]
pub struct JointTrace {
    pub joint: String,
    pub commanded: Vec<(f64, f64)>,
    pub measured: Vec<(f64, f64)>,
    /// Values left out: not finite, or beyond [`MAX_PLOT_RAD`].
    pub left_out: usize,
    pub chunk_arrivals: Vec<f64>,
    /// Time of each mode change and the mode entered.
    pub mode_changes: Vec<(f64, String)>,
}

impl JointTrace {
    /// The trace of `joint` (a name from the recording's metadata, or an index).
    pub fn from_recording(reader: &Reader, joint: &str) -> Result<JointTrace, String> {
        let names = reader.joint_names();
        let index = names
            .iter()
            .position(|n| n == joint)
            .or_else(|| joint.parse::<usize>().ok())
            .ok_or_else(|| {
                let shown: Vec<&str> = names.iter().take(8).map(String::as_str).collect();
                format!(
                    "--joint {joint:?} is not a joint of this recording; it has {} joints: {}{}",
                    names.len(),
                    shown.join(", "),
                    if names.len() > 8 { ", ..." } else { "" }
                )
            })?;
        let err = |e: eatr_recording::ReadError| e.to_string();
        let commands = reader.messages::<Command>(channel::COMMAND).map_err(err)?;
        let states = reader.messages::<Proprio>(channel::PROPRIO).map_err(err)?;
        let chunks = reader.messages::<Chunk>(channel::CHUNK).map_err(err)?;
        let modes = reader
            .messages::<Executor>(channel::EXECUTOR)
            .map_err(err)?;
        let t0 = commands
            .iter()
            .map(|m| m.message.t_ns)
            .chain(states.iter().map(|m| m.message.t_ns))
            .min()
            .ok_or("the recording has neither commands nor proprio states to plot")?;
        let seconds = |t_ns: u64| t_ns.saturating_sub(t0) as f64 / 1e9;
        let mut trace = JointTrace {
            joint: names
                .get(index)
                .cloned()
                .unwrap_or_else(|| joint.to_string()),
            ..Default::default()
        };
        for m in &commands {
            if let Some(&q) = m.message.q_target_rad.get(index) {
                trace.keep_commanded(seconds(m.message.t_ns), f64::from(q));
            }
        }
        for m in &states {
            // An invalid joint keeps its last value: plot only fresh ones.
            let valid = index < 64 && m.message.valid_mask & (1 << index) != 0;
            if let (true, Some(&q)) = (valid, m.message.q_rad.get(index)) {
                trace.keep_measured(seconds(m.message.t_ns), f64::from(q));
            }
        }
        if trace.commanded.is_empty() && trace.measured.is_empty() {
            return Err(format!(
                "joint {index} has no values in this recording (it has {} commands, {} states)",
                commands.len(),
                states.len()
            ));
        }
        trace.chunk_arrivals = chunks.iter().map(|m| seconds(m.message.t_ns)).collect();
        let mut last_mode: Option<&str> = None;
        for m in &modes {
            if last_mode != Some(m.message.mode.as_str()) {
                trace
                    .mode_changes
                    .push((seconds(m.message.t_ns), m.message.mode.clone()));
                last_mode = Some(m.message.mode.as_str());
            }
        }
        Ok(trace)
    }

    /// Adds a commanded position, unless it cannot be drawn (counted in `left_out`).
    pub fn keep_commanded(&mut self, t_s: f64, q_rad: f64) {
        if plottable(q_rad) && t_s.is_finite() {
            self.commanded.push((t_s, q_rad));
        } else {
            self.left_out += 1;
        }
    }

    /// Adds a measured position, unless it cannot be drawn (counted in `left_out`).
    pub fn keep_measured(&mut self, t_s: f64, q_rad: f64) {
        if plottable(q_rad) && t_s.is_finite() {
            self.measured.push((t_s, q_rad));
        } else {
            self.left_out += 1;
        }
    }

    /// Draws the trace as SVG (points that cannot be drawn are skipped here too).
    pub fn draw(&self, out: &Path) -> Result<(), String> {
        let points = self
            .commanded
            .iter()
            .chain(&self.measured)
            .filter(|(t, q)| plottable(*q) && t.is_finite());
        let (t1, lo, hi) = points.fold(
            (0f64, f64::INFINITY, f64::NEG_INFINITY),
            |(t1, lo, hi), &(t, q)| (t1.max(t), lo.min(q), hi.max(q)),
        );
        if !(lo.is_finite() && hi.is_finite()) {
            return Err(format!(
                "{}: no position that can be drawn ({} left out: not finite or beyond {MAX_PLOT_RAD} rad)",
                self.joint, self.left_out
            ));
        }
        let pad = ((hi - lo) * 0.15).max(1e-3);
        let (y0, y1) = (lo - pad, hi + pad);
        let mut svg = String::new();
        self.draw_into(&mut svg, t1, y0, y1)?;
        eatr_rt_config::files::write_output(out, svg.as_bytes())
    }

    /// Draws the trace into `svg` over `0..t1` s and `y0..y1` rad.
    fn draw_into(&self, svg: &mut String, t1: f64, y0: f64, y1: f64) -> Result<(), String> {
        let root = SVGBackend::with_string(svg, (1200, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "{}: commanded vs measured ({} chunks, {} mode changes)",
                    self.joint,
                    self.chunk_arrivals.len(),
                    self.mode_changes.len()
                ),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(0f64..t1.max(1e-3), y0..y1)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc("position (rad)")
            .y_label_formatter(&|y| format!("{y:.3}"))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(|e| e.to_string())?;
        // Chunk arrivals: short ticks along the bottom.
        let tick = (y1 - y0) * 0.04;
        let chunk_colour = RGBColor(90, 140, 230);
        chart
            .draw_series(self.chunk_arrivals.iter().map(|&t| {
                PathElement::new(vec![(t, y0), (t, y0 + tick)], chunk_colour.stroke_width(1))
            }))
            .map_err(|e| e.to_string())?
            .label("chunk arrival")
            .legend(move |(x, y)| PathElement::new(vec![(x, y - 5), (x, y + 5)], chunk_colour));
        // Mode changes: a vertical line and the mode's name.
        let mode_colour = RGBColor(200, 120, 20);
        chart
            .draw_series(self.mode_changes.iter().map(|(t, _)| {
                PathElement::new(
                    vec![(*t, y0), (*t, y1)],
                    mode_colour.mix(0.6).stroke_width(1),
                )
            }))
            .map_err(|e| e.to_string())?
            .label("mode change")
            .legend(move |(x, y)| PathElement::new(vec![(x, y - 5), (x, y + 5)], mode_colour));
        chart
            .draw_series(self.mode_changes.iter().map(|(t, mode)| {
                Text::new(
                    mode.clone(),
                    (*t, y1 - tick),
                    ("sans-serif", 13).into_font().color(&mode_colour),
                )
            }))
            .map_err(|e| e.to_string())?;
        let series = [
            ("commanded", &self.commanded, RGBColor(20, 150, 70), 2),
            ("measured", &self.measured, RGBColor(40, 40, 40), 1),
        ];
        for (name, points, colour, width) in series {
            let style = ShapeStyle::from(&colour).stroke_width(width);
            let drawable = points
                .iter()
                .copied()
                .filter(|(t, q)| plottable(*q) && t.is_finite());
            chart
                .draw_series(LineSeries::new(drawable, style))
                .map_err(|e| e.to_string())?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], style));
        }
        chart
            .configure_series_labels()
            .border_style(BLACK.mix(0.3))
            .background_style(WHITE.mix(0.9))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eatr_recording::Writer;
    use eatr_shm_schema::{
        ActionChunk, ExecutorState, JointCommand, Mode, ProprioState, SampleHeader, ZeroValid,
    };

    #[test]
    fn the_trace_holds_one_joints_targets_and_fresh_measurements_and_the_marks() {
        let dir = std::env::temp_dir().join(format!("eatr-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.mcap");
        let names = vec!["hip".to_string(), "knee".to_string()];
        let mut w = Writer::create(&path, &names).unwrap();
        for k in 0..4u64 {
            let t = 1_000_000_000 + k * 100_000_000;
            let mut c = JointCommand::zeroed_box();
            c.header = SampleHeader::new(k + 1, t);
            c.n_joints = 2;
            c.q_target_rad[1] = k as f32;
            c.mode = if k < 2 { Mode::Starting } else { Mode::Running }.into();
            w.command(&c).unwrap();
            let mut s = ProprioState::zeroed_box();
            s.header = SampleHeader::new(k + 1, t + 1);
            s.n_joints = 2;
            s.q_rad[1] = 0.5 * k as f32;
            // The second state has knee invalid: it must not be plotted.
            s.valid_mask = if k == 1 { 0b01 } else { 0b11 };
            w.proprio(&s).unwrap();
            let mut e = ExecutorState::zeroed_box();
            e.header = SampleHeader::new(k + 1, t);
            e.mode = c.mode;
            w.executor(&e).unwrap();
        }
        let mut chunk = ActionChunk::zeroed_box();
        chunk.header = SampleHeader::new(1, 1_150_000_000);
        w.chunk(&chunk).unwrap();
        w.finish().unwrap();

        let reader = Reader::open(&path).unwrap();
        let trace = JointTrace::from_recording(&reader, "knee").unwrap();
        let q: Vec<f64> = trace.commanded.iter().map(|p| p.1).collect();
        assert_eq!(q, [0.0, 1.0, 2.0, 3.0]);
        assert!((trace.commanded[3].0 - 0.3).abs() < 1e-9);
        let measured: Vec<f64> = trace.measured.iter().map(|p| p.1).collect();
        assert_eq!(measured, [0.0, 1.0, 1.5]);
        assert_eq!(trace.chunk_arrivals.len(), 1);
        assert!((trace.chunk_arrivals[0] - 0.15).abs() < 1e-9);
        let modes: Vec<&str> = trace.mode_changes.iter().map(|m| m.1.as_str()).collect();
        assert_eq!(modes, ["starting", "running"]);
        let err = JointTrace::from_recording(&reader, "ankle").unwrap_err();
        assert!(err.contains("hip, knee"), "{err}");
        let svg = dir.join("t.svg");
        trace.draw(&svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.contains("knee: commanded vs measured (1 chunks, 2 mode changes)"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A crafted recording's 1e39 reads as an infinite f32: the axis to it never finished.
    #[test]
    fn values_that_are_no_position_are_left_out_and_counted() {
        let mut trace = JointTrace {
            joint: "knee".into(),
            ..Default::default()
        };
        for (k, q) in [0.1, f64::INFINITY, f64::NAN, 1e39, -2e4, 0.3]
            .into_iter()
            .enumerate()
        {
            trace.keep_commanded(k as f64 * 0.1, q);
            trace.keep_measured(k as f64 * 0.1, q);
        }
        assert_eq!(trace.left_out, 8);
        assert_eq!(trace.commanded, [(0.0, 0.1), (0.5, 0.3)]);
        let svg = std::env::temp_dir().join(format!("eatr-plot-wild-{}.svg", std::process::id()));
        trace.draw(&svg).unwrap();
        std::fs::remove_file(&svg).unwrap();
        // Pushed past the filter, they are skipped when drawing; nothing left: an error.
        let wild = JointTrace {
            joint: "knee".into(),
            commanded: vec![(0.0, f64::INFINITY), (1.0, f64::NAN)],
            ..Default::default()
        };
        let err = wild.draw(&svg).unwrap_err();
        assert!(err.contains("no position that can be drawn"), "{err}");
    }
}
