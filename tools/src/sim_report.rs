//! `eatrctl sim report`: the method's study from its evaluation files — the four tables of
//! the method (main comparison, ablation, position and semantic behaviour, occlusion
//! recovery) with Wilson 95% intervals, pooled over training seeds, which differences are
//! inside the intervals, the scale the study ran at, and two plots (success per condition,
//! recovery times). `tools/study/run.sh` runs the study and then this.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;
use eatr_sim::study::{display_name, with_expert, Evaluation, Study, Table, ALL};
use eatr_sim::Condition;
use plotters::prelude::*;

#[derive(Args)]
pub struct ReportOpts {
    /// The study's folder: `eval/<variant>.seed<k>.<condition>.json` and
    /// `eval/expert.<condition>.json` (`sim eval --out` files), and `study.json`, the scale it
    /// ran at, and `wall.tsv`, the wall time of each step, where tools/study/run.sh wrote them.
    #[arg(long, value_name = "DIR")]
    dir: PathBuf,
    /// Markdown put after the report's header: what the tables say, written by hand.
    #[arg(long, value_name = "NOTES.md")]
    notes: Option<PathBuf>,
    /// Folder for the plots (SVG; created if missing), linked from the report.
    #[arg(long, value_name = "DIR")]
    plots: Option<PathBuf>,
    /// The report (Markdown).
    #[arg(long, value_name = "RESULTS.md")]
    out: PathBuf,
}

pub fn run(o: &ReportOpts) -> ExitCode {
    match report(o) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eatr_tools::esay!("eatrctl sim report: {message}");
            ExitCode::from(2)
        }
    }
}

/// The most evaluation files one study reads (nine variants x seeds x conditions, with room).
const MAX_FILES: usize = 4096;
/// The largest evaluation file read, bytes (10 000 trials of ~1 kB).
const MAX_FILE_BYTES: u64 = 64 << 20;
/// The largest settings, notes or wall-time file read, bytes.
const MAX_TEXT_BYTES: u64 = 1 << 20;

/// A whole text file, refused (not read) when over `max_bytes`, or when it grows past them
/// while read.
fn read_text(path: &Path, max_bytes: u64) -> Result<String, String> {
    use std::io::Read;
    let failed = |e: std::io::Error| format!("{}: {e}", path.display());
    let file = std::fs::File::open(path).map_err(failed)?;
    let size = file.metadata().map_err(failed)?.len();
    if size > max_bytes {
        return Err(format!(
            "{}: {size} bytes, more than such a file holds ({max_bytes})",
            path.display()
        ));
    }
    let mut text = String::with_capacity(size as usize);
    file.take(max_bytes + 1)
        .read_to_string(&mut text)
        .map_err(failed)?;
    if text.len() as u64 > max_bytes {
        return Err(format!(
            "{}: grew past {max_bytes} bytes while read",
            path.display()
        ));
    }
    Ok(text)
}

fn read_study(dir: &Path) -> Result<Study, String> {
    let eval_dir = dir.join("eval");
    let entries = std::fs::read_dir(&eval_dir).map_err(|e| {
        format!(
            "cannot read {}: {e} (run tools/study/run.sh, or point --dir at a study)",
            eval_dir.display()
        )
    })?;
    let mut names: Vec<String> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| format!("{}: {e}", eval_dir.display()))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        // Partial files (written under a dot name, then renamed) are not evaluations yet.
        if name.ends_with(".json") && !name.starts_with('.') {
            names.push(name);
        }
        if names.len() > MAX_FILES {
            return Err(format!(
                "{}: more than {MAX_FILES} evaluation files",
                eval_dir.display()
            ));
        }
    }
    names.sort();
    let mut evaluations = Vec::new();
    for name in names {
        let text = read_text(&eval_dir.join(&name), MAX_FILE_BYTES)?;
        evaluations.push(
            Evaluation::parse(&name, &text).map_err(|e| format!("{}: {e}", eval_dir.display()))?,
        );
    }
    Study::new(evaluations).map_err(|e| format!("{}: {e}", eval_dir.display()))
}

