//! Top-k retrieval on the GPU: exactly the exhaustive ranking (same kernel, so the same
//! numbers), the same neighbours as the CPU, also with long references (up to 2000
//! frames, past lavapipe's loop limit) among short ones, and lower bounds that agree with
//! the CPU mirror and never exceed the DTW cost.
mod common;

use common::*;
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{
    select_top_k, synthetic, Backend, DtwOptions, FrameCost, Pairs, TopK, Trajectories,
};
use fmgpu::gpu::GpuBackend;
use fmgpu::rng::Rng;

/// GPU top-k `g` is the exhaustive ranking of the GPU's own matrix `full` (`nr` columns)
/// and has the CPU's neighbours `c`, in the same order unless two are within float noise.
fn check_top_k(
    seed: u64,
    opts: &DtwOptions,
    k: usize,
    g: &TopK,
    c: &TopK,
    full: &[f32],
    nr: usize,
) {
    assert_eq!(g.neighbors.len(), c.neighbors.len());
    for (qi, (gn, cn)) in g.neighbors.iter().zip(&c.neighbors).enumerate() {
        let want = select_top_k(&full[qi * nr..(qi + 1) * nr], k);
        assert_eq!(
            gn, &want,
            "seed {seed} {opts:?} k {k} query {qi}: not the exhaustive answer"
        );
        assert_eq!(gn.len(), cn.len(), "seed {seed} k {k} query {qi}");
        for (a, b) in gn.iter().zip(cn) {
            assert!(
                close(a.distance, b.distance, 1e-4, 1e-6),
                "seed {seed} k {k}: {a:?} vs {b:?}"
            );
            if a.index != b.index {
                let other = full[qi * nr + b.index as usize];
                assert!(
                    close(a.distance, other, 1e-4, 1e-6),
                    "seed {seed} k {k}: {a:?} vs {b:?}"
                );
            }
        }
    }
}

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
            check_top_k(seed, &opts, k, &g, &c, &full, r.len());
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

/// Quaternion trajectories of the given lengths.
fn quats_of_lengths(rng: &mut Rng, lens: &[usize]) -> Trajectories {
    let mut t = Trajectories::new(4).unwrap_or_else(|e| panic!("{e}"));
    for &len in lens {
        t.push_quats(&synthetic::wrist_orientations(rng, len))
            .unwrap_or_else(|e| panic!("{e}"));
    }
    t
}

#[test]
fn top_k_is_exact_with_long_references_among_short_ones() {
    let Some(gpu) = test_backend() else { return };
    let cpu = CpuBackend::new();
    let seed = 2000;
    let mut rng = Rng::new(seed);
    // Long references (most twice: long pairs in the same tile) among 40 short ones; every
    // query length meets each of them.
    let mut lens = vec![1, 2, 255, 256, 1000, 1200, 2000, 2, 256, 1000, 1200, 2000];
    lens.extend((0..40).map(|_| 3 + rng.below(60)));
    let r = quats_of_lengths(&mut rng, &lens);
    let q = quats_of_lengths(&mut rng, &[2000, 1200, 1000, 256, 255, 40, 2, 1]);
    let (gr, cr) = (gpu.upload(&r).unwrap(), cpu.upload(&r).unwrap());
    for opts in [
        DtwOptions::new().cost(FrameCost::Quaternion),
        DtwOptions::new()
            .cost(FrameCost::Quaternion)
            .band(40)
            .normalize(true),
    ] {
        let full = gpu.dtw(&q, &gr, Pairs::Matrix, &opts).unwrap();
        let exact = cpu.dtw(&q, &cr, Pairs::Matrix, &opts).unwrap();
        for (k, (a, b)) in full.iter().zip(&exact).enumerate() {
            assert!(
                close(*a, *b, 1e-4, 1e-6),
                "seed {seed} {opts:?} pair {k}: gpu {a} cpu {b}"
            );
        }
        let mut abandoned = 0;
        for k in [1usize, 3, 8] {
            let g = gpu.top_k(&q, &gr, k, &opts).unwrap();
            let c = cpu.top_k(&q, &cr, k, &opts).unwrap();
            check_top_k(seed, &opts, k, &g, &c, &full, r.len());
            abandoned += g.stats.abandoned;
        }
        // The bounded kernel's abandoning took part, not only the bounds.
        assert!(abandoned > 0, "seed {seed} {opts:?}: nothing abandoned");
    }
    assert_eq!(gpu.gpu().dtw_tiles_rerun(), 0);
}

