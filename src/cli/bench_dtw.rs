//! `fmgpu bench dtw`: DTW throughput (cells/s, pairs/s) of the GPU and CPU backends on
//! seeded wrist-orientation trajectories, and top-k retrieval queries/s with pruning.
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::{Args, ValueEnum};
use serde::Serialize;

use fmgpu::backend::AnyBackend;
use fmgpu::engine::{
    select_top_k, synthetic, Backend, DtwOptions, FrameCost, Pairs, PruneStats, ReferenceSet,
    Trajectories,
};
use fmgpu::rng::Rng;

use super::{open_backend, Globals};

#[derive(Args)]
#[command(
    about = "DTW throughput of the GPU and CPU backends (cells/s, pairs/s, retrieval queries/s)",
    long_about = "Runs, on seeded smooth random-walk wrist orientations (unit quaternions, 4 \
        values per frame): (a) 1 query × 16,384 references, the references resident on the \
        device; (b) 256 × 4,096; (c) all pairs of 2,048; and exact top-k retrieval with \
        lower-bound pruning on (a). Cells = Σ len_q × len_r. With --backend auto both the GPU \
        (if an adapter exists) and the CPU run.",
    after_help = "Examples:\n  fmgpu bench dtw\n  fmgpu bench dtw --quick --json\n  \
        fmgpu bench dtw --backend gpu --workload a --cost sqeuclid\n  \
        fmgpu bench dtw --dump-data /tmp/wrists.f32   # workload (a) as raw f32 for peers"
)]
pub struct DtwBenchArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Smaller sizes (a: 2,048 refs; b: 32 × 1,024; c: 512) for a fast check.
    #[arg(long)]
    quick: bool,
    /// Which workload to run.
    #[arg(long, value_enum, default_value_t = Workload::All)]
    workload: Workload,
    /// Frame cost.
    #[arg(long, value_enum, default_value_t = CostArg::Quat)]
    cost: CostArg,
    /// Sakoe–Chiba band half-width in frames (default: none, as in the paper).
    #[arg(long)]
    band: Option<u32>,
    /// Neighbours per query for retrieval.
    #[arg(long, default_value_t = 10)]
    k: usize,
    /// Timed repetitions of workload (a) (median and best reported).
    #[arg(long, default_value_t = 7)]
    repeat: usize,
    /// Retrieval queries to time.
    #[arg(long, default_value_t = 16)]
    topk_queries: usize,
    /// Frames per trajectory.
    #[arg(long, default_value_t = 64)]
    frames: usize,
    #[arg(long, default_value_t = 20_150_601)]
    seed: u64,
    /// Write workload (a) (query, then the references; little-endian f32, frame-major) to
    /// FILE, its shape to FILE.json, and the raw DTW cost of the query against every
    /// reference (with --cost, from the --backend) to FILE.dist.f32; then exit.
    #[arg(long, value_name = "FILE")]
    dump_data: Option<PathBuf>,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Workload {
    A,
    B,
    C,
    Topk,
    All,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
enum CostArg {
    /// min(|a−b|², |a+b|²), sign-blind quaternion distance.
    Quat,
    /// Squared Euclidean (what dtaidistance accumulates).
    Sqeuclid,
}

#[derive(Serialize)]
struct Row {
    backend: &'static str,
    workload: &'static str,
    queries: usize,
    references: usize,
    pairs: u64,
    cells: u64,
    seconds_median: f64,
    seconds_best: f64,
    repeats: usize,
    cells_per_s: f64,
    pairs_per_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    upload_seconds: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    cells_per_s_with_upload: Option<f64>,
    /// CPU seconds (all threads) per run: cells per CPU-second is steadier than wall time
    /// on a shared machine.
    #[serde(skip_serializing_if = "Option::is_none")]
    cpu_seconds: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    queries_per_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    prune: Option<PruneStats>,
    #[serde(skip_serializing_if = "Option::is_none")]
    matches_exhaustive: Option<bool>,
}

#[derive(Serialize)]
struct Report {
    adapter: Option<String>,
    cost: CostArg,
    band: Option<u32>,
    frames: usize,
    seed: u64,
    quick: bool,
    rows: Vec<Row>,
}

struct Sizes {
    a_refs: usize,
    b_queries: usize,
    b_refs: usize,
    c_set: usize,
}

fn trajectories(rng: &mut Rng, count: usize, frames: usize) -> anyhow::Result<Trajectories> {
    let mut t = Trajectories::new(4)?;
    for _ in 0..count {
        t.push_quats(&synthetic::wrist_orientations(rng, frames))?;
    }
    Ok(t)
}

fn subset(t: &Trajectories, n: usize) -> anyhow::Result<Trajectories> {
    Ok(Trajectories::from_slices(
        t.dim(),
        (0..n.min(t.len())).map(|i| t.get(i)),
    )?)
}

fn cells(q: &Trajectories, r: &Trajectories) -> u64 {
    let sq: u64 = q.lengths().iter().map(|&l| l as u64).sum();
    let sr: u64 = r.lengths().iter().map(|&l| l as u64).sum();
    sq * sr
}

/// CPU seconds this process has used (all threads, lavapipe's workers included), from
/// /proc/self/stat; `None` where that does not exist. On a shared machine wall time
/// suffers from other jobs, while cells per CPU-second mostly does not.
pub(super) fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

pub(super) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn dump(
    path: &Path,
    query: &Trajectories,
    refs: &Trajectories,
    frames: usize,
) -> anyhow::Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    for v in query.data().iter().chain(refs.data()) {
        f.write_all(&v.to_le_bytes())?;
    }
    f.flush()?;
    let meta = serde_json::json!({
        "queries": query.len(), "references": refs.len(), "frames": frames, "dim": 4,
        "layout": "little-endian f32; the query, then the references; frame-major, 4 values (x, y, z, w) per frame",
    });
    let meta_path = PathBuf::from(format!("{}.json", path.display()));
    std::fs::write(&meta_path, serde_json::to_string_pretty(&meta)?)
        .with_context(|| format!("writing {}", meta_path.display()))?;
    eprintln!("wrote {} and {}", path.display(), meta_path.display());
    Ok(())
}

