//! The report's tables, built once from an [`EvalReport`] and rendered three ways: plain
//! columns for the terminal (`fmgpu eval`), Markdown (`report.md`) and HTML (`report.html`),
//! so every view shows the same figures formatted the same way.
use crate::eval::cv::{EvalOptions, EvalReport};
use std::fmt::Write;

/// One table: a title, a header row, body rows and an optional note under it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Table {
    pub title: String,
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
    pub note: Option<String>,
    /// Columns after the first are numbers: right-aligned.
    pub numeric: bool,
}

/// A fraction as a percentage, `-` when absent.
pub fn pct(x: Option<f32>) -> String {
    x.map_or("-".into(), |v| format!("{:.1} %", 100.0 * v))
}

fn strings<const N: usize>(cells: [&str; N]) -> Vec<String> {
    cells.iter().map(|c| c.to_string()).collect()
}

/// Every table of the report, in reading order.
pub fn tables(r: &EvalReport, options: &EvalOptions) -> Vec<Table> {
    let mut out =
        vec![Table {
        title: "Methods (held-out segments)".into(),
        header: strings(["method", "phase", "type", "finger error", "gap closed", "speed"]),
        rows: r
            .methods
            .iter()
            .map(|m| {
                vec![
                    m.method.clone(),
                    pct(m.phase_accuracy),
                    pct(m.type_accuracy),
                    m.finger_error_deg
                        .map_or("-".into(), |e| format!("{e:.2}°")),
                    pct(m.gap_closed),
                    m.speed_ratio.map_or("-".into(), |v| format!("{v:.2}")),
                ]
            })
            .collect(),
        note: Some(
            "gap closed: (mean-pose − method)/(mean-pose − oracle); speed: estimated over true \
             finger angular speed"
                .into(),
        ),
        numeric: true,
    }];
    if !r.phase_choices.is_empty() {
        out.push(Table {
            title: "Phase decision alone (Fig. 6)".into(),
            header: strings(["phase rule", "accuracy"]),
            rows: r
                .phase_choices
                .iter()
                .map(|(name, acc)| vec![name.clone(), pct(Some(*acc))])
                .collect(),
            note: Some(
                "eq1: Eq. 1 as printed (or), and, sum; the six features: printed, gaussian, \
                 pooled, knn"
                    .into(),
            ),
            numeric: true,
        });
    }
    if let Some(f) = &r.feature_accuracy {
        out.push(Table {
            title: "Gesture type by feature (Fig. 7/8)".into(),
            header: strings(["feature", "alone", "with the ones above"]),
            rows: f
                .features
                .iter()
                .zip(f.alone.iter().zip(&f.cumulative))
                .map(|(name, (a, c))| vec![name.clone(), pct(Some(*a)), pct(Some(*c))])
                .collect(),
            note: Some(format!(
                "the type stage alone on {} truly active, labelled held-out segments",
                f.segments
            )),
            numeric: true,
        });
    }
    let counts = |title: &str, m: &std::collections::BTreeMap<String, usize>| Table {
        title: title.into(),
        header: strings(["choice", "folds"]),
        rows: m
            .iter()
            .map(|(s, n)| vec![s.clone(), n.to_string()])
            .collect(),
        note: None,
        numeric: true,
    };
    if !r.auto_phase_choices.is_empty() {
        out.push(counts("Auto phase chose", &r.auto_phase_choices));
    }
    if !r.auto_choices.is_empty() {
        out.push(counts("Auto scorer chose", &r.auto_choices));
    }
    if !r.frame_tuning_choices.is_empty() {
        out.push(counts(
            "Per-frame tuning chose (per fold, on its kept files only)",
            &r.frame_tuning_choices,
        ));
    }
    if r.confidence_calibration.iter().any(|b| b.frames > 0) {
        out.push(Table {
            title: format!(
                "{} finger error by per-frame confidence (held-out frames)",
                r.default_method
            ),
            header: strings(["confidence", "frames", "finger error"]),
            rows: r
                .confidence_calibration
                .iter()
                .map(|b| {
                    vec![
                        if b.from == b.to {
                            format!("{:.2}", b.from)
                        } else {
                            format!("{:.2}–{:.2}", b.from, b.to)
                        },
                        b.frames.to_string(),
                        if b.frames > 0 {
                            format!("{:.2}°", b.error_deg)
                        } else {
                            "-".into()
                        },
                    ]
                })
                .collect(),
            note: None,
            numeric: true,
        });
    }
    if !r.transitions.is_empty() {
        out.push(Table {
            title: format!(
                "Transitions of mousas/{} (mean Eq. 12 cost, rad²; Fig. 13)",
                options.estimate.model.scorer.name()
            ),
            header: strings(["phases", "count", "global", "local", "change"]),
            rows: r
                .transitions
                .iter()
                .map(|c| {
                    vec![
                        c.phases.clone(),
                        c.count.to_string(),
                        format!("{:.2e}", c.global_cost),
                        format!("{:.2e}", c.local_cost),
                        format!(
                            "{:.1} %",
                            100.0 * (c.local_cost - c.global_cost) / c.global_cost.max(1e-12)
                        ),
                    ]
                })
                .collect(),
            note: Some("local: each hand part at its own frame".into()),
            numeric: true,
        });
    }
    if !r.joerg_weights.is_empty() {
        out.push(Table {
            title: "joerg2012 weights (fitted on each whole hand)".into(),
            header: strings([
                "hand",
                "position",
                "orientation",
                "velocity",
                "angular velocity",
            ]),
            rows: r
                .joerg_weights
                .iter()
                .map(|(side, w)| {
                    let mut row = vec![side.to_string()];
                    row.extend(w.weights.iter().map(|v| format!("{v:.2}")));
                    row
                })
                .collect(),
            note: None,
            numeric: true,
        });
    }
    if !r.labels.is_empty() && !r.default_method.is_empty() {
        let mut header = vec!["truth \\ estimate".to_string()];
        header.extend(r.labels.iter().cloned());
        out.push(Table {
            title: format!("Gesture-type confusion of {} (Fig. 9)", r.default_method),
            header,
            rows: r
                .labels
                .iter()
                .zip(&r.confusion)
                .map(|(l, row)| {
                    let mut cells = vec![l.clone()];
                    cells.extend(row.iter().map(|c| c.to_string()));
                    cells
                })
                .collect(),
            note: Some("counts; a segment estimated passive is not counted".into()),
            numeric: true,
        });
    }
    if let Some(rows) = &r.cross_set {
        out.push(Table {
            title: "Other set, estimated by the paper's method against the whole labelled set"
                .into(),
            header: strings(["phase by", "phase", "type", "segments", "active in both"]),
            rows: rows
                .iter()
                .map(|c| {
                    vec![
                        c.phase.clone(),
                        pct(Some(c.phase_agreement)),
                        pct(c.type_agreement),
                        c.segments.to_string(),
                        c.active_both.to_string(),
                    ]
                })
                .collect(),
            note: None,
            numeric: true,
        });
    }
    if !r.stage_seconds.is_empty() {
        out.push(Table {
            title: "Time per stage".into(),
            header: strings(["stage", "seconds"]),
            rows: r
                .stage_seconds
                .iter()
                .map(|(s, t)| vec![s.clone(), format!("{t:.1}")])
                .collect(),
            note: None,
            numeric: true,
        });
    }
    out
}

