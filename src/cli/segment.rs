//! `fmgpu segment`: how a take is cut at its wrist-speed maxima, per hand; with a labels
//! manifest, how well the cuts agree with the designed ones.
use super::common::{
    find_bvh_inputs, parse_in_range, parse_smoothing, read_input_or_skip, HandArg, SkipArgs,
};
use super::Globals;
use anyhow::Context;
use clap::Args;
use fmgpu::batch::{BatchSummary, Skip, SkipReason};
use fmgpu::dataset::labels::Manifest;
use fmgpu::eval::segmentation::{match_cuts, SegmentationScore};
use fmgpu::mocap::find_hands;
use fmgpu::motion::analysis::{analyze_hand, AnalysisOptions};
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Args)]
#[command(
    about = "Cut takes at wrist-speed maxima and show the segments (and, with --truth, their agreement with a labels manifest)",
    after_help = "Examples:\n  fmgpu segment datasets_mini/gestures/ok_01.bvh\n  fmgpu segment datasets_mini/gestures --truth datasets_mini/labels.json"
)]
pub struct SegmentArgs {
    /// BVH files or folders (searched recursively for *.bvh).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    #[arg(long, value_enum, default_value = "both")]
    hand: HandArg,
    /// A labels manifest (labels.json from `fmgpu gen-dataset`) with the designed cuts.
    #[arg(long, value_name = "labels.json")]
    truth: Option<PathBuf>,
    /// Frames a found cut may lie from a designed one and still match it.
    #[arg(long, default_value_t = 10)]
    tolerance: usize,
    /// Smoothing of the wrist speed, seconds (Gaussian σ, 0 to 10).
    #[arg(long, default_value_t = AnalysisOptions::default().segment.smoothing_s, value_parser = parse_smoothing)]
    smoothing: f32,
    /// Minimum prominence of a maximum, as a fraction of the take's top speed (0 to 1).
    #[arg(long, default_value_t = AnalysisOptions::default().segment.min_prominence_rel, value_parser = |s: &str| parse_in_range(s, 0.0, 1.0, "the prominence"))]
    prominence: f32,
    /// Minimum prominence in arm lengths per second (0 to 1000).
    #[arg(long, default_value_t = AnalysisOptions::default().segment.min_prominence_abs, value_parser = |s: &str| parse_in_range(s, 0.0, 1000.0, "the prominence"))]
    prominence_abs: f32,
    /// Minimum spacing of maxima, seconds (0 to 60).
    #[arg(long, default_value_t = AnalysisOptions::default().segment.min_spacing_s, value_parser = |s: &str| parse_in_range(s, 0.0, 60.0, "the spacing"))]
    spacing: f32,
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    skips: SkipArgs,
}

