//! `fmgpu bench estimate`: what the paper's hierarchy buys in time. Builds a large library in
//! memory from generated gesture clips, then times the estimator for mousas, flat and
//! joerg2012 on held-out generated takes, plus library build, save and load times.
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;
use serde::Serialize;

use fmgpu::backend::AnyBackend;
use fmgpu::bench_data::clips::{generate_and_analyse, ClipStream, LibraryGrower, Timings};
use fmgpu::bench_data::timed::{BackendTimes, KernelTime, Timed};
use fmgpu::dataset::GestureType;
use fmgpu::engine::{Backend, SegmentFeatures};
use fmgpu::estimate::pipeline::{EstimateOptions, Estimator, Method, TakeEstimate};
use fmgpu::library::build::BuildOptions;
use fmgpu::library::Library;
use fmgpu::mocap::hand::HandSide;
use fmgpu::motion::analysis::{take_features, HandTake};
use fmgpu::motion::Phase;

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
    #[arg(long, value_delimiter = ',', default_value = "mousas,flat,joerg2012", value_parser = super::common::parse_method)]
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
    /// Fraction of the input strokes (active segments) whose reported gesture type is the
    /// input's (a check that the speed is not bought by a broken search).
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

/// Grows the library to `target` segments behind a progress bar.
fn grow(
    grower: &mut LibraryGrower,
    backend: &Bench,
    target: usize,
    what: &str,
) -> anyhow::Result<()> {
    let bar = progress_bar(target, what);
    grower.grow_to(backend, target, &|done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    Ok(())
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
    fn pass(&self, queries: &[Query]) -> anyhow::Result<(f64, BackendTimes, Vec<TakeEstimate>)> {
        if let Some(q) = queries
            .iter()
            .find(|q| !self.estimators.iter().any(|e| e.side() == q.side))
        {
            bail!("no estimator for the {} hand", q.side);
        }
        self.backend.take();
        let t = Instant::now();
        let mut out = vec![TakeEstimate::default(); queries.len()];
        for e in &self.estimators {
            let mine: Vec<usize> = (0..queries.len())
                .filter(|&i| queries[i].side == e.side())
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
        // Over the strokes (the clips' active segments), as `eval` scores gesture types.
        let (mut segments, mut agree) = (0usize, 0usize);
        for (q, estimates) in queries.iter().zip(&first) {
            for (e, s) in estimates.segments.iter().zip(&q.hand.segments) {
                if s.phase != Phase::Active {
                    continue;
                }
                segments += 1;
                let got = e.gesture.map(|g| library.labels[g as usize].as_str());
                agree += usize::from(got == Some(q.label.as_str()));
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
        .inner()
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
    grow(
        &mut grower,
        &backend,
        sizes.segments,
        "generating the library",
    )?;
    // The estimators use the library as `fmgpu estimate` does: loaded from its file, the
    // finger motion read from disk when a segment is retrieved.
    let (library_row, library) = save_and_load(&grower, &tmp.0, "bench.fmlib", 3)?;
    say(build_line("library", &library_row));
    // The in-memory copy is kept only to grow the load-test library from it.
    let mut grower = (sizes.load_segments > 0).then_some(grower);

    // Inputs are analysed with the settings the library records, as `fmgpu estimate` does.
    let query_options = BuildOptions {
        analysis: library.build.analysis,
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
        let estimate_options = args.method_args.estimate_options(method)?;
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
            grow(
                grower,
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
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }
}
