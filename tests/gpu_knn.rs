//! Batched k nearest neighbours: the GPU kernel against its CPU mirror and both against an
//! independent brute-force reference (f64 distances, full sort by (distance, index)) on
//! seeded random points — dimensions 1 to 128 (the maximum), k from 1 to 64, k larger
//! than the reference set, exact ties, group exclusion, empty sets, chunking forced by
//! lowered limits, a lowered loop budget, a set that needs many dispatches at the
//! default budget, a raised budget, and bad inputs.
//!
//! Tolerances: a reported distance is within `REL` (relative) + `ABS` of the exact one
//! (an f32 sum of at most 128 non-negative squares is within about (128/4 + 4)·2⁻²⁴ ≈
//! 2.2e-6 of it), and so is the distance at every rank; indices agree except where two
//! references are that close to each other (a tie within rounding). On integer-valued
//! points every distance is exact, and answers must agree bit for bit, ties included.
mod common;

use common::*;
use fmgpu::backend::{AnyBackend, AnyPointRefs};
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{Backend, EngineError, Neighbor, PointSet, Points, MAX_KNN_K, MAX_POINT_DIM};
use fmgpu::gpu::GpuBackend;
use fmgpu::rng::Rng;

const REL: f64 = 1e-5;
const ABS: f64 = 1e-6;

fn gaussian(rng: &mut Rng, n: usize, dim: usize) -> Points {
    let data = (0..n * dim).map(|_| rng.normal() as f32).collect();
    Points::from_vec(dim, data).unwrap_or_else(|e| panic!("{e}"))
}

fn exact_distance(q: &[f32], r: &[f32]) -> f64 {
    q.iter()
        .zip(r)
        .map(|(&a, &b)| (a as f64 - b as f64).powi(2))
        .sum()
}

/// The brute-force answer: every qualifying reference ranked by (f64 distance, index).
fn brute_force(
    queries: &Points,
    refs: &Points,
    groups: &[u32],
    k: usize,
    exclude: Option<&[u32]>,
) -> Vec<Vec<(f64, u32)>> {
    (0..queries.len())
        .map(|q| {
            let mut all: Vec<(f64, u32)> = (0..refs.len())
                .filter(|&r| exclude.is_none_or(|e| e[q] != groups[r]))
                .map(|r| (exact_distance(queries.row(q), refs.row(r)), r as u32))
                .collect();
            all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            all.truncate(k);
            all
        })
        .collect()
}

fn near(a: f64, b: f64) -> bool {
    (a - b).abs() <= REL * a.abs().max(b.abs()) + ABS
}

