//! The CPU DTW (the reference the GPU is checked against) against a hand-computed example
//! and an independent naive O(n·m) implementation written here, plus the contracts of
//! bounded DTW, lower bounds, warping paths and top-k retrieval.
mod common;

use common::*;
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{
    select_top_k, Backend, DtwOptions, EngineError, FrameCost, InputError, Pairs, Trajectories,
};
use fmgpu::rng::Rng;

/// One frame's cost in f64, from the definition: squared Euclidean, or for the quaternion
/// cost the first four values compared up to sign plus the rest compared plainly.
fn naive_cost(a: &[f32], b: &[f32], cost: FrameCost) -> f64 {
    let sq = |a: &[f32], b: &[f32], sign: f64| -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (*x as f64 - sign * *y as f64).powi(2))
            .sum()
    };
    match cost {
        FrameCost::SquaredEuclidean => sq(a, b, 1.0),
        FrameCost::Quaternion => {
            let k = a.len().min(4);
            let (aq, at) = a.split_at(k);
            let (bq, bt) = b.split_at(k);
            sq(aq, bq, 1.0).min(sq(aq, bq, -1.0)) + sq(at, bt, 1.0)
        }
    }
}

/// Textbook DTW in f64 over the full matrix, with the band rule written out directly.
fn naive(q: &[f32], r: &[f32], dim: usize, opts: &DtwOptions) -> f64 {
    let n = q.len() / dim;
    let m = r.len() / dim;
    let cost = |i: usize, j: usize| -> f64 {
        naive_cost(
            &q[i * dim..(i + 1) * dim],
            &r[j * dim..(j + 1) * dim],
            opts.cost,
        )
    };
    let allowed = |i: usize, j: usize| match opts.band {
        None => true,
        Some(w) => {
            (i as i64 - j as i64).unsigned_abs()
                <= (w as u64).max((n as i64 - m as i64).unsigned_abs())
        }
    };
    let mut d = vec![vec![f64::INFINITY; m + 1]; n + 1];
    d[0][0] = 0.0;
    for i in 1..=n {
        for j in 1..=m {
            if allowed(i - 1, j - 1) {
                d[i][j] = cost(i - 1, j - 1) + d[i - 1][j].min(d[i][j - 1]).min(d[i - 1][j - 1]);
            }
        }
    }
    let raw = d[n][m];
    if opts.normalize {
        raw / n as f64
    } else {
        raw
    }
}

fn one_d(values: &[&[f32]]) -> Trajectories {
    Trajectories::from_slices(1, values.iter().copied()).expect("valid 1-D set")
}

#[test]
fn hand_computed_example() {
    // q = (0, 1, 2), r = (0, 2), squared differences:
    //        r0=0  r1=2
    //  q0=0    0     4        D = 0  4
    //  q1=1    1     1            1  1
    //  q2=2    4     0            5  1   → DTW = 1, path (0,0) (1,0) (2,1)
    let cpu = CpuBackend::new();
    let q = one_d(&[&[0.0, 1.0, 2.0]]);
    let refs = cpu.upload(&one_d(&[&[0.0, 2.0]])).unwrap();
    let opts = DtwOptions::new();
    assert_eq!(cpu.dtw(&q, &refs, Pairs::Matrix, &opts).unwrap(), vec![1.0]);
    let norm = opts.normalize(true);
    assert_eq!(
        cpu.dtw(&q, &refs, Pairs::Matrix, &norm).unwrap(),
        vec![1.0 / 3.0]
    );
    let path = cpu.warping_paths(&q, &refs, &[(0, 0)], &opts).unwrap();
    // At (2,1) the diagonal (1,0) and (1,1) both hold 1: the tie goes to the diagonal.
    assert_eq!(path[0].cells, vec![(0, 0), (1, 0), (2, 1)]);
    assert_eq!(path[0].distance, 1.0);
}

