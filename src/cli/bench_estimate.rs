//! `fmgpu bench estimate`: what the paper's hierarchy buys in time. Builds a large library in
//! memory from generated gesture clips, then times the estimator for mousas, flat and
//! joerg2012 on held-out generated takes, plus library build, save and load times.
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;
use rayon::prelude::*;
use serde::Serialize;

use fmgpu::dataset::{generate_take, take_list, DatasetConfig, GestureType, TakeSpec};
use fmgpu::engine::{
    AnyBackend, Backend, ClassStats, DtwOptions, FeatureTable, Neighbor, Pairs, Points, PruneStats,
    SegmentBatch, SegmentFeatures, TopK, Trajectories, WarpPath,
};
use fmgpu::estimate::pipeline::{EstimateOptions, Estimator, Method, SegmentEstimate};
use fmgpu::library::build::{
    analyse_bvh, assemble_into, empty_library, AnalysedTake, BuildOptions, BuildReport,
};
use fmgpu::library::Library;
use fmgpu::mocap::hand::HandSide;
use fmgpu::motion::analysis::{take_features, AnalysisOptions, HandTake};
use fmgpu::motion::Phase;
use fmgpu::rng::Rng;

use super::common::{progress_bar, HandArg, MethodArgs};
use super::{open_backend, Globals};

#[derive(Args)]
#[command(
    about = "Estimation speed of mousas vs flat vs joerg2012 on a large generated library, and library load time",
    long_about = "Generates gesture clips (fmgpu::dataset, in memory, no files) until the library \
        holds --segments segments, builds it (analysis + features), saves it and loads it back; \
        the estimators use the loaded library, as `fmgpu estimate` does. Held-out clips \
        (seed + 1) are added until they hold --queries segments. For each method an \
        estimator is fitted per hand (timed apart: fit + upload), then the estimator runs \
        over every held-out hand take (--batch takes per call): one untimed warm-up pass (it also uploads the \
        candidate groups mousas searches on first use), then up to --repeat timed passes \
        within --method-budget; the median is reported. Last, the library is grown to \
        --load-segments, saved to a temporary folder, loaded (median of 3) and deleted. \
        Speed-ups are ratios of segments/s within this one run.",
    after_help = "Examples:\n  fmgpu bench estimate\n  fmgpu bench estimate --quick --json\n  \
        fmgpu bench estimate --segments 20000 --queries 50 --methods mousas,flat\n  \
        fmgpu bench estimate --batch 0\n  \
        fmgpu --backend cpu bench estimate --load-segments 0"
)]
pub struct EstimateBenchArgs {
    /// Library size: clips are generated until the library holds at least this many
    /// segments, both hands counted [default: 50000; --quick: 5000].
    #[arg(long)]
    segments: Option<usize>,
    /// Input segments to estimate: held-out clips (both hands, ~4.6 segments each) are
    /// added whole until they hold this many [default: 100; --quick: 24].
    #[arg(long)]
    queries: Option<usize>,
    /// Timed passes over the queries per method, after the warm-up pass [default: 3;
    /// --quick: 1].
    #[arg(long)]
    repeat: Option<usize>,
    /// No further timed pass of a method starts once its own warm-up and passes have
    /// taken this long (at least one timed pass always runs).
    #[arg(long, default_value_t = 60.0, value_name = "SECONDS")]
    method_budget: f64,
    /// Size of the library whose save and load are timed (the bench library grown by more
    /// clips); 0 skips it [default: 100000; --quick: 8000].
    #[arg(long)]
    load_segments: Option<usize>,
    /// Methods to time, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "mousas,flat,joerg2012", value_parser = parse_method)]
    methods: Vec<Method>,
    /// Hands to index and estimate.
    #[arg(long, value_enum, default_value = "both")]
    hand: HandArg,
    #[command(flatten)]
    method_args: MethodArgs,
    /// Hand takes per estimator call: 1, as `fmgpu estimate` runs one take per hand; 0 puts
    /// all the held-out takes of a hand in one call (`Estimator::estimate_takes`), as an
    /// archive job would, so the backend's per-call costs are paid once.
    #[arg(long, default_value_t = 1, value_name = "TAKES")]
    batch: usize,
    /// Seed of the library's clips; the held-out clips use seed + 1.
    #[arg(long, default_value_t = 2015)]
    seed: u64,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    /// Smaller sizes (5,000 segments, 24 queries, 1 pass, 8,000-segment load test).
    #[arg(long)]
    quick: bool,
}

fn parse_method(s: &str) -> Result<Method, String> {
    Method::parse(s).ok_or_else(|| format!("unknown method {s:?}: mousas, flat or joerg2012"))
}

/// The sizes in force after --quick and explicit flags.
struct Sizes {
    segments: usize,
    queries: usize,
    repeat: usize,
    load_segments: usize,
}