pub fn run(globals: &Globals, args: &DtwBenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.frames > 0, "--frames must be positive");
    let sizes = if args.quick {
        Sizes {
            a_refs: 2048,
            b_queries: 32,
            b_refs: 1024,
            c_set: 512,
        }
    } else {
        Sizes {
            a_refs: 16_384,
            b_queries: 256,
            b_refs: 4096,
            c_set: 2048,
        }
    };
    let mut rng = Rng::new(args.seed);
    let query = trajectories(&mut rng, 1, args.frames)?;
    let refs_a = trajectories(&mut rng, sizes.a_refs, args.frames)?;
    let opts = DtwOptions {
        cost: match args.cost {
            CostArg::Quat => FrameCost::Quaternion,
            CostArg::Sqeuclid => FrameCost::SquaredEuclidean,
        },
        band: args.band,
        normalize: false,
    };
    if let Some(path) = &args.dump_data {
        dump(path, &query, &refs_a, args.frames)?;
        let b = open_backend(globals.backend)?;
        let d = b.dtw(&query, &b.upload(&refs_a)?, Pairs::Matrix, &opts)?;
        let dist_path = PathBuf::from(format!("{}.dist.f32", path.display()));
        let bytes: Vec<u8> = d.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&dist_path, bytes)
            .with_context(|| format!("writing {}", dist_path.display()))?;
        eprintln!("wrote {} ({} backend)", dist_path.display(), b.name());
        return Ok(());
    }
    let queries_b = trajectories(&mut rng, sizes.b_queries, args.frames)?;
    let topk_queries = trajectories(&mut rng, args.topk_queries, args.frames)?;
    let refs_b = subset(&refs_a, sizes.b_refs)?;
    let set_c = subset(&refs_a, sizes.c_set)?;

    let backends: Vec<AnyBackend> = super::bench_backends(globals.backend)?;
    let adapter = backends
        .iter()
        .find_map(|b| b.as_gpu().map(|g| g.gpu().adapter().name.clone()));
    let wants = |w: Workload| args.workload == Workload::All || args.workload == w;
    let mut rows = Vec::new();
    for b in &backends {
        let name = b.name();
        if wants(Workload::A) || wants(Workload::Topk) {
            let t = Instant::now();
            let resident = b.upload(&refs_a)?;
            let upload = t.elapsed().as_secs_f64();
            if wants(Workload::A) {
                // One untimed call compiles the pipeline.
                b.dtw(&query, &resident, Pairs::Matrix, &opts)?;
                let mut times = Vec::new();
                let cpu0 = process_cpu_seconds();
                for _ in 0..args.repeat.max(1) {
                    let t = Instant::now();
                    let d = b.dtw(&query, &resident, Pairs::Matrix, &opts)?;
                    times.push(t.elapsed().as_secs_f64());
                    anyhow::ensure!(d.len() == refs_a.len(), "wrong result count");
                }
                let cpu = match (cpu0, process_cpu_seconds()) {
                    (Some(a), Some(b)) => Some((b - a) / times.len() as f64),
                    _ => None,
                };
                let c = cells(&query, &refs_a);
                let med = median(times.clone());
                rows.push(Row {
                    backend: name,
                    workload: "a: 1 x refs, resident",
                    queries: 1,
                    references: refs_a.len(),
                    pairs: refs_a.len() as u64,
                    cells: c,
                    seconds_median: med,
                    seconds_best: times.iter().copied().fold(f64::INFINITY, f64::min),
                    repeats: times.len(),
                    cells_per_s: c as f64 / med,
                    pairs_per_s: refs_a.len() as f64 / med,
                    upload_seconds: Some(upload),
                    cells_per_s_with_upload: Some(c as f64 / (med + upload)),
                    cpu_seconds: cpu,
                    queries_per_s: None,
                    prune: None,
                    matches_exhaustive: None,
                });
                report_progress(args, rows.last());
            }
            if wants(Workload::Topk) {
                rows.push(bench_topk(
                    b,
                    &topk_queries,
                    &refs_a,
                    &resident,
                    args.k,
                    &opts,
                )?);
                report_progress(args, rows.last());
            }
        }
        if wants(Workload::B) {
            let resident = b.upload(&refs_b)?;
            let t = Instant::now();
            let d = b.dtw(&queries_b, &resident, Pairs::Matrix, &opts)?;
            let s = t.elapsed().as_secs_f64();
            anyhow::ensure!(
                d.len() == queries_b.len() * refs_b.len(),
                "wrong result count"
            );
            let c = cells(&queries_b, &refs_b);
            let pairs = (queries_b.len() * refs_b.len()) as u64;
            rows.push(one_shot(
                name,
                "b: many x many",
                queries_b.len(),
                refs_b.len(),
                pairs,
                c,
                s,
            ));
            report_progress(args, rows.last());
        }
        if wants(Workload::C) {
            let resident = b.upload(&set_c)?;
            let t = Instant::now();
            let d = b.dtw_all_pairs(&resident, &opts)?;
            let s = t.elapsed().as_secs_f64();
            let n = set_c.len();
            let pairs = (n * (n - 1) / 2) as u64;
            anyhow::ensure!(d.len() as u64 == pairs, "wrong result count");
            let per = (args.frames * args.frames) as u64;
            rows.push(one_shot(name, "c: all pairs", n, n, pairs, pairs * per, s));
            report_progress(args, rows.last());
        }
    }
    let report = Report {
        adapter,
        cost: args.cost,
        band: args.band,
        frames: args.frames,
        seed: args.seed,
        quick: args.quick,
        rows,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(())
}