#[test]
fn band_example() {
    // Equal lengths and band 0: only the diagonal, so the shifted spike costs twice.
    let cpu = CpuBackend::new();
    let q = one_d(&[&[0.0, 0.0, 0.0, 0.0, 5.0]]);
    let refs = cpu.upload(&one_d(&[&[5.0, 0.0, 0.0, 0.0, 0.0]])).unwrap();
    let banded = cpu
        .dtw(&q, &refs, Pairs::Matrix, &DtwOptions::new().band(0))
        .unwrap();
    assert_eq!(banded, vec![50.0]);
    // Unbanded, (0,0) and (4,4) still lie on every path and cost 25 each; every other
    // cell of the cheapest path pairs two zeros: also 50.
    let free = cpu
        .dtw(&q, &refs, Pairs::Matrix, &DtwOptions::new())
        .unwrap();
    assert_eq!(free, vec![50.0]);
    // Shifting the reference's spike to the end makes the unbanded warp free except for
    // the first cell, while band 0 still pays both spikes.
    let late = cpu.upload(&one_d(&[&[0.0, 0.0, 0.0, 5.0, 5.0]])).unwrap();
    assert_eq!(
        cpu.dtw(&q, &late, Pairs::Matrix, &DtwOptions::new())
            .unwrap(),
        vec![0.0]
    );
    assert_eq!(
        cpu.dtw(&q, &late, Pairs::Matrix, &DtwOptions::new().band(0))
            .unwrap(),
        vec![25.0]
    );
    // Lengths 2 and 5 with band 0: widened to |5 − 2| = 3, so a path exists.
    let short = one_d(&[&[0.0, 5.0]]);
    let d = cpu
        .dtw(&short, &refs, Pairs::Matrix, &DtwOptions::new().band(0))
        .unwrap();
    assert!(d[0].is_finite());
    assert_eq!(
        d[0] as f64,
        naive(
            short.get(0),
            refs.trajectories().get(0),
            1,
            &DtwOptions::new().band(0)
        )
    );
}

#[test]
fn quaternion_cost_ignores_sign() {
    let cpu = CpuBackend::new();
    let mut rng = Rng::new(11);
    let a = quat_set(&mut rng, 1, 20..=20);
    let neg: Vec<f32> = a.get(0).iter().map(|v| -v).collect();
    let b = Trajectories::from_slices(4, [neg.as_slice()]).unwrap();
    let refs = cpu.upload(&b).unwrap();
    let q = cpu
        .dtw(
            &a,
            &refs,
            Pairs::Matrix,
            &DtwOptions::new().cost(FrameCost::Quaternion),
        )
        .unwrap();
    assert_eq!(q, vec![0.0]);
    let e = cpu
        .dtw(&a, &refs, Pairs::Matrix, &DtwOptions::new())
        .unwrap();
    assert!(
        e[0] > 1.0,
        "squared Euclidean sees q and −q as far apart: {}",
        e[0]
    );
}

#[test]
fn quaternion_tail_cost_by_hand() {
    // a = (q; p), b = (−q rotated a little; p + (0.1, 0, −0.2)): the quaternion part costs
    // |a_q + b_q|² (the nearer sign), the tail |Δp|² plainly.
    let a = [0.5f32, 0.5, 0.5, 0.5, 1.0, 2.0, 3.0];
    let b = [-0.5f32, -0.5, -0.7, -0.1, 1.1, 2.0, 2.8];
    // a_q + b_q = (0, 0, −0.2, 0.4): 0.04 + 0.16 = 0.2; a_q − b_q = (1, 1, 1.2, 0.6): 3.8.
    // Tail: 0.01 + 0 + 0.04 = 0.05.
    let c = FrameCost::Quaternion.between(&a, &b);
    assert!((c - 0.25).abs() < 1e-6, "{c}");
    // Squared Euclidean over all seven: 3.8 + 0.05.
    let e = FrameCost::SquaredEuclidean.between(&a, &b);
    assert!((e - 3.85).abs() < 1e-5, "{e}");
    // Four values: the old quaternion cost exactly.
    assert!((FrameCost::Quaternion.between(&a[..4], &b[..4]) - 0.2).abs() < 1e-6);
}