impl Sizes {
    fn of(args: &EstimateBenchArgs) -> Sizes {
        let q = args.quick;
        Sizes {
            segments: args.segments.unwrap_or(if q { 5_000 } else { 50_000 }),
            queries: args.queries.unwrap_or(if q { 24 } else { 100 }),
            repeat: args.repeat.unwrap_or(if q { 1 } else { 3 }).max(1),
            load_segments: args
                .load_segments
                .unwrap_or(if q { 8_000 } else { 100_000 }),
        }
    }
}

/// A generated library's size and times. For the load test, which grows the bench library,
/// the generation and build times are cumulative (the bench library's included).
#[derive(Serialize)]
struct BuildRow {
    segments: usize,
    active: usize,
    passive: usize,
    takes: usize,
    /// Clips the generator gave up on (skipped).
    takes_failed: usize,
    frames: u64,
    generate_s: f64,
    analyse_s: f64,
    features_s: f64,
    /// analysis + features: what `fmgpu index` would spend on these takes once read.
    build_s: f64,
    save_s: f64,
    file_bytes: u64,
    /// Median of the loads (the file is in the page cache: it was just written).
    load_s: f64,
    loads: Vec<f64>,
}

#[derive(Serialize)]
struct QueryRow {
    takes: usize,
    hand_takes: usize,
    segments: usize,
    active: usize,
    frames: u64,
}

#[derive(Clone, Copy, Serialize)]
struct FitRow {
    hand: &'static str,
    members: usize,
    seconds: f64,
    /// Of which in backend calls (uploads, the DTW of the Jörg weight fit).
    backend_s: f64,
    /// The phase decision and type scorer in use (mousas; `auto` picks them per hand).
    #[serde(skip_serializing_if = "Option::is_none")]
    phase: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    scorer: Option<&'static str>,
}

#[derive(Serialize)]
struct MethodRow {
    method: &'static str,
    /// Estimator::new per hand (model fit or weight fit, and the uploads it does).
    fit: Vec<FitRow>,
    fit_s: f64,
    /// The untimed warm-up pass (mousas uploads each candidate group on first search).
    warmup_s: f64,
    passes_s: Vec<f64>,
    median_s: f64,
    /// (max − min) / median of the timed passes.
    spread: f64,
    segments_per_s: f64,
    takes_per_s: f64,
    /// Mean over the timed passes: backend calls, and the rest (the estimator's own work).
    backend_per_pass: BackendTimes,
    host_s_per_pass: f64,
    /// Fraction of input segments whose best retrieval comes from a clip of the input's
    /// gesture type (a check that the speed is not bought by a broken search).
    label_agreement: f64,
}

#[derive(Serialize)]
struct Speedups {
    #[serde(skip_serializing_if = "Option::is_none")]
    mousas_over_flat: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    mousas_over_joerg2012: Option<f64>,
}

#[derive(Serialize)]
struct Report {
    backend: &'static str,
    adapter: Option<String>,
    quick: bool,
    seed: u64,
    query_seed: u64,
    /// Hand takes per estimator call (0: all of a hand's).
    batch: usize,
    library: BuildRow,
    queries: QueryRow,
    methods: Vec<MethodRow>,
    speedups: Speedups,
    #[serde(skip_serializing_if = "Option::is_none")]
    load_test: Option<BuildRow>,
    /// Peak resident memory (VmHWM) after the estimation benches (with a load test this
    /// includes the in-memory library kept to grow it), and at the end.
    peak_rss_mib_estimation: Option<f64>,
    peak_rss_mib: Option<f64>,
}

/// One hand of a held-out take, analysed, with its features and true gesture type.
struct Query {
    side: HandSide,
    hand: HandTake,
    features: Vec<SegmentFeatures>,
    label: String,
}

/// Build times of a generated library (seconds).
#[derive(Default)]
struct Timings {
    generate: f64,
    analyse: f64,
    features: f64,
    failed: usize,
}

/// A folder under the system temp dir, removed with everything in it when dropped (on
/// errors too).
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> anyhow::Result<TempDir> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let dir = std::env::temp_dir().join(format!(
            "fmgpu-bench-estimate-{}-{nanos}",
            std::process::id()
        ));
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        Ok(TempDir(dir))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A clip list in which the eight types take turns (repetition-major), so that any prefix
/// holds them all about equally.
fn interleaved_clips(config: &DatasetConfig) -> Vec<(String, TakeSpec)> {
    let list = take_list(config);
    let types = GestureType::ALL.len();
    let reps = config.reps;
    (0..reps * types)
        .filter_map(|k| list.get((k % types) * reps + k / types).cloned())
        .collect()
}

/// Repetitions of each gesture type in one block of a [`ClipStream`].
const BLOCK_REPS: usize = 32;

/// An endless seeded sequence of gesture clips: blocks of [`BLOCK_REPS`] repetitions of
/// each type (types taking turns), each block a dataset of its own seed, so what the first
/// N clips are does not depend on how many are drawn in all or in what chunks.
struct ClipStream {
    seed: u64,
    block: u64,
    config: DatasetConfig,
    clips: Vec<(String, TakeSpec)>,
    at: usize,
}