fn one_shot(
    backend: &'static str,
    workload: &'static str,
    queries: usize,
    references: usize,
    pairs: u64,
    cells: u64,
    s: f64,
) -> Row {
    Row {
        backend,
        workload,
        queries,
        references,
        pairs,
        cells,
        seconds_median: s,
        seconds_best: s,
        repeats: 1,
        cells_per_s: cells as f64 / s,
        pairs_per_s: pairs as f64 / s,
        upload_seconds: None,
        cells_per_s_with_upload: None,
        cpu_seconds: None,
        queries_per_s: None,
        prune: None,
        matches_exhaustive: None,
    }
}

fn bench_topk(
    b: &AnyBackend,
    queries: &Trajectories,
    refs: &Trajectories,
    resident: &<AnyBackend as Backend>::Refs,
    k: usize,
    opts: &DtwOptions,
) -> anyhow::Result<Row> {
    // One query at a time, as an interactive lookup would do.
    let one = |i: usize| Trajectories::from_slices(4, [queries.get(i)]);
    b.top_k(&one(0)?, resident, k, opts)?;
    let mut stats = PruneStats::default();
    let t = Instant::now();
    let mut answers = Vec::new();
    for i in 0..queries.len() {
        let r = b.top_k(&one(i)?, resident, k, opts)?;
        stats.add(&r.stats);
        answers.push(r.neighbors);
    }
    let s = t.elapsed().as_secs_f64();
    // Exactness check on the first query against the exhaustive ranking (not timed).
    let full = b.dtw(&one(0)?, resident, Pairs::Matrix, opts)?;
    let exact = answers
        .first()
        .and_then(|a| a.first())
        .is_some_and(|got| *got == select_top_k(&full, k));
    let c = cells(queries, refs);
    let pairs = (queries.len() * resident.len()) as u64;
    Ok(Row {
        queries_per_s: Some(queries.len() as f64 / s),
        prune: Some(stats),
        matches_exhaustive: Some(exact),
        ..one_shot(
            b.name(),
            "top-k on a, pruned",
            queries.len(),
            refs.len(),
            pairs,
            c,
            s,
        )
    })
}

