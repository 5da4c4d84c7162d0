//! `eatrctl stitch`: runs the executor's own transition code on a JSON case, prints the result
//! as JSON, and optionally plots it.
//!
//! Exit codes: 0 computed (whether or not the chunk was accepted); 2 unreadable or malformed
//! input (the message names the field).

use eatr_executor::case::{StitchCase, StitchOutcome};
use plotters::prelude::*;
use std::io::Read;
use std::path::Path;

/// A plotted line: name, points, colour, stroke width.
type Series<'a> = (&'a str, &'a Vec<(f64, f64)>, RGBColor, u32);

/// Largest case file read, in bytes: a case of 64 joints over thousands of ticks is a few MB.
pub const MAX_CASE_BYTES: u64 = 16 << 20;

/// Reads a case from `path` (`-` = stdin), at most [`MAX_CASE_BYTES`] of it.
pub fn read_case(path: &Path) -> Result<StitchCase, String> {
    let origin = path.display().to_string();
    let source: Box<dyn Read> = if origin == "-" {
        Box::new(std::io::stdin())
    } else {
        Box::new(std::fs::File::open(path).map_err(|e| format!("cannot read {origin}: {e}"))?)
    };
    let mut text = String::new();
    source
        .take(MAX_CASE_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(|e| format!("cannot read {origin}: {e}"))?;
    if text.len() as u64 > MAX_CASE_BYTES {
        return Err(format!(
            "{origin}: larger than {} MiB: not a stitch case",
            MAX_CASE_BYTES >> 20
        ));
    }
    let mut deserializer = serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(&mut deserializer).map_err(|e| {
        let field = e.path().to_string();
        let inner = e.into_inner();
        format!(
            "{origin}:{}:{}: {}: {}",
            inner.line(),
            inner.column(),
            if field == "." {
                "<top level>".to_string()
            } else {
                field
            },
            inner
        )
    })
}

/// Draws, per joint, the committed trajectory, the raw chunk, a naive switch and the stitched
/// result around the boundary, with the blending window shaded.
pub fn plot(
    case: &StitchCase,
    outcome: &StitchOutcome,
    joints: &[usize],
    out: &Path,
) -> Result<(), String> {
    let dof = case.committed[0].len();
    if let Some(&bad) = joints.iter().find(|&&j| j >= dof) {
        return Err(format!(
            "--joints: joint {bad} does not exist (the case has {dof} joints)"
        ));
    }
    let height = 320 * joints.len() as u32;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let panels = root.split_evenly((joints.len(), 1));
        let x_range = ticks_shown(case, outcome);
        for (panel, &joint) in panels.iter().zip(joints) {
            let series = JointSeries::new(case, outcome, joint);
            draw_joint(panel, case, outcome, joint, &series, x_range)?;
        }
        root.present().map_err(|e| e.to_string())?;
    }
    eatr_rt_config::files::write_output(out, svg.as_bytes())
}

/// The ticks every panel shows: from the first committed or chunk row to a little past the
/// blending window (but not past the data).
fn ticks_shown(case: &StitchCase, outcome: &StitchOutcome) -> (f64, f64) {
    let committed_end = case.committed_start_tick + case.committed.len() as u64;
    let chunk_end = case.chunk_obs_tick + case.chunk.len() as u64;
    let x0 = case.committed_start_tick.min(case.chunk_obs_tick) as f64;
    let x1 = (outcome.blend_end_tick + 10).min(chunk_end.max(committed_end)) as f64;
    (x0, x1)
}

/// One joint's lines, `(tick, rad)`.
struct JointSeries {
    committed: Vec<(f64, f64)>,
    chunk: Vec<(f64, f64)>,
    /// The committed trajectory up to the window's start, the raw chunk from there: what a
    /// switch without blending would command.
    naive: Vec<(f64, f64)>,
    stitched: Vec<(f64, f64)>,
}