#[test]
fn top_k_is_exact_when_chunked() {
    let Some(small) = test_gpu_limited(32 * 1024).map(GpuBackend::with_gpu) else {
        return;
    };
    topk_case(&small, 3, 2, 400);
}

/// GPU lower bounds of `q` against the resident `gr` equal the CPU mirror's (1e-4
/// relative) and never exceed the DTW cost.
fn check_bounds(
    seed: u64,
    opts: &DtwOptions,
    gpu: &GpuBackend,
    gr: &<GpuBackend as Backend>::Refs,
    cpu: &CpuBackend,
    cr: &<CpuBackend as Backend>::Refs,
    q: &Trajectories,
) {
    let gl = gpu.lower_bounds(q, gr, opts).unwrap();
    let cl = cpu.lower_bounds(q, cr, opts).unwrap();
    let d = cpu.dtw(q, cr, Pairs::Matrix, opts).unwrap();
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
            check_bounds(seed, &opts, &gpu, &gr, &cpu, &cr, &q);
        }
    }
}

/// Long trajectories (up to 3000 frames) among short ones, and queries of 3000, 1200 and
/// 40 frames.
fn long_bound_case(rng: &mut Rng) -> (Trajectories, Trajectories) {
    let q = quats_of_lengths(rng, &[3000, 40, 1200]);
    let r = quats_of_lengths(rng, &[3000, 2, 2500, 1200, 60, 3000, 7, 900, 1, 50, 30, 20]);
    (q, r)
}

#[test]
fn lower_bounds_of_long_banded_pairs_match_cpu() {
    // Wide windows over long trajectories: each row's box is the union of many envelope
    // blocks, far past lavapipe's 65,535 loop iterations per invocation; those bounds come
    // from the CPU mirror, the others from the kernel.
    let Some(gpu) = test_backend() else { return };
    let cpu = CpuBackend::new();
    let seed = 3000;
    let (q, r) = long_bound_case(&mut Rng::new(seed));
    let (gr, cr) = (gpu.upload(&r).unwrap(), cpu.upload(&r).unwrap());
    for opts in [
        DtwOptions::new().cost(FrameCost::Quaternion).band(400),
        DtwOptions::new().band(1000),
        DtwOptions::new().cost(FrameCost::Quaternion),
    ] {
        check_bounds(seed, &opts, &gpu, &gr, &cpu, &cr, &q);
    }
}

#[test]
fn long_banded_bounds_are_past_the_drivers_loop_limit() {
    // The same case with no fallback (a budget far past the limit): on lavapipe the kernel
    // alone gets some of these bounds wrong, so the test above does test the fallback.
    let Some(gpu) = test_backend_with_budget(Some(50_000_000), None) else {
        return;
    };
    if !gpu.gpu().adapter().name.to_lowercase().contains("llvmpipe") {
        return;
    }
    let cpu = CpuBackend::new();
    let (q, r) = long_bound_case(&mut Rng::new(3000));
    let opts = DtwOptions::new().cost(FrameCost::Quaternion).band(400);
    let gl = gpu
        .lower_bounds(&q, &gpu.upload(&r).unwrap(), &opts)
        .unwrap();
    let cl = cpu
        .lower_bounds(&q, &cpu.upload(&r).unwrap(), &opts)
        .unwrap();
    let wrong = gl
        .iter()
        .zip(&cl)
        .filter(|(g, c)| !close(**g, **c, 1e-4, 1e-6))
        .count();
    assert!(wrong > 0, "lavapipe finished every long bound?");
}