#[test]
fn flipping_a_quaternion_part_changes_no_cost() {
    // Frame by frame, DTW, lower bounds and paths: a frame's cost is the same, bit for bit,
    // when the sign of its quaternion part flips (−x ± y = −(x ∓ y) exactly in floats);
    // flipping the tail's sign is a different frame.
    let cpu = CpuBackend::new();
    let seed = 12;
    let mut rng = Rng::new(seed);
    let q = quat_tail_set(&mut rng, 3, 1..=40);
    let r = quat_tail_set(&mut rng, 20, 1..=40);
    let rq = flip_quaternion_parts(&r, &mut |_, _| rng.below(2) == 0);
    let qq = flip_quaternion_parts(&q, &mut |_, _| rng.below(2) == 0);
    for (a, b) in r.data().chunks(7).zip(rq.data().chunks(7)) {
        let z = q.get(0);
        assert_eq!(
            FrameCost::Quaternion.between(&z[..7], a).to_bits(),
            FrameCost::Quaternion.between(&z[..7], b).to_bits(),
            "seed {seed}"
        );
    }
    let mut tail_flipped = r.get(0).to_vec();
    tail_flipped[4] = -tail_flipped[4] + 0.5;
    assert_ne!(
        FrameCost::Quaternion.between(&r.get(0)[..7], &tail_flipped[..7]),
        0.0,
        "the tail is compared plainly"
    );
    let (refs, flipped) = (cpu.upload(&r).unwrap(), cpu.upload(&rq).unwrap());
    for opts in [
        DtwOptions::new().cost(FrameCost::Quaternion),
        DtwOptions::new().cost(FrameCost::Quaternion).band(3),
    ] {
        let d = cpu.dtw(&q, &refs, Pairs::Matrix, &opts).unwrap();
        let df = cpu.dtw(&qq, &flipped, Pairs::Matrix, &opts).unwrap();
        assert_eq!(d, df, "seed {seed} {opts:?}: DTW changed with the signs");
        // The bounds see sign-aligned envelopes of either set: valid for both.
        let lb = cpu.lower_bounds(&qq, &flipped, &opts).unwrap();
        for (k, (l, x)) in lb.iter().zip(&d).enumerate() {
            assert!(*l <= *x * (1.0 + 1e-5), "seed {seed} pair {k}: {l} > {x}");
        }
        let pairs: Vec<(u32, u32)> = (0..3).flat_map(|a| (0..20).map(move |b| (a, b))).collect();
        let p = cpu.warping_paths(&q, &refs, &pairs, &opts).unwrap();
        let pf = cpu.warping_paths(&qq, &flipped, &pairs, &opts).unwrap();
        assert_eq!(p, pf, "seed {seed} {opts:?}: paths changed with the signs");
    }
    // Under the plain cost, the same flips do change the distances.
    let e = cpu
        .dtw(&q, &refs, Pairs::Matrix, &DtwOptions::new())
        .unwrap();
    let ef = cpu
        .dtw(&qq, &flipped, Pairs::Matrix, &DtwOptions::new())
        .unwrap();
    assert_ne!(e, ef);
}

#[test]
fn matches_naive_reference() {
    let cpu = CpuBackend::new();
    for seed in 0..52u64 {
        let mut rng = Rng::new(seed);
        // Seeds 40 on: quaternion + position frames (dim 7) under the quaternion cost.
        let tail = seed >= 40;
        let dim = if tail {
            7
        } else {
            [1, 2, 3, 4, 5, 8, 13, 16][rng.below(8)]
        };
        let (q, r) = if tail {
            (
                quat_tail_set(&mut rng, 3, 1..=30),
                quat_tail_set(&mut rng, 5, 1..=30),
            )
        } else {
            (
                walk_set(&mut rng, 3, dim, 1..=30),
                walk_set(&mut rng, 5, dim, 1..=30),
            )
        };
        let refs = cpu.upload(&r).unwrap();
        let band = [None, Some(0), Some(2), Some(7)][rng.below(4)];
        let cost = if !tail && rng.below(2) == 0 {
            FrameCost::SquaredEuclidean
        } else {
            FrameCost::Quaternion
        };
        let opts = DtwOptions {
            cost,
            band,
            normalize: rng.below(2) == 0,
        };
        let got = cpu.dtw(&q, &refs, Pairs::Matrix, &opts).unwrap();
        for qi in 0..q.len() {
            for ri in 0..r.len() {
                let want = naive(q.get(qi), r.get(ri), dim, &opts);
                let g = got[qi * r.len() + ri] as f64;
                // The single-pair row sweep gives the tile kernel's numbers exactly.
                let single = fmgpu::cpu::dtw::dtw_raw(
                    q.get(qi),
                    r.get(ri),
                    dim,
                    &opts,
                    f32::INFINITY,
                    &mut Default::default(),
                );
                assert_eq!(
                    opts.finish(single, q.frames_of(qi)),
                    got[qi * r.len() + ri],
                    "seed {seed}"
                );
                assert!(
                    (g - want).abs() <= 1e-5 * want.abs() + 1e-6,
                    "seed {seed} dim {dim} {opts:?} pair ({qi},{ri}): {g} vs naive {want}"
                );
            }
        }
    }
}