/// `got` against the brute-force answer, query by query (the `which` queries only).
#[allow(clippy::too_many_arguments)]
fn check_against_brute_force(
    seed: u64,
    what: &str,
    got: &[Vec<Neighbor>],
    queries: &Points,
    refs: &Points,
    groups: &[u32],
    k: usize,
    exclude: Option<&[u32]>,
    which: impl Iterator<Item = usize>,
) {
    assert_eq!(got.len(), queries.len(), "seed {seed} {what}: query count");
    let subset: Vec<usize> = which.collect();
    let sub_q = Points::from_vec(
        queries.dim(),
        subset
            .iter()
            .flat_map(|&q| queries.row(q).to_vec())
            .collect(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let sub_ex: Option<Vec<u32>> = exclude.map(|e| subset.iter().map(|&q| e[q]).collect());
    let want = brute_force(&sub_q, refs, groups, k, sub_ex.as_deref());
    for (&q, want) in subset.iter().zip(&want) {
        let got = &got[q];
        let at = format!("seed {seed} {what} query {q}");
        assert_eq!(got.len(), want.len(), "{at}: neighbour count");
        let mut seen = std::collections::HashSet::new();
        for (j, (n, &(wd, wi))) in got.iter().zip(want).enumerate() {
            let r = n.index as usize;
            assert!(r < refs.len(), "{at} rank {j}: index {r} out of range");
            assert!(seen.insert(r), "{at} rank {j}: index {r} twice");
            assert!(
                exclude.is_none_or(|e| e[q] != groups[r]),
                "{at} rank {j}: index {r} is of the excluded group"
            );
            let true_d = exact_distance(queries.row(q), refs.row(r));
            let d = n.distance as f64;
            assert!(
                near(d, true_d),
                "{at} rank {j}: index {r} reported {d}, exactly {true_d}"
            );
            assert!(
                near(d, wd),
                "{at} rank {j}: distance {d} (index {r}), brute force {wd} (index {wi})"
            );
            if r as u32 != wi {
                assert!(
                    near(true_d, wd),
                    "{at} rank {j}: index {r} instead of {wi}, not a tie ({true_d} vs {wd})"
                );
            }
            if j > 0 {
                let p = &got[j - 1];
                assert!(
                    (p.distance, p.index) < (n.distance, n.index),
                    "{at} rank {j}: not sorted by (distance, index): {p:?} then {n:?}"
                );
            }
        }
    }
}

/// The GPU's answers against the CPU mirror's: the same count per query, distances within
/// the tolerance at every rank, the same indices except at ties within it.
fn check_same_answers(seed: u64, what: &str, gpu: &[Vec<Neighbor>], cpu: &[Vec<Neighbor>]) {
    assert_eq!(gpu.len(), cpu.len(), "seed {seed} {what}: query count");
    for (q, (g, c)) in gpu.iter().zip(cpu).enumerate() {
        assert_eq!(g.len(), c.len(), "seed {seed} {what} query {q}: count");
        for (j, (a, b)) in g.iter().zip(c).enumerate() {
            // Different indices at a rank are a tie: their distances are that close.
            assert!(
                near(a.distance as f64, b.distance as f64),
                "seed {seed} {what} query {q} rank {j}: gpu {a:?} cpu {b:?}"
            );
        }
    }
}

fn check_same_bits(seed: u64, what: &str, a: &[Vec<Neighbor>], b: &[Vec<Neighbor>]) {
    assert_eq!(a.len(), b.len(), "seed {seed} {what}: query count");
    for (q, (x, y)) in a.iter().zip(b).enumerate() {
        let bits = |v: &[Neighbor]| -> Vec<(u32, u32)> {
            v.iter().map(|n| (n.index, n.distance.to_bits())).collect()
        };
        assert_eq!(bits(x), bits(y), "seed {seed} {what} query {q}");
    }
}

/// One case on both backends: CPU against brute force, GPU against both.
#[allow(clippy::too_many_arguments)]
fn run_case(
    gpu: Option<&GpuBackend>,
    seed: u64,
    what: &str,
    queries: &Points,
    refs: &Points,
    groups: &[u32],
    k: usize,
    exclude: Option<&[u32]>,
) -> Vec<Vec<Neighbor>> {
    let cpu = CpuBackend::new();
    let c = cpu
        .knn(
            queries,
            &cpu.upload_points(refs, groups).unwrap(),
            k,
            exclude,
        )
        .unwrap();
    let all = 0..queries.len();
    check_against_brute_force(
        seed,
        &format!("{what} cpu"),
        &c,
        queries,
        refs,
        groups,
        k,
        exclude,
        all.clone(),
    );
    if let Some(gpu) = gpu {
        let g = gpu
            .knn(
                queries,
                &gpu.upload_points(refs, groups).unwrap(),
                k,
                exclude,
            )
            .unwrap();
        check_against_brute_force(
            seed,
            &format!("{what} gpu"),
            &g,
            queries,
            refs,
            groups,
            k,
            exclude,
            all,
        );
        check_same_answers(seed, what, &g, &c);
    }
    c
}

#[test]
fn random_points_match_the_mirror_and_brute_force() {
    let gpu = test_backend();
    let seed = 1000;
    let mut rng = Rng::new(seed);
    for (case, dim) in [1usize, 2, 3, 4, 5, 7, 24, 48, 96, 127, MAX_POINT_DIM]
        .into_iter()
        .enumerate()
    {
        // Counts that are not multiples of a workgroup or a tile; k from 1 to the maximum.
        let nq = 1 + rng.below(90);
        let nr = 1 + rng.below(700);
        let k = match case % 3 {
            0 => 1,
            1 => MAX_KNN_K,
            _ => 1 + rng.below(MAX_KNN_K),
        };
        let q = gaussian(&mut rng, nq, dim);
        let r = gaussian(&mut rng, nr, dim);
        let groups = vec![0u32; nr];
        let what = format!("dim {dim}, {nq} x {nr}, k {k}");
        run_case(gpu.as_ref(), seed, &what, &q, &r, &groups, k, None);
    }
}

#[test]
fn k_larger_than_the_reference_set_returns_them_all() {
    let gpu = test_backend();
    let seed = 1001;
    let mut rng = Rng::new(seed);
    let q = gaussian(&mut rng, 9, 6);
    let r = gaussian(&mut rng, 5, 6);
    for k in [5usize, 6, MAX_KNN_K] {
        let c = run_case(
            gpu.as_ref(),
            seed,
            &format!("k {k}"),
            &q,
            &r,
            &[0; 5],
            k,
            None,
        );
        assert!(c.iter().all(|n| n.len() == 5), "seed {seed} k {k}");
    }
}

/// Points on a small integer grid: every distance is a small integer, exact in f32 in any
/// order of summation, so the many equal distances must be ordered by index on both
/// backends exactly as the brute force orders them.
#[test]
fn ties_are_broken_by_index() {
    let gpu = test_backend();
    let seed = 1002;
    let mut rng = Rng::new(seed);
    for dim in [1usize, 3, 9] {
        let grid = |rng: &mut Rng, n: usize| {
            let data = (0..n * dim).map(|_| rng.below(3) as f32).collect();
            Points::from_vec(dim, data).unwrap()
        };
        let q = grid(&mut rng, 40);
        let r = grid(&mut rng, 300);
        let groups: Vec<u32> = (0..300).map(|i| i % 4).collect();
        let exclude: Vec<u32> = (0..40).map(|i| i % 5).collect();
        for (k, ex) in [(1, None), (17, None), (MAX_KNN_K, Some(&exclude[..]))] {
            let what = format!("dim {dim} k {k} exclude {}", ex.is_some());
            let c = run_case(gpu.as_ref(), seed, &what, &q, &r, &groups, k, ex);
            let want = brute_force(&q, &r, &groups, k, ex);
            for (qi, (got, want)) in c.iter().zip(&want).enumerate() {
                let got: Vec<(f64, u32)> =
                    got.iter().map(|n| (n.distance as f64, n.index)).collect();
                assert_eq!(&got, want, "seed {seed} {what} query {qi}");
            }
            if let Some(gpu) = &gpu {
                let g = gpu
                    .knn(&q, &gpu.upload_points(&r, &groups).unwrap(), k, ex)
                    .unwrap();
                check_same_bits(seed, &what, &g, &c);
            }
        }
    }
}

#[test]
fn exclusion_skips_the_queries_own_group() {
    let gpu = test_backend();
    let seed = 1003;
    let mut rng = Rng::new(seed);
    let dim = 24;
    // Seven "takes"; each query is a slightly moved copy of a reference, so without
    // exclusion its nearest neighbour is in its own take.
    let r = gaussian(&mut rng, 420, dim);
    let groups: Vec<u32> = (0..420).map(|i| (i / 60) as u32).collect();
    let picks: Vec<usize> = (0..50).map(|_| rng.below(420)).collect();
    let q = Points::from_vec(
        dim,
        picks
            .iter()
            .flat_map(|&p| {
                r.row(p)
                    .iter()
                    .map(|v| v + 0.01 * rng.normal() as f32)
                    .collect::<Vec<_>>()
            })
            .collect(),
    )
    .unwrap();
    let own: Vec<u32> = picks.iter().map(|&p| groups[p]).collect();
    let k = 8;
    let plain = run_case(gpu.as_ref(), seed, "no exclusion", &q, &r, &groups, k, None);
    let held = run_case(
        gpu.as_ref(),
        seed,
        "own take held out",
        &q,
        &r,
        &groups,
        k,
        Some(&own),
    );
    for (i, (p, h)) in plain.iter().zip(&held).enumerate() {
        assert_eq!(p[0].index as usize, picks[i], "seed {seed} query {i}");
        assert!(
            h.iter().all(|n| groups[n.index as usize] != own[i]),
            "seed {seed} query {i}"
        );
    }
    // A group nobody has changes nothing; excluding the only group leaves nothing.
    let absent = vec![99u32; q.len()];
    let same = run_case(
        gpu.as_ref(),
        seed,
        "absent group",
        &q,
        &r,
        &groups,
        k,
        Some(&absent),
    );
    check_same_bits(seed, "absent group", &same, &plain);
    let one_group = vec![5u32; r.len()];
    let all = vec![5u32; q.len()];
    let none = run_case(
        gpu.as_ref(),
        seed,
        "all excluded",
        &q,
        &r,
        &one_group,
        k,
        Some(&all),
    );
    assert!(none.iter().all(Vec::is_empty));
}

#[test]
fn empty_query_and_reference_sets() {
    let gpu = test_backend();
    let mut rng = Rng::new(1004);
    let some = gaussian(&mut rng, 4, 3);
    let none = Points::new(3).unwrap();
    let cpu = CpuBackend::new();
    let backends: Vec<AnyBackend> = [Some(AnyBackend::Cpu(cpu))]
        .into_iter()
        .chain([gpu.map(AnyBackend::Gpu)])
        .flatten()
        .collect();
    for b in &backends {
        let refs = b.upload_points(&some, &[0; 4]).unwrap();
        let empty = b.upload_points(&none, &[]).unwrap();
        assert!(empty.is_empty());
        assert!(b.knn(&none, &refs, 3, None).unwrap().is_empty());
        assert!(b.knn(&none, &refs, 3, Some(&[])).unwrap().is_empty());
        assert_eq!(
            b.knn(&some, &empty, 3, None).unwrap(),
            vec![Vec::<Neighbor>::new(); 4],
            "{}",
            b.name()
        );
    }
}

#[test]
fn bad_inputs_are_clear_errors() {
    let gpu = test_backend();
    let cpu = CpuBackend::new();
    let msg = |e: EngineError| e.to_string();
    assert!(msg(Points::new(0).unwrap_err()).contains("1..=128, got 0"));
    assert!(msg(Points::new(MAX_POINT_DIM + 1).unwrap_err()).contains("got 129"));
    let e = msg(Points::from_vec(3, vec![0.0; 7]).unwrap_err());
    assert!(e.contains("7 values") && e.contains("3-dimensional"), "{e}");
    let e = msg(Points::from_vec(3, vec![0.0, 1.0, 2.0, 3.0, f32::NAN, 5.0]).unwrap_err());
    assert!(e.contains("value 1 of point 1 is NaN"), "{e}");
    let mut p = Points::new(2).unwrap();
    p.push(&[1.0, 2.0]).unwrap();
    let e = msg(p.push(&[f32::INFINITY, 0.0]).unwrap_err());
    assert!(e.contains("value 0 of point 1 is inf"), "{e}");
    let e = msg(p.push(&[1.0]).unwrap_err());
    assert!(
        e.contains("point 1 has 1 values") && e.contains("2 per point"),
        "{e}"
    );
    assert_eq!(p.len(), 1, "a rejected point is not added");

    let mut rng = Rng::new(1005);
    let r = gaussian(&mut rng, 10, 4);
    let q = gaussian(&mut rng, 3, 4);
    let q5 = gaussian(&mut rng, 3, 5);
    let backends: Vec<AnyBackend> = [Some(AnyBackend::Cpu(cpu))]
        .into_iter()
        .chain([gpu.clone().map(AnyBackend::Gpu)])
        .flatten()
        .collect();
    for b in &backends {
        let e = msg(b.upload_points(&r, &[0; 9]).err().expect("group count"));
        assert!(e.contains("9 groups for 10 points"), "{}: {e}", b.name());
        let refs = b.upload_points(&r, &[0; 10]).unwrap();
        let e = msg(b.knn(&q5, &refs, 3, None).unwrap_err());
        assert!(e.contains("5 dimensions") && e.contains("have 4"), "{e}");
        for k in [0, MAX_KNN_K + 1] {
            let e = msg(b.knn(&q, &refs, k, None).unwrap_err());
            assert!(e.contains(&format!("k must be 1..=64, got {k}")), "{e}");
        }
        let e = msg(b.knn(&q, &refs, 3, Some(&[0, 1])).unwrap_err());
        assert!(e.contains("2 excluded groups for 3 queries"), "{e}");
    }
    if let Some(gpu) = gpu {
        // A set resident on one backend cannot be searched on another ...
        let any_gpu = AnyBackend::Gpu(gpu.clone());
        let cpu_refs = AnyBackend::Cpu(CpuBackend::new())
            .upload_points(&r, &[0; 10])
            .unwrap();
        assert!(matches!(cpu_refs, AnyPointRefs::Cpu(_)));
        let e = any_gpu.knn(&q, &cpu_refs, 3, None).unwrap_err();
        assert!(matches!(e, EngineError::BackendMismatch { .. }), "{e}");
        // ... nor on another GPU context.
        let other = test_backend_with_budget(None, None).expect("a second context");
        let refs = other.upload_points(&r, &[0; 10]).unwrap();
        let e = msg(gpu.knn(&q, &refs, 3, None).unwrap_err());
        assert!(e.contains("different GPU context"), "{e}");
    }
}

#[test]
fn lowered_limits_chunk_queries_and_references() {
    let Some(full) = test_backend() else { return };
    // 80 KiB buffers and bindings and 7 × 7 workgroups per dispatch: the references span
    // several buffers (one 64 KiB window each), the queries several chunks, and the grid
    // is two-dimensional with overshoot.
    let bytes = 80 * 1024;
    let Some(small) = test_gpu_limited(bytes).map(GpuBackend::with_gpu) else {
        return;
    };
    let seed = 1006;
    let mut rng = Rng::new(seed);
    for (dim, k) in [(5usize, 6usize), (48, 3)] {
        let (nq, nr) = (1700, 9000);
        let q = gaussian(&mut rng, nq, dim);
        let r = gaussian(&mut rng, nr, dim);
        let groups: Vec<u32> = (0..nr as u32).map(|i| i % 3).collect();
        let exclude: Vec<u32> = (0..nq as u32).map(|i| i % 3).collect();
        let refs = small.upload_points(&r, &groups).unwrap();
        assert!(refs.part_count() >= 3, "{} parts", refs.part_count());
        let plan = small.knn_plan(nq, &refs, k).unwrap();
        assert!(plan.query_chunk < nq, "{plan:?}");
        for ex in [None, Some(&exclude[..])] {
            let what = format!("dim {dim} k {k} exclude {}", ex.is_some());
            let got = small.knn(&q, &refs, k, ex).unwrap();
            let base = full
                .knn(&q, &full.upload_points(&r, &groups).unwrap(), k, ex)
                .unwrap();
            check_same_bits(seed, &what, &got, &base);
            check_against_brute_force(seed, &what, &got, &q, &r, &groups, k, ex, 0..nq);
        }
    }
}

#[test]
fn a_lowered_loop_budget_changes_no_bit() {
    let Some(full) = test_backend() else { return };
    let seed = 1007;
    let mut rng = Rng::new(seed);
    let (nq, nr, dim, k) = (70, 3000, 20, 12);
    let q = gaussian(&mut rng, nq, dim);
    let r = gaussian(&mut rng, nr, dim);
    let groups: Vec<u32> = (0..nr as u32).map(|i| i / 100).collect();
    let exclude: Vec<u32> = (0..nq as u32).map(|i| i % 30).collect();
    let refs = full.upload_points(&r, &groups).unwrap();
    let base = full.knn(&q, &refs, k, Some(&exclude)).unwrap();
    check_against_brute_force(
        seed,
        "base",
        &base,
        &q,
        &r,
        &groups,
        k,
        Some(&exclude),
        0..nq,
    );
    let windows = full.knn_plan(nq, &refs, k).unwrap().dispatches;
    // 1 step: one mask of 32 references per dispatch; 2,000: a few masks; a 2 × 2 grid
    // holds one workgroup of queries per dispatch, and overshoots.
    for (budget, grid) in [(1u32, None), (2000, None), (2000, Some(2u32))] {
        let Some(small) = test_backend_with_budget(Some(budget), grid) else {
            return;
        };
        let refs = small.upload_points(&r, &groups).unwrap();
        let plan = small.knn_plan(nq, &refs, k).unwrap();
        let what = format!("budget {budget} grid {grid:?}: {plan:?}");
        assert!(plan.dispatches > 2 * windows, "{what}");
        let got = small.knn(&q, &refs, k, Some(&exclude)).unwrap();
        check_same_bits(seed, &what, &got, &base);
    }
}

/// At the default budget a dispatch walks one window of references (341 points of 48
/// values); this set needs many, so the heaps resumed between dispatches and the step count
/// of a full window are both exercised on the real limit.
#[test]
fn a_set_needing_many_dispatches_at_the_default_budget() {
    let Some(gpu) = test_backend() else { return };
    let seed = 1008;
    let mut rng = Rng::new(seed);
    let (nq, nr, dim, k) = (300, 20_000, 48, MAX_KNN_K);
    let q = gaussian(&mut rng, nq, dim);
    let r = gaussian(&mut rng, nr, dim);
    let groups: Vec<u32> = (0..nr as u32).map(|i| i / 500).collect();
    let exclude: Vec<u32> = (0..nq as u32).map(|i| i % 40).collect();
    let refs = gpu.upload_points(&r, &groups).unwrap();
    let plan = gpu.knn_plan(nq, &refs, k).unwrap();
    assert!(plan.dispatches >= 50, "{plan:?}");
    let got = gpu.knn(&q, &refs, k, Some(&exclude)).unwrap();
    let cpu = CpuBackend::new();
    let c = cpu
        .knn(
            &q,
            &cpu.upload_points(&r, &groups).unwrap(),
            k,
            Some(&exclude),
        )
        .unwrap();
    check_same_answers(seed, "many dispatches", &got, &c);
    let every = (0..nq).step_by(7);
    check_against_brute_force(
        seed,
        "many dispatches",
        &got,
        &q,
        &r,
        &groups,
        k,
        Some(&exclude),
        every,
    );
}

/// A dispatch never walks more than one window of references (at most 4,096 points, some
/// 47,000 loop steps at worst), so even a budget far past lavapipe's limit of 65,535 steps
/// gives right answers (the probe's own test, in gpu::knn, makes the driver cut it short).
#[test]
fn a_raised_loop_budget_is_still_bounded_by_the_window() {
    let Some(gpu) = test_backend_with_budget(Some(50_000_000), None) else {
        return;
    };
    let seed = 1009;
    let mut rng = Rng::new(seed);
    let q = gaussian(&mut rng, 8, 1);
    let r = gaussian(&mut rng, 20_000, 1);
    let groups = vec![0u32; r.len()];
    let refs = gpu.upload_points(&r, &groups).unwrap();
    let plan = gpu.knn_plan(q.len(), &refs, MAX_KNN_K).unwrap();
    assert_eq!(plan.span, 4096, "{plan:?}");
    let got = gpu.knn(&q, &refs, MAX_KNN_K, None).unwrap();
    check_against_brute_force(
        seed,
        "unbounded",
        &got,
        &q,
        &r,
        &groups,
        MAX_KNN_K,
        None,
        0..8,
    );
}

#[test]
fn points_accessors() {
    let p = Points::from_vec(2, vec![1.0, 2.0, 3.0, 4.0]).unwrap();
    assert_eq!((p.len(), p.dim(), p.is_empty()), (2, 2, false));
    assert_eq!(p.row(1), &[3.0, 4.0]);
    assert!(p.row(2).is_empty());
    assert_eq!(p.data(), &[1.0, 2.0, 3.0, 4.0]);
    let e = Points::new(7).unwrap();
    assert_eq!((e.len(), e.is_empty()), (0, true));
}
