//! The Jörg, Hodgins, Safonova 2012 baseline as METHOD.md reads it: no phase or type stage;
//! every library segment is a candidate, scored by a weighted sum of DTW distances of four
//! wrist trajectories (position, orientation, linear and angular velocity), with weights
//! fitted once per library; consecutive choices in a take also pay a finger-pose smoothness
//! cost at their join, minimised by dynamic programming over the take's segments.
use crate::engine::{DtwOptions, FrameCost, Result as EngineResult, Trajectories};
use crate::library::Library;
use glam::{Quat, Vec3};
use serde::Serialize;

/// The four trajectories compared, in this order.
pub const KINDS: [&str; 4] = ["position", "orientation", "velocity", "angular_velocity"];

/// The DTW settings for each kind: quaternion cost for orientations, squared Euclidean for
/// the rest, all normalised by the query length.
pub fn kind_dtw(kind: usize) -> DtwOptions {
    let cost = if kind == 1 {
        FrameCost::Quaternion
    } else {
        FrameCost::SquaredEuclidean
    };
    DtwOptions::new().cost(cost).normalize(true)
}

/// The four trajectories of a segment, each `frames × dim` values: positions (3),
/// orientations (4), linear velocity (3, per second) and angular velocity (3, rad/s).
/// Velocities use backward differences (the first frame copies the second).
pub fn kind_frames(positions: &[Vec3], rotations: &[Quat], fps: f32) -> [Vec<f32>; 4] {
    let n = positions.len();
    let p: Vec<f32> = positions.iter().flat_map(|v| v.to_array()).collect();
    let o: Vec<f32> = rotations.iter().flat_map(|q| q.to_array()).collect();
    let mut v = Vec::with_capacity(3 * n);
    let mut w = Vec::with_capacity(3 * n);
    for t in 0..n {
        let (a, b) = match t {
            0 if n > 1 => (0, 1),
            0 => (0, 0),
            _ => (t - 1, t),
        };
        v.extend(((positions[b] - positions[a]) * fps).to_array());
        let mut r = rotations[b] * rotations[a].inverse();
        if r.w < 0.0 {
            r = -r;
        }
        let (axis, angle) = r.normalize().to_axis_angle();
        let omega = if angle.is_finite() && axis.is_finite() {
            axis * angle * fps
        } else {
            Vec3::ZERO
        };
        w.extend(omega.to_array());
    }
    [p, o, v, w]
}

/// Appends a segment's four trajectories to the four sets.
pub fn push_segment(
    sets: &mut [Trajectories; 4],
    positions: &[Vec3],
    rotations: &[Quat],
    fps: f32,
) -> EngineResult<()> {
    for (set, frames) in sets.iter_mut().zip(kind_frames(positions, rotations, fps)) {
        set.push(&frames)?;
    }
    Ok(())
}

/// Four empty trajectory sets with the right dimensions.
pub fn empty_sets() -> EngineResult<[Trajectories; 4]> {
    Ok([
        Trajectories::new(3)?,
        Trajectories::new(4)?,
        Trajectories::new(3)?,
        Trajectories::new(3)?,
    ])
}

/// The four trajectory sets of library segments, in the order given.
pub fn library_sets(library: &Library, segments: &[u32]) -> EngineResult<[Trajectories; 4]> {
    let mut sets = empty_sets()?;
    for &i in segments {
        let i = i as usize;
        push_segment(
            &mut sets,
            library.positions(i),
            library.orientations(i),
            library.segments[i].fps,
        )?;
    }
    Ok(sets)
}

/// The baseline's fitted weights.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct JoergWeights {
    /// Weight of each kind (sums to 1).
    pub weights: [f32; 4],
    /// Typical distance of each kind (median over library pairs); costs are divided by it
    /// so the weights are unitless.
    pub scales: [f32; 4],
    /// Weight of the finger-pose transition cost against the data cost.
    pub smoothness: f32,
    /// Typical finger-pose jump between consecutive library segments (median).
    pub transition_scale: f32,
    /// Leave-one-out accuracy (nearest segment has the right phase and label) the chosen
    /// weights reached on the fitting sample.
    pub fit_accuracy: f32,
}

