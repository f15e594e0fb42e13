//! Warping paths on the GPU against the CPU mirror: the same cells (the tie-break is
//! shared) and the same distance, also across chunked dispatches.
mod common;

use common::*;
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{Backend, DtwOptions, FrameCost, Trajectories};
use fmgpu::gpu::GpuBackend;
use fmgpu::rng::Rng;

fn compare(gpu: &GpuBackend, seed: u64, q: &Trajectories, r: &Trajectories, opts: &DtwOptions) {
    let cpu = CpuBackend::new();
    let (gr, cr) = (gpu.upload(r).unwrap(), cpu.upload(r).unwrap());
    let pairs: Vec<(u32, u32)> = (0..q.len() as u32)
        .flat_map(|a| (0..r.len() as u32).map(move |b| (a, b)))
        .collect();
    let g = gpu.warping_paths(q, &gr, &pairs, opts).unwrap();
    let c = cpu.warping_paths(q, &cr, &pairs, opts).unwrap();
    assert_eq!(g.len(), pairs.len());
    for ((p, gp), cp) in pairs.iter().zip(&g).zip(&c) {
        assert_eq!(
            gp.cells, cp.cells,
            "seed {seed} {opts:?} pair {p:?}: paths differ"
        );
        assert!(
            close(gp.distance, cp.distance, 1e-4, 1e-6),
            "seed {seed} pair {p:?}: {} vs {}",
            gp.distance,
            cp.distance
        );
    }
}

#[test]
fn paths_match_cpu() {
    let Some(gpu) = test_backend() else { return };
    for seed in 0..4u64 {
        let mut rng = Rng::new(seed);
        let q = quat_set(&mut rng, 3, 1..=40);
        let r = quat_set(&mut rng, 13, 1..=45);
        compare(
            &gpu,
            seed,
            &q,
            &r,
            &DtwOptions::new().cost(FrameCost::Quaternion),
        );
        compare(
            &gpu,
            seed,
            &q,
            &r,
            &DtwOptions::new()
                .cost(FrameCost::Quaternion)
                .band(2)
                .normalize(true),
        );
        compare(&gpu, seed, &q, &r, &DtwOptions::new());
    }
}

#[test]
fn paths_with_exact_ties_match_cpu() {
    // Repeated frames make many cells cost exactly the same; the tie-break decides.
    let Some(gpu) = test_backend() else { return };
    let q =
        Trajectories::from_slices(1, [&[0.0f32, 0.0, 1.0, 1.0, 0.0][..], &[2.0f32][..]]).unwrap();
    let r =
        Trajectories::from_slices(1, [&[0.0f32, 1.0, 1.0, 1.0][..], &[0.0f32, 0.0][..]]).unwrap();
    compare(&gpu, 0, &q, &r, &DtwOptions::new());
    compare(&gpu, 0, &q, &r, &DtwOptions::new().band(0));
}

#[test]
fn chunked_paths_match_cpu() {
    // 8 KiB bindings: a 40 × 45 cost matrix alone is 7 KiB, so nearly every path is its
    // own dispatch.
    let Some(small) = test_gpu_limited(8 * 1024).map(GpuBackend::with_gpu) else {
        return;
    };
    let mut rng = Rng::new(5);
    let q = quat_set(&mut rng, 4, 20..=40);
    let r = quat_set(&mut rng, 9, 20..=45);
    compare(
        &small,
        5,
        &q,
        &r,
        &DtwOptions::new().cost(FrameCost::Quaternion),
    );
    // A single matrix over the binding is a typed error.
    let big = quat_set(&mut rng, 1, 60..=60);
    let refs = small.upload(&big).unwrap();
    let err = small
        .warping_paths(&big, &refs, &[(0, 0)], &DtwOptions::new())
        .unwrap_err();
    assert!(err.to_string().contains("cost matrix"), "{err}");
}
