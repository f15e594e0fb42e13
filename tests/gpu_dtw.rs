//! GPU DTW against the CPU mirror on seeded inputs: ragged lengths that are not multiples
//! of the workgroup size, 1- and 2-frame trajectories, several dimensions, band and
//! normalisation, empty sets, queries long enough for the scratch row buffer, and sets
//! larger than one storage binding (lowered limits). Tolerance: 1e-4 relative.
mod common;

use common::*;
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{Backend, DtwOptions, FrameCost, Pairs, Trajectories};
use fmgpu::gpu::GpuBackend;
use fmgpu::rng::Rng;

const REL: f32 = 1e-4;

fn assert_all_close(seed: u64, what: &str, gpu: &[f32], cpu: &[f32]) {
    assert_eq!(gpu.len(), cpu.len(), "seed {seed} {what}: lengths");
    for (k, (a, b)) in gpu.iter().zip(cpu).enumerate() {
        assert!(
            close(*a, *b, REL, 1e-6),
            "seed {seed} {what} item {k}: gpu {a} cpu {b}"
        );
    }
}

fn argmin(v: &[f32]) -> Option<usize> {
    (0..v.len()).min_by(|&a, &b| v[a].total_cmp(&v[b]).then(a.cmp(&b)))
}

/// Same argmin per row, unless the runner-up is within the tolerance (a float tie).
fn assert_same_argmin(seed: u64, gpu: &[f32], cpu: &[f32], cols: usize) {
    if cols == 0 {
        return;
    }
    for (row, (g, c)) in gpu.chunks(cols).zip(cpu.chunks(cols)).enumerate() {
        let (ga, ca) = (argmin(g), argmin(c));
        if ga != ca {
            let (x, y) = (c[ga.unwrap_or(0)], c[ca.unwrap_or(0)]);
            assert!(
                close(x, y, REL, 1e-6),
                "seed {seed} row {row}: argmin gpu {ga:?} cpu {ca:?} ({x} vs {y})"
            );
        }
    }
}

fn check_all_modes(
    gpu: &GpuBackend,
    seed: u64,
    q: &Trajectories,
    r: &Trajectories,
    opts: &DtwOptions,
) {
    let cpu = CpuBackend::new();
    let (gr, cr) = (gpu.upload(r).unwrap(), cpu.upload(r).unwrap());
    let g = gpu.dtw(q, &gr, Pairs::Matrix, opts).unwrap();
    let c = cpu.dtw(q, &cr, Pairs::Matrix, opts).unwrap();
    assert_all_close(seed, &format!("matrix {opts:?}"), &g, &c);
    assert_same_argmin(seed, &g, &c, r.len());
    // A scattered pair list with repeats.
    let mut rng = Rng::new(seed ^ 0xabc);
    let pairs: Vec<(u32, u32)> = if q.is_empty() || r.is_empty() {
        Vec::new()
    } else {
        (0..37)
            .map(|_| (rng.below(q.len()) as u32, rng.below(r.len()) as u32))
            .collect()
    };
    let gl = gpu.dtw(q, &gr, Pairs::List(&pairs), opts).unwrap();
    let cl = cpu.dtw(q, &cr, Pairs::List(&pairs), opts).unwrap();
    assert_all_close(seed, &format!("list {opts:?}"), &gl, &cl);
    // All pairs of the reference set.
    let ga = gpu.dtw_all_pairs(&gr, opts).unwrap();
    let ca = cpu.dtw_all_pairs(&cr, opts).unwrap();
    assert_all_close(seed, &format!("all pairs {opts:?}"), &ga, &ca);
}