impl ClipStream {
    fn new(seed: u64) -> ClipStream {
        let mut s = ClipStream {
            seed,
            block: 0,
            config: DatasetConfig::default(),
            clips: Vec::new(),
            at: 0,
        };
        s.load_block();
        s
    }

    fn load_block(&mut self) {
        let block_seed =
            Rng::new(self.seed ^ self.block.wrapping_mul(0x9E37_79B9_7F4A_7C15)).next_u64();
        self.config = DatasetConfig {
            seed: block_seed,
            reps: BLOCK_REPS,
            freeform: 0,
            ..DatasetConfig::default()
        };
        // Names stay unique across blocks: the library tells takes apart by source name.
        self.clips = interleaved_clips(&self.config)
            .into_iter()
            .map(|(file, spec)| (format!("block{:04}/{file}", self.block), spec))
            .collect();
        self.at = 0;
    }

    /// The next clips (at most `n`, fewer at the end of a block) and the configuration that
    /// generates them.
    fn next_chunk(&mut self, n: usize) -> (DatasetConfig, &[(String, TakeSpec)]) {
        if self.at >= self.clips.len() {
            self.block += 1;
            self.load_block();
        }
        let start = self.at;
        self.at = (start + n.max(1)).min(self.clips.len());
        (self.config.clone(), &self.clips[start..self.at])
    }
}

/// Generates and analyses `clips` in parallel; clips the generator gives up on are counted
/// in `timings.failed` and skipped.
fn generate_and_analyse(
    config: &DatasetConfig,
    clips: &[(String, TakeSpec)],
    options: &BuildOptions,
    timings: &mut Timings,
) -> anyhow::Result<Vec<AnalysedTake>> {
    let t = Instant::now();
    let takes: Vec<_> = clips
        .par_iter()
        .map(|(file, spec)| generate_take(config, file, spec))
        .collect();
    timings.generate += t.elapsed().as_secs_f64();
    let t = Instant::now();
    let analysed: Vec<AnalysedTake> = takes
        .into_par_iter()
        .filter_map(|take| take.ok())
        .map(|take| {
            let path = PathBuf::from(&take.file);
            analyse_bvh(&take.bvh, &path, options).map(|hands| AnalysedTake {
                path,
                label: Some(take.labels.label.clone()),
                hands,
            })
        })
        .collect::<Result<_, String>>()
        .map_err(anyhow::Error::msg)?;
    timings.analyse += t.elapsed().as_secs_f64();
    timings.failed += clips.len() - analysed.len();
    Ok(analysed)
}

/// A library grown from a [`ClipStream`] in chunks: only one chunk of whole takes is alive
/// at a time, and a bigger library later continues the same stream.
struct LibraryGrower {
    clips: ClipStream,
    options: BuildOptions,
    library: Library,
    timings: Timings,
    report: BuildReport,
}

impl LibraryGrower {
    fn new(seed: u64, options: &BuildOptions) -> LibraryGrower {
        LibraryGrower {
            clips: ClipStream::new(seed),
            options: options.clone(),
            library: empty_library(options),
            timings: Timings::default(),
            report: BuildReport::default(),
        }
    }

    /// Adds clips until the library holds at least `target` segments.
    fn grow_to(&mut self, backend: &Bench, target: usize, what: &str) -> anyhow::Result<()> {
        // A clip gives at least one segment per hand indexed (4.6 over both on average).
        let hands = self.options.sides.len().max(1);
        let bar = progress_bar(target, what);
        while self.library.len() < target {
            // Chunks shrink near the target so the library does not overshoot it by much.
            let left = target - self.library.len();
            let (config, clips) = self.clips.next_chunk((left / (2 * hands)).clamp(8, 256));
            let analysed = generate_and_analyse(&config, clips, &self.options, &mut self.timings)?;
            let before = self.library.len();
            let t = Instant::now();
            assemble_into(backend, &mut self.library, &analysed, &mut self.report)
                .context("computing segment features")?;
            self.timings.features += t.elapsed().as_secs_f64();
            if self.library.len() == before {
                bail!("{} generated clips gave no segments", analysed.len());
            }
            bar.set_position(self.library.len().min(target) as u64);
        }
        bar.finish_and_clear();
        if !self.report.hands_without_fingers.is_empty() {
            bail!("generated clips without finger joints: has the generator's skeleton changed?");
        }
        Ok(())
    }
}

