//! The report's figures as PNG bytes, drawn with `plotters` into an RGB buffer. Text uses a
//! font compiled into the binary (a Latin/Greek subset of DejaVu Sans), so a machine
//! without fonts or fontconfig renders the same labels.
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};
use std::sync::Once;

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("drawing {figure}: {message}")]
    Draw { figure: String, message: String },
    #[error("encoding {figure} as PNG: {source}")]
    Png {
        figure: String,
        source: png::EncodingError,
    },
}

const FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans-subset.ttf");
const FAMILY: &str = "sans-serif";

/// Registers the embedded font once per process (plotters keeps a global font table).
fn font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in and tested (every plot test draws text with it), so a
        // failure here is a build defect, not something a user input can cause.
        if register_font(FAMILY, FontStyle::Normal, FONT).is_err() {
            panic!("the embedded font does not parse");
        }
    });
}

/// Colours of the series, in order (Tableau 10: distinguishable, colour-blind friendly).
pub const SERIES: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
const GREY: RGBColor = RGBColor(127, 127, 127);

/// An RGB canvas the size of a figure, and the PNG encoding of what was drawn on it.
struct Canvas {
    name: String,
    size: (u32, u32),
    pixels: Vec<u8>,
}

impl Canvas {
    fn new(name: &str, size: (u32, u32)) -> Self {
        font();
        Canvas {
            name: name.to_string(),
            size,
            pixels: vec![255; (size.0 * size.1 * 3) as usize],
        }
    }

    fn draw<F>(&mut self, f: F) -> Result<(), PlotError>
    where
        F: FnOnce(
            DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
        ) -> Result<(), Box<dyn std::error::Error + '_>>,
    {
        let root = BitMapBackend::with_buffer(&mut self.pixels, self.size).into_drawing_area();
        let message = f(root).err().map(|e| e.to_string());
        match message {
            Some(message) => Err(PlotError::Draw {
                figure: self.name.clone(),
                message,
            }),
            None => Ok(()),
        }
    }

    fn png(self) -> Result<Vec<u8>, PlotError> {
        let err = |source| PlotError::Png {
            figure: self.name.clone(),
            source,
        };
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, self.size.0, self.size.1);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(err)?;
        writer.write_image_data(&self.pixels).map_err(err)?;
        writer.finish().map_err(err)?;
        Ok(out)
    }
}

fn style(size: u32) -> TextStyle<'static> {
    (FAMILY, size).into_font().into()
}

/// The label of a category axis position (`None` between categories).
fn category(labels: &[String], x: f64) -> String {
    let i = x.round();
    if (x - i).abs() > 1e-6 || i < 0.0 {
        return String::new();
    }
    labels.get(i as usize).cloned().unwrap_or_default()
}

/// One series of a bar chart: a name for the legend, a value per category (`None`: no bar).
pub struct Bars<'a> {
    pub name: &'a str,
    pub values: Vec<Option<f64>>,
}

/// Grouped vertical bars over named categories, with the value written above each bar.
pub fn bar_chart(
    name: &str,
    title: &str,
    categories: &[String],
    series: &[Bars<'_>],
    y_desc: &str,
    y_max: f64,
    value_format: &dyn Fn(f64) -> String,
) -> Result<Vec<u8>, PlotError> {
    let mut canvas = Canvas::new(name, (960, 520));
    let n = categories.len().max(1);
    canvas.draw(|root| {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, style(24))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d(-0.5f64..n as f64 - 0.5, 0f64..y_max)?;
        chart
            .configure_mesh()
            .light_line_style(TRANSPARENT)
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&|x| category(categories, *x))
            .x_label_style(style(15))
            .y_label_style(style(14))
            .y_desc(y_desc)
            .axis_desc_style(style(16))
            .draw()?;
        let width = 0.8 / series.len().max(1) as f64;
        for (s, bars) in series.iter().enumerate() {
            let color = SERIES[s % SERIES.len()];
            let left = |i: usize| i as f64 - 0.4 + s as f64 * width;
            chart
                .draw_series(bars.values.iter().enumerate().filter_map(|(i, v)| {
                    v.map(|v| {
                        Rectangle::new(
                            [(left(i), 0.0), (left(i) + width * 0.92, v.min(y_max))],
                            color.filled(),
                        )
                    })
                }))?
                .label(bars.name)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 14, y + 6)], color.filled())
                });
            chart.draw_series(bars.values.iter().enumerate().filter_map(|(i, v)| {
                v.map(|v| {
                    Text::new(
                        value_format(v),
                        (left(i) + width * 0.46, v.min(y_max)),
                        style(12).pos(Pos::new(HPos::Center, VPos::Bottom)),
                    )
                })
            }))?;
        }
        if series.len() > 1 {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .background_style(WHITE.mix(0.9))
                .border_style(BLACK)
                .label_font(style(14))
                .draw()?;
        }
        root.present()?;
        Ok(())
    })?;
    canvas.png()
}

