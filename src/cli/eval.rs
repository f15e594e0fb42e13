//! `fmgpu eval`: leave-one-out cross-validation of the method and its baselines over a
//! labelled set of captures.
use super::common::{
    collect_inputs, print_read_warnings, progress_bar, HandArg, LabelArgs, MethodArgs, SynthArgs,
};
use super::Globals;
use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use fmgpu::dataset::labels::Manifest;
use fmgpu::engine::Backend;
use fmgpu::estimate::model::PhaseChoice;
use fmgpu::eval::cross_set::{cross_set, CrossSetRow, TestTake};
use fmgpu::eval::report::html::summary;
use fmgpu::eval::report::tables::tables;
use fmgpu::eval::report::{report_json, write_report, ReportInput};
use fmgpu::eval::{cross_validate_with_progress, CvMode, EvalOptions};
use fmgpu::library::build::{analyse_file_with_warnings, build_library, BuildOptions};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum CvArg {
    /// Hold out one segment at a time (the paper's protocol; its neighbours, which share
    /// frames with it, stay in the library).
    Segment,
    /// Hold out every segment of one file at a time (the honest figure).
    File,
    /// Hold out every take of one gesture label at a time (a gesture the library lacks).
    Label,
    /// Hold out contiguous blocks of each take in turn, with a guard gap (long takes).
    Block,
}

#[derive(Args)]
#[command(
    about = "Cross-validate phase, gesture type and finger-pose error on labelled captures",
    after_help = "Examples:\n  fmgpu eval datasets_mini/gestures --labels datasets_mini/labels.csv\n  fmgpu eval datasets_mini/gestures --labels datasets_mini/labels.csv --test datasets_mini/freeform --truth datasets_mini/labels.json\n  fmgpu eval datasets_mini/gestures --labels datasets_mini/labels.csv --cv segment --json\n  fmgpu eval take.bvh --label-regex '(.*)' --cv block --block-s 8 --guard-s 1\n  fmgpu eval takes/ --label-regex '^([a-z]+)_' --hand right --blend 3"
)]
pub struct EvalArgs {
    /// BVH files or folders (searched recursively for *.bvh), with finger motion.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    #[command(flatten)]
    labels: LabelArgs,
    /// What is held out at a time.
    #[arg(long, value_enum, default_value = "file")]
    cv: CvArg,
    /// With --cv block: the length of a held-out block, in seconds.
    #[arg(long, default_value_t = 8.0, value_name = "SECONDS")]
    block_s: f32,
    /// With --cv block: segments this close to a held-out block are held out too.
    #[arg(long, default_value_t = 1.0, value_name = "SECONDS")]
    guard_s: f32,
    #[arg(long, value_enum, default_value = "both")]
    hand: HandArg,
    #[command(flatten)]
    method_args: MethodArgs,
    #[command(flatten)]
    synth_args: SynthArgs,
    /// Only these method rows (comma-separated, as the table names them: mousas/auto,
    /// mousas/printed, flat, joerg2012, frames, frames/type, ...); the baselines always run.
    #[arg(long, value_delimiter = ',', value_name = "ROWS")]
    only: Vec<String>,
    /// Skip the finger-pose oracle (it warps every pair of segments).
    #[arg(long)]
    no_oracle: bool,
    /// Joint mapping (JSON or TOML) instead of detection by joint names.
    #[arg(long, value_name = "FILE")]
    hand_map: Option<PathBuf>,
    /// Also estimate these takes (files or folders) against the whole labelled set and
    /// score them against --truth (trained on one set, tested on another: the paper's Fig. 6).
    #[arg(long, num_args = 1.., value_name = "INPUTS", requires = "truth")]
    test: Vec<PathBuf>,
    /// The labels manifest (labels.json) with the ground-truth segments of the --test takes.
    #[arg(long, value_name = "labels.json")]
    truth: Option<PathBuf>,
    /// Also write a report into this folder (created if missing): report.json (what
    /// --json prints), report.md (the tables), the figures as PNG, and report.html (one
    /// self-contained page: tables, figures and an animated before/after hand viewer).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// With --out: the take the time-line figure shows (a file name or the source path as
    /// listed; default: the first take).
    #[arg(long, value_name = "NAME", requires = "out")]
    report_file: Option<String>,
    /// With --out: held-out segments the hand viewer shows of each of the default method's
    /// best, median and worst by finger error.
    #[arg(long, value_name = "N", default_value_t = 2, requires = "out")]
    viewer_segments: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// With --json, include every held-out segment's outcome per method.
    #[arg(long, requires = "json")]
    details: bool,
}

