//! Top-k retrieval on the GPU: exactly the exhaustive ranking (same kernel, so the same
//! numbers), the same neighbours as the CPU, and lower bounds that agree with the CPU
//! mirror and never exceed the DTW cost.
mod common;

use common::*;
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{select_top_k, Backend, DtwOptions, FrameCost, Pairs};
use fmgpu::gpu::GpuBackend;
use fmgpu::rng::Rng;

fn topk_case(gpu: &GpuBackend, seed: u64, nq: usize, nr: usize) {
    let cpu = CpuBackend::new();
    let mut rng = Rng::new(seed);
    let q = quat_set(&mut rng, nq, 20..=64);
    let mut r = quat_set(&mut rng, nr, 16..=70);
    let dup = r.get(3).to_vec();
    r.push(&dup).unwrap();
    let (gr, cr) = (gpu.upload(&r).unwrap(), cpu.upload(&r).unwrap());
    for opts in [
        DtwOptions::new().cost(FrameCost::Quaternion),
        DtwOptions::new()
            .cost(FrameCost::Quaternion)
            .band(6)
            .normalize(true),
    ] {
        let full = gpu.dtw(&q, &gr, Pairs::Matrix, &opts).unwrap();
        for k in [1usize, 7, 40] {
            let g = gpu.top_k(&q, &gr, k, &opts).unwrap();
            let c = cpu.top_k(&q, &cr, k, &opts).unwrap();
            for qi in 0..nq {
                let want = select_top_k(&full[qi * r.len()..(qi + 1) * r.len()], k);
                assert_eq!(
                    g.neighbors[qi], want,
                    "seed {seed} {opts:?} k {k} query {qi}: not the exhaustive answer"
                );
                // Against the CPU: same references in the same order, unless two of them
                // are within float noise of each other.
                for (a, b) in g.neighbors[qi].iter().zip(&c.neighbors[qi]) {
                    assert!(
                        close(a.distance, b.distance, 1e-4, 1e-6),
                        "seed {seed} k {k}: {a:?} vs {b:?}"
                    );
                    if a.index != b.index {
                        let other = full[qi * r.len() + b.index as usize];
                        assert!(
                            close(a.distance, other, 1e-4, 1e-6),
                            "seed {seed} k {k}: {a:?} vs {b:?}"
                        );
                    }
                }
            }
            assert_eq!(g.stats.pairs, (nq * r.len()) as u64);
            if k == 1 {
                assert!(
                    g.stats.completed < g.stats.pairs / 3,
                    "seed {seed}: little pruning: {:?}",
                    g.stats
                );
            }
        }
    }
}

#[test]
fn top_k_is_exact() {
    let Some(gpu) = test_backend() else { return };
    topk_case(&gpu, 1, 3, 300);
    topk_case(&gpu, 2, 1, 77);
}

#[test]
fn top_k_is_exact_when_chunked() {
    let Some(small) = test_gpu_limited(32 * 1024).map(GpuBackend::with_gpu) else {
        return;
    };
    topk_case(&small, 3, 2, 400);
}

#[test]
fn lower_bounds_match_cpu_and_bound_dtw() {
    let Some(gpu) = test_backend() else { return };
    let cpu = CpuBackend::new();
    for seed in 0..3u64 {
        let mut rng = Rng::new(50 + seed);
        let q = quat_set(&mut rng, 3, 1..=60);
        let r = quat_set(&mut rng, 45, 1..=60);
        let (gr, cr) = (gpu.upload(&r).unwrap(), cpu.upload(&r).unwrap());
        for opts in [
            DtwOptions::new().cost(FrameCost::Quaternion),
            DtwOptions::new().cost(FrameCost::Quaternion).band(3),
            DtwOptions::new().band(8),
        ] {
            let gl = gpu.lower_bounds(&q, &gr, &opts).unwrap();
            let cl = cpu.lower_bounds(&q, &cr, &opts).unwrap();
            let d = cpu.dtw(&q, &cr, Pairs::Matrix, &opts).unwrap();
            for k in 0..gl.len() {
                assert!(
                    close(gl[k], cl[k], 1e-4, 1e-6),
                    "seed {seed} {opts:?} pair {k}: gpu {} cpu {}",
                    gl[k],
                    cl[k]
                );
                assert!(
                    gl[k] <= d[k] * (1.0 + 1e-5),
                    "seed {seed} {opts:?} pair {k}: bound {} > dtw {}",
                    gl[k],
                    d[k]
                );
            }
        }
    }
}