/// Type accuracy with each feature alone (bars) and as features are added (a line).
pub fn feature_chart(
    features: &[String],
    alone: &[f32],
    cumulative: &[f32],
) -> Result<Vec<u8>, PlotError> {
    let mut canvas = Canvas::new("type_features", (960, 520));
    let n = features.len().max(1);
    let cumulative_labels: Vec<String> = (0..features.len())
        .map(|i| {
            if i == 0 {
                features[0].clone()
            } else {
                format!("+ {}", features[i])
            }
        })
        .collect();
    canvas.draw(|root| {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption("Gesture-type accuracy by feature (Fig. 7/8)", style(24))
            .margin(14)
            .x_label_area_size(60)
            .y_label_area_size(64)
            .build_cartesian_2d(-0.5f64..n as f64 - 0.5, 0f64..105.0)?;
        chart
            .configure_mesh()
            .light_line_style(TRANSPARENT)
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&|x| category(&cumulative_labels, *x))
            .x_label_style(style(14))
            .y_label_style(style(14))
            .y_desc("type accuracy (%)")
            .x_desc("feature (alone), or added to the ones left of it (line)")
            .axis_desc_style(style(16))
            .draw()?;
        let c0 = SERIES[0];
        chart
            .draw_series(alone.iter().enumerate().map(|(i, v)| {
                Rectangle::new(
                    [(i as f64 - 0.3, 0.0), (i as f64 + 0.3, 100.0 * *v as f64)],
                    c0.mix(0.7).filled(),
                )
            }))?
            .label("feature alone")
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], c0.filled()));
        let c1 = SERIES[1];
        let line: Vec<(f64, f64)> = cumulative
            .iter()
            .enumerate()
            .map(|(i, v)| (i as f64, 100.0 * *v as f64))
            .collect();
        chart
            .draw_series(LineSeries::new(line.clone(), c1.stroke_width(3)))?
            .label("features added one at a time")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], c1.stroke_width(3)));
        chart.draw_series(line.iter().map(|&p| Circle::new(p, 5, c1.filled())))?;
        chart.draw_series(line.iter().map(|&(x, y)| {
            Text::new(
                format!("{y:.1}"),
                (x, y + 1.5),
                style(13).pos(Pos::new(HPos::Center, VPos::Bottom)),
            )
        }))?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font(style(14))
            .draw()?;
        root.present()?;
        Ok(())
    })?;
    canvas.png()
}