#[derive(Serialize)]
struct HandCuts {
    file: String,
    hand: &'static str,
    segments: Vec<(usize, usize, &'static str)>,
    truth_cuts: Option<Vec<usize>>,
}

#[derive(Serialize)]
struct Report {
    hands: Vec<HandCuts>,
    score: Option<SegmentationScore>,
}

pub fn run(globals: &Globals, args: &SegmentArgs) -> anyhow::Result<()> {
    let found = find_bvh_inputs(&args.inputs)?;
    let manifest = match &args.truth {
        Some(p) => Some(Manifest::load(p).with_context(|| format!("reading {}", p.display()))?),
        None => None,
    };
    let mut options = AnalysisOptions::default();
    options.segment.smoothing_s = args.smoothing;
    options.segment.min_prominence_rel = args.prominence;
    options.segment.min_prominence_abs = args.prominence_abs;
    options.segment.min_spacing_s = args.spacing;
    let mut report = Report {
        hands: Vec::new(),
        score: manifest.as_ref().map(|_| SegmentationScore::default()),
    };
    let mut summary = BatchSummary {
        used: 0,
        skipped: found.skipped.clone(),
    };
    let skip = |path: &Path, reason, message: String| Skip {
        path: path.to_path_buf(),
        reason,
        message,
    };
    for path in &found.files {
        let bvh = match read_input_or_skip(path, &globals.read) {
            Ok(b) => b,
            Err(s) => {
                summary.skipped.push(s);
                continue;
            }
        };
        let hands = match find_hands(&bvh.skeleton, None) {
            Ok(h) => h,
            Err(e) => {
                let msg = format!("{}: {e}", path.display());
                summary.skipped.push(skip(path, SkipReason::NoHands, msg));
                continue;
            }
        };
        let labels = manifest
            .as_ref()
            .zip(args.truth.as_deref())
            .and_then(|(m, t)| m.file(&relative_to_manifest(path, t)));
        let mut cut = Vec::new();
        let mut failed = None;
        for map in hands
            .iter()
            .filter(|m| args.hand.sides().contains(&m.side()))
        {
            match analyze_hand(&bvh, map, &options) {
                Ok(take) => cut.push((map.side(), take)),
                Err(e) => failed = Some(format!("{}: {e}", path.display())),
            }
        }
        if let Some(msg) = failed {
            summary.skipped.push(skip(path, SkipReason::BadMotion, msg));
            continue;
        }
        summary.used += 1;
        for (side, take) in cut {
            let found: Vec<usize> = take.segments.iter().skip(1).map(|s| s.start).collect();
            let truth: Option<Vec<usize>> = labels.map(|l| {
                l.hands
                    .iter()
                    .filter(|h| h.hand.name() == side.name())
                    .flat_map(|h| h.peaks.iter().map(|p| p.frame))
                    .collect()
            });
            if let (Some(score), Some(t)) = (report.score.as_mut(), &truth) {
                score.add(&match_cuts(t, &found, args.tolerance));
            }
            report.hands.push(HandCuts {
                file: path.display().to_string(),
                hand: side.name(),
                segments: take
                    .segments
                    .iter()
                    .map(|s| (s.start, s.end, s.phase.name()))
                    .collect(),
                truth_cuts: truth,
            });
        }
    }
    if summary.used == 0 {
        let why = format!(
            "none of the {} input(s) could be segmented",
            found.files.len()
        );
        return args.skips.nothing_done(&summary, why);
    }
    print_report(args, &report)?;
    args.skips.finish(&summary, "files")
}

fn print_report(args: &SegmentArgs, report: &Report) -> anyhow::Result<()> {
    if args.json {
        println!("{}", serde_json::to_string_pretty(report)?);
        return Ok(());
    }
    for h in &report.hands {
        let segs: Vec<String> = h
            .segments
            .iter()
            .map(|(a, b, p)| format!("{a}-{b} {p}"))
            .collect();
        print!("{} {}: {}", h.file, h.hand, segs.join(", "));
        match &h.truth_cuts {
            Some(t) => println!("   (designed cuts {t:?})"),
            None => println!(),
        }
    }
    if let Some(s) = &report.score {
        println!(
            "\n{} hand-takes: segment count agrees on {} ({:.1} %); {} of {} designed cuts found \
             within {} frames (mean error {:.2}, max {}), {} missed, {} extra",
            s.takes,
            s.count_agreement,
            100.0 * s.count_agreement as f64 / s.takes.max(1) as f64,
            s.matched,
            s.true_cuts,
            args.tolerance,
            s.mean_error_frames,
            s.max_error_frames,
            s.missed,
            s.extra
        );
    }
    Ok(())
}

/// The input's path relative to the manifest's folder, with `/` separators (how the
/// manifest names files).
fn relative_to_manifest(input: &Path, manifest: &Path) -> String {
    let dir = manifest.parent().unwrap_or(Path::new(""));
    let rel = input.strip_prefix(dir).unwrap_or(input);
    rel.to_string_lossy().replace('\\', "/")
}