fn report_progress(args: &DtwBenchArgs, row: Option<&Row>) {
    let Some(r) = row else { return };
    if args.json {
        return;
    }
    let mut line = format!(
        "{:<4} {:<24} {:>6} x {:<6} {:>9.1} M cells/s {:>10.0} pairs/s  ({:.3} s",
        r.backend,
        r.workload,
        r.queries,
        r.references,
        r.cells_per_s / 1e6,
        r.pairs_per_s,
        r.seconds_median
    );
    if r.repeats > 1 {
        line.push_str(&format!(
            " median of {}, best {:.3} s",
            r.repeats, r.seconds_best
        ));
    }
    line.push(')');
    if let Some(c) = r.cpu_seconds {
        line.push_str(&format!(
            "; {:.1} M cells per CPU-second",
            r.cells as f64 / c / 1e6
        ));
    }
    if let (Some(u), Some(w)) = (r.upload_seconds, r.cells_per_s_with_upload) {
        line.push_str(&format!(
            "; upload {u:.3} s -> {:.1} M cells/s with upload",
            w / 1e6
        ));
    }
    if let (Some(q), Some(p)) = (r.queries_per_s, &r.prune) {
        let frac = |x: u64| 100.0 * x as f64 / p.pairs.max(1) as f64;
        line.push_str(&format!(
            "; {q:.1} queries/s, {:.1}% pruned by bound, {:.1}% abandoned, {:.1}% warped fully, exact: {}",
            frac(p.pruned_by_bound),
            frac(p.abandoned),
            frac(p.completed),
            r.matches_exhaustive.unwrap_or(false)
        ));
    }
    println!("{line}");
}
