//! `fmgpu synth`: the user's animation back with fingers. Estimates each hand of every input
//! against a library, assembles the finger motion with transitions, retargets it onto the
//! input's rig (adding finger joints to a hand-less one) and writes the BVH; optionally a
//! JSON report per input.
use super::common::{
    find_bvh_inputs, fit_estimator, print_read_warnings, progress_bar, HandArg, MethodArgs,
    SkipArgs, SynthArgs,
};
use super::Globals;
use anyhow::{bail, Context};
use clap::Args;
use fmgpu::batch::{BatchSummary, Skip};
use fmgpu::estimate::pipeline::Method;
use fmgpu::library::Library;
use fmgpu::synth::batch::{plan_outputs, BatchSynth, FileReport, SynthJob, CHUNK};
use std::path::PathBuf;

#[derive(Args)]
#[command(
    about = "Give an animation finger motion: estimate both hands against a library and write the BVH",
    long_about = "Estimates the finger motion of each hand of every input from its wrist motion \
        (phase, gesture type, retrieval from the library), assembles it over the whole take \
        with transitions between segments, retargets it onto the input's own hand rig — or \
        adds finger joints, named in the rig's convention, to a hand that has none — and \
        writes a copy of the input whose body channels are unchanged. With several inputs, \
        -o is a folder and the output mirrors the input names.",
    after_help = "Examples:\n  fmgpu synth body.bvh --library gestures.fmlib -o body_fingers.bvh\n  \
        fmgpu synth takes/ --library gestures.fmlib -o out/ --report out/report.json\n  \
        fmgpu synth body.bvh --library gestures.fmlib -o out.bvh --truth original.bvh --transitions global\n  \
        fmgpu synth take.bvh --library lib.fmlib -o out.bvh --hand right --method flat --blend 3\n  \
        fmgpu synth archive/ --library lib.fmlib -o out/ --resume   (after an interruption)\n\n\
        Exit status: 0 done; 3 outputs were written but inputs were skipped (see --allow-skips);\n\
        1 nothing could be done; 130/143 interrupted (finished outputs are kept for --resume)."
)]
pub struct SynthCliArgs {
    /// BVH files or folders (searched recursively for *.bvh): the body motion to give
    /// fingers (their own finger motion, if any, is ignored and replaced).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Library built by `fmgpu index`.
    #[arg(long, value_name = "LIB.fmlib")]
    library: PathBuf,
    /// Output BVH file (one input), or folder (created; the output mirrors input names).
    #[arg(short, long, value_name = "OUT")]
    output: PathBuf,
    #[arg(long, value_enum, default_value = "both")]
    hand: HandArg,
    /// frames (per-frame nearest library frames over wrist-motion windows, tuned on the
    /// library: the default), mousas (the paper), flat (retrieval over the whole library),
    /// joerg2012 (baseline).
    #[arg(long, default_value = "frames", value_parser = super::common::parse_method)]
    method: Method,
    #[command(flatten)]
    method_args: MethodArgs,
    #[command(flatten)]
    synth_args: SynthArgs,
    /// Joint mapping (JSON or TOML) instead of detection by joint names.
    #[arg(long, value_name = "FILE")]
    hand_map: Option<PathBuf>,
    /// Write a JSON report: per input and hand the segments, the transitions with their
    /// Eq. 12 costs, and (with true fingers) the finger-pose error.
    #[arg(long, value_name = "FILE.json")]
    report: Option<PathBuf>,
    /// The same take with its real fingers (one input only), to score the synthesised
    /// fingers against; an input that has finger motion of its own is scored against it.
    #[arg(long, value_name = "FILE.bvh")]
    truth: Option<PathBuf>,
    /// Continue an interrupted run of the same command: inputs whose output it finished
    /// (its journal beside the outputs says so, and the input is unchanged) are not redone.
    #[arg(long)]
    resume: bool,
    #[command(flatten)]
    skips: SkipArgs,
}

/// Output paths (see [`plan_outputs`]), and what could not be searched.
fn jobs(args: &SynthCliArgs) -> anyhow::Result<(Vec<SynthJob>, Vec<Skip>)> {
    let found = find_bvh_inputs(&args.inputs)?;
    let jobs = plan_outputs(&args.inputs, &found.files, &args.output)?;
    Ok((jobs, found.skipped))
}

/// The journal of finished outputs: inside the output folder, or beside a single output.
fn open_journal(
    args: &SynthCliArgs,
    jobs: &[SynthJob],
    fingerprint: &str,
) -> anyhow::Result<fmgpu::batch::DoneJournal> {
    use fmgpu::batch::{DoneJournal, JournalStart};
    let path = if jobs.len() == 1 && jobs[0].output == args.output {
        fmgpu::fsutil::sibling(&args.output, "fmgpu-synth.journal")?
    } else {
        std::fs::create_dir_all(&args.output)
            .with_context(|| format!("creating {}", args.output.display()))?;
        args.output.join(".fmgpu-synth.journal")
    };
    let (journal, start) = DoneJournal::open(&path, fingerprint, args.resume)?;
    if start == JournalStart::Replaced {
        eprintln!(
            "note: removed the journal of an earlier, unfinished run ({}); --resume continues one",
            path.display()
        );
    }
    Ok(journal)
}

