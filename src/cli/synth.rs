//! `fmgpu synth`: the user's animation back with fingers. Estimates each hand of every input
//! against a library, assembles the finger motion with transitions, retargets it onto the
//! input's rig (adding finger joints to a hand-less one) and writes the BVH; optionally a
//! JSON report per input.
use super::common::{
    find_bvh_inputs, fit_estimator, progress_bar, read_input, read_input_or_skip, HandArg,
    MethodArgs, SkipArgs, SynthArgs,
};
use super::Globals;
use anyhow::{bail, Context};
use clap::Args;
use fmgpu::batch::{BatchSummary, Skip, SkipReason};
use fmgpu::engine::Backend;
use fmgpu::estimate::pipeline::{Estimator, Method, SegmentEstimate, TakeEstimate};
use fmgpu::estimate::stats::{angle_between, mean_quat};
use fmgpu::library::Library;
use fmgpu::mocap::hand::HandSide;
use fmgpu::mocap::{find_hands, write_bvh, Bvh, Hands, ReadOptions, WriteOptions};
use fmgpu::motion::analysis::{analyze_hand, take_features, AnalysisError, HandTake};
use fmgpu::motion::fingers::{finger_rotations, HandLayout};
use fmgpu::motion::retarget::Retarget;
use fmgpu::synth::{synthesize, Assembly, SynthOptions, Synthesis, Transition};
use glam::Quat;
use serde::Serialize;
use std::path::{Path, PathBuf};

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

/// One library segment as the report names it.
#[derive(Serialize)]
struct SegmentReport {
    start: usize,
    end: usize,
    phase: &'static str,
    gesture: Option<String>,
    library_source: Option<String>,
    library_frames: Option<(u32, u32)>,
    dtw_distance: Option<f32>,
}

/// The finger-pose error of one hand against its true fingers, next to two still poses.
#[derive(Serialize)]
struct ErrorReport {
    /// Mean geodesic angle (degrees) over every finger joint the hands share and frame.
    synthesised_deg: f32,
    /// The library's mean hand pose, held still.
    library_mean_pose_deg: f32,
    /// The rig's rest pose (all finger rotations zero).
    rest_pose_deg: f32,
    /// Synthesised over true finger angular speed (1: as lively as the real hand).
    speed_ratio: f32,
}

/// The per-frame method's confidence over a hand's frames (see `--frames-confidence`).
#[derive(Serialize)]
struct ConfidenceReport {
    /// Mean per-frame confidence in [0, 1].
    mean: f32,
    /// Share of frames below full confidence (drawn toward the library's mean pose).
    low_share: f32,
}

#[derive(Serialize)]
struct HandReport {
    hand: &'static str,
    /// The estimation method (`--method`).
    method: &'static str,
    /// Whether finger joints were added (the input had none for this hand).
    fingers_added: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    confidence: Option<ConfidenceReport>,
    segments: Vec<SegmentReport>,
    transitions: Vec<Transition>,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<ErrorReport>,
}

#[derive(Serialize)]
struct FileReport {
    input: String,
    output: String,
    frames: usize,
    transitions: &'static str,
    hands: Vec<HandReport>,
}

/// An input and where its output goes.
struct Job {
    input: PathBuf,
    output: PathBuf,
}