/// `study.json`: the settings tools/study/run.sh ran with, shown as the study's scale.
fn read_manifest(dir: &Path) -> Result<Option<serde_json::Map<String, serde_json::Value>>, String> {
    let path = dir.join("study.json");
    if !path.exists() {
        return Ok(None);
    }
    let text = read_text(&path, MAX_TEXT_BYTES)?;
    match serde_json::from_str(&text) {
        Ok(serde_json::Value::Object(map)) => Ok(Some(map)),
        Ok(_) => Err(format!("{}: not a JSON object", path.display())),
        Err(e) => Err(format!("{}: {e}", path.display())),
    }
}

fn scale_line(
    manifest: Option<&serde_json::Map<String, serde_json::Value>>,
    study: &Study,
    condition: Condition,
) -> String {
    let get = |key: &str| -> String {
        manifest
            .and_then(|m| m.get(key))
            .map(|v| match v {
                serde_json::Value::String(s) => s.clone(),
                other => other.to_string(),
            })
            .unwrap_or_else(|| "?".into())
    };
    let eval = study
        .evaluations()
        .find(|e| e.file.condition == condition)
        .map(|e| {
            let (kind, charged) = match e.file.latency_ms {
                Some(ms) => ("lockstep", format!(", {ms} ms charged per policy step")),
                None => ("live", String::new()),
            };
            format!(
                "{} {kind} trials per training seed (scenes {}..{}, {} positions, {} \
                 instructions, {} s timeout{charged})",
                e.file.trials.len(),
                e.file.seed,
                e.file.seed + e.file.trials.len() as u64 - 1,
                e.file.positions,
                e.file.instructions,
                e.file.timeout_s,
            )
        })
        .unwrap_or_else(|| "no trials yet".into());
    match manifest {
        Some(_) => format!(
            "*Scale: `{}` preset, {} demonstration runs, {} steps at batch {}, training seeds \
             {}; {eval}.*",
            get("preset"),
            get("demo_runs"),
            get("steps"),
            get("batch"),
            get("train_seeds"),
        ),
        None => format!("*Scale: {eval} (no study.json: training settings unknown).*"),
    }
}

