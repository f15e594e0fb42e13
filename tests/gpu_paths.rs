//! Warping paths on the GPU against the CPU backend (a full-matrix backtrack): the same
//! cells (the tie-break is shared) and the same distance, also for pairs long enough that
//! the kernel must stop and resume across dispatches, and across chunked dispatches.
mod common;

use common::*;
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{Backend, DtwOptions, EngineError, FrameCost, Trajectories};
use fmgpu::gpu::{GpuBackend, GpuError};
use fmgpu::rng::Rng;

fn compare(gpu: &GpuBackend, seed: u64, q: &Trajectories, r: &Trajectories, opts: &DtwOptions) {
    let pairs: Vec<(u32, u32)> = (0..q.len() as u32)
        .flat_map(|a| (0..r.len() as u32).map(move |b| (a, b)))
        .collect();
    compare_pairs(gpu, seed, q, r, &pairs, opts);
}

fn compare_pairs(
    gpu: &GpuBackend,
    seed: u64,
    q: &Trajectories,
    r: &Trajectories,
    pairs: &[(u32, u32)],
    opts: &DtwOptions,
) {
    let cpu = CpuBackend::new();
    let (gr, cr) = (gpu.upload(r).unwrap(), cpu.upload(r).unwrap());
    let g = gpu.warping_paths(q, &gr, pairs, opts).unwrap();
    let c = cpu.warping_paths(q, &cr, pairs, opts).unwrap();
    assert_eq!(g.len(), pairs.len());
    for ((p, gp), cp) in pairs.iter().zip(&g).zip(&c) {
        let size = (q.frames_of(p.0 as usize), r.frames_of(p.1 as usize));
        assert_eq!(
            gp.cells, cp.cells,
            "seed {seed} {opts:?} pair {p:?} of {size:?} frames: paths differ"
        );
        assert!(
            close(gp.distance, cp.distance, 1e-4, 1e-6),
            "seed {seed} pair {p:?} of {size:?} frames: {} vs {}",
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
        // Quaternion + position frames (dim 7) under the quaternion cost.
        let q = quat_tail_set(&mut rng, 3, 1..=40);
        let r = quat_tail_set(&mut rng, 13, 1..=45);
        for opts in [
            DtwOptions::new().cost(FrameCost::Quaternion),
            DtwOptions::new().cost(FrameCost::Quaternion).band(4),
        ] {
            compare(&gpu, seed, &q, &r, &opts);
        }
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
}

/// Trajectories of exactly these lengths: wrist orientations (dim 4), quaternion +
/// position frames (dim 7 under the quaternion cost), or random walks.
fn ragged(rng: &mut Rng, lens: &[usize], dim: usize, cost: FrameCost) -> Trajectories {
    let mut t = Trajectories::new(dim).unwrap();
    for &len in lens {
        let one = match (dim, cost) {
            (4, _) => quat_set(rng, 1, len..=len),
            (7, FrameCost::Quaternion) => quat_tail_set(rng, 1, len..=len),
            _ => walk_set(rng, 1, dim, len..=len),
        };
        t.push(one.get(0)).unwrap();
    }
    t
}

#[test]
fn long_ragged_paths_match_cpu() {
    // lavapipe ends an invocation's loops after 65535 iterations in all; a single-dispatch
    // kernel returned 2-cell paths (and distance 0) for every pair above 255 × 255 cells.
    // The long set: one- and two-frame trajectories, both sides of 255/256, several
    // hundred, and about a thousand frames, plus short random ones.
    let Some(gpu) = test_backend() else { return };
    for (seed, dim, opts) in [
        (
            31u64,
            4,
            DtwOptions::new()
                .cost(FrameCost::Quaternion)
                .normalize(true),
        ),
        (32, 7, DtwOptions::new().band(40)),
        (
            33,
            7,
            DtwOptions::new().cost(FrameCost::Quaternion).band(40),
        ),
    ] {
        let mut rng = Rng::new(seed);
        let mut lens = vec![1, 2, 255, 256, 333, 480, 714, 950, 1000, 1100];
        lens.extend((0..8).map(|_| 1 + rng.below(120)));
        let set = ragged(&mut rng, &lens, dim, opts.cost);
        // Every pair with a side of 250 frames or more (both ways round), and a spread of
        // the rest: 234 pairs in one call.
        let n = lens.len() as u32;
        let mut pairs: Vec<(u32, u32)> = (0..n)
            .flat_map(|a| (0..n).map(move |b| (a, b)))
            .filter(|&(a, b)| lens[a as usize].max(lens[b as usize]) >= 250)
            .collect();
        pairs.extend((0..n * n).step_by(3).map(|k| (k / n, k % n)));
        assert!(pairs.len() > 200);
        compare_pairs(&gpu, seed, &set, &set, &pairs, &opts);
    }
}

#[test]
fn paths_under_lowered_limits_are_chunked_or_refused() {
    // 8 KiB bindings and a 7 × 7 grid. A 300 × 100 pair's direction bits take 7500 bytes,
    // so two such never share a chunk, and 40 references of 60-100 frames (a block of 8
    // takes up to 3200 bytes) are split over several parts.
    let Some(small) = test_gpu_limited(8 * 1024).map(GpuBackend::with_gpu) else {
        return;
    };
    let seed = 41;
    let mut rng = Rng::new(seed);
    let q = walk_set(&mut rng, 5, 1, 200..=300);
    let r = walk_set(&mut rng, 40, 1, 60..=100);
    assert!(small.upload(&r).unwrap().part_count() > 1);
    compare(&small, seed, &q, &r, &DtwOptions::new());
    compare(
        &small,
        seed,
        &q,
        &r,
        &DtwOptions::new().band(3).normalize(true),
    );

    // 600 × 60 = 36000 cells need 9000 bytes of direction bits: a typed error naming the
    // limit, not a wrong path. (Its 659 path cells, 5272 bytes, alone would fit.)
    let long_q = walk_set(&mut rng, 1, 1, 600..=600);
    let short_r = walk_set(&mut rng, 1, 1, 60..=60);
    let refs = small.upload(&short_r).unwrap();
    let err = small
        .warping_paths(&long_q, &refs, &[(0, 0)], &DtwOptions::new())
        .unwrap_err();
    match &err {
        EngineError::Gpu(GpuError::TooLarge {
            needed,
            limit,
            limit_name,
            ..
        }) => {
            assert_eq!((*needed, *limit), (9000, 8192), "{err}");
            assert_eq!(*limit_name, "max_storage_buffer_binding_size");
        }
        other => panic!("expected TooLarge, got {other}"),
    }
    assert!(err.to_string().contains("direction bits"), "{err}");
}

#[test]
fn paths_over_a_one_workgroup_grid_match_cpu() {
    // One workgroup per dispatch: a chunk holds one workgroup's worth of pairs.
    let Some(one) = test_gpu_small_grid(1).map(GpuBackend::with_gpu) else {
        return;
    };
    let seed = 51;
    let mut rng = Rng::new(seed);
    let q = quat_set(&mut rng, 3, 1..=300);
    let r = quat_set(&mut rng, 13, 1..=300);
    compare(
        &one,
        seed,
        &q,
        &r,
        &DtwOptions::new().cost(FrameCost::Quaternion),
    );
}