impl JoergWeights {
    /// The combined data cost from the four kinds' distances.
    pub fn cost(&self, d: [f32; 4]) -> f32 {
        (0..4)
            .map(|k| self.weights[k] * d[k] / self.scales[k])
            .sum()
    }
}

/// Median of the finite values (0 when there are none).
fn median(mut v: Vec<f32>) -> f32 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// Fits the weights by grid search on a sample of `n` library segments whose four
/// distance matrices are given (`n × n` each, row = query): every weight vector with
/// entries in {0, 1, 2} (not all zero) is tried, scoring leave-one-out accuracy of the
/// nearest segment's class (`class[i]`: phase and label together). Ties prefer the
/// more even weighting (the earlier in the grid's order).
pub fn fit_weights(matrices: &[Vec<f32>; 4], class: &[u32], transition_scale: f32) -> JoergWeights {
    let n = class.len();
    let scales: [f32; 4] = std::array::from_fn(|k| {
        let off_diagonal: Vec<f32> = (0..n * n)
            .filter(|i| i / n != i % n)
            .map(|i| matrices[k][i])
            .collect();
        let m = median(off_diagonal);
        if m > 0.0 {
            m
        } else {
            1.0
        }
    });
    let mut grid: Vec<[f32; 4]> = Vec::new();
    for code in 1..81u32 {
        let w: [f32; 4] = std::array::from_fn(|k| ((code / 3u32.pow(k as u32)) % 3) as f32);
        grid.push(w);
    }
    // Even weightings first: sort by spread of the weights, stable.
    grid.sort_by(|a, b| {
        let spread = |w: &[f32; 4]| {
            let hi = w.iter().copied().fold(0.0f32, f32::max);
            let lo = w.iter().copied().fold(f32::INFINITY, f32::min);
            hi - lo
        };
        spread(a).total_cmp(&spread(b))
    });
    // Normalised, each weighting once: a multiple of an earlier one normalises to the same
    // bits, so it would score the same and could not beat it (only a strictly better score
    // replaces the best).
    let mut weightings: Vec<[f32; 4]> = Vec::with_capacity(grid.len());
    for w in grid {
        let total: f32 = w.iter().sum();
        let w = w.map(|x| x / total);
        if !weightings
            .iter()
            .any(|o| o.map(f32::to_bits) == w.map(f32::to_bits))
        {
            weightings.push(w);
        }
    }
    // Each kind divided by its scale once, so a weighting's cost is a plain dot product.
    let scaled: [Vec<f32>; 4] =
        std::array::from_fn(|k| matrices[k].iter().map(|d| d / scales[k]).collect());
    let mut best = ([0.25f32; 4], -1.0f32);
    let mut cost = vec![0.0f32; n];
    for w in weightings {
        let correct = (0..n)
            .filter(|&q| {
                nearest_other(&scaled, &w, q, &mut cost).is_some_and(|r| class[r] == class[q])
            })
            .count();
        let acc = if n > 0 {
            correct as f32 / n as f32
        } else {
            0.0
        };
        if acc > best.1 {
            best = (w, acc);
        }
    }
    JoergWeights {
        weights: best.0,
        scales,
        smoothness: 1.0,
        transition_scale: if transition_scale > 0.0 {
            transition_scale
        } else {
            1.0
        },
        fit_accuracy: best.1.max(0.0),
    }
}

/// The segment nearest to `q` (row `q` of the `n × n` matrices) under weighting `w`, other
/// than `q` itself: the first of equals (`None` without another segment). A NaN cost (an
/// infinite distance under a zero weight) is never nearest, except that the first other
/// segment stands when its own cost is NaN: a running `<` from it never moves. `cost` is
/// scratch of length `n`.
fn nearest_other(
    scaled: &[Vec<f32>; 4],
    w: &[f32; 4],
    q: usize,
    cost: &mut [f32],
) -> Option<usize> {
    let n = cost.len();
    let first = usize::from(q == 0);
    if first >= n {
        return None;
    }
    // Every cost of the row first (plain arithmetic LLVM vectorises).
    let row = |k: usize| &scaled[k][q * n..(q + 1) * n];
    let (s0, s1, s2, s3) = (row(0), row(1), row(2), row(3));
    for (r, c) in cost.iter_mut().enumerate() {
        *c = w[0] * s0[r] + w[1] * s1[r] + w[2] * s2[r] + w[3] * s3[r];
    }
    if cost[first].is_nan() {
        return Some(first);
    }
    // The smallest value in eight running minima (NaN, which q itself is made, never
    // passes a `<`): the value one running minimum from the first other segment reaches,
    // in vector lanes.
    cost[q] = f32::NAN;
    let mut lanes = [f32::INFINITY; 8];
    let mut chunks = cost.chunks_exact(8);
    for chunk in chunks.by_ref() {
        for (m, &c) in lanes.iter_mut().zip(chunk) {
            *m = if c < *m { c } else { *m };
        }
    }
    let low = chunks
        .remainder()
        .iter()
        .chain(&lanes)
        .fold(f32::INFINITY, |m, &c| if c < m { c } else { m });
    cost.iter().position(|&c| c == low).or(Some(first))
}

