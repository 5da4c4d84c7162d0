//! The plain-text output of `eatrctl watch --plain`: `eatrctl status`'s table, then the watch
//! panels and the joint as sparklines, one snapshot per refresh (for logs, pipes and tests).

use super::view::View;
use crate::status;

/// A text sparkline of `values` in `width` columns over `bounds` (each column the mean of
/// its values; a space where there is none).
pub fn sparkline(values: &[(f64, f64)], span_s: f64, width: usize, bounds: [f64; 2]) -> String {
    const BARS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];
    let mut sums = vec![(0.0, 0usize); width];
    for &(x, q) in values {
        // x runs from -span_s (oldest) to 0 (now).
        let col = (((x + span_s) / span_s) * width as f64).floor();
        if col >= 0.0 && width > 0 {
            let col = (col as usize).min(width - 1);
            sums[col].0 += q;
            sums[col].1 += 1;
        }
    }
    let range = (bounds[1] - bounds[0]).max(f64::MIN_POSITIVE);
    sums.iter()
        .map(|&(sum, n)| {
            if n == 0 {
                ' '
            } else {
                let level = ((sum / n as f64 - bounds[0]) / range * 8.0).floor();
                BARS[(level.max(0.0) as usize).min(7)]
            }
        })
        .collect()
}

pub(super) fn fmt_rad(q: Option<f64>) -> String {
    q.map_or("-".to_string(), |q| format!("{q:+.4}"))
}

/// The plain-text snapshot: `eatrctl status`'s table, then the watch panels.
pub fn render_plain(view: &View, frame: u64, elapsed_s: f64) -> String {
    let mut out = format!("== eatrctl watch  frame {frame}  t=+{elapsed_s:.1}s\n");
    out.push_str(&match &view.status {
        Some(s) => status::render_table(s),
        None => status::render_empty_table(),
    });
    if let Some(note) = &view.note {
        out.push_str(&format!("note: {note}\n"));
    }
    for (label, value) in view.executor.iter().chain(&view.rates) {
        out.push_str(&format!("  {label:<27} {value}\n"));
    }
    let j = &view.joint;
    let err = match (j.last_commanded, j.last_measured) {
        (Some(c), Some(m)) => format!("{:+.4}", m - c),
        _ => "-".to_string(),
    };
    out.push_str(&format!(
        "joint {} [{}]  commanded {} rad  measured {} rad  error {} rad  ({} / {} points, last {:.0} s, range [{:+.3}, {:+.3}] rad)\n",
        j.name,
        j.index,
        fmt_rad(j.last_commanded),
        fmt_rad(j.last_measured),
        err,
        j.commanded.len(),
        j.measured.len(),
        j.span_s,
        j.y_bounds[0],
        j.y_bounds[1],
    ));
    const WIDTH: usize = 60;
    out.push_str(&format!(
        "  commanded |{}|\n",
        sparkline(&j.commanded, j.span_s, WIDTH, j.y_bounds)
    ));
    out.push_str(&format!(
        "  measured  |{}|\n",
        sparkline(&j.measured, j.span_s, WIDTH, j.y_bounds)
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::watch::draw::draw;
    use crate::watch::fixtures::status_sample;
    use crate::watch::model::WatchModel;

    const MS: u64 = 1_000_000;
    const S: u64 = 1_000_000_000;

    #[test]
    fn the_y_range_covers_both_series_and_the_sparkline_spans_the_history() {
        let mut m = WatchModel::new(0, "a", 100 * MS);
        assert_eq!(m.view(0).joint.y_bounds, [-1.0, 1.0]);
        m.ingest_command(S, 1, &[1.0]);
        m.ingest_measured(2 * S, 1, &[0.0], true);
        m.ingest_measured(3 * S, 2, &[0.5], true);
        let j = m.view(3 * S).joint;
        assert!((j.y_bounds[0] + 0.1).abs() < 1e-9 && (j.y_bounds[1] - 1.1).abs() < 1e-9);
        let line = sparkline(&j.measured, j.span_s, 15, j.y_bounds);
        assert_eq!(line.chars().count(), 15);
        // -1 s and -0 s both land in the last of 15 one-second columns (their mean, 0.25 rad,
        // is the third of eight levels over [-0.1, 1.1]); the rest is empty.
        assert_eq!(line.trim_start().chars().count(), 1);
        assert!(line.ends_with('▃'), "{line:?}");
        // The oldest second is the first column.
        assert_eq!(
            sparkline(&[(-14.5, 1.0)], 15.0, 15, [0.0, 1.0]),
            format!("█{}", " ".repeat(14))
        );
        assert_eq!(sparkline(&[], 15.0, 4, [0.0, 1.0]), "    ");
    }

    #[test]
    fn the_plain_snapshot_and_the_terminal_frame_show_the_panels() {
        let mut m = WatchModel::new(0, "left_hip_pitch", 100 * MS);
        m.ingest_status(0, status_sample());
        m.ingest_command(S, 1, &[0.25]);
        m.ingest_measured(S + MS, 1, &[0.2], true);
        let view = m.view(2 * S);
        let text = render_plain(&view, 1, 0.0);
        assert!(text.starts_with("== eatrctl watch  frame 1"), "{text}");
        assert!(
            text.contains("eatr RUNNING  prefix=eatr  robot=r"),
            "{text}"
        );
        assert!(text.contains("joint left_hip_pitch [0]  commanded +0.2500 rad  measured +0.2000 rad  error -0.0500 rad"), "{text}");

        let backend = ratatui::backend::TestBackend::new(160, 40);
        let mut terminal = ratatui::Terminal::new(backend).unwrap();
        terminal.draw(|f| draw(f, &view, 200)).unwrap();
        let screen: String = terminal
            .backend()
            .buffer()
            .content()
            .iter()
            .map(|c| c.symbol())
            .collect();
        for needle in [
            "RUNNING",
            "roles",
            "executor",
            "left_hip_pitch",
            "q / Esc / Ctrl-C quit",
            "p50 120.5 ms",
        ] {
            assert!(screen.contains(needle), "{needle} missing");
        }
    }
}