fn report(o: &ReportOpts) -> Result<(), String> {
    let study = read_study(&o.dir)?;
    let manifest = read_manifest(&o.dir)?;
    let notes = match &o.notes {
        Some(path) => Some(read_text(path, MAX_TEXT_BYTES)?),
        None => None,
    };
    let mut md = String::new();
    md.push_str("# The method's study in simulation\n\n");
    md.push_str(
        "Generated by `eatrctl sim report` from the evaluation files of `tools/study/run.sh` \
         (do not edit by hand: edit the notes and run it again). Every rate is the pooled \
         rate over the training seeds, `k/n` trials, and its Wilson 95% interval in \
         brackets; stage success is the mean of grasp and full-task success, its interval \
         the mean of theirs. A dash is a configuration not evaluated yet.\n\n",
    );
    if let Some(manifest) = &manifest {
        md.push_str("## Scale and settings\n\n");
        for (key, value) in manifest {
            match value {
                serde_json::Value::String(text) => md.push_str(&format!("- `{key}`: {text}\n")),
                other => md.push_str(&format!("- `{key}`: {other}\n")),
            }
        }
        md.push('\n');
    }
    if let Some(notes) = notes {
        md.push_str(notes.trim_end());
        md.push_str("\n\n");
    }
    let clean = Condition::Clean;
    let sections: [(&str, &str, Table, Condition); 4] = [
        ("Main comparison", "main", study.main_table(clean), clean),
        ("Ablation", "ablation", study.ablation_table(clean), clean),
        (
            "Position generalisation and semantic compliance",
            "position",
            study.position_semantic_table(clean),
            clean,
        ),
        (
            "Occlusion recovery",
            "occlusion",
            study.occlusion_table(),
            Condition::Occluded,
        ),
    ];
    for (title, table_arg, table, condition) in &sections {
        md.push_str(&format!("## {title}\n\n{}\n\n", table.caption));
        md.push_str(&scale_line(manifest.as_ref(), &study, *condition));
        md.push_str("\n\n");
        md.push_str(&table.markdown());
        md.push('\n');
        if !table.remarks.is_empty() {
            md.push_str("Against EATR-Stereo (overlapping Wilson intervals: inside):\n\n");
            for remark in &table.remarks {
                md.push_str(&format!("- {remark}\n"));
            }
            md.push('\n');
        }
        md.push_str(&format!(
            "Reproduce: `tools/study/run.sh --table {table_arg}`\n\n"
        ));
    }
    if let Some(plots) = &o.plots {
        std::fs::create_dir_all(plots).map_err(|e| format!("{}: {e}", plots.display()))?;
        let success = plots.join("success-per-condition.svg");
        draw_success(&study, &success)?;
        let recovery = plots.join("recovery-times.svg");
        draw_recovery(&study, &recovery)?;
        md.push_str("## Plots\n\n");
        for (caption, path) in [
            ("Full-task success per condition", &success),
            ("Recovery times under occlusion", &recovery),
        ] {
            md.push_str(&format!(
                "![{caption}]({})\n\n",
                relative_to(path, o.out.parent().unwrap_or(Path::new(".")))
            ));
        }
    }
    let wall = o.dir.join("wall.tsv");
    if wall.exists() {
        let text = read_text(&wall, MAX_TEXT_BYTES)?;
        md.push_str("## Wall time of each step\n\n| Step | Wall time (s) |\n|---|---|\n");
        for line in text.lines().filter(|l| !l.trim().is_empty()) {
            let mut parts = line.rsplitn(2, '\t');
            let (seconds, step) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
            md.push_str(&format!("| {step} | {seconds} |\n"));
        }
        md.push('\n');
    }
    md.push_str("## Evaluation files\n\n");
    for e in study.evaluations() {
        md.push_str(&format!(
            "- `{}`: {}, {} trials\n",
            e.source,
            e.file.weights.as_deref().unwrap_or(&e.file.policy),
            e.file.trials.len()
        ));
    }
    eatr_rt_config::files::write_output(&o.out, md.as_bytes())?;
    let conditions = study.conditions();
    eatr_tools::say!(
        "{}: {} evaluations of {} configurations",
        o.out.display(),
        study.len(),
        with_expert(&ALL)
            .into_iter()
            .filter(|l| conditions.iter().any(|c| study.pooled(l, *c).is_some()))
            .count()
    );
    Ok(())
}

/// `path` as a link from a file in `base` (both as given: no file system lookups).
fn relative_to(path: &Path, base: &Path) -> String {
    let path_parts: Vec<_> = path.components().collect();
    let base_parts: Vec<_> = base.components().collect();
    let common = path_parts
        .iter()
        .zip(&base_parts)
        .take_while(|(a, b)| a == b)
        .count();
    let mut out = PathBuf::new();
    for _ in common..base_parts.len() {
        out.push("..");
    }
    for part in &path_parts[common..] {
        out.push(part);
    }
    out.display().to_string()
}

fn condition_colour(condition: Condition) -> RGBColor {
    match condition {
        Condition::Clean => RGBColor(70, 120, 200),
        Condition::Occluded => RGBColor(220, 120, 40),
        Condition::HeadMotion => RGBColor(90, 170, 90),
    }
}

