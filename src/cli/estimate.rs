//! `fmgpu estimate`: phase, gesture type and the retrieved library segment for every
//! segment of an input's hands.
use super::common::{fit_estimator, read_input, HandArg, MethodArgs};
use super::Globals;
use anyhow::{bail, Context};
use clap::Args;
use fmgpu::engine::Backend;
use fmgpu::estimate::pipeline::Method;
use fmgpu::estimate::report::HandRecord;
use fmgpu::library::Library;
use fmgpu::mocap::find_hands;
use fmgpu::motion::analysis::{analyze_hand, take_features};
use std::path::PathBuf;

#[derive(Args)]
#[command(
    about = "Estimate each wrist segment's phase, gesture type and best library match",
    after_help = "Examples:\n  fmgpu estimate take.bvh --library gestures.fmlib\n  fmgpu estimate take.bvh --library gestures.fmlib --hand right --json\n  fmgpu estimate take.bvh --library gestures.fmlib --method joerg2012"
)]
pub struct EstimateArgs {
    /// Body motion to estimate fingers for (its own finger joints, if any, are ignored).
    input: PathBuf,
    /// Library built by `fmgpu index`.
    #[arg(long, value_name = "LIB.fmlib")]
    library: PathBuf,
    #[arg(long, value_enum, default_value = "both")]
    hand: HandArg,
    /// frames (per-frame nearest library frames over wrist-motion windows, tuned on the
    /// library: the default), mousas (the paper), flat (retrieval over the whole library),
    /// joerg2012 (baseline).
    #[arg(long, default_value = "frames", value_parser = super::common::parse_method)]
    method: Method,
    #[command(flatten)]
    method_args: MethodArgs,
    /// Joint mapping (JSON or TOML) instead of detection by joint names.
    #[arg(long, value_name = "FILE")]
    hand_map: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(globals: &Globals, args: &EstimateArgs) -> anyhow::Result<()> {
    let library = Library::load(&args.library)?;
    let analysis = library.build.analysis;
    let bvh = read_input(&args.input, &globals.read)?;
    let hands = find_hands(&bvh.skeleton, args.hand_map.as_deref())
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.input.display()))?;
    let backend = super::open_backend(globals.backend)?;
    let options = args.method_args.estimate_options(args.method)?;
    let mut out = Vec::new();
    for side in args.hand.sides() {
        let Some(map) = hands.get(side) else {
            if args.hand != HandArg::Both {
                bail!("{}: no {side} hand found", args.input.display());
            }
            continue;
        };
        let take = analyze_hand(&bvh, map, &analysis)
            .with_context(|| format!("{}", args.input.display()))?;
        let features = take_features(&backend, &[&take])?.remove(0);
        let estimator = match fit_estimator(&backend, &library, &args.library, side, options) {
            Ok(e) => e,
            // With both hands asked for, a hand the library cannot serve is skipped, and
            // the other still estimated.
            Err(e) if args.hand == HandArg::Both => {
                eprintln!("note: skipped the {side} hand: {e:#}");
                continue;
            }
            Err(e) => return Err(e),
        };
        let estimates = estimator.estimate(&take, &features)?;
        out.push(HandRecord::new(&library, &estimator, &estimates));
    }
    if out.is_empty() {
        bail!("{}: no hands to estimate", args.input.display());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "{} ({} frames) against {} ({} segments), {} backend",
        args.input.display(),
        bvh.motion.num_frames,
        args.library.display(),
        library.len(),
        backend.name()
    );
    for h in &out {
        println!(
            "\n{} hand, method {}{}{}",
            h.hand,
            h.method,
            h.scorer
                .map(|s| format!(", scorer {s}"))
                .unwrap_or_default(),
            h.frames
                .as_ref()
                .map(|f| format!(" ({f})"))
                .unwrap_or_default()
        );
        println!(
            "  {:>11}  {:<8} {:>7}  {:<18} {:>7}  {:<40} {:>8}",
            "frames", "phase", "margin", "gesture", "margin", "library segment", "DTW"
        );
        for s in &h.segments {
            let src = s
                .library_source
                .as_deref()
                .map(|p| {
                    let name = std::path::Path::new(p)
                        .file_name()
                        .map_or(p.into(), |n| n.to_string_lossy().into_owned());
                    let (a, b) = s.library_frames.unwrap_or_default();
                    format!("{name} {a}-{b}")
                })
                .unwrap_or_else(|| "-".into());
            println!(
                "  {:>5}-{:<5}  {:<8} {:>7}  {:<18} {:>7}  {:<40} {:>8}",
                s.start,
                s.end,
                s.phase.unwrap_or(s.library_phase.unwrap_or("-")),
                s.phase_margin.map_or("-".into(), |m| format!("{m:.2}")),
                // A passive segment has no type of its own: the gesture its retrieved
                // preparation or retraction belongs to, in parentheses.
                s.gesture
                    .clone()
                    .or_else(|| s.library_label.as_ref().map(|l| format!("({l})")))
                    .unwrap_or_else(|| "-".into()),
                s.gesture_margin.map_or("-".into(), |m| format!("{m:.2}")),
                src,
                s.dtw_distance.map_or("-".into(), |d| format!("{d:.4}")),
            );
        }
    }
    println!(
        "\nmargins: the winner's lead (k-NN: vote share, 1 = unanimous); (gesture): the gesture \
         a passive segment's retrieved library segment belongs to"
    );
    Ok(())
}
