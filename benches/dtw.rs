//! Criterion benchmarks of batched DTW on both backends, parameterised over sizes:
//! (a) one query against N resident references (N = 1,024 … 16,384), (b) Q × R matrices,
//! (c) all pairs, and exact top-k retrieval on (a). Throughput is in cells
//! (Σ len_q × len_r), so criterion's elements/s reads as cells/s.
//! Run: `cargo bench --bench dtw` (add `-- gpu` or `-- cpu` to filter).
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use fmgpu::backend::{AnyBackend, BackendChoice};
use fmgpu::engine::{synthetic, Backend, DtwOptions, FrameCost, Pairs, Trajectories};
use fmgpu::gpu::GpuOptions;
use fmgpu::rng::Rng;

const FRAMES: usize = 64;

fn set(rng: &mut Rng, n: usize) -> Trajectories {
    let mut t = Trajectories::new(4).expect("dim 4");
    for _ in 0..n {
        t.push_quats(&synthetic::wrist_orientations(rng, FRAMES))
            .expect("finite");
    }
    t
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
    let query = set(&mut rng, 1);
    let refs = set(&mut rng, 16_384);
    let opts = DtwOptions::new().cost(FrameCost::Quaternion);
    let cells = |q: usize, r: usize| (q * r * FRAMES * FRAMES) as u64;
    for b in backends() {
        let name = b.name();
        let mut g = c.benchmark_group(format!("dtw/{name}/a_one_to_many"));
        g.sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(3));
        for n in [1024usize, 4096, 16_384] {
            let sub = Trajectories::from_slices(4, (0..n).map(|i| refs.get(i))).expect("subset");
            let resident = b.upload(&sub).expect("upload");
            g.throughput(Throughput::Elements(cells(1, n)));
            g.bench_with_input(BenchmarkId::from_parameter(n), &n, |bch, _| {
                bch.iter(|| b.dtw(&query, &resident, Pairs::Matrix, &opts).expect("dtw"))
            });
            if n == 16_384 {
                g.bench_function("16384_with_upload", |bch| {
                    bch.iter(|| {
                        let r = b.upload(&sub).expect("upload");
                        b.dtw(&query, &r, Pairs::Matrix, &opts).expect("dtw")
                    })
                });
            }
        }
        g.finish();

        let mut g = c.benchmark_group(format!("dtw/{name}/b_many_to_many"));
        g.sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(3));
        let queries = set(&mut rng, 64);
        for r in [256usize, 1024] {
            let sub = Trajectories::from_slices(4, (0..r).map(|i| refs.get(i))).expect("subset");
            let resident = b.upload(&sub).expect("upload");
            g.throughput(Throughput::Elements(cells(queries.len(), r)));
            g.bench_with_input(
                BenchmarkId::from_parameter(format!("64x{r}")),
                &r,
                |bch, _| {
                    bch.iter(|| {
                        b.dtw(&queries, &resident, Pairs::Matrix, &opts)
                            .expect("dtw")
                    })
                },
            );
        }
        g.finish();

        let mut g = c.benchmark_group(format!("dtw/{name}/c_all_pairs"));
        g.sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(3));
        for n in [128usize, 512] {
            let sub = Trajectories::from_slices(4, (0..n).map(|i| refs.get(i))).expect("subset");
            let resident = b.upload(&sub).expect("upload");
            g.throughput(Throughput::Elements(cells(n * (n - 1) / 2, 1)));
            g.bench_with_input(BenchmarkId::from_parameter(n), &n, |bch, _| {
                bch.iter(|| b.dtw_all_pairs(&resident, &opts).expect("all pairs"))
            });
        }
        g.finish();

        let mut g = c.benchmark_group(format!("dtw/{name}/topk10_pruned"));
        g.sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(3));
        for n in [4096usize, 16_384] {
            let sub = Trajectories::from_slices(4, (0..n).map(|i| refs.get(i))).expect("subset");
            let resident = b.upload(&sub).expect("upload");
            g.throughput(Throughput::Elements(1));
            g.bench_with_input(BenchmarkId::from_parameter(n), &n, |bch, _| {
                bch.iter(|| b.top_k(&query, &resident, 10, &opts).expect("top-k"))
            });
        }
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