/// Full-task success of every configuration in each condition evaluated: bars with their
/// Wilson 95% intervals.
fn draw_success(study: &Study, out: &Path) -> Result<(), String> {
    let conditions = study.conditions();
    let labels = with_expert(&ALL);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1400, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Full-task success per condition (pooled over training seeds, Wilson 95%)",
                ("sans-serif", 18),
            )
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(0f64..labels.len() as f64, 0f64..100f64)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc("full-task success (%)")
            .draw()
            .map_err(|e| e.to_string())?;
        let width = 0.8 / conditions.len().max(1) as f64;
        for (c, condition) in conditions.iter().enumerate() {
            let colour = condition_colour(*condition);
            let mut bars = Vec::new();
            let mut whiskers = Vec::new();
            for (i, label) in labels.iter().enumerate() {
                let Some(pooled) = study.pooled(label, *condition) else {
                    continue;
                };
                let rate = pooled.summary.full_task_success;
                let (Some(r), Some(lo), Some(hi)) = (rate.rate, rate.lo, rate.hi) else {
                    continue;
                };
                let x0 = i as f64 + 0.1 + c as f64 * width;
                bars.push(Rectangle::new(
                    [(x0, 0.0), (x0 + width * 0.9, 100.0 * r)],
                    colour.filled(),
                ));
                let xm = x0 + width * 0.45;
                whiskers.push(PathElement::new(
                    vec![(xm, 100.0 * lo), (xm, 100.0 * hi)],
                    BLACK.stroke_width(1),
                ));
            }
            chart
                .draw_series(bars)
                .map_err(|e| e.to_string())?
                .label(condition.as_str())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 10, y + 5)], colour.filled())
                });
            chart.draw_series(whiskers).map_err(|e| e.to_string())?;
        }
        chart
            .draw_series(labels.iter().enumerate().map(|(i, label)| {
                Text::new(
                    display_name(label).to_string(),
                    (i as f64 + 0.1, -4.0),
                    ("sans-serif", 13).into_font(),
                )
            }))
            .map_err(|e| e.to_string())?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    eatr_rt_config::files::write_output(out, svg.as_bytes())
}

/// Each recovered occluded trial's recovery time, per configuration, and the 90-s limit.
fn draw_recovery(study: &Study, out: &Path) -> Result<(), String> {
    let labels = with_expert(&ALL);
    let limit_s = eatr_sim::eval::RECOVERY_TIMEOUT_S;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1400, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Recovery time under severe asymmetric occlusion (each recovered trial; \
                 unrecovered trials counted under the name)",
                ("sans-serif", 18),
            )
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(0f64..labels.len() as f64, 0f64..(limit_s + 5.0))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc("time to lift (s)")
            .draw()
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(0.0, limit_s), (labels.len() as f64, limit_s)],
                RED.mix(0.6).stroke_width(1),
            )))
            .map_err(|e| e.to_string())?;
        let colour = condition_colour(Condition::Occluded);
        let mut dots = Vec::new();
        let mut names = Vec::new();
        for (i, label) in labels.iter().enumerate() {
            let (recovered, total) = match study.pooled(label, Condition::Occluded) {
                Some(p) => {
                    for (k, t) in p.trials.iter().filter_map(|t| t.recovery_s).enumerate() {
                        // A fixed spread across the column, so equal times stay visible.
                        let x = i as f64 + 0.2 + 0.6 * ((k * 7) % 11) as f64 / 10.0;
                        dots.push(Circle::new((x, t), 3, colour.filled()));
                    }
                    (
                        p.summary.recovery_success.k.to_string(),
                        p.summary.recovery_success.n.to_string(),
                    )
                }
                None => ("—".into(), "—".into()),
            };
            names.push(Text::new(
                format!("{} ({recovered}/{total})", display_name(label)),
                (i as f64 + 0.05, -2.0),
                ("sans-serif", 12).into_font(),
            ));
        }
        chart.draw_series(dots).map_err(|e| e.to_string())?;
        chart.draw_series(names).map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    eatr_rt_config::files::write_output(out, svg.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plot_links_are_relative_to_the_report() {
        assert_eq!(
            relative_to(Path::new("docs/results/a.svg"), Path::new("docs")),
            "results/a.svg"
        );
        assert_eq!(
            relative_to(Path::new("plots/a.svg"), Path::new("docs")),
            "../plots/a.svg"
        );
    }
}
