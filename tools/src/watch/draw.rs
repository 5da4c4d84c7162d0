//! The terminal frame: a title line, the roles table, the executor and rates panels side by
//! side, the joint's chart and a footer, laid out top to bottom so the table and panels keep
//! their height and the chart takes what is left.

use super::text::fmt_rad;
use super::view::{JointView, View};
use eatr_shm_schema::Mode;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Cell, Chart, Dataset, GraphType, LegendPosition, Paragraph, Row, Table,
};
use ratatui::Frame;

fn bold() -> Style {
    Style::default().add_modifier(Modifier::BOLD)
}

/// Green while the executor follows chunks, yellow while it waits or drains, red otherwise.
fn mode_color(mode: Option<Mode>) -> Color {
    match mode {
        Some(Mode::Running) => Color::Green,
        Some(Mode::Starting | Mode::Draining) => Color::Yellow,
        Some(_) => Color::Red,
        None => Color::DarkGray,
    }
}

/// The terminal frame.
pub fn draw(frame: &mut Frame, view: &View, period_ms: u64) {
    let role_rows = view.roles.len() as u16;
    let [title, roles_area, panels, chart_area, footer] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(role_rows + 3),
        Constraint::Length(view.executor.len().max(view.rates.len()) as u16 + 2),
        Constraint::Min(6),
        Constraint::Length(1),
    ])
    .areas(frame.area());
    draw_title(frame, view, title);
    draw_roles(frame, view, roles_area);
    draw_panels(frame, view, panels);
    draw_joint(frame, &view.joint, chart_area);
    draw_footer(frame, view, period_ms, footer);
}

/// The system's state and the executor's mode, each in its colour.
fn draw_title(frame: &mut Frame, view: &View, area: Rect) {
    let system_color = match view.system.as_str() {
        "running" => Color::Green,
        "degraded" => Color::Yellow,
        _ => Color::Red,
    };
    let (prefix, robot) = view.status.as_ref().map_or(("?", "?"), |s| {
        (s.service_prefix.as_str(), s.robot.as_str())
    });
    frame.render_widget(
        Paragraph::new(Line::from(vec![
            Span::styled("eatr ", bold()),
            Span::styled(view.system.to_uppercase(), bold().fg(system_color)),
            Span::raw(format!("  prefix={prefix}  robot={robot}  executor ")),
            Span::styled(
                view.mode
                    .map_or("-".to_string(), |m| m.as_str().to_uppercase()),
                bold().fg(mode_color(view.mode)),
            ),
        ])),
        area,
    );
}

/// `eatrctl status`'s table, the STATE column coloured.
fn draw_roles(frame: &mut Frame, view: &View, area: Rect) {
    let header = Row::new([
        "ROLE", "ALIVE", "PID", "STATE", "RATE_HZ", "AGE_MS", "DETAILS",
    ])
    .style(bold());
    let rows = view.roles.iter().map(|r| {
        let color = match r[3].as_str() {
            "ok" => Color::Green,
            "degraded" | "silent" => Color::Yellow,
            _ => Color::Red,
        };
        Row::new(
            r.iter()
                .enumerate()
                .map(|(i, c)| {
                    let cell = Cell::from(c.clone());
                    if i == 3 {
                        cell.style(Style::default().fg(color))
                    } else {
                        cell
                    }
                })
                .collect::<Vec<_>>(),
        )
    });
    frame.render_widget(
        Table::new(
            rows,
            [
                Constraint::Length(10),
                Constraint::Length(5),
                Constraint::Length(7),
                Constraint::Length(9),
                Constraint::Length(8),
                Constraint::Length(8),
                Constraint::Fill(1),
            ],
        )
        .header(header)
        .block(Block::bordered().title(" roles ")),
        area,
    );
}

/// Labelled values, the labels padded to `width`.
fn panel_lines(items: &[(String, String)], width: usize) -> Vec<Line<'static>> {
    items
        .iter()
        .map(|(k, v)| {
            Line::from(vec![
                Span::styled(format!("{k:<width$} "), Style::default().fg(Color::Cyan)),
                Span::raw(v.clone()),
            ])
        })
        .collect()
}

/// The executor panel (its mode in colour) on the left, rates and latencies on the right.
fn draw_panels(frame: &mut Frame, view: &View, area: Rect) {
    let [left, right] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(area);
    let mut executor_lines = panel_lines(&view.executor, 26);
    if let Some(first) = executor_lines.first_mut() {
        *first = Line::from(vec![
            Span::styled(format!("{:<26} ", "mode"), Style::default().fg(Color::Cyan)),
            Span::styled(view.executor[0].1.clone(), bold().fg(mode_color(view.mode))),
        ]);
    }
    frame.render_widget(
        Paragraph::new(executor_lines).block(Block::bordered().title(" executor ")),
        left,
    );
    frame.render_widget(
        Paragraph::new(panel_lines(&view.rates, 22))
            .block(Block::bordered().title(" rates and latencies ")),
        right,
    );
}

/// The joint's commanded and measured position over the history, the newest on the right.
fn draw_joint(frame: &mut Frame, j: &JointView, area: Rect) {
    let err = match (j.last_commanded, j.last_measured) {
        (Some(c), Some(m)) => format!("{:+.4}", m - c),
        _ => "-".to_string(),
    };
    let datasets = vec![
        Dataset::default()
            .name(format!("commanded {}", fmt_rad(j.last_commanded)))
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Yellow))
            .data(&j.commanded),
        Dataset::default()
            .name(format!("measured {}", fmt_rad(j.last_measured)))
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Cyan))
            .data(&j.measured),
    ];
    let [y0, y1] = j.y_bounds;
    let chart = Chart::new(datasets)
        .block(Block::bordered().title(format!(
            " joint {} [{}]: commanded vs measured, rad (error {err}) ",
            j.name, j.index
        )))
        .x_axis(Axis::default().bounds([-j.span_s, 0.0]).labels([
            format!("-{} s", j.span_s),
            format!("-{} s", j.span_s / 2.0),
            "now".to_string(),
        ]))
        .y_axis(Axis::default().bounds([y0, y1]).labels([
            format!("{y0:+.3}"),
            format!("{:+.3}", (y0 + y1) / 2.0),
            format!("{y1:+.3}"),
        ]))
        // The newest points are on the right: the legend goes over the oldest.
        .legend_position(Some(LegendPosition::TopLeft))
        .hidden_legend_constraints((Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)));
    frame.render_widget(chart, area);
}

/// A connection problem in red, else the keys and the refresh period.
fn draw_footer(frame: &mut Frame, view: &View, period_ms: u64, area: Rect) {
    let footer_text = match &view.note {
        Some(note) => Line::from(Span::styled(note.clone(), Style::default().fg(Color::Red))),
        None => Line::from(Span::styled(
            format!("q / Esc / Ctrl-C quit   refresh {period_ms} ms"),
            Style::default().fg(Color::DarkGray),
        )),
    };
    frame.render_widget(Paragraph::new(footer_text), area);
}