pub fn run(globals: &Globals, args: &SynthCliArgs) -> anyhow::Result<()> {
    let (jobs, not_searched) = jobs(args)?;
    if args.truth.is_some() && jobs.len() > 1 {
        bail!("--truth scores one input; {} were given", jobs.len());
    }
    let library = Library::load(&args.library)?;
    let backend = super::open_backend(globals.backend)?;
    let options = args.method_args.estimate_options(args.method)?;
    let synth = args.synth_args.options()?;
    // One estimator per hand the library has; a hand it lacks is said once and skipped.
    let mut estimators = Vec::new();
    for side in args.hand.sides() {
        if !library.segments.iter().any(|s| s.side == side) {
            eprintln!(
                "note: {} has no {side}-hand segments; that hand keeps the input's fingers",
                args.library.display()
            );
            continue;
        }
        let e = fit_estimator(&backend, &library, &args.library, side, options)?;
        estimators.push(e);
    }
    if estimators.is_empty() {
        bail!(
            "{}: no segments of the hands asked for",
            args.library.display()
        );
    }
    // What identifies this run, so that --resume only continues the same one.
    let fingerprint = format!(
        "{:?}",
        (
            args.library.canonicalize().ok(),
            fmgpu::batch::file_stamp(&args.library),
            args.method,
            options,
            &synth,
            args.hand,
            &args.hand_map,
            globals.read,
            &args.truth,
        )
    );
    let mut journal = open_journal(args, &jobs, &fingerprint)?;
    let bar = progress_bar(jobs.len(), "synthesising");
    // Every finished input's report (those of an earlier run too), in input order; the
    // ones done now are also printed.
    let mut reports: Vec<serde_json::Value> = Vec::new();
    let mut done_now = Vec::new();
    let mut resumed = 0;
    let mut summary = BatchSummary {
        used: 0,
        skipped: not_searched,
    };
    let batch = BatchSynth::new(
        &library,
        estimators,
        synth,
        args.hand_map.clone(),
        globals.read,
        args.truth.clone(),
    )?;
    // A batch of files at a time: one search per candidate group for all their hands.
    for chunk in jobs.chunks(CHUNK) {
        let mut todo = Vec::new();
        for job in chunk {
            match journal.done(&job.input, &job.output) {
                Some(record) => {
                    reports.push(record.clone());
                    resumed += 1;
                }
                None => todo.push(job.clone()),
            }
        }
        let done = batch.run(&backend, &todo)?;
        print_read_warnings(&done.read_warnings);
        for n in &done.notes {
            eprintln!("note: {n}");
        }
        // Each output is in place before its journal line is appended.
        for (job, outcome) in todo.iter().zip(done.outcomes) {
            match outcome {
                Ok(r) => {
                    let record = serde_json::to_value(&r)?;
                    journal.record(&job.input, &job.output, record.clone())?;
                    reports.push(record);
                    done_now.push(r);
                }
                Err(skip) => summary.skipped.push(skip),
            }
        }
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();
    journal.finish()?;
    for r in &done_now {
        print_summary(r);
    }
    if resumed > 0 {
        println!(
            "resumed: {resumed} of {} files were done already",
            jobs.len()
        );
    }
    if let Some(path) = &args.report {
        let json = if reports.len() == 1 && jobs.len() == 1 {
            serde_json::to_vec_pretty(&reports[0])?
        } else {
            serde_json::to_vec_pretty(&reports)?
        };
        fmgpu::fsutil::atomic_write(path, |w| w.write_all(&json))
            .with_context(|| format!("writing {}", path.display()))?;
        println!("report: {}", path.display());
    }
    summary.used = reports.len();
    if reports.is_empty() {
        let why = format!("none of the {} input(s) could be synthesised", jobs.len());
        return args.skips.nothing_done(&summary, why);
    }
    args.skips.finish(&summary, "files")
}

use std::io::Write as _;

fn print_summary(r: &FileReport) {
    println!("wrote {} ({} frames) from {}", r.output, r.frames, r.input);
    for h in &r.hands {
        let active = h.segments.iter().filter(|s| s.phase == "active").count();
        let (g, l) = h.transitions.iter().fold((0.0f64, 0.0f64), |(g, l), t| {
            (g + t.global_cost as f64, l + t.local_cost as f64)
        });
        let n = h.transitions.len().max(1) as f64;
        print!(
            "  {} hand: {} segments ({active} active){}, {} transitions (mean Eq. 12 cost global {:.2e}, local {:.2e})",
            h.hand,
            h.segments.len(),
            if h.fingers_added { ", finger joints added" } else { "" },
            h.transitions.len(),
            g / n,
            l / n
        );
        match &h.error {
            Some(e) => println!(
                "; finger error {:.2}° (library mean pose {:.2}°, rest pose {:.2}°), speed ratio {:.2}",
                e.synthesised_deg, e.library_mean_pose_deg, e.rest_pose_deg, e.speed_ratio
            ),
            None => println!(),
        }
    }
}