impl JointSeries {
    fn new(case: &StitchCase, outcome: &StitchOutcome, joint: usize) -> Self {
        let rows = |start: u64, rows: &[Vec<f64>]| -> Vec<(f64, f64)> {
            rows.iter()
                .enumerate()
                .map(|(i, r)| ((start + i as u64) as f64, r[joint]))
                .collect()
        };
        let committed = rows(case.committed_start_tick, &case.committed);
        let chunk = rows(case.chunk_obs_tick, &case.chunk);
        let s = outcome.blend_start_tick as f64;
        let mut naive: Vec<(f64, f64)> =
            committed.iter().copied().filter(|(t, _)| *t < s).collect();
        naive.extend(chunk.iter().copied().filter(|(t, _)| *t >= s));
        let stitched = rows(outcome.start_tick, &outcome.trajectory);
        Self {
            committed,
            chunk,
            naive,
            stitched,
        }
    }

    /// The lowest and highest position shown between ticks `x0` and `x1` (the naive switch
    /// only joins the other lines, so it does not widen the range).
    fn y_range(&self, (x0, x1): (f64, f64)) -> (f64, f64) {
        self.committed
            .iter()
            .chain(&self.chunk)
            .chain(&self.stitched)
            .filter(|p| p.0 >= x0 && p.0 <= x1)
            .map(|p| p.1)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            })
    }
}

/// The panel title: the transition, its window, and why the chunk was refused if it was.
fn caption(case: &StitchCase, outcome: &StitchOutcome, joint: usize) -> String {
    format!(
        "joint {joint}: transition at tick {} (window {}..{}){}",
        case.now_tick,
        outcome.blend_start_tick,
        outcome.blend_end_tick,
        if outcome.accepted {
            String::new()
        } else {
            format!(" — refused: {}", outcome.reason.as_deref().unwrap_or(""))
        }
    )
}

/// One joint's panel: the shaded window, the four lines with their points, the legend.
fn draw_joint<DB: DrawingBackend>(
    panel: &DrawingArea<DB, plotters::coord::Shift>,
    case: &StitchCase,
    outcome: &StitchOutcome,
    joint: usize,
    series: &JointSeries,
    (x0, x1): (f64, f64),
) -> Result<(), String> {
    let (s, e) = (outcome.blend_start_tick, outcome.blend_end_tick);
    let (lo, hi) = series.y_range((x0, x1));
    let pad = ((hi - lo) * 0.1).max(1e-3);
    let mut chart = ChartBuilder::on(panel)
        .caption(caption(case, outcome, joint), ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, (lo - pad)..(hi + pad))
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("tick")
        .y_desc("position (rad)")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{:.2}", if y.abs() < 5e-4 { 0.0 } else { *y }))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(|e| e.to_string())?;
    let shade = RGBColor(255, 236, 179);
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(s as f64, lo - pad), (e as f64, hi + pad)],
            shade.filled(),
        )))
        .map_err(|e| e.to_string())?
        .label("blending window")
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], shade.filled()));
    let in_view = |p: &&(f64, f64)| p.0 >= x0 && p.0 <= x1;
    let lines: [Series; 4] = [
        ("committed", &series.committed, RGBColor(40, 40, 40), 2),
        ("raw chunk", &series.chunk, RGBColor(90, 140, 230), 1),
        ("naive switch", &series.naive, RGBColor(220, 60, 50), 1),
        ("stitched", &series.stitched, RGBColor(20, 150, 70), 3),
    ];
    for (name, points, colour, width) in lines {
        let style = ShapeStyle::from(&colour).stroke_width(width);
        chart
            .draw_series(LineSeries::new(
                points.iter().copied().filter(|p| in_view(&p)),
                style,
            ))
            .map_err(|e| e.to_string())?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], style));
        chart
            .draw_series(
                points
                    .iter()
                    .filter(in_view)
                    .map(|&(x, y)| Circle::new((x, y), 2, colour.filled())),
            )
            .map_err(|e| e.to_string())?;
    }
    chart
        .configure_series_labels()
        .border_style(BLACK.mix(0.3))
        .background_style(WHITE.mix(0.9))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(())
}