/// A row-normalised confusion matrix (percent of each true type) as a heat map.
pub fn confusion_chart(
    title: &str,
    labels: &[String],
    counts: &[Vec<usize>],
) -> Result<Vec<u8>, PlotError> {
    let n = labels.len().max(1);
    let side = (70 + 56 * n as u32).clamp(420, 1400);
    let mut canvas = Canvas::new("confusion", (side + 200, side + 60));
    let percent: Vec<Vec<f64>> = counts
        .iter()
        .map(|row| {
            let total: usize = row.iter().sum();
            row.iter()
                .map(|&c| 100.0 * c as f64 / total.max(1) as f64)
                .collect()
        })
        .collect();
    canvas.draw(|root| {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, style(22))
            .margin(14)
            .x_label_area_size(54)
            .y_label_area_size(150)
            .build_cartesian_2d(-0.5f64..n as f64 - 0.5, -0.5f64..n as f64 - 0.5)?;
        // Rows from the top: the first truth label is the top row.
        let flip = |i: usize| (n - 1 - i) as f64;
        // Columns by number (names would overlap), rows by name and number.
        let numbers: Vec<String> = (1..=n).map(|i| i.to_string()).collect();
        let rev: Vec<String> = labels
            .iter()
            .enumerate()
            .rev()
            .map(|(i, l)| format!("{l} ({})", i + 1))
            .collect();
        chart
            .configure_mesh()
            .light_line_style(TRANSPARENT)
            .disable_mesh()
            .x_labels(n)
            .y_labels(n)
            .x_label_formatter(&|x| category(&numbers, *x))
            .y_label_formatter(&|y| category(&rev, *y))
            .x_label_style(style(13))
            .y_label_style(style(13))
            .x_desc("estimated type (numbered as the rows)")
            .y_desc("true type")
            .axis_desc_style(style(16))
            .draw()?;
        chart.draw_series(percent.iter().enumerate().flat_map(|(r, row)| {
            row.iter().enumerate().map(move |(c, &p)| {
                let t = p / 100.0;
                // White through a strong blue: readable numbers at both ends.
                let color = RGBColor(
                    (255.0 - 224.0 * t) as u8,
                    (255.0 - 136.0 * t) as u8,
                    (255.0 - 75.0 * t) as u8,
                );
                Rectangle::new(
                    [
                        (c as f64 - 0.5, flip(r) - 0.5),
                        (c as f64 + 0.5, flip(r) + 0.5),
                    ],
                    color.filled(),
                )
            })
        }))?;
        chart.draw_series(percent.iter().enumerate().flat_map(|(r, row)| {
            row.iter().enumerate().map(move |(c, &p)| {
                let ink: &'static RGBColor = if p > 55.0 { &WHITE } else { &BLACK };
                Text::new(
                    format!("{p:.0}"),
                    (c as f64, flip(r)),
                    style(13)
                        .color(ink)
                        .pos(Pos::new(HPos::Center, VPos::Center)),
                )
            })
        }))?;
        root.present()?;
        Ok(())
    })?;
    canvas.png()
}

/// One method row of the comparison chart.
pub struct MethodBar {
    pub name: String,
    pub error_deg: Option<f32>,
    pub gap_closed: Option<f32>,
    pub speed_ratio: Option<f32>,
}

