//! Top-k retrieval on the GPU: exactly the exhaustive ranking (same kernel, so the same
//! numbers), the same neighbours as the CPU, also with long references (up to 2000
//! frames, past lavapipe's loop limit) among short ones, and lower bounds that equal the
//! bound computed from its definition in the test (as the CPU mirror's do) and never
//! exceed the DTW cost.
mod common;

use common::*;
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{
    select_top_k, synthetic, Backend, DtwOptions, FrameCost, Pairs, TopK, Trajectories,
    ENVELOPE_BLOCK,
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

/// Top-k of `nq` queries against `nr` references (and a duplicate): wrist orientations, or
/// with `tail` quaternion + position frames (dim 7).
fn topk_case(gpu: &GpuBackend, seed: u64, nq: usize, nr: usize, tail: bool) {
    let cpu = CpuBackend::new();
    let mut rng = Rng::new(seed);
    let set = |rng: &mut Rng, n, lens| {
        if tail {
            quat_tail_set(rng, n, lens)
        } else {
            quat_set(rng, n, lens)
        }
    };
    let q = set(&mut rng, nq, 20..=64);
    let mut r = set(&mut rng, nr, 16..=70);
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
    topk_case(&gpu, 1, 3, 300, false);
    topk_case(&gpu, 2, 1, 77, false);
    topk_case(&gpu, 4, 2, 150, true);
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
    topk_case(&small, 3, 2, 400, false);
}

/// max(LB_Kim, LB_Keogh) of `q` against `r` written from its definition (see
/// `Backend::lower_bounds` and `engine::bounds`), in f64, straight from the frames with no
/// envelopes. LB_Kim: the cost of the first cells plus that of the last cells. LB_Keogh:
/// per query row, the cost to the min/max box of the reference frames in every
/// ENVELOPE_BLOCK-frame block that the row's band window |i − j| ≤ max(w, |n − m|)
/// touches (the whole reference without a band). For the quaternion cost, the quaternion
/// part (the first four values) of each reference frame is first negated where that brings
/// it closer to the previous (aligned) frame's, and a row costs the nearer of q and −q to
/// the box's quaternion part plus the tail's plain distance to the box.
fn reference_bound(q: &[f32], r: &[f32], dim: usize, opts: &DtwOptions) -> f64 {
    let (n, m) = (q.len() / dim, r.len() / dim);
    let quat = opts.cost == FrameCost::Quaternion;
    // Values compared up to sign.
    let nq = if quat { dim.min(4) } else { 0 };
    let frame = |x: &[f32], i: usize| -> Vec<f64> {
        x[i * dim..(i + 1) * dim]
            .iter()
            .map(|&v| v as f64)
            .collect()
    };
    let cost = |a: &[f64], b: &[f64]| {
        let sq = |s: f64, range: std::ops::Range<usize>| -> f64 {
            range.map(|d| (a[d] - s * b[d]).powi(2)).sum()
        };
        sq(1.0, 0..nq).min(sq(-1.0, 0..nq)) + sq(1.0, nq..dim)
    };
    let mut kim = cost(&frame(q, 0), &frame(r, 0));
    if n > 1 || m > 1 {
        kim += cost(&frame(q, n - 1), &frame(r, m - 1));
    }
    let mut refs: Vec<Vec<f64>> = (0..m).map(|j| frame(r, j)).collect();
    for j in 1..m {
        let dot: f64 = (0..nq).map(|d| refs[j - 1][d] * refs[j][d]).sum();
        if dot < 0.0 {
            refs[j][..nq].iter_mut().for_each(|v| *v = -*v);
        }
    }
    let boxed = |lo_f: usize, hi_f: usize| -> (Vec<f64>, Vec<f64>) {
        let lo = (0..dim)
            .map(|d| {
                (lo_f..=hi_f)
                    .map(|j| refs[j][d])
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let hi = (0..dim)
            .map(|d| {
                (lo_f..=hi_f)
                    .map(|j| refs[j][d])
                    .fold(f64::NEG_INFINITY, f64::max)
            })
            .collect();
        (lo, hi)
    };
    let to_box = |a: &[f64], lo: &[f64], hi: &[f64]| -> f64 {
        let excess = |x: f64, l: f64, h: f64| (l - x).max(x - h).max(0.0).powi(2);
        let pos: f64 = (0..nq).map(|d| excess(a[d], lo[d], hi[d])).sum();
        let neg: f64 = (0..nq).map(|d| excess(-a[d], lo[d], hi[d])).sum();
        let tail: f64 = (nq..dim).map(|d| excess(a[d], lo[d], hi[d])).sum();
        pos.min(neg) + tail
    };
    let whole = boxed(0, m - 1);
    let eb = ENVELOPE_BLOCK;
    let mut keogh = 0.0;
    for i in 0..n {
        let row = frame(q, i);
        let (lo, hi) = match opts.band {
            None => whole.clone(),
            Some(b) => {
                let w = (b as usize).max(n.abs_diff(m));
                let (jlo, jhi) = (i.saturating_sub(w), (i + w).min(m - 1));
                boxed(jlo / eb * eb, ((jhi / eb + 1) * eb).min(m) - 1)
            }
        };
        keogh += to_box(&row, &lo, &hi);
    }
    kim.max(keogh)
}

/// The reference bound of every query × reference pair, row-major.
fn reference_bounds(q: &Trajectories, r: &Trajectories, opts: &DtwOptions) -> Vec<f64> {
    (0..q.len())
        .flat_map(|a| (0..r.len()).map(move |b| reference_bound(q.get(a), r.get(b), q.dim(), opts)))
        .collect()
}

/// GPU lower bounds of `q` against the resident `gr` equal the bound computed from its
/// definition (1e-4 relative), as do the CPU mirror's, and never exceed the DTW cost.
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
    let want = reference_bounds(q, cr.trajectories(), opts);
    let d = cpu.dtw(q, cr, Pairs::Matrix, opts).unwrap();
    for k in 0..gl.len() {
        let w = want[k] as f32;
        assert!(
            close(gl[k], w, 1e-4, 1e-6) && close(cl[k], w, 1e-4, 1e-6),
            "seed {seed} {opts:?} pair {k}: gpu {} cpu {} reference {w}",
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
fn lower_bounds_match_their_definition_and_bound_dtw() {
    let Some(gpu) = test_backend() else { return };
    let cpu = CpuBackend::new();
    for seed in 0..5u64 {
        let mut rng = Rng::new(50 + seed);
        // Seeds 3 and 4: quaternion + position frames (dim 7).
        let (q, r) = if seed >= 3 {
            (
                quat_tail_set(&mut rng, 3, 1..=60),
                quat_tail_set(&mut rng, 45, 1..=60),
            )
        } else {
            (
                quat_set(&mut rng, 3, 1..=60),
                quat_set(&mut rng, 45, 1..=60),
            )
        };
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
fn lower_bounds_of_long_banded_pairs_are_exact() {
    // Wide windows over long trajectories: each row's box is the union of many envelope
    // blocks, far past lavapipe's 65,535 loop iterations per invocation; those bounds come
    // from the fallback (engine::bounds), the others from the kernel.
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
fn long_banded_bounds_without_the_fallback_meet_the_adapters_loop_limit() {
    // The same case with no fallback (a budget far past any limit), so every bound comes
    // from the kernel. Where QUIRKS lists a loop limit (lavapipe), the kernel alone must
    // get some of these bounds wrong, which is why the fallback exists and why the test
    // above does test it; elsewhere the kernel alone must get every bound right.
    let Some(gpu) = test_backend_with_budget(Some(50_000_000), None) else {
        return;
    };
    let seed = 3000;
    let (q, r) = long_bound_case(&mut Rng::new(seed));
    let opts = DtwOptions::new().cost(FrameCost::Quaternion).band(400);
    let gl = gpu
        .lower_bounds(&q, &gpu.upload(&r).unwrap(), &opts)
        .unwrap();
    let want = reference_bounds(&q, &r, &opts);
    let wrong: Vec<usize> = (0..gl.len())
        .filter(|&k| !close(gl[k], want[k] as f32, 1e-4, 1e-6))
        .collect();
    let adapter = &gpu.gpu().adapter().name;
    match loop_limit(gpu.gpu()) {
        Some(limit) => assert!(
            !wrong.is_empty(),
            "seed {seed}: {adapter} (loop limit {limit} in QUIRKS) finished every long bound"
        ),
        None => assert!(
            wrong.is_empty(),
            "seed {seed}: {adapter} (no loop limit in QUIRKS) got pairs {wrong:?} wrong"
        ),
    }
}
