//! `fmgpu bench pipeline`: the whole path from BVH files to finger motion, end to end and
//! per stage (read, FK, segmentation, features, library write, retrieval, synthesis), on
//! an archive generated on the fly, for the GPU and the CPU backend side by side.
use super::Globals;
use anyhow::{ensure, Context, Result};
use clap::Args;
use fmgpu::backend::AnyBackend;
use fmgpu::dataset::{generate_take, take_list, DatasetConfig};
use fmgpu::engine::Backend;
use fmgpu::estimate::pipeline::{EstimateOptions, Estimator, Method};
use fmgpu::library::build::{index_files, IndexOptions, LabelSource};
use fmgpu::library::Library;
use fmgpu::mocap::{find_hands, parse_bvh, write_bvh, Bvh, HandSide, WriteOptions};
use fmgpu::motion::analysis::{analyze_hand, take_features, AnalysisOptions, HandTake};
use fmgpu::motion::segment::{segment_take, speed};
use fmgpu::synth::{take_motion, SynthOptions};
use rayon::prelude::*;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

/// Measure the pipeline from BVH files to finger motion on a generated archive.
///
/// The archive (gesture clips and free-form takes, labelled) is written to a temporary
/// folder and removed afterwards. Stages run one after the other over the whole archive
/// (in chunks of about 64 MB), each parallel where the pipeline is; "index (streamed)" is
/// `fmgpu index` itself, where reading and analysis overlap the backend's work.
///
/// Example: fmgpu bench pipeline --minutes 30 --json
#[derive(Args, Debug, Clone)]
pub struct PipelineBenchArgs {
    /// Minutes of motion in the archive (files are added until it has this much).
    #[arg(long, default_value_t = 10.0, conflicts_with = "files")]
    pub minutes: f64,
    /// Files in the archive instead of --minutes.
    #[arg(long)]
    pub files: Option<usize>,
    /// Seed of the generated archive.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Takes estimated (and their fingers synthesised) against the archive's library.
    #[arg(long, default_value_t = 40)]
    pub queries: usize,
    /// Folder for the generated archive (default: the system's temporary folder).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Estimation method measured: frames (the default; its finger motion comes out of
    /// retrieval, so there is no separate synthesis stage) or mousas, flat, joerg2012 (their
    /// retrievals assembled with transitions in the synthesis stage).
    #[arg(long, default_value = "frames", value_parser = super::common::parse_method)]
    pub method: Method,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// One stage's time and what it processed.
#[derive(Clone, Debug, Default, Serialize)]
struct Stage {
    name: &'static str,
    seconds: f64,
    /// Units processed and their name (MB, files, frames, segments).
    amount: f64,
    unit: &'static str,
}

impl Stage {
    fn rate(&self) -> f64 {
        self.amount / self.seconds.max(1e-9)
    }
}

#[derive(Serialize)]
struct BackendRun {
    backend: &'static str,
    adapter: Option<String>,
    stages: Vec<Stage>,
}

#[derive(Serialize)]
struct Report {
    files: usize,
    frames: usize,
    minutes: f64,
    megabytes: f64,
    threads: usize,
    runs: Vec<BackendRun>,
}

/// The generated archive: its files, total frames and bytes.
struct Archive {
    dir: PathBuf,
    files: Vec<PathBuf>,
    frames: usize,
    bytes: u64,
    labels: PathBuf,
}

impl Drop for Archive {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn generate(args: &PipelineBenchArgs) -> Result<Archive> {
    let base = args.dir.clone().unwrap_or_else(std::env::temp_dir);
    let dir = base.join(format!("fmgpu-bench-pipeline-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    // Enough takes for either target: free-form takes are long, gesture clips short.
    let reps = args
        .files
        .map_or(((args.minutes * 12.0).ceil() as usize).max(2), |n| {
            n.div_ceil(9).max(1)
        });
    let config = DatasetConfig {
        seed: args.seed,
        reps,
        freeform: reps / 8 + 1,
        ..DatasetConfig::default()
    };
    let mut archive = Archive {
        dir: dir.clone(),
        files: Vec::new(),
        frames: 0,
        bytes: 0,
        labels: dir.join("labels.csv"),
    };
    let mut csv = String::from("file,label\n");
    let target_frames = (args.minutes * 60.0 * config.fps) as usize;
    for chunk in take_list(&config).chunks(64) {
        let written: Vec<(PathBuf, usize, String)> = chunk
            .par_iter()
            .map(|(file, spec)| -> Result<_> {
                let take = generate_take(&config, file, spec)?;
                let path = dir.join(file);
                if let Some(parent) = path.parent() {
                    std::fs::create_dir_all(parent)?;
                }
                write_bvh(&path, &take.bvh, &WriteOptions::default())?;
                Ok((path, take.bvh.motion.num_frames, take.labels.label))
            })
            .collect::<Result<_>>()?;
        for (path, frames, label) in written {
            let done = match args.files {
                Some(n) => archive.files.len() >= n,
                None => archive.frames >= target_frames,
            };
            if done {
                break;
            }
            archive.bytes += std::fs::metadata(&path)?.len();
            archive.frames += frames;
            let rel = path
                .strip_prefix(&dir)
                .unwrap_or(&path)
                .to_string_lossy()
                .replace('\\', "/");
            csv.push_str(&format!("{rel},{label}\n"));
            archive.files.push(path);
        }
    }
    std::fs::write(&archive.labels, csv)?;
    archive.files.sort();
    ensure!(!archive.files.is_empty(), "the archive is empty");
    Ok(archive)
}

/// Chunks of the archive of about 64 MB.
fn chunks(files: &[PathBuf]) -> Vec<Vec<PathBuf>> {
    let mut out = vec![Vec::new()];
    let mut bytes = 0u64;
    for f in files {
        let size = std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
        if bytes + size > 64 << 20 && !out.last().is_some_and(Vec::is_empty) {
            out.push(Vec::new());
            bytes = 0;
        }
        bytes += size;
        if let Some(last) = out.last_mut() {
            last.push(f.clone());
        }
    }
    out
}

fn run_backend(
    backend: &AnyBackend,
    archive: &Archive,
    args: &PipelineBenchArgs,
) -> Result<BackendRun> {
    let options = AnalysisOptions::default();
    let mb = archive.bytes as f64 / 1e6;
    let frames = archive.frames as f64;
    let (mut read, mut analyse, mut segment, mut features) = (0.0, 0.0, 0.0, 0.0);
    let mut query_takes: Vec<HandTake> = Vec::new();
    for chunk in chunks(&archive.files) {
        let t = Instant::now();
        let bvhs: Vec<Bvh> = chunk
            .par_iter()
            .map(|p| -> Result<Bvh> { Ok(parse_bvh(&std::fs::read(p)?)?) })
            .collect::<Result<_>>()?;
        read += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let hands: Vec<HandTake> = bvhs
            .par_iter()
            .map(|b| -> Result<Vec<HandTake>> {
                let maps = find_hands(&b.skeleton, None)?;
                Ok(maps
                    .iter()
                    .map(|m| analyze_hand(b, m, &options))
                    .collect::<std::result::Result<_, _>>()?)
            })
            .collect::<Result<Vec<_>>>()?
            .into_iter()
            .flatten()
            .collect();
        analyse += t.elapsed().as_secs_f64();
        // Segmentation alone, on the trajectories the analysis made (its share of it).
        let t = Instant::now();
        let cuts: usize = hands
            .par_iter()
            .map(|h| {
                segment_take(
                    &speed(&h.wrist.positions, h.wrist.fps),
                    h.wrist.fps,
                    &options.segment,
                )
                .len()
            })
            .sum();
        segment += t.elapsed().as_secs_f64();
        ensure!(cuts > 0, "no segments in the archive");
        let t = Instant::now();
        let refs: Vec<&HandTake> = hands.iter().collect();
        std::hint::black_box(take_features(backend, &refs)?);
        features += t.elapsed().as_secs_f64();
        let free = hands.into_iter().filter(|h| h.side == HandSide::Right);
        query_takes.extend(free.take(args.queries.saturating_sub(query_takes.len())));
    }
    // The real pipeline: streamed, reading and analysis overlapping the backend.
    let lib_path = archive.dir.join("bench.fmlib");
    let labels = LabelSource::from_csv(&archive.labels)?;
    let t = Instant::now();
    let report = index_files(
        backend,
        &archive.files,
        &labels,
        &lib_path,
        &IndexOptions::default(),
        &|_| {},
    )?;
    let index = t.elapsed().as_secs_f64();
    ensure!(report.written, "the archive gave no library");
    let library = Library::load(&lib_path)?;
    // Library write alone: the same segments through the writer again.
    let t = Instant::now();
    let copy = archive.dir.join("copy.fmlib");
    fmgpu::library::merge::merge_libraries(
        std::slice::from_ref(&lib_path),
        &copy,
        None::<&AnyBackend>,
    )?;
    let write = t.elapsed().as_secs_f64();
    let lib_mb = std::fs::metadata(&copy)?.len() as f64 / 1e6;

    let t = Instant::now();
    let estimator = Estimator::new(
        backend,
        &library,
        HandSide::Right,
        EstimateOptions {
            method: args.method,
            ..EstimateOptions::default()
        },
    )?;
    let fit = t.elapsed().as_secs_f64();
    let refs: Vec<&HandTake> = query_takes.iter().collect();
    let feats = take_features(backend, &refs)?;
    let inputs: Vec<(&HandTake, &[fmgpu::engine::SegmentFeatures])> = query_takes
        .iter()
        .zip(&feats)
        .map(|(t, f)| (t, f.as_slice()))
        .collect();
    let t = Instant::now();
    let estimates = estimator.estimate_takes(&inputs)?;
    let retrieve = t.elapsed().as_secs_f64();
    let segments: usize = estimates.iter().map(|e| e.segments.len()).sum();
    // Synthesis as `fmgpu synth` does it: each take's retrievals assembled into one finger
    // motion with the default transitions (writing the BVH is `bench bvh`'s).
    let t = Instant::now();
    let mut synth_frames = 0usize;
    for (take, est) in query_takes.iter().zip(&estimates) {
        let frames = take.wrist.positions.len();
        let motion = take_motion(
            &library,
            HandSide::Right,
            est,
            frames,
            take.wrist.fps,
            &SynthOptions::default(),
        )?;
        synth_frames += motion.frames;
    }
    let synth = t.elapsed().as_secs_f64();
    let stage = |name, seconds, amount, unit| Stage {
        name,
        seconds,
        amount,
        unit,
    };
    let files = archive.files.len() as f64;
    let query_frames: usize = query_takes.iter().map(|t| t.wrist.positions.len()).sum();
    Ok(BackendRun {
        backend: backend.name(),
        adapter: backend.as_gpu().map(|g| g.gpu().adapter().name.clone()),
        stages: vec![
            stage("read (parse)", read, mb, "MB"),
            stage(
                "FK (wrist, fingers)",
                (analyse - segment).max(0.0),
                frames,
                "frames",
            ),
            stage("segmentation", segment, frames, "frames"),
            stage("features", features, frames, "frames"),
            stage("library write", write, lib_mb, "MB"),
            stage("index (streamed, end to end)", index, mb, "MB"),
            stage("index (streamed): files", index, files, "files"),
            stage("estimator fit", fit, library.len() as f64, "segments"),
            stage("retrieval", retrieve, segments as f64, "segments"),
            stage("retrieval: frames", retrieve, query_frames as f64, "frames"),
        ]
        .into_iter()
        // The per-frame method's fingers come out of retrieval: nothing left to assemble.
        .chain(
            (args.method != Method::Frames)
                .then_some([
                    stage("synthesis (fingers)", synth, synth_frames as f64, "frames"),
                    stage("synthesis: takes", synth, query_takes.len() as f64, "files"),
                ])
                .into_iter()
                .flatten(),
        )
        .collect(),
    })
}

pub fn run(globals: &Globals, args: &PipelineBenchArgs) -> Result<()> {
    ensure!(
        args.minutes.is_finite() && args.minutes > 0.0,
        "--minutes must be a positive number"
    );
    let t = Instant::now();
    let archive = generate(args)?;
    eprintln!(
        "generated {} files ({:.0} MB, {:.1} min of motion) in {:.1} s under {}",
        archive.files.len(),
        archive.bytes as f64 / 1e6,
        archive.frames as f64 / DatasetConfig::default().fps / 60.0,
        t.elapsed().as_secs_f64(),
        archive.dir.display()
    );
    let backends = super::bench_backends(globals.backend)?;
    let mut runs = Vec::new();
    for b in &backends {
        eprintln!("measuring the {} backend ...", b.name());
        runs.push(run_backend(b, &archive, args)?);
    }
    let report = Report {
        files: archive.files.len(),
        frames: archive.frames,
        minutes: archive.frames as f64 / DatasetConfig::default().fps / 60.0,
        megabytes: archive.bytes as f64 / 1e6,
        threads: rayon::current_num_threads(),
        runs,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    print_table(&report);
    Ok(())
}

fn print_table(r: &Report) {
    println!(
        "archive: {} files, {:.0} MB of BVH, {} frames ({:.1} min), {} threads",
        r.files, r.megabytes, r.frames, r.minutes, r.threads
    );
    let mut header = format!("{:<30}", "stage");
    for run in &r.runs {
        let name = match &run.adapter {
            Some(a) => format!("{} ({a})", run.backend),
            None => run.backend.to_string(),
        };
        header.push_str(&format!(
            " | {:<34}",
            name.chars().take(34).collect::<String>()
        ));
    }
    println!("{header}");
    let Some(first) = r.runs.first() else { return };
    for (i, s) in first.stages.iter().enumerate() {
        let mut line = format!("{:<30}", s.name);
        for run in &r.runs {
            let s = &run.stages[i];
            line.push_str(&format!(
                " | {:>8.3} s {:>12.1} {:<9}",
                s.seconds,
                s.rate(),
                format!("{}/s", s.unit)
            ));
        }
        println!("{line}");
    }
}