/// Every method's finger error, share of the mean-pose→oracle gap closed, and finger
/// speed ratio, as three panels of horizontal bars over the same method rows (Fig. 12).
pub fn methods_chart(rows: &[MethodBar]) -> Result<Vec<u8>, PlotError> {
    let n = rows.len().max(1);
    let height = (140 + 34 * n as u32).max(360);
    let mut canvas = Canvas::new("methods", (1500, height));
    let names: Vec<String> = rows.iter().rev().map(|r| r.name.clone()).collect();
    let err_max = rows
        .iter()
        .filter_map(|r| r.error_deg)
        .fold(1.0f32, f32::max) as f64
        * 1.15;
    let speed_max = rows
        .iter()
        .filter_map(|r| r.speed_ratio)
        .fold(1.2f32, f32::max) as f64
        * 1.1;
    // Far below zero (the rest pose often is) would squeeze every real method's bar.
    let gap_min = (rows
        .iter()
        .filter_map(|r| r.gap_closed)
        .fold(0.0f32, f32::min) as f64
        * 100.0)
        .max(-60.0);
    canvas.draw(|root| {
        root.fill(&WHITE)?;
        let (top, body) = root.split_vertically(40);
        top.titled(
            "Methods against the mean-pose and oracle baselines (Fig. 12)",
            style(24),
        )?;
        let panels = body.split_evenly((1, 3));
        type Get = fn(&MethodBar) -> Option<f32>;
        let specs: [(&str, f64, f64, f64, Get, f64); 3] = [
            (
                "finger error (degrees, lower is better)",
                0.0,
                err_max,
                1.0,
                |r| r.error_deg,
                0.0,
            ),
            (
                "gap closed, mean pose → oracle (%)",
                gap_min.min(0.0) - 5.0,
                110.0,
                100.0,
                |r| r.gap_closed,
                100.0,
            ),
            (
                "finger speed ratio (estimated / true)",
                0.0,
                speed_max,
                1.0,
                |r| r.speed_ratio,
                1.0,
            ),
        ];
        for (p, (panel, (desc, lo, hi, scale, get, mark))) in panels.iter().zip(specs).enumerate() {
            let mut chart = ChartBuilder::on(panel)
                .margin(10)
                .x_label_area_size(44)
                .y_label_area_size(if p == 0 { 130 } else { 12 })
                .build_cartesian_2d(lo..hi, -0.5f64..n as f64 - 0.5)?;
            chart
                .configure_mesh()
                .light_line_style(TRANSPARENT)
                .disable_y_mesh()
                .y_labels(n)
                .y_label_formatter(&|y| {
                    if p == 0 {
                        category(&names, *y)
                    } else {
                        String::new()
                    }
                })
                .x_label_style(style(13))
                .y_label_style(style(14))
                .x_desc(desc)
                .axis_desc_style(style(15))
                .draw()?;
            let color = SERIES[p];
            chart.draw_series(rows.iter().rev().enumerate().filter_map(|(i, r)| {
                let v = get(r)? as f64 * scale;
                let c = match r.name.as_str() {
                    "mean-pose" | "rest-pose" | "oracle" => GREY,
                    _ => color,
                };
                Some(Rectangle::new(
                    [(0.0, i as f64 - 0.35), (v.clamp(lo, hi), i as f64 + 0.35)],
                    c.filled(),
                ))
            }))?;
            chart.draw_series(rows.iter().rev().enumerate().filter_map(|(i, r)| {
                let v = get(r)? as f64 * scale;
                let text = if p == 1 {
                    format!("{v:.0} %")
                } else {
                    format!("{v:.2}")
                };
                Some(Text::new(
                    text,
                    (v.clamp(lo, hi), i as f64),
                    style(12).pos(Pos::new(HPos::Left, VPos::Center)),
                ))
            }))?;
            if p > 0 {
                // The reference: the oracle's G (100 %), the true hands' speed (1).
                chart.draw_series(std::iter::once(PathElement::new(
                    [(mark, -0.5), (mark, n as f64 - 0.5)],
                    BLACK.stroke_width(1),
                )))?;
            }
            if p == 0 {
                // The two baselines as dashed lines across the error panel.
                for (base, c) in [("mean-pose", SERIES[3]), ("oracle", SERIES[2])] {
                    if let Some(e) = rows
                        .iter()
                        .find(|r| r.name == base)
                        .and_then(|r| r.error_deg)
                    {
                        chart
                            .draw_series(DashedLineSeries::new(
                                [(e as f64, -0.5), (e as f64, n as f64 - 0.5)],
                                6,
                                4,
                                c.stroke_width(2),
                            ))?
                            .label(base)
                            .legend(move |(x, y)| {
                                PathElement::new([(x, y), (x + 16, y)], c.stroke_width(2))
                            });
                    }
                }
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::UpperRight)
                    .background_style(WHITE.mix(0.9))
                    .border_style(BLACK)
                    .label_font(style(13))
                    .draw()?;
            }
        }
        root.present()?;
        Ok(())
    })?;
    canvas.png()
}

/// The segments of a take for [`trace_chart`].
pub struct TraceSegment {
    pub start: usize,
    pub end: usize,
    pub active: bool,
    pub estimated_active: bool,
    pub label: String,
}