#[test]
fn pair_list_all_pairs_and_matrix_agree() {
    let cpu = CpuBackend::new();
    let mut rng = Rng::new(5);
    let set = quat_set(&mut rng, 9, 1..=25);
    let refs = cpu.upload(&set).unwrap();
    let opts = DtwOptions::new()
        .cost(FrameCost::Quaternion)
        .normalize(true);
    let full = cpu.dtw(&set, &refs, Pairs::Matrix, &opts).unwrap();
    let condensed = cpu.dtw_all_pairs(&refs, &opts).unwrap();
    let n = set.len();
    let mut k = 0;
    for i in 0..n {
        for j in i + 1..n {
            assert_eq!(condensed[k], full[i * n + j], "pair ({i},{j})");
            k += 1;
        }
    }
    assert_eq!(k, condensed.len());
    let pairs = [(3u32, 1u32), (0, 8), (3, 1), (8, 8)];
    let listed = cpu.dtw(&set, &refs, Pairs::List(&pairs), &opts).unwrap();
    for (&(q, r), d) in pairs.iter().zip(&listed) {
        assert_eq!(*d, full[q as usize * n + r as usize]);
    }
    assert_eq!(listed[3], 0.0, "a trajectory is at distance 0 from itself");
}

#[test]
fn bounded_dtw_is_exact_at_or_below_the_threshold() {
    let cpu = CpuBackend::new();
    let mut rng = Rng::new(21);
    let q = quat_set(&mut rng, 4, 10..=50);
    let r = quat_set(&mut rng, 30, 10..=50);
    let refs = cpu.upload(&r).unwrap();
    let opts = DtwOptions::new().cost(FrameCost::Quaternion);
    let full = cpu.dtw(&q, &refs, Pairs::Matrix, &opts).unwrap();
    let pairs: Vec<(u32, u32)> = (0..4).flat_map(|a| (0..30).map(move |b| (a, b))).collect();
    // Threshold per query: its median distance.
    let thr: Vec<f32> = (0..4)
        .map(|a| {
            let mut row = full[a * 30..(a + 1) * 30].to_vec();
            row.sort_by(f32::total_cmp);
            row[15]
        })
        .collect();
    let got = cpu.dtw_bounded(&q, &refs, &pairs, &thr, &opts).unwrap();
    let mut abandoned = 0;
    for (k, &(a, b)) in pairs.iter().enumerate() {
        let exact = full[a as usize * 30 + b as usize];
        if exact <= thr[a as usize] {
            assert_eq!(
                got[k], exact,
                "pair ({a},{b}) under the threshold must be exact"
            );
        } else {
            assert!(
                got[k] == exact || got[k] == f32::INFINITY,
                "pair ({a},{b}): {} vs {exact}",
                got[k]
            );
            abandoned += got[k].is_infinite() as usize;
        }
    }
    assert!(
        abandoned > 0,
        "some pairs far above the median should be abandoned"
    );
}

