//! `fmgpu bench knn`: batched k-nearest-neighbour throughput (queries/s, distance
//! evaluations/s) of the GPU and CPU backends on seeded feature vectors like the
//! estimator's z-scored wrist-motion windows, the references resident.
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use serde::Serialize;

use fmgpu::engine::{Backend, Neighbor, Points};
use fmgpu::rng::Rng;

use super::bench_backends;
use super::bench_dtw::{median, process_cpu_seconds};
use super::{open_backend, Globals};

#[derive(Args)]
#[command(
    about = "k-NN throughput of the GPU and CPU backends (queries/s, distance evaluations/s)",
    long_about = "Finds the k nearest of --refs reference points (resident on the device) for \
        each of --queries query points, --dim values each, under squared Euclidean distance, \
        on seeded smooth random walks z-scored per value (like the estimator's wrist-motion \
        windows). With --backend auto both the GPU (if an adapter exists) and the CPU mirror \
        run, and the GPU's answers are checked against the CPU's.",
    after_help = "Examples:\n  fmgpu bench knn\n  fmgpu bench knn --quick --json\n  \
        fmgpu bench knn --backend cpu --dim 96 --k 32\n  \
        fmgpu bench knn --quick --dump-data /tmp/knn.f32   # the data as raw f32 for peers"
)]
pub struct KnnBenchArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Smaller sizes (2,000 queries × 10,000 references) for a fast check.
    #[arg(long)]
    quick: bool,
    /// Query points (default 20,000; --quick 2,000).
    #[arg(long)]
    queries: Option<usize>,
    /// Reference points (default 100,000; --quick 10,000).
    #[arg(long)]
    refs: Option<usize>,
    /// Values per point.
    #[arg(long, default_value_t = 48)]
    dim: usize,
    /// Neighbours per query.
    #[arg(long, default_value_t = 10)]
    k: usize,
    /// Timed repetitions per backend (median and best reported).
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    #[arg(long, default_value_t = 20_150_601)]
    seed: u64,
    /// Write the queries, then the references (little-endian f32, row-major) to FILE, the
    /// shape to FILE.json, and the neighbour indices (u32, k per query, from --backend) to
    /// FILE.knn.u32; then exit.
    #[arg(long, value_name = "FILE")]
    dump_data: Option<PathBuf>,
}

#[derive(Serialize)]
struct Row {
    backend: &'static str,
    queries: usize,
    references: usize,
    dim: usize,
    k: usize,
    /// Query × reference distances evaluated per call.
    distances: u64,
    seconds_median: f64,
    seconds_best: f64,
    repeats: usize,
    queries_per_s: f64,
    distances_per_s: f64,
    upload_seconds: f64,
    /// CPU seconds (all threads, lavapipe's included) per call: steadier than wall time
    /// on a shared machine.
    #[serde(skip_serializing_if = "Option::is_none")]
    cpu_seconds: Option<f64>,
    /// Share of queries whose neighbour indices equal the CPU backend's (GPU rows).
    #[serde(skip_serializing_if = "Option::is_none")]
    same_as_cpu: Option<f64>,
}

#[derive(Serialize)]
struct Report {
    adapter: Option<String>,
    seed: u64,
    quick: bool,
    rows: Vec<Row>,
}

/// `n` points of a smooth random walk (each value an AR(1) process, so neighbouring
/// points are close, as consecutive frames' windows are), z-scored per value.
fn features(rng: &mut Rng, n: usize, dim: usize) -> anyhow::Result<Points> {
    let mut data = vec![0.0f32; n * dim];
    let mut x = vec![0.0f64; dim];
    for row in data.chunks_exact_mut(dim) {
        for (v, out) in x.iter_mut().zip(row.iter_mut()) {
            *v = 0.97 * *v + 0.25 * rng.normal();
            *out = *v as f32;
        }
    }
    for d in 0..dim {
        let col = || data.iter().skip(d).step_by(dim).map(|&v| v as f64);
        let mean = col().sum::<f64>() / n.max(1) as f64;
        let var = col().map(|v| (v - mean).powi(2)).sum::<f64>() / n.max(1) as f64;
        let sd = var.sqrt().max(1e-9);
        for v in data.iter_mut().skip(d).step_by(dim) {
            *v = ((*v as f64 - mean) / sd) as f32;
        }
    }
    Ok(Points::from_vec(dim, data)?)
}

