//! GPU DTW against the CPU mirror on seeded inputs: ragged lengths that are not multiples
//! of the workgroup size, 1- and 2-frame trajectories, several dimensions, band and
//! normalisation, empty sets, queries long enough for the scratch row buffer, sets larger
//! than one storage binding (lowered limits), and long pairs (up to 2000 × 2000 frames,
//! past lavapipe's loop limit, in tiles with short ones) that need the resumable kernel.
//! Tolerance: 1e-4 relative.
mod common;

use common::*;
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{synthetic, Backend, DtwOptions, FrameCost, Pairs, Trajectories};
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
fn quaternion_with_position_tail_matches_cpu() {
    // Dim 7: the quaternion part compared up to sign, the position tail plainly; flipping
    // quaternion signs frame by frame changes no distance.
    let Some(gpu) = test_backend() else { return };
    for seed in 20..24u64 {
        let mut rng = Rng::new(seed);
        let (nq, nr) = (1 + rng.below(5), 1 + rng.below(40));
        let q = quat_tail_set(&mut rng, nq, 1..=70);
        let r = quat_tail_set(&mut rng, nr, 1..=90);
        for opts in [
            DtwOptions::new().cost(FrameCost::Quaternion),
            DtwOptions::new()
                .cost(FrameCost::Quaternion)
                .band(3)
                .normalize(true),
        ] {
            check_all_modes(&gpu, seed, &q, &r, &opts);
            let flipped = flip_quaternion_parts(&r, &mut |_, _| rng.below(2) == 0);
            let a = gpu
                .dtw(&q, &gpu.upload(&r).unwrap(), Pairs::Matrix, &opts)
                .unwrap();
            let b = gpu
                .dtw(&q, &gpu.upload(&flipped).unwrap(), Pairs::Matrix, &opts)
                .unwrap();
            assert_all_close(seed, &format!("flipped {opts:?}"), &b, &a);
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

/// Lengths the long-pair tests mix into tiles with short ones: 1 and 2 frames, either side
/// of the 256 frames the private row buffer holds, and pairs past lavapipe's 65,535 loop
/// iterations per invocation (1000 × 1000 frames are 63 stripes of 1000 columns).
const LONG_MIX: [usize; 7] = [1, 2, 255, 256, 1000, 1200, 2000];

/// `LONG_MIX` and `short` trajectories of 3..=40 frames, shuffled: quaternions (`None`),
/// quaternion + position frames (`Some(7)` under the quaternion cost, see `long_cases`),
/// or random walks of `dim` values.
fn long_mix(rng: &mut Rng, dim: Option<usize>, short: usize) -> Trajectories {
    long_mix_of(rng, dim, short, false)
}

fn long_mix_of(rng: &mut Rng, dim: Option<usize>, short: usize, tail: bool) -> Trajectories {
    let mut lens: Vec<usize> = LONG_MIX.to_vec();
    lens.extend((0..short).map(|_| 3 + rng.below(38)));
    for i in (1..lens.len()).rev() {
        lens.swap(i, rng.below(i + 1));
    }
    let mut t = Trajectories::new(dim.unwrap_or(4)).unwrap_or_else(|e| panic!("{e}"));
    for len in lens {
        match dim {
            None => t.push_quats(&synthetic::wrist_orientations(rng, len)),
            Some(7) if tail => t.push(&quat_tail_frames(rng, len)),
            Some(d) => t.push(walk_set(rng, 1, d, len..=len).get(0)),
        }
        .unwrap_or_else(|e| panic!("{e}"));
    }
    t
}

/// Options for the long-pair tests: quaternion (banded and normalised too), plain
/// squared distances on 7 and 16 values per frame, where lavapipe did not unroll the old
/// kernel's loop over a column's cells (it was wrong there from 241 × 241 frames on), and
/// quaternion + position frames (7 values) under the quaternion cost.
fn long_cases() -> [(Option<usize>, DtwOptions); 5] {
    [
        (None, DtwOptions::new().cost(FrameCost::Quaternion)),
        (
            None,
            DtwOptions::new()
                .cost(FrameCost::Quaternion)
                .band(30)
                .normalize(true),
        ),
        (Some(7), DtwOptions::new()),
        (Some(16), DtwOptions::new().band(100)),
        (
            Some(7),
            DtwOptions::new().cost(FrameCost::Quaternion).band(60),
        ),
    ]
}

#[test]
fn long_pairs_mixed_with_short_ones_match_cpu() {
    let Some(gpu) = test_backend() else { return };
    for (case, (dim, opts)) in long_cases().into_iter().enumerate() {
        let seed = 500 + case as u64;
        let mut rng = Rng::new(seed);
        // Sorted by length, the 16 references fill two blocks of 8 (lavapipe's lanes), the
        // second one short ones and 255 ... 2000 frames together.
        let tail = opts.cost == FrameCost::Quaternion;
        let q = long_mix_of(&mut rng, dim, 3, tail);
        let r = long_mix_of(&mut rng, dim, 9, tail);
        check_all_modes(&gpu, seed, &q, &r, &opts);
    }
    // lavapipe unrolls as the step costs assume: nothing needed the slow rerun.
    assert_eq!(gpu.gpu().dtw_tiles_rerun(), 0);
}

/// The median of each row of a matrix with `cols` columns: a threshold that about half
/// of the row's pairs exceed.
fn row_medians(m: &[f32], cols: usize) -> Vec<f32> {
    m.chunks(cols)
        .map(|row| {
            let mut v = row.to_vec();
            v.sort_by(f32::total_cmp);
            v[v.len() / 2]
        })
        .collect()
}

/// Bounded DTW of every query × reference pair against `thr` per query, checked against
/// the exact costs: a pair whose cost is under its threshold is exact, any other is exact
/// or abandoned (+inf). Returns the number abandoned.
fn check_bounded(
    gpu: &GpuBackend,
    seed: u64,
    q: &Trajectories,
    r: &Trajectories,
    thr: &[f32],
    opts: &DtwOptions,
) -> usize {
    let cpu = CpuBackend::new();
    let exact = cpu
        .dtw(q, &cpu.upload(r).unwrap(), Pairs::Matrix, opts)
        .unwrap();
    let nr = r.len() as u32;
    let pairs: Vec<(u32, u32)> = (0..q.len() as u32)
        .flat_map(|a| (0..nr).map(move |b| (a, b)))
        .collect();
    let g = gpu
        .dtw_bounded(q, &gpu.upload(r).unwrap(), &pairs, thr, opts)
        .unwrap();
    let mut abandoned = 0;
    for (k, &(a, b)) in pairs.iter().enumerate() {
        let want = exact[k];
        let (n, m) = (q.frames_of(a as usize), r.frames_of(b as usize));
        if want <= thr[a as usize] * (1.0 - 1e-4) || g[k].is_finite() {
            assert!(
                close(g[k], want, REL, 0.0),
                "seed {seed} {opts:?} pair ({a},{b}) of {n} x {m}: gpu {} cpu {want} thr {}",
                g[k],
                thr[a as usize]
            );
        } else {
            abandoned += 1;
        }
    }
    abandoned
}

#[test]
fn bounded_dtw_on_long_pairs_matches_cpu_where_it_must() {
    let Some(gpu) = test_backend() else { return };
    let cpu = CpuBackend::new();
    let seed = 600;
    let mut rng = Rng::new(seed);
    let q = long_mix(&mut rng, None, 2);
    let r = long_mix(&mut rng, None, 9);
    let opts = DtwOptions::new().cost(FrameCost::Quaternion);
    let exact = cpu
        .dtw(&q, &cpu.upload(&r).unwrap(), Pairs::Matrix, &opts)
        .unwrap();
    // About half of each row is abandoned, long pairs included.
    let thr = row_medians(&exact, r.len());
    let abandoned = check_bounded(&gpu, seed, &q, &r, &thr, &opts);
    assert!(
        abandoned > q.len() * 2,
        "seed {seed}: only {abandoned} abandoned"
    );
    assert_eq!(gpu.gpu().dtw_tiles_rerun(), 0);
}

fn assert_same_bits(seed: u64, what: &str, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "seed {seed} {what}: lengths");
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert_eq!(
            x.to_bits(),
            y.to_bits(),
            "seed {seed} {what} item {k}: {x} vs {y}"
        );
    }
}

#[test]
fn resuming_every_few_steps_changes_no_bit() {
    let Some(gpu) = test_backend() else { return };
    // (steps per dispatch, grid side, query lengths). 18 steps: a stripe entry (17) and
    // one column per dispatch; 40 and 333 stop inside and between stripes elsewhere. With
    // a 3 × 3 grid, dispatches of 5 or 7 tiles overshoot: the extra workgroups redo the
    // last tile in the spare scratch tile, also with queries past the private row buffer.
    let configs = [
        (Some(18u32), None, 1..=90),
        (Some(40), None, 1..=90),
        (Some(333), None, 1..=90),
        (Some(40), Some(3u32), 1..=90),
        (None, Some(3), 257..=300),
    ];
    let mut abandoned = 0;
    for (case, (steps, grid, qlens)) in configs.into_iter().enumerate() {
        let Some(small) = test_backend_with_budget(steps, grid) else {
            return;
        };
        let seed = 700 + case as u64;
        let mut rng = Rng::new(seed);
        let q = quat_set(&mut rng, 4, qlens);
        // 33 references: 5 blocks of 8 on lavapipe, one query row per 3 × 3 grid.
        let r = quat_set(&mut rng, 33, 1..=90);
        let pairs: Vec<(u32, u32)> = (0..40)
            .map(|_| (rng.below(q.len()) as u32, rng.below(r.len()) as u32))
            .collect();
        for opts in [
            DtwOptions::new().cost(FrameCost::Quaternion),
            DtwOptions::new()
                .cost(FrameCost::Quaternion)
                .band(3)
                .normalize(true),
        ] {
            let (gr, sr) = (gpu.upload(&r).unwrap(), small.upload(&r).unwrap());
            let what = format!("{steps:?} steps, grid {grid:?}, {opts:?}");
            let full = gpu.dtw(&q, &gr, Pairs::Matrix, &opts).unwrap();
            let resumed = small.dtw(&q, &sr, Pairs::Matrix, &opts).unwrap();
            assert_same_bits(seed, &format!("{what} matrix"), &resumed, &full);
            let list = |b: &GpuBackend, refs| b.dtw(&q, refs, Pairs::List(&pairs), &opts).unwrap();
            assert_same_bits(
                seed,
                &format!("{what} list"),
                &list(&small, &sr),
                &list(&gpu, &gr),
            );
            assert_same_bits(
                seed,
                &format!("{what} all pairs"),
                &small.dtw_all_pairs(&sr, &opts).unwrap(),
                &gpu.dtw_all_pairs(&gr, &opts).unwrap(),
            );
            // Abandoning decides at the same stripe ends however the sweep is cut up.
            let raw = gpu
                .dtw(&q, &gr, Pairs::Matrix, &opts.normalize(false))
                .unwrap();
            let thr = row_medians(&raw, r.len());
            let all: Vec<(u32, u32)> = (0..q.len() as u32)
                .flat_map(|a| (0..r.len() as u32).map(move |b| (a, b)))
                .collect();
            let bounded =
                |b: &GpuBackend, refs| b.dtw_bounded(&q, refs, &all, &thr, &opts).unwrap();
            let (bs, bf) = (bounded(&small, &sr), bounded(&gpu, &gr));
            assert_same_bits(seed, &format!("{what} bounded"), &bs, &bf);
            abandoned += bf.iter().filter(|v| v.is_infinite()).count();
        }
        assert_eq!(small.gpu().dtw_tiles_rerun(), 0, "case {case}");
    }
    assert!(abandoned > 0, "nothing was abandoned");
}

#[test]
fn loops_cut_short_by_the_driver_are_rerun_not_returned() {
    // A budget far past lavapipe's limit: every tile runs in one dispatch, the long ones
    // are cut short there, the probe sees it, and they are rerun with every loop counted.
    let Some(gpu) = test_backend_with_budget(Some(50_000_000), None) else {
        return;
    };
    let seed = 800;
    let mut rng = Rng::new(seed);
    let q = long_mix(&mut rng, None, 2);
    let r = long_mix(&mut rng, None, 9);
    check_all_modes(
        &gpu,
        seed,
        &q,
        &r,
        &DtwOptions::new().cost(FrameCost::Quaternion),
    );
    // Where QUIRKS lists a loop limit the driver must have cut long tiles short (and they
    // were rerun); elsewhere nothing needs a rerun.
    let reruns = gpu.gpu().dtw_tiles_rerun();
    let adapter = &gpu.gpu().adapter().name;
    match loop_limit(gpu.gpu()) {
        Some(limit) => assert!(
            reruns > 0,
            "{adapter} (loop limit {limit}) cut nothing short?"
        ),
        None => assert_eq!(reruns, 0, "{adapter} (no loop limit in QUIRKS) reran tiles"),
    }
}