/// Output paths: one input may go to a file; otherwise `-o` is a folder and each output
/// keeps the input's path below the folder it was found in (or its file name). Also what
/// could not be searched.
fn jobs(args: &SynthCliArgs) -> anyhow::Result<(Vec<Job>, Vec<Skip>)> {
    let found = find_bvh_inputs(&args.inputs)?;
    let files = found.files;
    let to_folder = files.len() > 1 || args.output.is_dir();
    if to_folder && args.output.exists() && !args.output.is_dir() {
        bail!(
            "{}: several inputs need -o to be a folder, and this is a file",
            args.output.display()
        );
    }
    let mut jobs = Vec::with_capacity(files.len());
    if !to_folder {
        jobs.push(Job {
            input: files[0].clone(),
            output: args.output.clone(),
        });
    }
    for f in files.into_iter().filter(|_| to_folder) {
        let rel = args
            .inputs
            .iter()
            .filter(|given| given.is_dir())
            .find_map(|dir| f.strip_prefix(dir).ok())
            .map(Path::to_path_buf)
            .or_else(|| f.file_name().map(PathBuf::from))
            .unwrap_or_else(|| f.clone());
        jobs.push(Job {
            output: args.output.join(rel),
            input: f,
        });
    }
    let mut outputs: Vec<&PathBuf> = jobs.iter().map(|j| &j.output).collect();
    outputs.sort();
    if let Some(w) = outputs.windows(2).find(|w| w[0] == w[1]) {
        bail!(
            "two inputs would both be written to {}; give them different names",
            w[0].display()
        );
    }
    for j in &jobs {
        if same_file(&j.input, &j.output) {
            bail!(
                "{}: the output would replace its input; choose another -o",
                j.input.display()
            );
        }
    }
    Ok((jobs, found.skipped))
}

/// The journal of finished outputs: inside the output folder, or beside a single output.
fn open_journal(
    args: &SynthCliArgs,
    jobs: &[Job],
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

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}

/// One input, read and analysed.
struct Input {
    job: usize,
    bvh: Bvh,
    hands: Hands,
    takes: Vec<HandTake>,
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
    let means: Vec<Vec<Quat>> = estimators
        .iter()
        .map(|e| library_mean_pose(&library, e.side()))
        .collect::<anyhow::Result<_>>()?;