/// Saves the grower's library under `dir`, loads it back `loads` times, and fills a
/// [`BuildRow`].
fn save_and_load(
    grown: &LibraryGrower,
    dir: &Path,
    name: &str,
    loads: usize,
) -> anyhow::Result<(BuildRow, Library)> {
    let library = &grown.library;
    let timings = &grown.timings;
    let path = dir.join(name);
    let t = Instant::now();
    library
        .save(&path)
        .with_context(|| format!("writing {}", path.display()))?;
    let save_s = t.elapsed().as_secs_f64();
    let file_bytes = std::fs::metadata(&path)
        .with_context(|| format!("reading {}", path.display()))?
        .len();
    let mut times = Vec::new();
    let mut loaded = None;
    for _ in 0..loads.max(1) {
        drop(loaded.take());
        let t = Instant::now();
        let l = Library::load(&path)?;
        times.push(t.elapsed().as_secs_f64());
        loaded = Some(l);
    }
    let Some(loaded) = loaded else {
        bail!("no load ran");
    };
    if loaded.len() != library.len() {
        bail!(
            "{}: saved {} segments, loaded {}",
            path.display(),
            library.len(),
            loaded.len()
        );
    }
    let active = library
        .segments
        .iter()
        .filter(|s| s.phase == Phase::Active)
        .count();
    let row = BuildRow {
        segments: library.len(),
        active,
        passive: library.len() - active,
        takes: grown.report.files_indexed,
        takes_failed: timings.failed,
        frames: library.segments.iter().map(|s| s.frames() as u64).sum(),
        generate_s: timings.generate,
        analyse_s: timings.analyse,
        features_s: timings.features,
        build_s: timings.analyse + timings.features,
        save_s,
        file_bytes,
        load_s: median(&times),
        loads: times,
    };
    Ok((row, loaded))
}

/// The held-out takes: clips of `seed` (types taking turns), each hand analysed as the
/// library was, added whole until they hold `segments` segments; features in one batch.
/// Returns the hands and the number of clips.
fn held_out_queries(
    backend: &Bench,
    seed: u64,
    segments: usize,
    options: &BuildOptions,
) -> anyhow::Result<(Vec<Query>, usize)> {
    let mut stream = ClipStream::new(seed);
    let mut timings = Timings::default();
    let mut queries = Vec::new();
    let mut takes = 0;
    let mut count = 0;
    while count < segments {
        let (config, clips) = stream.next_chunk(GestureType::ALL.len());
        let before = count;
        for take in generate_and_analyse(&config, clips, options, &mut timings)? {
            if count >= segments {
                break;
            }
            let label = take.label.unwrap_or_default();
            takes += 1;
            for hand in take.hands {
                count += hand.segments.len();
                queries.push(Query {
                    side: hand.side,
                    hand,
                    features: Vec::new(),
                    label: label.clone(),
                });
            }
        }
        if count == before {
            bail!("{} held-out clips gave no segments", clips.len());
        }
    }
    let refs: Vec<&HandTake> = queries.iter().map(|q| &q.hand).collect();
    let features = take_features(backend, &refs).context("computing query features")?;
    for (q, f) in queries.iter_mut().zip(features) {
        q.features = f;
    }
    Ok((queries, takes))
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// The backend every estimator runs on: the chosen one, its calls timed.
type Bench = Timed<AnyBackend>;

/// One method under test: its estimators (one per hand, built once) and its timings.
struct MethodBench<'a> {
    method: Method,
    backend: &'a Bench,
    estimators: Vec<Estimator<'a, Bench>>,
    /// Hand takes per estimator call (0: all of a hand's).
    batch: usize,
    fit: Vec<FitRow>,
    warmup_s: f64,
    passes_s: Vec<f64>,
    /// Backend time of all timed passes together.
    backend_times: BackendTimes,
    label_agreement: f64,
}

impl<'a> MethodBench<'a> {
    /// Fits one estimator per hand, timing each.
    fn fit(
        backend: &'a Bench,
        library: &'a Library,
        options: EstimateOptions,
        sides: &[HandSide],
        batch: usize,
    ) -> anyhow::Result<Self> {
        let mut fit = Vec::new();
        let mut estimators = Vec::new();
        for &side in sides {
            backend.take();
            let t = Instant::now();
            let e = Estimator::new(backend, library, side, options).with_context(|| {
                format!(
                    "fitting {} on the {side}-hand library",
                    options.method.name()
                )
            })?;
            fit.push(FitRow {
                hand: side.name(),
                members: e.members().len(),
                seconds: t.elapsed().as_secs_f64(),
                backend_s: backend.take().seconds(),
                phase: e.model.as_ref().map(|m| m.phase.choice().name()),
                scorer: e.model.as_ref().map(|m| m.scorer.name()),
            });
            estimators.push(e);
        }
        Ok(MethodBench {
            method: options.method,
            backend,
            estimators,
            batch,
            fit,
            warmup_s: 0.0,
            passes_s: Vec::new(),
            backend_times: BackendTimes::default(),
            label_agreement: 0.0,
        })
    }

