//! Criterion benchmarks of batched k nearest neighbours on both backends, parameterised
//! over the reference count (1,000 … 30,000), the dimension (24, 48, 96) and k (1, 10,
//! 64), 1,000 queries each, references resident. Throughput is in distance evaluations
//! (queries × references), so criterion's elements/s reads as distances/s.
//! Run: `cargo bench --bench knn` (add `-- gpu` or `-- cpu` to filter).
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use fmgpu::backend::{AnyBackend, BackendChoice};
use fmgpu::engine::{Backend, Points};
use fmgpu::gpu::GpuOptions;
use fmgpu::rng::Rng;

const QUERIES: usize = 1000;

fn points(rng: &mut Rng, n: usize, dim: usize) -> Points {
    Points::from_vec(dim, (0..n * dim).map(|_| rng.normal() as f32).collect()).expect("finite")
}

fn backends() -> Vec<AnyBackend> {
    let opts = GpuOptions::from_env().expect("GPU environment");
    let mut out = Vec::new();
    match AnyBackend::open(BackendChoice::Gpu, &opts) {
        Ok((b, _)) => out.push(b),
        Err(e) => eprintln!("no GPU backend, benchmarking the CPU only: {e}"),
    }
    out.push(AnyBackend::open(BackendChoice::Cpu, &opts).expect("cpu").0);
    out
}

fn bench(c: &mut Criterion) {
    let mut rng = Rng::new(20_150_601);
    for b in backends() {
        let name = b.name();
        let mut run = |group: String, cases: &[(usize, usize, usize)]| {
            let mut g = c.benchmark_group(group);
            g.sample_size(10)
                .warm_up_time(Duration::from_millis(500))
                .measurement_time(Duration::from_secs(3));
            for &(nr, dim, k) in cases {
                let q = points(&mut rng, QUERIES, dim);
                let r = points(&mut rng, nr, dim);
                let resident = b.upload_points(&r, &vec![0; nr]).expect("upload");
                g.throughput(Throughput::Elements((QUERIES * nr) as u64));
                g.bench_with_input(
                    BenchmarkId::from_parameter(format!("{nr}x{dim}_k{k}")),
                    &nr,
                    |bch, _| bch.iter(|| b.knn(&q, &resident, k, None).expect("knn")),
                );
            }
            g.finish();
        };
        run(
            format!("knn/{name}/refs"),
            &[(1000, 48, 10), (10_000, 48, 10), (30_000, 48, 10)],
        );
        run(
            format!("knn/{name}/dim"),
            &[(10_000, 24, 10), (10_000, 96, 10)],
        );
        run(
            format!("knn/{name}/k"),
            &[(10_000, 48, 1), (10_000, 48, 64)],
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