#[test]
fn lower_bounds_never_exceed_dtw() {
    let cpu = CpuBackend::new();
    for seed in 0..16u64 {
        let mut rng = Rng::new(100 + seed);
        // Every fourth seed: quaternion + position frames (dim 7).
        let (q, r) = if seed % 4 == 3 {
            (
                quat_tail_set(&mut rng, 4, 1..=60),
                quat_tail_set(&mut rng, 40, 1..=60),
            )
        } else {
            (
                quat_set(&mut rng, 4, 1..=60),
                quat_set(&mut rng, 40, 1..=60),
            )
        };
        let refs = cpu.upload(&r).unwrap();
        for opts in [
            DtwOptions::new().cost(FrameCost::Quaternion),
            DtwOptions::new().cost(FrameCost::Quaternion).band(4),
            DtwOptions::new().band(1),
            DtwOptions::new(),
        ] {
            let lb = cpu.lower_bounds(&q, &refs, &opts).unwrap();
            let d = cpu.dtw(&q, &refs, Pairs::Matrix, &opts).unwrap();
            let mut useful = 0;
            for (k, (l, x)) in lb.iter().zip(&d).enumerate() {
                assert!(
                    *l <= *x * (1.0 + 1e-5),
                    "seed {seed} {opts:?} pair {k}: bound {l} > dtw {x}"
                );
                useful += (*l > 0.1 * *x) as usize;
            }
            assert!(
                useful > lb.len() / 4,
                "seed {seed} {opts:?}: bounds are almost all trivial"
            );
        }
    }
}