    /// Estimates every query once, `batch` hand takes per call (in query order per hand).
    fn pass(
        &self,
        queries: &[Query],
    ) -> anyhow::Result<(f64, BackendTimes, Vec<Vec<SegmentEstimate>>)> {
        if let Some(q) = queries
            .iter()
            .find(|q| !self.estimators.iter().any(|e| e.side == q.side))
        {
            bail!("no estimator for the {} hand", q.side);
        }
        self.backend.take();
        let t = Instant::now();
        let mut out = vec![Vec::new(); queries.len()];
        for e in &self.estimators {
            let mine: Vec<usize> = (0..queries.len())
                .filter(|&i| queries[i].side == e.side)
                .collect();
            let per_call = if self.batch == 0 {
                mine.len().max(1)
            } else {
                self.batch
            };
            for chunk in mine.chunks(per_call) {
                let takes: Vec<_> = chunk
                    .iter()
                    .map(|&i| (&queries[i].hand, &queries[i].features[..]))
                    .collect();
                for (&i, estimates) in chunk.iter().zip(e.estimate_takes(&takes)?) {
                    out[i] = estimates;
                }
            }
        }
        Ok((t.elapsed().as_secs_f64(), self.backend.take(), out))
    }

    /// The untimed first pass, which also measures how often the retrieval's gesture type
    /// is the input's.
    fn warm_up(&mut self, library: &Library, queries: &[Query]) -> anyhow::Result<()> {
        let (seconds, _, first) = self.pass(queries)?;
        self.warmup_s = seconds;
        let (mut segments, mut agree) = (0usize, 0usize);
        for (q, estimates) in queries.iter().zip(&first) {
            for e in estimates {
                segments += 1;
                let best = e.retrieved.first().map(|r| r.segment as usize);
                if best.and_then(|b| library.label_of(b)) == Some(q.label.as_str()) {
                    agree += 1;
                }
            }
        }
        self.label_agreement = agree as f64 / segments.max(1) as f64;
        Ok(())
    }

    fn timed_pass(&mut self, queries: &[Query]) -> anyhow::Result<()> {
        let (seconds, times, _) = self.pass(queries)?;
        self.passes_s.push(seconds);
        self.backend_times.add(&times);
        Ok(())
    }

    /// Whether another timed pass fits in `repeat` and the budget, which counts this
    /// method's own passes, warm-up included (the first timed pass always fits).
    fn wants_pass(&self, repeat: usize, budget_s: f64) -> bool {
        let spent = self.warmup_s + self.passes_s.iter().sum::<f64>();
        self.passes_s.len() < repeat && (self.passes_s.is_empty() || spent < budget_s)
    }

    fn row(&self, segments: usize, takes: usize) -> MethodRow {
        let median_s = median(&self.passes_s);
        let (lo, hi) = self
            .passes_s
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), &x| {
                (lo.min(x), hi.max(x))
            });
        let n = self.passes_s.len();
        let backend = self.backend_times.per_pass(n);
        let mean_s = self.passes_s.iter().sum::<f64>() / n.max(1) as f64;
        MethodRow {
            method: self.method.name(),
            fit_s: self.fit.iter().map(|f| f.seconds).sum(),
            fit: self.fit.clone(),
            warmup_s: self.warmup_s,
            passes_s: self.passes_s.clone(),
            median_s,
            spread: (hi - lo) / median_s,
            segments_per_s: segments as f64 / median_s,
            takes_per_s: takes as f64 / median_s,
            host_s_per_pass: mean_s - backend.seconds(),
            backend_per_pass: backend,
            label_agreement: self.label_agreement,
        }
    }
}

/// Calls and seconds of one backend entry point.
#[derive(Clone, Copy, Debug, Default, Serialize)]
struct KernelTime {
    calls: u64,
    seconds: f64,
}

/// Where a pass spends its backend time, per entry point, and the work top-k retrieval did.
#[derive(Clone, Debug, Default, Serialize)]
struct BackendTimes {
    kernels: std::collections::BTreeMap<&'static str, KernelTime>,
    top_k: PruneStats,
}

impl BackendTimes {
    fn add(&mut self, other: &BackendTimes) {
        for (name, k) in &other.kernels {
            let e = self.kernels.entry(name).or_default();
            e.calls += k.calls;
            e.seconds += k.seconds;
        }
        self.top_k.add(&other.top_k);
    }

    /// The mean of `passes` passes' worth of these totals.
    fn per_pass(&self, passes: usize) -> BackendTimes {
        let n = passes.max(1);
        let mut out = self.clone();
        for k in out.kernels.values_mut() {
            k.calls /= n as u64;
            k.seconds /= n as f64;
        }
        let t = &mut out.top_k;
        t.pairs /= n as u64;
        t.pruned_by_bound /= n as u64;
        t.abandoned /= n as u64;
        t.completed /= n as u64;
        t.rounds /= n as u32;
        out
    }

    fn seconds(&self) -> f64 {
        self.kernels.values().map(|k| k.seconds).sum()
    }
}

/// A backend that passes every call through and records its wall time, so a pass's time
/// splits into backend calls and the estimator's own host work. `top_k` goes to the
/// wrapped backend's own `top_k`, so a backend that specialises it is measured as it runs.
struct Timed<B> {
    inner: B,
    times: std::sync::Mutex<BackendTimes>,
}

