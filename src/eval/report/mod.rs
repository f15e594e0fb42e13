//! `fmgpu eval --out DIR`: the cross-validation as a report a person reads at a glance.
//! `report.json` is the [`EvalReport`] exactly as `eval --json` prints it, `report.md` its
//! tables, the PNGs its figures, and `report.html` one self-contained page with the tables,
//! the figures (as data URIs) and an animated before/after hand viewer.
pub mod html;
pub mod plots;
pub mod tables;
pub mod viewer;

use crate::eval::cv::{EvalOptions, EvalReport, RecordedSegment};
use crate::fsutil::{atomic_write, WriteError};
use crate::library::Library;
use crate::motion::segment::{smooth, speed};
use crate::motion::Phase;
use plots::{Bars, MethodBar, PlotError, TraceSegment};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Plot(#[from] PlotError),
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error("creating the report folder {}: {source}", path.display())]
    Folder {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("serialising the report: {0}")]
    Json(#[from] serde_json::Error),
    #[error("--report-file {name}: no held-out take of that name (takes: {known})")]
    UnknownFile { name: String, known: String },
}

/// What a report is made from.
pub struct ReportInput<'a> {
    /// From [`crate::eval::cross_validate`] with [`EvalOptions::record`] set (without it
    /// the report has no viewer and no take trace).
    pub report: &'a EvalReport,
    pub options: &'a EvalOptions,
    pub library: &'a Library,
    /// The take the time-line figure shows: a source name as the library stores it, or its
    /// file name; `None`: the first take with held-out segments.
    pub trace_file: Option<&'a str>,
    /// A line saying what was run (the command), shown at the top of the page.
    pub command: String,
    pub backend: String,
    /// Held-out segments the viewer shows of each of the best, median and worst.
    pub viewer_per_pick: usize,
}

/// The report, made in memory: file name and contents of each file.
pub struct Rendered {
    pub json: String,
    pub markdown: String,
    pub html: String,
    /// `(file name, PNG bytes, caption)`.
    pub plots: Vec<(String, Vec<u8>, String)>,
}

/// The JSON of the report: what `eval --json` prints.
pub fn report_json(report: &EvalReport) -> Result<String, serde_json::Error> {
    serde_json::to_string_pretty(report)
}

/// The figures of the take the time line shows, `None` without recorded segments.
struct Trace {
    title: String,
    fps: f32,
    speed: Vec<f32>,
    smoothed: Vec<f32>,
    segments: Vec<TraceSegment>,
    true_flexion: Vec<Option<f32>>,
    estimated_flexion: Vec<Option<f32>>,
    unit: String,
}

/// Mean finger joint angle from the rest pose per frame, degrees.
fn flexion(rotations: &[glam::Quat], joints: usize) -> Vec<f32> {
    rotations
        .chunks(joints.max(1))
        .map(|f| {
            let sum: f32 = f
                .iter()
                .map(|q| q.normalize().angle_between(glam::Quat::IDENTITY))
                .sum();
            (sum / f.len().max(1) as f32).to_degrees()
        })
        .collect()
}

