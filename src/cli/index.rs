//! `fmgpu index`: builds a motion library from labelled captures with finger motion.
use super::common::{
    collect_inputs, print_read_warnings, print_tuning, progress_bar, HandArg, LabelArgs,
};
use super::Globals;
use anyhow::{bail, Context};
use clap::Args;
use fmgpu::estimate::frames::FrameOptions;
use fmgpu::estimate::tune::tune_library;
use fmgpu::library::build::{build_library, BuildOptions};
use fmgpu::motion::Phase;
use std::path::PathBuf;

#[derive(Args)]
#[command(
    about = "Build a motion library (.fmlib) from captures that have finger motion",
    after_help = "Examples:\n  fmgpu index datasets_mini/gestures --labels datasets_mini/labels.csv -o gestures.fmlib\n  fmgpu index takes/*.bvh --label-regex '^([a-z_]+)_[0-9]+' -o lib.fmlib --hand right"
)]
pub struct IndexArgs {
    /// BVH files or folders (searched recursively for *.bvh).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    #[command(flatten)]
    labels: LabelArgs,
    /// Library file to write.
    #[arg(short, long, value_name = "LIB.fmlib")]
    output: PathBuf,
    /// Hands to index.
    #[arg(long, value_enum, default_value = "both")]
    hand: HandArg,
    /// Joint mapping (JSON or TOML) to use instead of detecting hands by joint names.
    #[arg(long, value_name = "FILE")]
    hand_map: Option<PathBuf>,
    /// Keep wrist positions in file units instead of dividing by the arm length.
    #[arg(long)]
    no_scale_normalize: bool,
    /// Fail (write nothing) if any input cannot be indexed.
    #[arg(long)]
    strict: bool,
    /// Do not tune the per-frame method on the library (estimate and synth then tune it
    /// when they load the library).
    #[arg(long)]
    no_tune: bool,
}

pub fn run(globals: &Globals, args: &IndexArgs) -> anyhow::Result<()> {
    let inputs = collect_inputs(&args.inputs)?;
    let labels = args.labels.source()?;
    let backend = super::open_backend(globals.backend)?;
    let mut options = BuildOptions {
        hand_map: args.hand_map.clone(),
        sides: args.hand.sides(),
        read: globals.read,
        ..Default::default()
    };
    options.analysis.wrist.normalize_scale = !args.no_scale_normalize;
    let bar = progress_bar(inputs.len(), "indexing");
    let (library, report) = build_library(&backend, &inputs, &labels, &options, &|_, _| bar.inc(1))
        .context("computing segment features")?;
    bar.finish_and_clear();
    print_read_warnings(&report.read_warnings);
    for (_, why) in &report.failed {
        eprintln!("skipped {why}");
    }
    if args.strict && !report.failed.is_empty() {
        bail!(
            "{} input(s) could not be indexed (--strict); nothing written",
            report.failed.len()
        );
    }
    if library.is_empty() {
        bail!("no segments with finger motion in the inputs; nothing written");
    }
    let mut library = library;
    if !args.no_tune {
        eprintln!("tuning the per-frame method on the library (held-out takes or blocks) ...");
        let tunings = tune_library(&backend, &mut library, FrameOptions::default())
            .context("tuning the per-frame method")?;
        for t in &tunings {
            print_tuning(t);
        }
    }
    library
        .save(&args.output)
        .with_context(|| format!("writing {}", args.output.display()))?;
    let active = library
        .segments
        .iter()
        .filter(|s| s.phase == Phase::Active)
        .count();
    println!(
        "wrote {}: {} segments ({} active, {} passive) from {} of {} files, {} labels",
        args.output.display(),
        library.len(),
        active,
        library.len() - active,
        report.files_indexed,
        inputs.len(),
        library.labels.len()
    );
    if !report.unlabelled.is_empty() {
        eprintln!(
            "note: {} file(s) had no label (first: {})",
            report.unlabelled.len(),
            report.unlabelled[0].display()
        );
    }
    if !report.hands_without_fingers.is_empty() {
        eprintln!(
            "note: {} hand(s) had no finger joints and were not indexed",
            report.hands_without_fingers.len()
        );
    }
    Ok(())
}