    // What identifies this run, so that --resume only continues the same one.
    let fingerprint = format!(
        "{:?}",
        (
            args.library.canonicalize().ok(),
            fmgpu::batch::file_stamp(&args.library),
            args.method,
            options,
            synth,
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
    // A batch of files at a time: one search per candidate group for all their hands.
    for chunk in (0..jobs.len()).collect::<Vec<_>>().chunks(16) {
        let mut inputs = Vec::new();
        for &j in chunk {
            if let Some(record) = journal.done(&jobs[j].input, &jobs[j].output) {
                reports.push(record.clone());
                resumed += 1;
                bar.inc(1);
                continue;
            }
            match read_take(&jobs[j].input, &globals.read, args, &library, &estimators) {
                Ok((bvh, hands, takes)) => inputs.push(Input {
                    job: j,
                    bvh,
                    hands,
                    takes,
                }),
                Err(skip) => summary.skipped.push(skip),
            }
            bar.inc(1);
        }
        let estimates = estimate_inputs(&backend, &estimators, &inputs)?;
        for (input, per_hand) in inputs.iter().zip(estimates) {
            let job = &jobs[input.job];
            match finish(
                &globals.read,
                args,
                &library,
                &estimators,
                &means,
                &synth,
                job,
                input,
                &per_hand,
            ) {
                Ok(r) => {
                    let record = serde_json::to_value(&r)?;
                    journal.record(&job.input, &job.output, record.clone())?;
                    reports.push(record);
                    done_now.push(r);
                }
                Err(e) => summary.skipped.push(Skip {
                    path: job.input.clone(),
                    reason: SkipReason::OutputFailed,
                    message: format!("{}: {e:#}", job.input.display()),
                }),
            }
        }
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

/// Reads an input and analyses the hands there are estimators for; a file that cannot be
/// used is a [`Skip`] with its reason.
fn read_take(
    path: &Path,
    read: &ReadOptions,
    args: &SynthCliArgs,
    library: &Library,
    estimators: &[Estimator<'_, impl Backend>],
) -> Result<(Bvh, Hands, Vec<HandTake>), Skip> {
    let skip = |reason, message: String| Skip {
        path: path.to_path_buf(),
        reason,
        message: format!("{}: {message}", path.display()),
    };
    let bvh = read_input_or_skip(path, read)?;
    let hands = find_hands(&bvh.skeleton, args.hand_map.as_deref())
        .map_err(|e| skip(SkipReason::NoHands, e.to_string()))?;
    let mut takes = Vec::new();
    for e in estimators {
        let Some(map) = hands.get(e.side()) else {
            eprintln!(
                "note: {}: no {} hand found; it is left as it is",
                path.display(),
                e.side()
            );
            continue;
        };
        let take = analyze_hand(&bvh, map, &library.build.analysis).map_err(|e| {
            let reason = match e {
                AnalysisError::Invalid(_) => SkipReason::Malformed,
                _ => SkipReason::BadMotion,
            };
            skip(reason, e.to_string())
        })?;
        takes.push(take);
    }
    if takes.is_empty() {
        return Err(skip(SkipReason::NoHands, "no hand to synthesise".into()));
    }
    Ok((bvh, hands, takes))
}

/// Per input, per analysed hand, the segment estimates (one search batch per hand).
fn estimate_inputs<B: Backend>(
    backend: &B,
    estimators: &[Estimator<'_, B>],
    inputs: &[Input],
) -> anyhow::Result<Vec<Vec<TakeEstimate>>> {
    let all: Vec<&HandTake> = inputs.iter().flat_map(|i| &i.takes).collect();
    let features = take_features(backend, &all).context("computing segment features")?;
    let mut out: Vec<Vec<TakeEstimate>> = inputs
        .iter()
        .map(|i| vec![TakeEstimate::default(); i.takes.len()])
        .collect();
    for e in estimators {
        let mut batch = Vec::new();
        let mut owners = Vec::new();
        let mut k = 0;
        for (i, input) in inputs.iter().enumerate() {
            for (t, take) in input.takes.iter().enumerate() {
                if take.side == e.side() {
                    batch.push((take, &features[k][..]));
                    owners.push((i, t));
                }
                k += 1;
            }
        }
        for ((i, t), estimates) in owners.into_iter().zip(e.estimate_takes(&batch)?) {
            out[i][t] = estimates;
        }
    }
    Ok(out)
}

/// Assembles, writes and reports one input.
#[allow(clippy::too_many_arguments)]
fn finish<B: Backend>(
    read: &ReadOptions,
    args: &SynthCliArgs,
    library: &Library,
    estimators: &[Estimator<'_, B>],
    means: &[Vec<Quat>],
    synth: &SynthOptions,
    job: &Job,
    input: &Input,
    estimates: &[TakeEstimate],
) -> anyhow::Result<FileReport> {
    let frames = input.bvh.motion.num_frames;
    let per_hand: Vec<(HandSide, &TakeEstimate)> = input
        .takes
        .iter()
        .zip(estimates)
        .map(|(take, est)| (take.side, est))
        .collect();
    let Synthesis {
        assemblies,
        output: out,
    } = synthesize(library, &input.bvh, &input.hands, &per_hand, synth)?;
    if let Some(dir) = job.output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    write_bvh(&job.output, &out.bvh, &WriteOptions::default())
        .with_context(|| format!("writing {}", job.output.display()))?;

    let truth = match &args.truth {
        Some(p) => Some(read_input(p, read)?),
        None => None,
    };
    let mut hands = Vec::new();
    for ((side, a), est) in assemblies.iter().zip(estimates) {
        let e = estimators
            .iter()
            .position(|e| e.side() == *side)
            .context("an estimator per hand")?;
        // Scored against --truth, else against the input's own fingers, if it has some.
        let real = truth.as_ref().unwrap_or(&input.bvh);
        let error = true_fingers(real, args, *side)?
            .map(|(layout, rotations)| score(a, &means[e], &layout, &rotations))
            .transpose()?;
        let confidence = est.confidence.as_ref().filter(|c| !c.is_empty()).map(|c| {
            let n = c.len() as f32;
            ConfidenceReport {
                mean: c.iter().sum::<f32>() / n,
                low_share: c.iter().filter(|&&x| x < 1.0).count() as f32 / n,
            }
        });
        hands.push(HandReport {
            hand: side.name(),
            method: args.method.name(),
            fingers_added: out.added.contains(side),
            confidence,
            segments: est
                .segments
                .iter()
                .map(|s| segment_report(library, s))
                .collect(),
            transitions: a.transitions.clone(),
            error,
        });
    }
    Ok(FileReport {
        input: job.input.display().to_string(),
        output: job.output.display().to_string(),
        frames,
        transitions: synth.transitions.name(),
        hands,
    })
}

fn segment_report(library: &Library, e: &SegmentEstimate) -> SegmentReport {
    let best = e.retrieved.first();
    let seg = best.map(|b| &library.segments[b.segment as usize]);
    SegmentReport {
        start: e.start,
        end: e.end,
        phase: e.phase.name(),
        gesture: e
            .gesture
            .and_then(|g| library.labels.get(g as usize).cloned()),
        library_source: seg.map(|s| library.sources[s.source as usize].clone()),
        library_frames: seg.map(|s| (s.start, s.end)),
        dtw_distance: best.map(|b| b.distance),
    }
}

/// A hand's true finger motion, when the take has finger joints for it.
fn true_fingers(
    bvh: &Bvh,
    args: &SynthCliArgs,
    side: HandSide,
) -> anyhow::Result<Option<(HandLayout, Vec<Quat>)>> {
    let hands = find_hands(&bvh.skeleton, args.hand_map.as_deref())?;
    Ok(hands.get(side).filter(|m| m.has_fingers()).map(|m| {
        (
            HandLayout::of(&bvh.skeleton, m),
            finger_rotations(&bvh.skeleton, &bvh.motion, m),
        )
    }))
}

/// The synthesised motion against the truth (both in the truth's rig), with the library's
/// mean pose and the rest pose as reference points.
fn score(
    a: &Assembly,
    mean: &[Quat],
    layout: &HandLayout,
    truth: &[Quat],
) -> anyhow::Result<ErrorReport> {
    let joints = layout.joints.len().max(1);
    if truth.len() != a.frames * layout.joints.len() {
        bail!(
            "the true take has {} frames, the input {}",
            truth.len() / joints,
            a.frames
        );
    }
    let to_truth = Retarget::new(&a.layout, layout);
    let synthesised = to_truth.apply_frames(&a.rotations);
    let mut mean_pose = vec![Quat::IDENTITY; joints];
    to_truth.apply(mean, &mut mean_pose);
    let error = |p: &dyn Fn(usize) -> Quat| -> f32 {
        let sum: f64 = truth
            .iter()
            .enumerate()
            .map(|(i, &q)| angle_between(p(i), q).to_degrees() as f64)
            .sum();
        (sum / truth.len().max(1) as f64) as f32
    };
    let turn = |r: &[Quat]| -> f64 {
        r.iter()
            .zip(r.iter().skip(joints))
            .map(|(x, y)| angle_between(*x, *y) as f64)
            .sum()
    };
    Ok(ErrorReport {
        synthesised_deg: error(&|i| synthesised[i]),
        library_mean_pose_deg: error(&|i| mean_pose[i % joints]),
        rest_pose_deg: error(&|_| Quat::IDENTITY),
        speed_ratio: (turn(&synthesised) / turn(truth).max(1e-12)) as f32,
    })
}

/// The mean hand pose over every frame of a hand's library segments, in its working layout.
fn library_mean_pose(library: &Library, side: HandSide) -> anyhow::Result<Vec<Quat>> {
    let layout = library
        .working_layout(side)
        .context("the library's working layout")?;
    let joints = layout.joints.len();
    let mut per_joint: Vec<Vec<Quat>> = vec![Vec::new(); joints];
    for (i, s) in library.segments.iter().enumerate() {
        if s.side != side || library.layouts[s.layout as usize] != *layout {
            continue;
        }
        for (k, q) in library.fingers(i)?.iter().enumerate() {
            per_joint[k % joints].push(*q);
        }
    }
    Ok(per_joint
        .into_iter()
        .map(|v| mean_quat(v.into_iter()).unwrap_or(Quat::IDENTITY))
        .collect())
}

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