pub fn run(globals: &Globals, args: &EvalArgs) -> anyhow::Result<()> {
    let inputs = collect_inputs(&args.inputs)?;
    let labels = args.labels.source()?;
    let backend = super::open_backend(globals.backend)?;
    let build = BuildOptions {
        hand_map: args.hand_map.clone(),
        sides: args.hand.sides(),
        read: globals.read,
        ..Default::default()
    };
    let bar = progress_bar(inputs.len(), "reading");
    let (library, report) = build_library(&backend, &inputs, &labels, &build, &|_, _| bar.inc(1))
        .context("computing segment features")?;
    bar.finish_and_clear();
    print_read_warnings(&report.read_warnings);
    for skip in &report.failed {
        eprintln!("skipped {}", skip.message);
    }
    if library.labels.is_empty() {
        bail!("no input has a label: give --labels FILE or --label-regex RE");
    }
    let mut options = EvalOptions {
        cv: match args.cv {
            CvArg::Segment => CvMode::Segment,
            CvArg::File => CvMode::File,
            CvArg::Label => CvMode::Label,
            CvArg::Block => CvMode::Block,
        },
        block_s: args.block_s,
        guard_s: args.guard_s,
        synth: args.synth_args.options()?,
        only: args.only.clone(),
        sides: args.hand.sides(),
        oracle: !args.no_oracle,
        details: args.details,
        record: args.out.is_some(),
        ..Default::default()
    };
    options.estimate = args.method_args.estimate_options(options.estimate.method)?;
    let bar = progress_bar(0, "cross-validating");
    let mut result =
        cross_validate_with_progress(&backend, &library, &options, &|what, done, total| {
            bar.set_message(what.to_string());
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        })?;
    bar.finish_and_clear();
    if let Some(truth) = &args.truth {
        let rows = cross_set_report(&backend, &library, &args.test, truth, &options, &build)?;
        result.cross_set = Some(rows);
    }
    if let Some(dir) = &args.out {
        let command: Vec<String> = std::env::args().collect();
        let input = ReportInput {
            report: &result,
            options: &options,
            library: &library,
            trace_file: args.report_file.as_deref(),
            command: command.join(" "),
            backend: backend.name().to_string(),
            viewer_per_pick: args.viewer_segments,
        };
        let written = write_report(dir, &input)
            .with_context(|| format!("writing the report into {}", dir.display()))?;
        eprintln!(
            "wrote {} files into {} (open report.html)",
            written.len(),
            dir.display()
        );
    }
    if args.json {
        println!("{}", report_json(&result)?);
        return Ok(());
    }
    println!("{}", summary(&result, &options, backend.name()));
    for t in tables(&result, &options) {
        print!("{}", t.text());
    }
    Ok(())
}

/// Estimates the --test takes with the paper's method under every phase choice (the default
/// first) and scores them.
fn cross_set_report<B: fmgpu::engine::Backend>(
    backend: &B,
    library: &fmgpu::library::Library,
    inputs: &[PathBuf],
    truth: &Path,
    options: &EvalOptions,
    build: &BuildOptions,
) -> anyhow::Result<Vec<CrossSetRow>> {
    let manifest = Manifest::load(truth).with_context(|| format!("reading {}", truth.display()))?;
    let files = collect_inputs(inputs)?;
    let dir = truth.parent().unwrap_or(Path::new(""));
    let mut takes = Vec::new();
    for path in &files {
        let rel = path.strip_prefix(dir).unwrap_or(path);
        let rel = rel.to_string_lossy().replace('\\', "/");
        let Some(labels) = manifest.file(&rel) else {
            eprintln!("skipped {}: not in {}", path.display(), truth.display());
            continue;
        };
        match analyse_file_with_warnings(path, build) {
            Ok((hands, warnings)) => {
                print_read_warnings(&warnings);
                takes.push(TestTake {
                    hands,
                    truth: labels,
                })
            }
            Err(why) => eprintln!("skipped {why}"),
        }
    }
    let default = options.estimate.model.phase;
    let mut choices = vec![default];
    choices.extend(PhaseChoice::all().into_iter().filter(|c| *c != default));
    choices.push(PhaseChoice::Auto);
    // The phase rules are the paper's method's stage: under the per-frame default every
    // rule would report the same frames' phases.
    let paper = fmgpu::estimate::pipeline::EstimateOptions {
        method: fmgpu::estimate::pipeline::Method::Mousas,
        ..options.estimate
    };
    Ok(cross_set(backend, library, &takes, &paper, &choices)?)
}