fn trace(input: &ReportInput<'_>) -> Result<Option<Trace>, ReportError> {
    let library = input.library;
    let recorded = &input.report.recorded;
    let source_of = |r: &RecordedSegment| library.segments[r.segment as usize].source;
    let source = match input.trace_file {
        // The first take with an active segment (a take at rest shows little).
        None => match recorded
            .iter()
            .filter(|r| library.segments[r.segment as usize].phase == Phase::Active)
            .map(source_of)
            .min()
            .or_else(|| recorded.iter().map(source_of).min())
        {
            Some(s) => s,
            None => return Ok(None),
        },
        Some(name) => {
            let matches = |s: &String| {
                s == name
                    || Path::new(s)
                        .file_name()
                        .is_some_and(|f| f.to_string_lossy() == name)
            };
            let found = recorded
                .iter()
                .map(source_of)
                .find(|&s| matches(&library.sources[s as usize]));
            match found {
                Some(s) => s,
                None => {
                    let mut known: Vec<&str> = recorded
                        .iter()
                        .map(|r| library.sources[source_of(r) as usize].as_str())
                        .collect();
                    known.sort_unstable();
                    known.dedup();
                    let more = known.len().saturating_sub(5);
                    known.truncate(5);
                    let mut known = known.join(", ");
                    if more > 0 {
                        known.push_str(&format!(" and {more} more"));
                    }
                    return Err(ReportError::UnknownFile {
                        name: name.to_string(),
                        known,
                    });
                }
            }
        }
    };
    // The hand of that take with the most held-out segments (the one that gestures).
    let mut sides: Vec<(usize, crate::mocap::hand::HandSide)> = Vec::new();
    for r in recorded.iter().filter(|r| source_of(r) == source) {
        let side = library.segments[r.segment as usize].side;
        match sides.iter_mut().find(|(_, s)| *s == side) {
            Some(e) => e.0 += 1,
            None => sides.push((1, side)),
        }
    }
    let Some(&(_, side)) = sides.iter().max_by_key(|(n, _)| *n) else {
        return Ok(None);
    };
    let Some(take) = library.hand_take(source, side) else {
        return Ok(None);
    };
    let wrist = &take.take.wrist;
    let fps = wrist.fps;
    let v = speed(&wrist.positions, fps);
    let smoothed = smooth(&v, library.build.analysis.segment.smoothing_s * fps);
    let frames = v.len();
    let mut true_flexion = vec![None; frames];
    let mut estimated_flexion = vec![None; frames];
    let mut segments = Vec::new();
    for r in recorded.iter().filter(|r| {
        let s = &library.segments[r.segment as usize];
        s.source == source && s.side == side
    }) {
        let s = &library.segments[r.segment as usize];
        let j = library.layouts[s.layout as usize].joints.len();
        let at = (s.start.saturating_sub(take.origin)) as usize;
        for (values, rotations) in [
            (&mut true_flexion, &r.truth),
            (&mut estimated_flexion, &r.predicted),
        ] {
            for (k, f) in flexion(rotations, j).into_iter().enumerate() {
                if let Some(slot) = values.get_mut(at + k) {
                    *slot = Some(f);
                }
            }
        }
        segments.push(TraceSegment {
            start: at,
            end: (s.end.saturating_sub(take.origin) as usize).min(frames.saturating_sub(1)),
            active: s.phase == Phase::Active,
            estimated_active: r.estimated_phase == Phase::Active,
            label: match (s.phase, library.label_of(r.segment as usize)) {
                (Phase::Active, Some(l)) => {
                    let got = r
                        .estimated_label
                        .and_then(|g| library.labels.get(g as usize))
                        .map_or("-", String::as_str);
                    if got == l {
                        l.to_string()
                    } else {
                        format!("{l} (est. {got})")
                    }
                }
                _ => String::new(),
            },
        });
    }
    segments.sort_by_key(|s| s.start);
    let unit = if (wrist.scale - 1.0).abs() > 1e-6 {
        "arm lengths/s"
    } else {
        "file units/s"
    };
    Ok(Some(Trace {
        title: format!(
            "{} ({} hand): wrist speed and segments over the finger flexion of {} (Fig. 3)",
            library.sources[source as usize], side, input.report.default_method
        ),
        fps,
        speed: v,
        smoothed,
        segments,
        true_flexion,
        estimated_flexion,
        unit: unit.to_string(),
    }))
}