impl Table {
    fn widths(&self) -> Vec<usize> {
        let mut w: Vec<usize> = self.header.iter().map(|h| h.chars().count()).collect();
        for row in &self.rows {
            for (i, c) in row.iter().enumerate() {
                if i >= w.len() {
                    w.push(0);
                }
                w[i] = w[i].max(c.chars().count());
            }
        }
        w
    }

    /// Plain aligned columns, indented, for a terminal.
    pub fn text(&self) -> String {
        let w = self.widths();
        let line = |cells: &[String]| {
            let mut s = String::from("   ");
            for (i, c) in cells.iter().enumerate() {
                let pad = w[i].saturating_sub(c.chars().count());
                if i == 0 || !self.numeric {
                    s.push(' ');
                    s.push_str(c);
                    s.push_str(&" ".repeat(pad));
                } else {
                    s.push_str(&" ".repeat(pad + 2));
                    s.push_str(c);
                }
            }
            s.trim_end().to_string()
        };
        let mut out = format!("\n  {}:\n", self.title);
        let _ = writeln!(out, "{}", line(&self.header));
        for row in &self.rows {
            let _ = writeln!(out, "{}", line(row));
        }
        if let Some(n) = &self.note {
            let _ = writeln!(out, "    ({n})");
        }
        out
    }

    /// A Markdown section: a level-3 title, a pipe table, the note in italics.
    pub fn markdown(&self) -> String {
        let cell = |c: &str| c.replace('|', "\\|");
        let mut out = format!("### {}\n\n", self.title);
        let row = |cells: &[String]| {
            let inner: Vec<String> = cells.iter().map(|c| cell(c)).collect();
            format!("| {} |\n", inner.join(" | "))
        };
        out.push_str(&row(&self.header));
        let rule: Vec<&str> = (0..self.header.len())
            .map(|i| if i > 0 && self.numeric { "---:" } else { "---" })
            .collect();
        let _ = writeln!(out, "|{}|", rule.join("|"));
        for r in &self.rows {
            out.push_str(&row(r));
        }
        if let Some(n) = &self.note {
            let _ = write!(out, "\n_{}_\n", cell(n));
        }
        out.push('\n');
        out
    }

    /// An HTML `<section>` with the title, a `<table>` and the note.
    pub fn html(&self) -> String {
        let mut out = format!("<section><h3>{}</h3><table>", escape(&self.title));
        out.push_str("<thead><tr>");
        for h in &self.header {
            let _ = write!(out, "<th>{}</th>", escape(h));
        }
        out.push_str("</tr></thead><tbody>");
        for r in &self.rows {
            out.push_str("<tr>");
            for (i, c) in r.iter().enumerate() {
                let class = if i > 0 && self.numeric {
                    " class=\"n\""
                } else {
                    ""
                };
                let _ = write!(out, "<td{class}>{}</td>", escape(c));
            }
            out.push_str("</tr>");
        }
        out.push_str("</tbody></table>");
        if let Some(n) = &self.note {
            let _ = write!(out, "<p class=\"note\">{}</p>", escape(n));
        }
        out.push_str("</section>\n");
        out
    }
}

/// Text made safe inside HTML elements and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}
