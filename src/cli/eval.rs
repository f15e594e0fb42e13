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
use fmgpu::eval::{cross_validate_with_progress, CvMode, EvalOptions, EvalReport};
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
        ..Default::default()
    };
    options.estimate = args.method_args.estimate_options(options.estimate.method)?;
    let t0 = std::time::Instant::now();
    let bar = progress_bar(0, "cross-validating");
    let mut result =
        cross_validate_with_progress(&backend, &library, &options, &|what, done, total| {
            bar.set_message(what.to_string());
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        })?;
    bar.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    if let Some(truth) = &args.truth {
        let rows = cross_set_report(&backend, &library, &args.test, truth, &options, &build)?;
        result.cross_set = Some(rows);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&result)?);
        return Ok(());
    }
    print_report(&result, &options, backend.name(), seconds);
    if let Some(rows) = &result.cross_set {
        let tests: Vec<String> = args.test.iter().map(|p| p.display().to_string()).collect();
        println!(
            "\n  other set ({}), estimated against the whole labelled set:",
            tests.join(", ")
        );
        println!("    {:<9} {:>9} {:>9}", "phase by", "phase", "type");
        for r in rows {
            println!(
                "    {:<9} {:>9} {:>9}   ({} segments, {} active in both)",
                r.phase,
                pct(Some(r.phase_agreement)),
                pct(r.type_agreement),
                r.segments,
                r.active_both
            );
        }
    }
    Ok(())
}

/// Estimates the --test takes under every phase choice (the default first) and scores them.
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
    Ok(cross_set(
        backend,
        library,
        &takes,
        &options.estimate,
        &choices,
    )?)
}

fn pct(x: Option<f32>) -> String {
    x.map_or("-".into(), |v| format!("{:.1} %", 100.0 * v))
}

fn print_report(r: &EvalReport, options: &EvalOptions, backend: &str, seconds: f64) {
    println!(
        "leave-one-{}-out cross-validation: {} segments from {} files, {} gesture types ({backend} backend, {seconds:.1} s)",
        options.cv.name(),
        r.segments,
        r.files,
        r.labels.len()
    );
    println!(
        "\n  {:<18} {:>9} {:>9} {:>14} {:>11} {:>7}",
        "method", "phase", "type", "finger error", "gap closed", "speed"
    );
    for m in &r.methods {
        println!(
            "  {:<18} {:>9} {:>9} {:>14} {:>11} {:>7}",
            m.method,
            pct(m.phase_accuracy),
            pct(m.type_accuracy),
            m.finger_error_deg
                .map_or("-".into(), |e| format!("{e:.2}°")),
            pct(m.gap_closed),
            m.speed_ratio.map_or("-".into(), |v| format!("{v:.2}")),
        );
    }
    println!(
        "  (gap closed: (mean-pose − method)/(mean-pose − oracle); speed: estimated over true \
         finger angular speed)"
    );
    if !r.phase_choices.is_empty() {
        println!(
            "\n  phase decision alone (eq1: or/and/sum; six features: printed/gaussian/pooled/knn):"
        );
        let line: Vec<String> = r
            .phase_choices
            .iter()
            .map(|(name, acc)| format!("{name} {}", pct(Some(*acc))))
            .collect();
        println!("    {}", line.join(", "));
    }
    if !r.auto_phase_choices.is_empty() {
        let choices: Vec<String> = r
            .auto_phase_choices
            .iter()
            .map(|(s, n)| format!("{s} ×{n}"))
            .collect();
        println!("  auto phase chose: {}", choices.join(", "));
    }
    if r.confidence_calibration.iter().any(|b| b.frames > 0) {
        println!(
            "  {} finger error by per-frame confidence (held-out frames):",
            r.default_method
        );
        for b in &r.confidence_calibration {
            let range = if b.from == b.to {
                format!("{:.2}", b.from)
            } else {
                format!("{:.2}–{:.2}", b.from, b.to)
            };
            println!(
                "    {range:>9}: {:>7} frames, {}",
                b.frames,
                if b.frames > 0 {
                    format!("{:.2}°", b.error_deg)
                } else {
                    "-".into()
                }
            );
        }
    }
    if !r.frame_tuning_choices.is_empty() {
        println!("  per-frame tuning chose (per fold, on its kept files only):");
        for (choice, n) in &r.frame_tuning_choices {
            println!("    {choice} ×{n}");
        }
    }
    if !r.auto_choices.is_empty() {
        let choices: Vec<String> = r
            .auto_choices
            .iter()
            .map(|(s, n)| format!("{s} ×{n}"))
            .collect();
        println!("  auto scorer chose: {}", choices.join(", "));
    }
    if !r.transitions.is_empty() {
        println!(
            "\n  transitions of mousas/{} (mean Eq. 12 cost, rad²; local: each hand part at its own frame):",
            options.estimate.model.scorer.name()
        );
        println!(
            "    {:<18} {:>6} {:>10} {:>10} {:>8}",
            "phases", "count", "global", "local", "change"
        );
        for c in &r.transitions {
            println!(
                "    {:<18} {:>6} {:>10.2e} {:>10.2e} {:>7.1}%",
                c.phases,
                c.count,
                c.global_cost,
                c.local_cost,
                100.0 * (c.local_cost - c.global_cost) / c.global_cost.max(1e-12)
            );
        }
    }
    for (side, w) in &r.joerg_weights {
        println!(
            "  joerg2012 weights ({side}): position {:.2}, orientation {:.2}, velocity {:.2}, angular velocity {:.2}",
            w.weights[0], w.weights[1], w.weights[2], w.weights[3]
        );
    }
    if !r.labels.is_empty() && !r.default_method.is_empty() {
        println!(
            "\n  gesture-type confusion ({}; rows: truth, columns: estimate):",
            r.default_method
        );
        let w = r.labels.iter().map(|l| l.len()).max().unwrap_or(4).max(4);
        print!("  {:>w$}", "");
        for l in &r.labels {
            print!(" {:>w$}", l);
        }
        println!();
        for (l, row) in r.labels.iter().zip(&r.confusion) {
            print!("  {:>w$}", l);
            for c in row {
                print!(" {:>w$}", c);
            }
            println!();
        }
    }
}