/// Mean squared geodesic angle (rad²) between two finger poses of equal layout.
pub fn pose_jump(a: &[Quat], b: &[Quat]) -> f32 {
    if a.is_empty() || a.len() != b.len() {
        return 0.0;
    }
    let sum: f32 = a
        .iter()
        .zip(b)
        .map(|(x, y)| crate::estimate::stats::angle_between(*x, *y).powi(2))
        .sum();
    sum / a.len() as f32
}

/// The typical finger-pose jump between consecutive library segments (their true joins
/// are continuous, so this measures pose change over one segment boundary's neighbourhood:
/// the last frame of one segment against the first frame of the segment after the next).
pub fn typical_jump(jumps: Vec<f32>) -> f32 {
    median(jumps)
}

/// Chooses one candidate per segment of a take by dynamic programming (Viterbi):
/// minimises Σ data cost + smoothness · Σ jump(previous choice's last pose, next choice's
/// first pose) / transition scale. `data[i]` lists (candidate, cost) for segment i;
/// `jump(a, b)` gives the finger-pose jump between candidates a then b. Returns the
/// candidate per segment (`None` for a segment with no candidate).
pub fn choose_sequence(
    data: &[Vec<(u32, f32)>],
    weights: &JoergWeights,
    mut jump: impl FnMut(u32, u32) -> f32,
) -> Vec<Option<u32>> {
    let mut choice = vec![None; data.len()];
    // Runs of segments with candidates are solved independently.
    let mut i = 0;
    while i < data.len() {
        if data[i].is_empty() {
            i += 1;
            continue;
        }
        let start = i;
        while i < data.len() && !data[i].is_empty() {
            i += 1;
        }
        let run = &data[start..i];
        let mut cost: Vec<f32> = run[0].iter().map(|c| c.1).collect();
        let mut back: Vec<Vec<usize>> = vec![Vec::new()];
        for s in 1..run.len() {
            let mut next = Vec::with_capacity(run[s].len());
            let mut from = Vec::with_capacity(run[s].len());
            for &(b, db) in &run[s] {
                let (k, c) = run[s - 1]
                    .iter()
                    .enumerate()
                    .map(|(k, &(a, _))| {
                        let t = weights.smoothness * jump(a, b) / weights.transition_scale;
                        (k, cost[k] + t)
                    })
                    .min_by(|x, y| x.1.total_cmp(&y.1).then(x.0.cmp(&y.0)))
                    .unwrap_or((0, f32::INFINITY));
                next.push(c + db);
                from.push(k);
            }
            cost = next;
            back.push(from);
        }
        let mut k = cost
            .iter()
            .enumerate()
            .min_by(|x, y| x.1.total_cmp(y.1).then(x.0.cmp(&y.0)))
            .map_or(0, |x| x.0);
        for s in (0..run.len()).rev() {
            choice[start + s] = Some(run[s][k].0);
            if s > 0 {
                k = back[s][k];
            }
        }
    }
    choice
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocities_by_hand() {
        let p = [
            Vec3::ZERO,
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(3.0, 0.0, 0.0),
        ];
        let q = [
            Quat::IDENTITY,
            Quat::from_rotation_z(0.1),
            Quat::from_rotation_z(0.3),
        ];
        let [_, _, v, w] = kind_frames(&p, &q, 10.0);
        assert_eq!(&v[..3], &[10.0, 0.0, 0.0]);
        assert_eq!(&v[6..], &[20.0, 0.0, 0.0]);
        assert!(
            (w[2] - 1.0).abs() < 1e-4 && (w[8] - 2.0).abs() < 1e-4,
            "{w:?}"
        );
    }

    #[test]
    fn dynamic_programming_trades_data_cost_for_smoothness() {
        let weights = JoergWeights {
            weights: [0.25; 4],
            scales: [1.0; 4],
            smoothness: 1.0,
            transition_scale: 1.0,
            fit_accuracy: 1.0,
        };
        // Segment 0: candidate 10 (cost 1) or 11 (cost 1.2); segment 1: candidate 20 (1).
        // 10 → 20 jumps by 5, 11 → 20 by 0: the path 11, 20 costs 2.2 < 7.
        let data = vec![vec![(10, 1.0), (11, 1.2)], vec![(20, 1.0)], vec![]];
        let jump = |a: u32, _b: u32| if a == 10 { 5.0 } else { 0.0 };
        assert_eq!(
            choose_sequence(&data, &weights, jump),
            vec![Some(11), Some(20), None]
        );
        // Without smoothness the cheapest data cost wins.
        let greedy = JoergWeights {
            smoothness: 0.0,
            ..weights
        };
        assert_eq!(
            choose_sequence(&data, &greedy, jump),
            vec![Some(10), Some(20), None]
        );
    }

    #[test]
    fn weight_search_finds_the_informative_kind() {
        // Three segments, class 0, 0, 1. Kind 0 separates the classes; the others mislead.
        let good = vec![0.0, 1.0, 9.0, 1.0, 0.0, 9.0, 9.0, 9.0, 0.0];
        let bad = vec![0.0, 9.0, 1.0, 9.0, 0.0, 1.0, 1.0, 1.0, 0.0];
        let w = fit_weights(&[good, bad.clone(), bad.clone(), bad], &[0, 0, 1], 1.0);
        assert!(w.weights[0] > w.weights[1], "{w:?}");
        assert!((w.weights.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        // Segment 2 has no classmate, so 2 of 3 is the best possible.
        assert!((w.fit_accuracy - 2.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn nearest_other_matches_a_running_minimum_with_ties_infinities_and_nans() {
        // The reference: one running `<` over the other segments from the first of them,
        // then the first segment at that value.
        fn reference(cost: &[f32], q: usize) -> Option<usize> {
            let first = usize::from(q == 0);
            if first >= cost.len() {
                return None;
            }
            let low = cost[..q]
                .iter()
                .chain(&cost[q + 1..])
                .fold(cost[first], |m, &c| if c < m { c } else { m });
            Some(
                (first..cost.len())
                    .find(|&r| r != q && cost[r] == low)
                    .unwrap_or(first),
            )
        }
        let mut rng = crate::rng::Rng::new(11);
        let mut checked = 0;
        for n in [1usize, 2, 3, 8, 9, 17, 40] {
            // Few distinct values (ties), some infinite distances.
            let matrices: [Vec<f32>; 4] = std::array::from_fn(|_| {
                (0..n * n)
                    .map(|_| match rng.below(10) {
                        0 => f32::INFINITY,
                        v => (v % 4) as f32,
                    })
                    .collect()
            });
            for w in [
                [1.0, 0.0, 0.0, 0.0],
                [0.5, 0.5, 0.0, 0.0],
                [0.25; 4],
                [0.0, 0.0, 0.0, 1.0],
            ] {
                let mut cost = vec![0.0; n];
                for q in 0..n {
                    let costs: Vec<f32> = (0..n)
                        .map(|r| {
                            (0..4)
                                .map(|k| w[k] * matrices[k][q * n + r])
                                .fold(0.0, |a, b| a + b)
                        })
                        .collect();
                    let got = nearest_other(&matrices, &w, q, &mut cost);
                    assert_eq!(
                        got,
                        reference(&costs, q),
                        "n {n} q {q} w {w:?} costs {costs:?}"
                    );
                    checked += usize::from(costs.iter().any(|c| c.is_nan()));
                }
            }
        }
        assert!(checked > 10, "NaN costs were exercised {checked} times");
    }
}