impl<B: Backend> Timed<B> {
    fn new(inner: B) -> Self {
        Timed {
            inner,
            times: std::sync::Mutex::new(BackendTimes::default()),
        }
    }

    fn time<T>(&self, name: &'static str, f: impl FnOnce() -> T) -> T {
        let t = Instant::now();
        let out = f();
        let seconds = t.elapsed().as_secs_f64();
        let mut times = self.times.lock().unwrap_or_else(|p| p.into_inner());
        let k = times.kernels.entry(name).or_default();
        k.calls += 1;
        k.seconds += seconds;
        out
    }

    /// What was recorded since the last call.
    fn take(&self) -> BackendTimes {
        std::mem::take(&mut *self.times.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

impl<B: Backend> Backend for Timed<B> {
    type Refs = B::Refs;

    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn segment_features(
        &self,
        batch: &SegmentBatch<'_>,
    ) -> fmgpu::engine::Result<Vec<SegmentFeatures>> {
        self.time("segment_features", || self.inner.segment_features(batch))
    }

    fn class_stats(&self, table: &FeatureTable<'_>) -> fmgpu::engine::Result<ClassStats> {
        self.time("class_stats", || self.inner.class_stats(table))
    }

    fn upload(&self, refs: &Trajectories) -> fmgpu::engine::Result<B::Refs> {
        self.time("upload", || self.inner.upload(refs))
    }

    fn dtw(
        &self,
        queries: &Trajectories,
        refs: &B::Refs,
        pairs: Pairs<'_>,
        opts: &DtwOptions,
    ) -> fmgpu::engine::Result<Vec<f32>> {
        self.time("dtw", || self.inner.dtw(queries, refs, pairs, opts))
    }

    fn dtw_all_pairs(&self, set: &B::Refs, opts: &DtwOptions) -> fmgpu::engine::Result<Vec<f32>> {
        self.time("dtw_all_pairs", || self.inner.dtw_all_pairs(set, opts))
    }

    fn warping_paths(
        &self,
        queries: &Trajectories,
        refs: &B::Refs,
        pairs: &[(u32, u32)],
        opts: &DtwOptions,
    ) -> fmgpu::engine::Result<Vec<WarpPath>> {
        self.time("warping_paths", || {
            self.inner.warping_paths(queries, refs, pairs, opts)
        })
    }

    fn lower_bounds(
        &self,
        queries: &Trajectories,
        refs: &B::Refs,
        opts: &DtwOptions,
    ) -> fmgpu::engine::Result<Vec<f32>> {
        self.time("lower_bounds", || {
            self.inner.lower_bounds(queries, refs, opts)
        })
    }

    fn dtw_bounded(
        &self,
        queries: &Trajectories,
        refs: &B::Refs,
        pairs: &[(u32, u32)],
        thresholds: &[f32],
        opts: &DtwOptions,
    ) -> fmgpu::engine::Result<Vec<f32>> {
        self.time("dtw_bounded", || {
            self.inner
                .dtw_bounded(queries, refs, pairs, thresholds, opts)
        })
    }

    fn top_k(
        &self,
        queries: &Trajectories,
        refs: &B::Refs,
        k: usize,
        opts: &DtwOptions,
    ) -> fmgpu::engine::Result<TopK> {
        let out = self.time("top_k", || self.inner.top_k(queries, refs, k, opts))?;
        let mut times = self.times.lock().unwrap_or_else(|p| p.into_inner());
        times.top_k.add(&out.stats);
        drop(times);
        Ok(out)
    }

    type PointRefs = B::PointRefs;

    fn upload_points(
        &self,
        points: &Points,
        groups: &[u32],
    ) -> fmgpu::engine::Result<B::PointRefs> {
        self.time("upload_points", || self.inner.upload_points(points, groups))
    }

    fn knn(
        &self,
        queries: &Points,
        refs: &B::PointRefs,
        k: usize,
        exclude: Option<&[u32]>,
    ) -> fmgpu::engine::Result<Vec<Vec<Neighbor>>> {
        self.time("knn", || self.inner.knn(queries, refs, k, exclude))
    }
}

/// Peak resident memory of this process so far (VmHWM), in MiB; `None` off Linux.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn build_line(what: &str, r: &BuildRow) -> String {
    format!(
        "{what}: {} segments ({} active, {} passive) from {} clips; generate {:.1} s, build {:.1} s \
         (analysis {:.1} s + features {:.1} s), save {:.2} s ({:.1} MB), load {:.3} s (median of {})",
        r.segments,
        r.active,
        r.passive,
        r.takes,
        r.generate_s,
        r.build_s,
        r.analyse_s,
        r.features_s,
        r.save_s,
        r.file_bytes as f64 / 1e6,
        r.load_s,
        r.loads.len()
    )
}

fn method_line(r: &MethodRow) -> String {
    let fits: Vec<String> = r
        .fit
        .iter()
        .map(|f| {
            let chosen = match (f.phase, f.scorer) {
                (Some(p), Some(s)) => format!(", phase {p}, scorer {s}"),
                _ => String::new(),
            };
            format!("{} {:.2} s ({} segs{chosen})", f.hand, f.seconds, f.members)
        })
        .collect();
    let mut kernels: Vec<(&&str, &KernelTime)> = r.backend_per_pass.kernels.iter().collect();
    kernels.sort_by(|a, b| b.1.seconds.total_cmp(&a.1.seconds));
    let kernels: Vec<String> = kernels
        .iter()
        .map(|(name, k)| format!("{name} {:.3} s/{}", k.seconds, k.calls))
        .collect();
    let t = &r.backend_per_pass.top_k;
    let warped = t.completed + t.abandoned;
    let top_k = match t.pairs {
        0 => String::new(),
        n => format!(
            " | top-k warped {warped} of {n} pairs ({:.2}%)",
            100.0 * warped as f64 / n as f64
        ),
    };
    format!(
        "{:<9} {:>8.1} segments/s {:>7.2} takes/s  (median {:.3} s of {}, spread {:.0}%; warm-up {:.3} s; \
         fit {}; label agreement {:.1}%)\n          per pass: host {:.3} s, backend {}{top_k}",
        r.method,
        r.segments_per_s,
        r.takes_per_s,
        r.median_s,
        r.passes_s.len(),
        100.0 * r.spread,
        r.warmup_s,
        fits.join(", "),
        100.0 * r.label_agreement,
        r.host_s_per_pass,
        kernels.join(", "),
    )
}

pub fn run(globals: &Globals, args: &EstimateBenchArgs) -> anyhow::Result<()> {
    let sizes = Sizes::of(args);
    if sizes.segments == 0 || sizes.queries == 0 {
        bail!("--segments and --queries must be positive");
    }
    if args.methods.is_empty() {
        bail!("--methods names no method");
    }
    let say = |line: String| {
        if !args.json {
            println!("{line}");
        }
    };
    let backend = Timed::new(open_backend(globals.backend)?);
    let adapter = backend
        .inner
        .as_gpu()
        .map(|g| g.gpu().adapter().name.clone());
    say(format!(
        "backend {}{}",
        backend.name(),
        adapter
            .as_deref()
            .map(|a| format!(" ({a})"))
            .unwrap_or_default()
    ));
    let sides = args.hand.sides();
    let options = BuildOptions {
        sides: sides.clone(),
        ..BuildOptions::default()
    };
    let tmp = TempDir::new()?;

    let mut grower = LibraryGrower::new(args.seed, &options);
    grower.grow_to(&backend, sizes.segments, "generating the library")?;
    // The estimators use the library as `fmgpu estimate` does: loaded from its file, the
    // finger motion read from disk when a segment is retrieved.
    let (library_row, library) = save_and_load(&grower, &tmp.0, "bench.fmlib", 3)?;
    say(build_line("library", &library_row));
    // The in-memory copy is kept only to grow the load-test library from it.
    let mut grower = (sizes.load_segments > 0).then_some(grower);

    // Inputs are analysed with the settings the library records, as `fmgpu estimate` does.
    let analysis: AnalysisOptions = serde_json::from_value(library.build.analysis.clone())
        .context("the library's analysis settings")?;
    let query_options = BuildOptions {
        analysis,
        ..options.clone()
    };
    let query_seed = args.seed.wrapping_add(1);
    let (queries, query_takes) =
        held_out_queries(&backend, query_seed, sizes.queries, &query_options)?;
    let query_segments = || queries.iter().flat_map(|q| &q.hand.segments);
    let query_row = QueryRow {
        takes: query_takes,
        hand_takes: queries.len(),
        segments: query_segments().count(),
        active: query_segments()
            .filter(|s| s.phase == Phase::Active)
            .count(),
        frames: query_segments().map(|s| s.len() as u64).sum(),
    };
    say(format!(
        "queries: {} held-out clips (seed {query_seed}), {} hand takes, {} segments ({} active); {}",
        query_row.takes,
        query_row.hand_takes,
        query_row.segments,
        query_row.active,
        match args.batch {
            0 => "all of a hand's takes per call".to_string(),
            1 => "one hand take per call".to_string(),
            n => format!("{n} hand takes per call"),
        }
    ));

    let mut benches = Vec::new();
    for &method in &args.methods {
        let estimate_options = EstimateOptions {
            method,
            blend: args.method_args.blend.max(1),
            position_weight: args.method_args.position_weight,
            model: args.method_args.model_options(),
            ..EstimateOptions::default()
        };
        let mut b = MethodBench::fit(&backend, &library, estimate_options, &sides, args.batch)?;
        b.warm_up(&library, &queries)?;
        benches.push(b);
    }
    // Passes take turns between methods, so a slow spell of this shared machine hits them
    // all rather than one.
    while benches
        .iter()
        .any(|b| b.wants_pass(sizes.repeat, args.method_budget))
    {
        for b in benches.iter_mut() {
            if b.wants_pass(sizes.repeat, args.method_budget) {
                b.timed_pass(&queries)?;
            }
        }
    }
    let methods: Vec<MethodRow> = benches
        .iter()
        .map(|b| b.row(query_row.segments, query_takes))
        .collect();
    drop(benches);
    for row in &methods {
        say(method_line(row));
    }
    let rate = |name: &str| {
        methods
            .iter()
            .find(|r| r.method == name)
            .map(|r| r.segments_per_s)
    };
    let over = |other: &str| rate("mousas").zip(rate(other)).map(|(a, b)| a / b);
    let speedups = Speedups {
        mousas_over_flat: over("flat"),
        mousas_over_joerg2012: over("joerg2012"),
    };
    if let Some(s) = speedups.mousas_over_flat {
        say(format!("mousas / flat: {s:.2}x segments/s"));
    }
    if let Some(s) = speedups.mousas_over_joerg2012 {
        say(format!("mousas / joerg2012: {s:.2}x segments/s"));
    }
    let peak_estimation = peak_rss_mib();
    drop(library);
    std::fs::remove_file(tmp.0.join("bench.fmlib")).context("removing the bench library")?;

    let load_test = match grower.as_mut() {
        Some(grower) => {
            grower.grow_to(
                &backend,
                sizes.load_segments,
                "growing the load-test library",
            )?;
            let (row, loaded) = save_and_load(grower, &tmp.0, "load-test.fmlib", 3)?;
            drop(loaded);
            std::fs::remove_file(tmp.0.join("load-test.fmlib"))
                .context("removing the load-test library")?;
            say(build_line("load test", &row));
            Some(row)
        }
        None => None,
    };
    drop(grower);
    let report = Report {
        backend: backend.name(),
        adapter,
        quick: args.quick,
        seed: args.seed,
        batch: args.batch,
        query_seed,
        library: library_row,
        queries: query_row,
        methods,
        speedups,
        load_test,
        peak_rss_mib_estimation: peak_estimation,
        peak_rss_mib: peak_rss_mib(),
    };
    match (args.json, report.peak_rss_mib) {
        (true, _) => println!("{}", serde_json::to_string_pretty(&report)?),
        (false, Some(p)) => println!("peak resident memory {p:.0} MiB"),
        (false, None) => {}
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interleaved_clips_take_turns_by_type() {
        let config = DatasetConfig {
            seed: 1,
            reps: 3,
            freeform: 0,
            ..DatasetConfig::default()
        };
        let list = take_list(&config);
        let inter = interleaved_clips(&config);
        assert_eq!(inter.len(), list.len());
        // The first eight are repetition 1 of each type, in type order.
        for (k, (file, _)) in inter.iter().take(8).enumerate() {
            let want = format!("gestures/{}_01.bvh", GestureType::ALL[k].name());
            assert_eq!(file, &want);
        }
        assert_eq!(inter[8].0, "gestures/attention_02.bvh");
        let mut a: Vec<_> = list.iter().map(|x| x.0.clone()).collect();
        let mut b: Vec<_> = inter.iter().map(|x| x.0.clone()).collect();
        a.sort();
        b.sort();
        assert_eq!(a, b, "the same clips, reordered");
    }

    #[test]
    fn clip_stream_is_the_same_whatever_the_chunks() {
        let draw = |chunk: usize, total: usize| {
            let mut s = ClipStream::new(7);
            let mut out = Vec::new();
            while out.len() < total {
                let (config, clips) = s.next_chunk(chunk);
                out.extend(
                    clips
                        .iter()
                        .map(|(f, spec)| (config.seed, f.clone(), spec.clone())),
                );
            }
            out.truncate(total);
            out
        };
        let block = 8 * BLOCK_REPS;
        let a = draw(7, block + 20);
        let b = draw(256, block + 20);
        assert_eq!(a, b);
        // A chunk never crosses a block, and the second block has its own seed and names.
        let mut s = ClipStream::new(7);
        assert_eq!(s.next_chunk(block + 5).1.len(), block);
        assert_eq!(s.next_chunk(3).1.len(), 3);
        assert_eq!(a[0].1, "block0000/gestures/attention_01.bvh");
        assert_eq!(a[block].1, "block0001/gestures/attention_01.bvh");
        assert_ne!(a[0].0, a[block].0);
        let names: std::collections::HashSet<&String> = a.iter().map(|x| &x.1).collect();
        assert_eq!(names.len(), a.len(), "clip names repeat");
        // The held-out stream (seed + 1) shares no block seed with the library's.
        let mut held = ClipStream::new(8);
        let held_seeds: Vec<u64> = (0..4)
            .map(|_| {
                let (c, _) = held.next_chunk(block);
                c.seed
            })
            .collect();
        let mut lib = ClipStream::new(7);
        for _ in 0..4 {
            let (c, _) = lib.next_chunk(block);
            assert!(!held_seeds.contains(&c.seed));
        }
    }

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }
}