fn dump(
    path: &Path,
    queries: &Points,
    refs: &Points,
    k: usize,
    answer: &[Vec<Neighbor>],
) -> anyhow::Result<()> {
    let write = |p: &Path, bytes: &mut dyn Iterator<Item = [u8; 4]>| -> anyhow::Result<()> {
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        );
        for b in bytes {
            f.write_all(&b)?;
        }
        f.flush()
            .with_context(|| format!("writing {}", p.display()))
    };
    write(
        path,
        &mut queries
            .data()
            .iter()
            .chain(refs.data())
            .map(|v| v.to_le_bytes()),
    )?;
    let meta = serde_json::json!({
        "queries": queries.len(), "references": refs.len(), "dim": queries.dim(), "k": k,
        "layout": "little-endian f32; the queries, then the references; row-major",
        "neighbours": "FILE.knn.u32: k little-endian u32 reference indices per query, nearest first",
    });
    let meta_path = PathBuf::from(format!("{}.json", path.display()));
    std::fs::write(&meta_path, serde_json::to_string_pretty(&meta)?)
        .with_context(|| format!("writing {}", meta_path.display()))?;
    let knn_path = PathBuf::from(format!("{}.knn.u32", path.display()));
    write(
        &knn_path,
        &mut answer
            .iter()
            .flat_map(|a| (0..k).map(|j| a.get(j).map_or(u32::MAX, |n| n.index).to_le_bytes())),
    )?;
    eprintln!(
        "wrote {}, {} and {}",
        path.display(),
        meta_path.display(),
        knn_path.display()
    );
    Ok(())
}

pub fn run(globals: &Globals, args: &KnnBenchArgs) -> anyhow::Result<()> {
    let nq = args
        .queries
        .unwrap_or(if args.quick { 2_000 } else { 20_000 });
    let nr = args
        .refs
        .unwrap_or(if args.quick { 10_000 } else { 100_000 });
    let mut rng = Rng::new(args.seed);
    let refs = features(&mut rng, nr, args.dim)?;
    let queries = features(&mut rng, nq, args.dim)?;
    let groups = vec![0u32; nr];
    if let Some(path) = &args.dump_data {
        let b = open_backend(globals.backend)?;
        let answer = b.knn(&queries, &b.upload_points(&refs, &groups)?, args.k, None)?;
        return dump(path, &queries, &refs, args.k, &answer);
    }
    let backends = bench_backends(globals.backend)?;
    let adapter = backends
        .iter()
        .find_map(|b| b.as_gpu().map(|g| g.gpu().adapter().name.clone()));
    let mut rows = Vec::new();
    let mut answers = Vec::new();
    for b in &backends {
        let t = Instant::now();
        let resident = b.upload_points(&refs, &groups)?;
        let upload_seconds = t.elapsed().as_secs_f64();
        // One untimed call on a few queries compiles the pipeline.
        let warm = Points::from_vec(
            args.dim,
            queries.data()[..args.dim.min(queries.data().len())].to_vec(),
        )?;
        b.knn(&warm, &resident, args.k, None)?;
        let mut times = Vec::new();
        let cpu0 = process_cpu_seconds();
        let mut answer = Vec::new();
        for _ in 0..args.repeat.max(1) {
            let t = Instant::now();
            answer = b.knn(&queries, &resident, args.k, None)?;
            times.push(t.elapsed().as_secs_f64());
        }
        anyhow::ensure!(answer.len() == nq, "wrong result count");
        let cpu_seconds = match (cpu0, process_cpu_seconds()) {
            (Some(a), Some(c)) => Some((c - a) / times.len() as f64),
            _ => None,
        };
        let med = median(times.clone());
        let distances = nq as u64 * nr as u64;
        rows.push(Row {
            backend: b.name(),
            queries: nq,
            references: nr,
            dim: args.dim,
            k: args.k,
            distances,
            seconds_median: med,
            seconds_best: times.iter().copied().fold(f64::INFINITY, f64::min),
            repeats: times.len(),
            queries_per_s: nq as f64 / med,
            distances_per_s: distances as f64 / med,
            upload_seconds,
            cpu_seconds,
            same_as_cpu: None,
        });
        answers.push(answer);
        if !args.json {
            print_row(rows.last());
        }
    }
    // The GPU's answers against the CPU's (indices; float ties aside they must agree).
    if let (Some(cpu_at), true) = (rows.iter().position(|r| r.backend == "cpu"), rows.len() > 1) {
        let same = |a: &[Neighbor], b: &[Neighbor]| {
            a.iter().map(|n| n.index).eq(b.iter().map(|n| n.index))
        };
        for i in 0..rows.len() {
            if i != cpu_at {
                let n = answers[i]
                    .iter()
                    .zip(&answers[cpu_at])
                    .filter(|(a, b)| same(a, b))
                    .count();
                rows[i].same_as_cpu = Some(n as f64 / nq.max(1) as f64);
                if !args.json {
                    println!(
                        "{}: {n} of {nq} queries have the CPU backend's neighbours",
                        rows[i].backend
                    );
                }
            }
        }
    }
    if args.json {
        let report = Report {
            adapter,
            seed: args.seed,
            quick: args.quick,
            rows,
        };
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(())
}

fn print_row(row: Option<&Row>) {
    let Some(r) = row else { return };
    let mut line = format!(
        "{:<4} {} x {} x {} dims, k {}: {:>9.0} queries/s {:>8.1} M distances/s  ({:.3} s",
        r.backend,
        r.queries,
        r.references,
        r.dim,
        r.k,
        r.queries_per_s,
        r.distances_per_s / 1e6,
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
            "; {:.1} M distances per CPU-second",
            r.distances as f64 / c / 1e6
        ));
    }
    line.push_str(&format!("; upload {:.3} s", r.upload_seconds));
    println!("{line}");
}