/// One take over time: the wrist speed with segment boundaries and phases (true phase as
/// the band colour, the estimate as a strip above it), over the true and the estimated
/// finger flexion (Fig. 3).
#[allow(clippy::too_many_arguments)]
pub fn trace_chart(
    title: &str,
    fps: f32,
    speed: &[f32],
    smoothed: &[f32],
    segments: &[TraceSegment],
    true_flexion: &[Option<f32>],
    estimated_flexion: &[Option<f32>],
    speed_unit: &str,
) -> Result<Vec<u8>, PlotError> {
    let mut canvas = Canvas::new("trace", (1400, 760));
    let frames = speed.len().max(2);
    let t_max = (frames - 1) as f64 / fps.max(1e-3) as f64;
    let t = |f: usize| f as f64 / fps.max(1e-3) as f64;
    let v_max = speed.iter().copied().fold(0.1f32, f32::max) as f64 * 1.18;
    let flex_max = true_flexion
        .iter()
        .chain(estimated_flexion)
        .flatten()
        .copied()
        .fold(1.0f32, f32::max) as f64
        * 1.1;
    let active_band = RGBColor(255, 224, 178);
    let passive_band = RGBColor(214, 230, 245);
    canvas.draw(|root| {
        root.fill(&WHITE)?;
        let (top, body) = root.split_vertically(40);
        top.titled(title, style(22))?;
        let (upper, lower) = body.split_vertically(380);
        let mut chart = ChartBuilder::on(&upper)
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(70)
            .build_cartesian_2d(0f64..t_max, 0f64..v_max)?;
        chart
            .configure_mesh()
            .light_line_style(TRANSPARENT)
            .disable_x_mesh()
            .y_desc(format!("wrist speed ({speed_unit})"))
            .x_label_style(style(13))
            .y_label_style(style(13))
            .axis_desc_style(style(15))
            .draw()?;
        let strip = v_max / 1.18;
        chart
            .draw_series(segments.iter().map(|s| {
                let c = if s.active { active_band } else { passive_band };
                Rectangle::new([(t(s.start), 0.0), (t(s.end), strip)], c.filled())
            }))?
            .label("true phase: active (orange) / passive (blue)")
            .legend(move |(x, y)| {
                Rectangle::new([(x, y - 6), (x + 14, y + 6)], active_band.filled())
            });
        chart
            .draw_series(segments.iter().map(|s| {
                let c = if s.estimated_active {
                    RGBColor(230, 120, 20)
                } else {
                    RGBColor(60, 120, 200)
                };
                Rectangle::new(
                    [(t(s.start), strip * 1.03), (t(s.end), strip * 1.08)],
                    c.filled(),
                )
            }))?
            .label("estimated phase (strip)")
            .legend(|(x, y)| {
                Rectangle::new(
                    [(x, y - 3), (x + 14, y + 3)],
                    RGBColor(230, 120, 20).filled(),
                )
            });
        chart.draw_series(segments.iter().filter(|s| !s.label.is_empty()).map(|s| {
            Text::new(
                s.label.clone(),
                ((t(s.start) + t(s.end)) / 2.0, strip * 1.09),
                style(12).pos(Pos::new(HPos::Center, VPos::Bottom)),
            )
        }))?;
        chart
            .draw_series(LineSeries::new(
                speed.iter().enumerate().map(|(f, v)| (t(f), *v as f64)),
                GREY.stroke_width(1),
            ))?
            .label("wrist speed")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], GREY.stroke_width(1)));
        chart
            .draw_series(LineSeries::new(
                smoothed.iter().enumerate().map(|(f, v)| (t(f), *v as f64)),
                BLACK.stroke_width(2),
            ))?
            .label("smoothed (what segmentation cuts)")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLACK.stroke_width(2)));
        let mut cuts: Vec<usize> = segments.iter().flat_map(|s| [s.start, s.end]).collect();
        cuts.sort_unstable();
        cuts.dedup();
        for c in cuts {
            chart.draw_series(DashedLineSeries::new(
                [(t(c), 0.0), (t(c), strip)],
                4,
                3,
                SERIES[3].stroke_width(1),
            ))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font(style(13))
            .draw()?;

        let mut chart = ChartBuilder::on(&lower)
            .margin(10)
            .x_label_area_size(44)
            .y_label_area_size(70)
            .build_cartesian_2d(0f64..t_max, 0f64..flex_max)?;
        chart
            .configure_mesh()
            .light_line_style(TRANSPARENT)
            .disable_x_mesh()
            .x_desc("time (s)")
            .y_desc("finger flexion (degrees)")
            .x_label_style(style(13))
            .y_label_style(style(13))
            .axis_desc_style(style(15))
            .draw()?;
        for (values, color, name) in [
            (true_flexion, SERIES[0], "true fingers"),
            (estimated_flexion, SERIES[1], "estimated fingers"),
        ] {
            // Broken where a frame has no value (outside every scored segment).
            let mut runs: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
            for (f, v) in values.iter().enumerate() {
                match v {
                    Some(v) => runs.last_mut().map(|r| r.push((t(f), *v as f64))),
                    None => {
                        runs.push(Vec::new());
                        None
                    }
                };
            }
            let mut first = true;
            for run in runs.into_iter().filter(|r| !r.is_empty()) {
                let series = chart.draw_series(LineSeries::new(run, color.stroke_width(2)))?;
                if first {
                    series.label(name).legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 16, y)], color.stroke_width(2))
                    });
                    first = false;
                }
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font(style(13))
            .draw()?;
        root.present()?;
        Ok(())
    })?;
    canvas.png()
}

/// Whether `bytes` start like a PNG file (the signature).
pub fn is_png(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A])
}