/// Every figure the report has data for: `(file name, PNG, caption)`.
fn figures(input: &ReportInput<'_>) -> Result<Vec<(String, Vec<u8>, String)>, ReportError> {
    let r = input.report;
    let mut out = Vec::new();
    if !r.phase_choices.is_empty() {
        let names: Vec<String> = r.phase_choices.iter().map(|(n, _)| n.clone()).collect();
        let png = plots::bar_chart(
            "phase_accuracy",
            "Phase accuracy per phase rule (Fig. 6)",
            &names,
            &[Bars {
                name: "held-out segments",
                values: r
                    .phase_choices
                    .iter()
                    .map(|(_, a)| Some(100.0 * *a as f64))
                    .collect(),
            }],
            "phase accuracy (%)",
            105.0,
            &|v| format!("{v:.1}"),
        )?;
        out.push((
            "phase_accuracy.png".into(),
            png,
            "Phase accuracy of each phase rule (Eq. 1 or/and/sum, and the six-feature \
             scorers), each fitted on the folds of the paper's method."
                .into(),
        ));
    }
    if let Some(f) = &r.feature_accuracy {
        let png = plots::feature_chart(&f.features, &f.alone, &f.cumulative)?;
        out.push((
            "type_features.png".into(),
            png,
            format!(
                "Gesture-type accuracy of the type stage alone with each feature alone (bars) \
                 and as features are added in the paper's order (line), over {} truly \
                 active, labelled held-out segments.",
                f.segments
            ),
        ));
    }
    if !r.labels.is_empty() && r.confusion.iter().flatten().any(|&c| c > 0) {
        let png = plots::confusion_chart(
            &format!(
                "Gesture-type confusion of {}, % of each true type (Fig. 9)",
                r.default_method
            ),
            &r.labels,
            &r.confusion,
        )?;
        out.push((
            "confusion.png".into(),
            png,
            "Rows: true type; columns: estimated type; each row in percent of its truly \
             active segments that were estimated active."
                .into(),
        ));
    }
    if !r.methods.is_empty() {
        let rows: Vec<MethodBar> = r
            .methods
            .iter()
            .map(|m| MethodBar {
                name: m.method.clone(),
                error_deg: m.finger_error_deg,
                gap_closed: m.gap_closed,
                speed_ratio: m.speed_ratio,
            })
            .collect();
        out.push((
            "methods.png".into(),
            plots::methods_chart(&rows)?,
            "Every method row: finger-pose error (dashed: mean pose and oracle), the share \
             of the mean-pose→oracle gap it closes, and its finger speed over the true \
             fingers' (1 = as lively as the real hands)."
                .into(),
        ));
    }
    if !r.transitions.is_empty() {
        // The pairs' costs differ by orders of magnitude: each is drawn against its own
        // global cost, the absolute means stay in the table.
        let names: Vec<String> = r
            .transitions
            .iter()
            .map(|c| format!("{} (×{})", c.phases, c.count))
            .collect();
        let relative = |c: &crate::eval::cv::TransitionCosts, v: f64| {
            (c.global_cost > 0.0).then(|| 100.0 * v / c.global_cost)
        };
        let png = plots::bar_chart(
            "transitions",
            "Transition cost, local against global, per phase pair (Fig. 13, Eq. 12)",
            &names,
            &[
                Bars {
                    name: "global (whole hand at one frame)",
                    values: r
                        .transitions
                        .iter()
                        .map(|c| relative(c, c.global_cost))
                        .collect(),
                },
                Bars {
                    name: "local (each hand part at its own frame)",
                    values: r
                        .transitions
                        .iter()
                        .map(|c| relative(c, c.local_cost))
                        .collect(),
                },
            ],
            "mean Eq. 12 cost, % of the global transition's",
            r.transitions
                .iter()
                .filter_map(|c| relative(c, c.local_cost))
                .fold(100.0, f64::max)
                * 1.3,
            &|v| format!("{v:.1} %"),
        )?;
        out.push((
            "transitions.png".into(),
            png,
            "Mean Eq. 12 cost at the joins of consecutive synthesised segments, per phase \
             pair, in percent of the global transition's (the absolute means are in the \
             table): one transition for the whole hand (global) against one per hand part \
             (local)."
                .into(),
        ));
    }
    if let Some(rows) = r.cross_set.as_ref().filter(|rows| !rows.is_empty()) {
        let names: Vec<String> = rows.iter().map(|c| c.phase.clone()).collect();
        let png = plots::bar_chart(
            "cross_set",
            "Another set, estimated against the whole labelled set (Fig. 6, other sets)",
            &names,
            &[
                Bars {
                    name: "phase agreement",
                    values: rows
                        .iter()
                        .map(|c| Some(100.0 * c.phase_agreement as f64))
                        .collect(),
                },
                Bars {
                    name: "type agreement (active in both)",
                    values: rows
                        .iter()
                        .map(|c| c.type_agreement.map(|t| 100.0 * t as f64))
                        .collect(),
                },
            ],
            "agreement with the labels (%)",
            118.0,
            &|v| format!("{v:.1}"),
        )?;
        out.push((
            "cross_set.png".into(),
            png,
            "The --test takes estimated against the whole labelled set, per phase rule (the \
             default first): the share of segments whose phase agrees with the --truth \
             labels, and of those active in both whose type agrees."
                .into(),
        ));
    }
    if let Some(t) = trace(input)? {
        let png = plots::trace_chart(
            &t.title,
            t.fps,
            &t.speed,
            &t.smoothed,
            &t.segments,
            &t.true_flexion,
            &t.estimated_flexion,
            &t.unit,
        )?;
        out.push((
            "trace.png".into(),
            png,
            "One take: the wrist speed (grey; black smoothed, as segmentation sees it) with \
             the segment boundaries (dashed), the true phase as the band colour and the \
             estimated phase as the strip above it; below, the mean finger joint angle of \
             the true and of the synthesised fingers (each segment as its fold estimated it)."
                .into(),
        ));
    }
    Ok(out)
}

/// Makes the whole report in memory.
pub fn render(input: &ReportInput<'_>) -> Result<Rendered, ReportError> {
    let tables = tables::tables(input.report, input.options);
    let json = report_json(input.report)?;
    let mut markdown = format!(
        "# fmgpu evaluation\n\n`{}`\n\n{}\n\n",
        input.command,
        html::summary(input.report, input.options, &input.backend)
    );
    for t in &tables {
        markdown.push_str(&t.markdown());
    }
    let plots = figures(input)?;
    for (name, _, caption) in &plots {
        markdown.push_str(&format!("![{caption}]({name})\n\n"));
    }
    let viewer =
        viewer::viewer_segments(input.library, &input.report.recorded, input.viewer_per_pick);
    let html = html::page(input, &tables, &plots, &viewer)?;
    Ok(Rendered {
        json,
        markdown,
        html,
        plots,
    })
}

/// Writes the report into `dir` (created if missing), each file atomically; returns the
/// paths written.
pub fn write_report(dir: &Path, input: &ReportInput<'_>) -> Result<Vec<PathBuf>, ReportError> {
    let rendered = render(input)?;
    std::fs::create_dir_all(dir).map_err(|source| ReportError::Folder {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut files: Vec<(String, &[u8])> = vec![
        ("report.json".into(), rendered.json.as_bytes()),
        ("report.md".into(), rendered.markdown.as_bytes()),
    ];
    files.extend(rendered.plots.iter().map(|(n, b, _)| (n.clone(), &b[..])));
    // The page last: once it is there, everything it stands for is.
    files.push(("report.html".into(), rendered.html.as_bytes()));
    let mut written = Vec::new();
    for (name, bytes) in files {
        let path = dir.join(name);
        atomic_write(&path, |w| w.write_all(bytes))?;
        written.push(path);
    }
    Ok(written)
}