#[test]
fn ragged_quaternion_sets_match_cpu() {
    let Some(gpu) = test_backend() else { return };
    for seed in 0..6u64 {
        let mut rng = Rng::new(seed);
        let (nq, nr) = (1 + rng.below(6), 1 + rng.below(60));
        let q = quat_set(&mut rng, nq, 1..=70);
        let r = quat_set(&mut rng, nr, 1..=90);
        for opts in [
            DtwOptions::new().cost(FrameCost::Quaternion),
            DtwOptions::new()
                .cost(FrameCost::Quaternion)
                .normalize(true),
            DtwOptions::new().cost(FrameCost::Quaternion).band(3),
            DtwOptions::new().cost(FrameCost::SquaredEuclidean).band(0),
        ] {
            check_all_modes(&gpu, seed, &q, &r, &opts);
        }
    }
}

#[test]
fn short_trajectories_and_other_dimensions_match_cpu() {
    let Some(gpu) = test_backend() else { return };
    for (seed, dim) in [(10u64, 1usize), (11, 3), (12, 7), (13, 16)] {
        let mut rng = Rng::new(seed);
        // Lengths 1 and 2 mixed with longer ones; 19 references (not a multiple of 8).
        let q = walk_set(&mut rng, 4, dim, 1..=3);
        let r = walk_set(&mut rng, 19, dim, 1..=40);
        check_all_modes(&gpu, seed, &q, &r, &DtwOptions::new());
        check_all_modes(
            &gpu,
            seed,
            &r,
            &q,
            &DtwOptions::new().band(1).normalize(true),
        );
    }
}

#[test]
fn empty_sets() {
    let Some(gpu) = test_backend() else { return };
    let mut rng = Rng::new(1);
    let some = quat_set(&mut rng, 3, 5..=9);
    let none = Trajectories::new(4).unwrap();
    let opts = DtwOptions::new();
    let refs = gpu.upload(&some).unwrap();
    let empty = gpu.upload(&none).unwrap();
    assert!(gpu
        .dtw(&none, &refs, Pairs::Matrix, &opts)
        .unwrap()
        .is_empty());
    assert!(gpu
        .dtw(&some, &empty, Pairs::Matrix, &opts)
        .unwrap()
        .is_empty());
    assert!(gpu
        .dtw(&some, &refs, Pairs::List(&[]), &opts)
        .unwrap()
        .is_empty());
    assert!(gpu.dtw_all_pairs(&empty, &opts).unwrap().is_empty());
    let one = gpu
        .upload(&Trajectories::from_slices(4, [some.get(0)]).unwrap())
        .unwrap();
    assert!(gpu.dtw_all_pairs(&one, &opts).unwrap().is_empty());
    assert!(gpu.lower_bounds(&some, &empty, &opts).unwrap().is_empty());
}

#[test]
fn long_queries_use_the_scratch_row_buffer() {
    let Some(gpu) = test_backend() else { return };
    // Queries over 256 frames do not fit the private row buffer.
    let mut rng = Rng::new(42);
    let q = quat_set(&mut rng, 2, 257..=300);
    let r = quat_set(&mut rng, 11, 20..=120);
    check_all_modes(
        &gpu,
        42,
        &q,
        &r,
        &DtwOptions::new().cost(FrameCost::Quaternion),
    );
    check_all_modes(
        &gpu,
        42,
        &q,
        &r,
        &DtwOptions::new().cost(FrameCost::Quaternion).band(20),
    );
}

fn chunked_case(bytes: u64, seed: u64, frames_per_query: std::ops::RangeInclusive<usize>) {
    // Lowered bindings and 7 workgroups per dimension: the references span several parts,
    // the queries several chunks, and dispatches several grids.
    let Some(small) = test_gpu_limited(bytes).map(GpuBackend::with_gpu) else {
        return;
    };
    assert!(small.gpu().limits().max_storage_buffer_binding_size <= bytes);
    let mut rng = Rng::new(seed);
    let q = quat_set(&mut rng, 70, frames_per_query);
    // ~25 frames of 16 bytes each: enough references for four bindings.
    let r = quat_set(&mut rng, (4 * bytes / (25 * 16)) as usize + 10, 10..=40);
    let data_bytes = (r.total_frames() * 4 * 4) as u64;
    assert!(
        data_bytes > 3 * bytes,
        "the test set must exceed several bindings"
    );
    let opts = DtwOptions::new().cost(FrameCost::Quaternion);
    check_all_modes(&small, seed, &q, &r, &opts);
    check_all_modes(&small, seed, &q, &r, &opts.band(4).normalize(true));
    let refs = small.upload(&r).unwrap();
    assert!(refs.part_count() >= 4, "{} parts", refs.part_count());
    // A query larger than one binding is a typed error, not a panic.
    let huge = quat_set(
        &mut rng,
        1,
        (bytes as usize / 16 + 10)..=(bytes as usize / 16 + 10),
    );
    let err = small.dtw(&huge, &refs, Pairs::Matrix, &opts).unwrap_err();
    assert!(
        err.to_string().contains("max_storage_buffer_binding_size"),
        "{err}"
    );
}