#[test]
fn top_k_equals_exhaustive_ranking() {
    let cpu = CpuBackend::new();
    for seed in 0..8u64 {
        let mut rng = Rng::new(300 + seed);
        // Seeds 6 and 7: quaternion + position frames (dim 7).
        let (q, mut r) = if seed >= 6 {
            (
                quat_tail_set(&mut rng, 3, 20..=40),
                quat_tail_set(&mut rng, 120, 15..=45),
            )
        } else {
            (
                quat_set(&mut rng, 3, 20..=40),
                quat_set(&mut rng, 120, 15..=45),
            )
        };
        // Duplicates make exact ties, which must be broken by index like the exhaustive sort.
        let dup = r.get(7).to_vec();
        r.push(&dup).unwrap();
        let refs = cpu.upload(&r).unwrap();
        for opts in [
            DtwOptions::new()
                .cost(FrameCost::Quaternion)
                .normalize(true),
            DtwOptions::new().cost(FrameCost::Quaternion).band(5),
        ] {
            let full = cpu.dtw(&q, &refs, Pairs::Matrix, &opts).unwrap();
            for k in [1usize, 5, 17, 200] {
                let got = cpu.top_k(&q, &refs, k, &opts).unwrap();
                for qi in 0..q.len() {
                    let want = select_top_k(&full[qi * r.len()..(qi + 1) * r.len()], k);
                    assert_eq!(
                        got.neighbors[qi], want,
                        "seed {seed} {opts:?} k {k} query {qi}"
                    );
                }
                let s = got.stats;
                assert_eq!(s.pairs, (q.len() * r.len()) as u64);
                assert_eq!(s.pruned_by_bound + s.abandoned + s.completed, s.pairs);
                if k <= 5 {
                    assert!(
                        s.completed < s.pairs / 2,
                        "seed {seed} k {k}: pruning did nothing: {s:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn warping_paths_are_valid_and_cost_the_distance() {
    let cpu = CpuBackend::new();
    let mut rng = Rng::new(77);
    let cases = [
        (
            quat_set(&mut rng, 3, 1..=30),
            quat_set(&mut rng, 4, 1..=30),
            DtwOptions::new().cost(FrameCost::Quaternion),
        ),
        (
            quat_set(&mut rng, 3, 1..=30),
            quat_set(&mut rng, 4, 1..=30),
            DtwOptions::new().band(2),
        ),
        (
            quat_tail_set(&mut rng, 3, 1..=30),
            quat_tail_set(&mut rng, 4, 1..=30),
            DtwOptions::new().cost(FrameCost::Quaternion).band(5),
        ),
    ];
    for (q, r, opts) in cases {
        let refs = cpu.upload(&r).unwrap();
        let dim = q.dim();
        let pairs: Vec<(u32, u32)> = (0..3).flat_map(|a| (0..4).map(move |b| (a, b))).collect();
        let paths = cpu.warping_paths(&q, &refs, &pairs, &opts).unwrap();
        let d = cpu.dtw(&q, &refs, Pairs::List(&pairs), &opts).unwrap();
        for ((&(a, b), p), &dist) in pairs.iter().zip(&paths).zip(&d) {
            let (n, m) = (
                q.frames_of(a as usize) as u32,
                r.frames_of(b as usize) as u32,
            );
            assert_eq!(p.cells.first(), Some(&(0, 0)));
            assert_eq!(p.cells.last(), Some(&(n - 1, m - 1)));
            let w = opts.effective_band(n as usize, m as usize);
            let mut sum = 0.0f64;
            for win in p.cells.windows(2) {
                let (di, dj) = (win[1].0 - win[0].0, win[1].1 - win[0].1);
                assert!(
                    matches!((di, dj), (1, 0) | (0, 1) | (1, 1)),
                    "bad step {win:?}"
                );
            }
            for &(i, j) in &p.cells {
                if let Some(w) = w {
                    assert!(
                        i.abs_diff(j) as usize <= w,
                        "cell ({i},{j}) outside band {w}"
                    );
                }
                let qa = &q.get(a as usize)[i as usize * dim..(i as usize + 1) * dim];
                let rb = &r.get(b as usize)[j as usize * dim..(j as usize + 1) * dim];
                sum += naive_cost(qa, rb, opts.cost);
            }
            assert!(
                (sum as f32 - dist).abs() <= 1e-5 * dist + 1e-6,
                "path cost {sum} vs {dist}"
            );
            assert_eq!(p.distance, dist);
        }
    }
}

#[test]
fn empty_sets_and_bad_inputs() {
    let cpu = CpuBackend::new();
    let mut rng = Rng::new(3);
    let set = quat_set(&mut rng, 4, 1..=5);
    let none = Trajectories::new(4).unwrap();
    let refs = cpu.upload(&set).unwrap();
    let empty_refs = cpu.upload(&none).unwrap();
    let opts = DtwOptions::new();
    assert!(cpu
        .dtw(&none, &refs, Pairs::Matrix, &opts)
        .unwrap()
        .is_empty());
    assert!(cpu
        .dtw(&set, &empty_refs, Pairs::Matrix, &opts)
        .unwrap()
        .is_empty());
    assert!(cpu.dtw_all_pairs(&empty_refs, &opts).unwrap().is_empty());
    let tk = cpu.top_k(&set, &empty_refs, 3, &opts).unwrap();
    assert_eq!(tk.neighbors, vec![Vec::new(); 4]);
    assert!(cpu
        .warping_paths(&set, &refs, &[], &opts)
        .unwrap()
        .is_empty());

    let mut with_empty = Trajectories::new(4).unwrap();
    with_empty.push(&[]).unwrap();
    assert!(matches!(
        cpu.upload(&with_empty),
        Err(EngineError::Input(InputError::EmptyTrajectory {
            set: "reference",
            index: 0
        }))
    ));
    let three = Trajectories::from_slices(3, [&[0.0f32, 1.0, 2.0][..]]).unwrap();
    assert!(matches!(
        cpu.dtw(&three, &refs, Pairs::Matrix, &opts),
        Err(EngineError::Input(InputError::DimensionMismatch {
            query: 3,
            reference: 4
        }))
    ));
    assert!(matches!(
        cpu.dtw(&set, &refs, Pairs::List(&[(0, 9)]), &opts),
        Err(EngineError::Input(InputError::OutOfRange {
            what: "reference",
            index: 9,
            len: 4
        }))
    ));
    assert!(matches!(
        Trajectories::new(4)
            .unwrap()
            .push(&[1.0, f32::NAN, 0.0, 0.0]),
        Err(EngineError::Input(InputError::NonFinite { index: 1, .. }))
    ));
    assert!(Trajectories::new(0).is_err() && Trajectories::new(17).is_err());
}
