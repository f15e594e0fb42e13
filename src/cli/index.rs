//! `fmgpu index`: builds a motion library from labelled captures with finger motion,
//! streamed (bounded memory), resumable, and shardable over several machines; then tunes
//! the per-frame method on it.
use super::common::{
    find_bvh_inputs, print_read_warnings, print_tuning, BatchProgress, Exit, HandArg, LabelArgs,
    SkipArgs,
};
use super::Globals;
use anyhow::{bail, Context};
use clap::Args;
use fmgpu::batch::{BatchSummary, Shard};
use fmgpu::fsutil::{check_output, interrupt};
use fmgpu::library::build::{index_files, BuildOptions, IndexOptions, IndexPlan};
use fmgpu::mocap::hand::HandMapFile;
use std::path::{Path, PathBuf};

#[derive(Args)]
#[command(
    about = "Build a motion library (.fmlib) from captures that have finger motion",
    after_help = "Examples:\n  fmgpu index datasets_mini/gestures --labels datasets_mini/labels.csv -o gestures.fmlib\n  fmgpu index takes/*.bvh --label-regex '^([a-z_]+)_[0-9]+' -o lib.fmlib --hand right\n  fmgpu index archive/ --labels labels.csv -o part3.fmlib --shard 3/8   (then fmgpu merge part*.fmlib -o all.fmlib)\n  fmgpu index archive/ --labels labels.csv -o lib.fmlib --resume        (after an interruption)\n\nExit status: 0 done; 3 the library was written but inputs were skipped (see --allow-skips);\n1 nothing written; 130/143 interrupted (the work so far is kept for --resume)."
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
    /// when they load the library). Shards (--shard) are never tuned: merge tunes.
    #[arg(long)]
    no_tune: bool,
    /// Continue an interrupted run of the same inputs and settings without redoing the
    /// files it finished (the result is the library an uninterrupted run writes).
    #[arg(long)]
    resume: bool,
    /// Index only shard K of N (inputs split by a hash of their path): run K = 1..N on
    /// as many machines with the same inputs, then `fmgpu merge` the N libraries.
    #[arg(long, value_name = "K/N", value_parser = Shard::parse)]
    shard: Option<Shard>,
    /// Input megabytes read and analysed per batch (memory grows with it).
    #[arg(long, default_value_t = 32, value_name = "MB", value_parser = clap::value_parser!(u64).range(1..=65536))]
    batch_mb: u64,
    #[command(flatten)]
    skips: SkipArgs,
    /// No progress output.
    #[arg(long, short)]
    quiet: bool,
}

pub fn run(globals: &Globals, args: &IndexArgs) -> anyhow::Result<()> {
    let found = find_bvh_inputs(&args.inputs)?;
    let labels = args.labels.source()?;
    // -o must never replace an input, the labels or the hand map with a library.
    let mut protected: Vec<(&'static str, &Path)> = found
        .files
        .iter()
        .map(|p| ("the input", p.as_path()))
        .collect();
    if let Some(p) = &args.labels.labels {
        protected.push(("the labels file", p));
    }
    if let Some(p) = &args.hand_map {
        protected.push(("the hand map", p));
    }
    check_output(&args.output, &protected)?;
    if let Some(p) = &args.hand_map {
        // A bad hand map would fail every file: say so once, up front.
        HandMapFile::load(p)?;
    }
    let plan = IndexPlan::new(found, &labels, args.shard)?;
    let files = &plan.files;
    let backend = super::open_backend(globals.backend)?;
    let mut options = IndexOptions {
        build: BuildOptions {
            hand_map: args.hand_map.clone(),
            sides: args.hand.sides(),
            read: globals.read,
            ..Default::default()
        },
        batch_bytes: args.batch_mb << 20,
        resume: args.resume,
        strict: args.strict,
        tune: plan.tune(!args.no_tune),
    };
    options.build.analysis.wrist.normalize_scale = !args.no_scale_normalize;
    if args.strict {
        if let Some(first) = plan.skipped_up_front().next() {
            bail!("{} (--strict: nothing written)", first.message);
        }
    }
    let progress = BatchProgress::new("indexing", args.quiet);
    let _cooperate = interrupt::Cooperate::new();
    let tuning_said = std::sync::Once::new();
    let report = index_files(&backend, files, &labels, &args.output, &options, &|p| {
        progress.update(p.files_done, p.files_total, p.bytes_done, p.bytes_total);
        if p.tuning && !args.quiet {
            tuning_said.call_once(|| {
                progress.finish();
                eprintln!(
                    "tuning the per-frame method on the library (held-out takes or blocks) ..."
                );
            });
        }
    })
    .with_context(|| format!("indexing into {}", args.output.display()))?;
    progress.finish();
    print_read_warnings(&report.read_warnings);
    if report.removed_stale {
        eprintln!(
            "note: removed the work files of an earlier, unfinished run into {} (--resume continues one)",
            args.output.display()
        );
    }
    if report.resumed > 0 {
        eprintln!(
            "resumed: {} of {} files were done already",
            report.resumed,
            files.len()
        );
    }
    if let Some(sig) = report.interrupted {
        let (data, journal) = report.work_files.clone().unwrap_or_default();
        eprintln!(
            "interrupted after {} of {} files; nothing written to {}. The work so far is in {} \
             and {}: run the same command with --resume to continue (without it, the next run \
             removes them).",
            report.files.len(),
            files.len(),
            args.output.display(),
            data.display(),
            journal.display()
        );
        return Err(Exit {
            code: interrupt::exit_status(sig),
            message: None,
        }
        .into());
    }
    let summary: BatchSummary = plan.summary(&report);
    if !report.written {
        return args.skips.nothing_done(
            &summary,
            "no segments with finger motion in the inputs; nothing written".into(),
        );
    }
    for t in &report.tunings {
        print_tuning(t);
    }
    println!(
        "wrote {}: {} segments ({} active, {} passive) from {} of {} files{}, {} labels",
        args.output.display(),
        report.segments,
        report.active,
        report.segments - report.active,
        summary.used,
        files.len(),
        args.shard
            .map(|s| format!(" (shard {s} of {} inputs)", plan.found.files.len()))
            .unwrap_or_default(),
        report.labels
    );
    let unlabelled = report.unlabelled();
    if !matches!(labels, fmgpu::library::build::LabelSource::None) && !unlabelled.is_empty() {
        eprintln!(
            "note: {} file(s) had no label (first: {})",
            unlabelled.len(),
            unlabelled[0].display()
        );
    }
    let no_fingers = report.hands_without_fingers();
    if no_fingers > 0 {
        eprintln!("note: {no_fingers} hand(s) had no finger joints and were not indexed");
    }
    args.skips.finish(&summary, "files")
}