#[test]
fn sets_larger_than_one_binding_are_chunked() {
    // 16 KiB: smaller than the 64 KiB uniform query block, so queries come from storage.
    chunked_case(16 * 1024, 7, 1..=50);
}

#[test]
fn query_blocks_are_chunked_too() {
    // 80 KiB: queries go in 64 KiB uniform blocks, several of them.
    chunked_case(80 * 1024, 8, 100..=200);
}

#[test]
fn small_dispatch_grids_fall_back_to_packed_tiles() {
    // 3 × 3 workgroups per dispatch: a query's row of 40 blocks does not fit one grid, so
    // the grid tiles are repacked and dispatched in pieces.
    let Some(small) = test_gpu_small_grid(3).map(GpuBackend::with_gpu) else {
        return;
    };
    let mut rng = Rng::new(31);
    let q = quat_set(&mut rng, 3, 5..=40);
    let r = quat_set(&mut rng, 317, 5..=40);
    check_all_modes(
        &small,
        31,
        &q,
        &r,
        &DtwOptions::new().cost(FrameCost::Quaternion),
    );
    let cpu = CpuBackend::new();
    let opts = DtwOptions::new().cost(FrameCost::Quaternion).band(3);
    let g = small
        .lower_bounds(&q, &small.upload(&r).unwrap(), &opts)
        .unwrap();
    let c = cpu
        .lower_bounds(&q, &cpu.upload(&r).unwrap(), &opts)
        .unwrap();
    assert_all_close(31, "bounds", &g, &c);
}

#[test]
fn bounded_dtw_matches_cpu_where_it_must() {
    let Some(gpu) = test_backend() else { return };
    let cpu = CpuBackend::new();
    let mut rng = Rng::new(99);
    let q = quat_set(&mut rng, 3, 30..=64);
    let r = quat_set(&mut rng, 40, 30..=64);
    let (gr, cr) = (gpu.upload(&r).unwrap(), cpu.upload(&r).unwrap());
    let opts = DtwOptions::new().cost(FrameCost::Quaternion);
    let full = cpu.dtw(&q, &cr, Pairs::Matrix, &opts).unwrap();
    let pairs: Vec<(u32, u32)> = (0..3).flat_map(|a| (0..40).map(move |b| (a, b))).collect();
    let thr: Vec<f32> = (0..3)
        .map(|a| {
            full[a * 40..(a + 1) * 40]
                .iter()
                .copied()
                .fold(f32::INFINITY, f32::min)
                * 1.5
        })
        .collect();
    let g = gpu.dtw_bounded(&q, &gr, &pairs, &thr, &opts).unwrap();
    let mut abandoned = 0;
    for (k, &(a, b)) in pairs.iter().enumerate() {
        let exact = full[a as usize * 40 + b as usize];
        if exact <= thr[a as usize] * (1.0 - 1e-4) {
            assert!(
                close(g[k], exact, REL, 0.0),
                "pair ({a},{b}) below threshold: gpu {} cpu {exact}",
                g[k]
            );
        } else if g[k].is_finite() {
            assert!(
                close(g[k], exact, REL, 0.0),
                "pair ({a},{b}): a kept value must be exact"
            );
        } else {
            abandoned += 1;
        }
    }
    assert!(abandoned > 0, "nothing was abandoned");
}
