//! Gesture-type estimation (paper §4.2, Eq. 4–9) and the alternatives METHOD.md asks for.
//! Each type's active segments give a centroid and a spread per feature; an input is scored
//! against every type and the lowest score wins.
use super::stats::{angle_between, guard_std, mean_quat, mean_std, FeatureRow};
use super::stats::{ANGLE_STD_FLOOR, SCALAR_STD_FLOOR};
use glam::Quat;
use serde::Serialize;

/// How a segment is scored against a gesture type.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Scorer {
    /// Eq. 9 as printed (with the proper σ of METHOD.md): g_T = Σ_f z_f², each z with the
    /// type's own σ. A widely spread type gives small z² to every input and tends to win.
    Printed,
    /// Gaussian negative log-likelihood: Σ_f z_f² + 2 log σ_{f,T}, which charges a type
    /// for its spread.
    Gaussian,
    /// Nearest centroid with one σ per feature pooled over all types.
    Pooled,
    /// k nearest neighbours in the globally z-scored feature space, distance-weighted vote.
    Knn,
}

impl Scorer {
    pub const ALL: [Scorer; 4] = [
        Scorer::Printed,
        Scorer::Gaussian,
        Scorer::Pooled,
        Scorer::Knn,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Scorer::Printed => "printed",
            Scorer::Gaussian => "gaussian",
            Scorer::Pooled => "pooled",
            Scorer::Knn => "knn",
        }
    }

    pub fn parse(name: &str) -> Option<Scorer> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// The spread-normalised feature vector of one type (or of the whole library, for k-NN).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Centroid {
    pub count: usize,
    pub mean: [f32; 5],
    pub std: [f32; 5],
    #[serde(skip)]
    pub orientation_mean: Quat,
    /// RMS geodesic angle (radians) to `orientation_mean`.
    pub orientation_std: f32,
}

impl Centroid {
    fn fit<'a>(rows: impl Iterator<Item = &'a FeatureRow> + Clone) -> Option<Centroid> {
        Self::fit_with_angles(rows).map(|(c, _)| c)
    }

    /// [`Centroid::fit`], and each row's angle to the mean orientation (in row order).
    fn fit_with_angles<'a>(
        rows: impl Iterator<Item = &'a FeatureRow> + Clone,
    ) -> Option<(Centroid, Vec<f32>)> {
        let orientation_mean = mean_quat(rows.clone().map(|r| r.orientation))?;
        let mut mean = [0.0; 5];
        let mut std = [0.0; 5];
        let mut count = 0;
        for f in 0..5 {
            let (m, s, n) = mean_std(rows.clone().map(|r| r.scalars[f]));
            mean[f] = m;
            std[f] = guard_std(s, m, SCALAR_STD_FLOOR);
            count = n;
        }
        let angles: Vec<f32> = rows
            .map(|r| angle_between(r.orientation, orientation_mean))
            .collect();
        let sq: f32 = angles.iter().map(|a| a.powi(2)).sum();
        let centroid = Centroid {
            count,
            mean,
            std,
            orientation_mean,
            orientation_std: (sq / count as f32).sqrt().max(ANGLE_STD_FLOOR),
        };
        Some((centroid, angles))
    }

    /// z_f for the five scalars and the orientation (Eq. 6–8), with σ overridable.
    fn z_squared(&self, row: &FeatureRow, std: &[f32; 5], orientation_std: f32) -> f32 {
        let scalars: f32 = (0..5)
            .map(|f| ((row.scalars[f] - self.mean[f]) / std[f]).powi(2))
            .sum();
        let o = angle_between(row.orientation, self.orientation_mean) / orientation_std;
        scalars + o * o
    }

    fn log_spread(&self) -> f32 {
        2.0 * (self.std.iter().map(|s| s.ln()).sum::<f32>() + self.orientation_std.ln())
    }
}

/// A type decision: the winner, its score, and the gap to the runner-up (larger = surer).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TypeDecision {
    pub label: u32,
    pub score: f32,
    pub margin: f32,
    pub runner_up: Option<u32>,
}

/// Everything the four scorers need, fitted on a library's active segments.
#[derive(Clone, Debug)]
pub struct TypeModel {
    /// Per type; `None` for a type with no active segment (it can never win).
    pub centroids: Vec<Option<Centroid>>,
    /// Within-type σ pooled over all types, per scalar feature, and for the orientation.
    pub pooled_std: [f32; 5],
    pub pooled_orientation_std: f32,
    /// For k-NN: the training rows, their labels, and the global spread.
    rows: Vec<FeatureRow>,
    labels: Vec<u32>,
    global: Option<Centroid>,
    pub k: usize,
}

impl TypeModel {
    /// Fits on `(row, type)` pairs of active segments; types are `0..n_types`.
    pub fn fit(rows: &[FeatureRow], labels: &[u32], n_types: usize, k: usize) -> TypeModel {
        let (centroids, angles) = Self::fit_types(rows, labels, n_types);
        let angles: Vec<&[f32]> = angles.iter().map(Vec::as_slice).collect();
        Self::assemble(rows, labels, k, centroids, &angles)
    }

    /// Each type's centroid and its rows' angles to its mean orientation (in row order).
    fn fit_types(
        rows: &[FeatureRow],
        labels: &[u32],
        n_types: usize,
    ) -> (Vec<Option<Centroid>>, Vec<Vec<f32>>) {
        // Group once, so each type's statistics touch only its own rows.
        let mut members: Vec<Vec<&FeatureRow>> = vec![Vec::new(); n_types];
        for (r, &l) in rows.iter().zip(labels) {
            if let Some(m) = members.get_mut(l as usize) {
                m.push(r);
            }
        }
        members
            .iter()
            .map(|m| match Centroid::fit_with_angles(m.iter().copied()) {
                Some((c, a)) => (Some(c), a),
                None => (None, Vec::new()),
            })
            .unzip()
    }

    /// The fit on `rows` without row `i`, given the types `fit_types` fitted on all of
    /// `rows`: only row `i`'s type is fitted again (the others have the same rows in the
    /// same order), so a leave-one-out pass measures one type's angles per held-out row
    /// instead of every type's. The same model as [`TypeModel::fit`] on the remaining rows.
    fn fit_without(
        rows: &[FeatureRow],
        labels: &[u32],
        k: usize,
        (centroids, angles): &(Vec<Option<Centroid>>, Vec<Vec<f32>>),
        i: usize,
    ) -> TypeModel {
        let (r, l) = (without(rows, i), without(labels, i));
        let mut centroids = centroids.clone();
        let mut angles: Vec<&[f32]> = angles.iter().map(Vec::as_slice).collect();
        let refitted;
        let own = labels[i] as usize;
        if own < centroids.len() {
            let members = r.iter().zip(&l).filter(|(_, &x)| x as usize == own);
            (centroids[own], refitted) =
                match Centroid::fit_with_angles(members.map(|(row, _)| row)) {
                    Some((c, a)) => (Some(c), a),
                    None => (None, Vec::new()),
                };
            angles[own] = &refitted;
        }
        Self::assemble(&r, &l, k, centroids, &angles)
    }

    /// The model from its types' centroids and angles: the pooled spreads and the global
    /// statistics over `rows`.
    fn assemble(
        rows: &[FeatureRow],
        labels: &[u32],
        k: usize,
        centroids: Vec<Option<Centroid>>,
        angles: &[&[f32]],
    ) -> TypeModel {
        let n_types = centroids.len();
        // Pooled within-type variance: Σ_T Σ_{i∈T} (f_i − μ_T)² / N, the orientation's
        // from the angles the centroids measured (each type's rows in row order).
        let mut sq = [0.0f64; 6];
        let mut next = vec![0usize; n_types];
        for (r, &l) in rows.iter().zip(labels) {
            if let Some(Some(c)) = centroids.get(l as usize) {
                for (f, acc) in sq.iter_mut().take(5).enumerate() {
                    *acc += ((r.scalars[f] - c.mean[f]) as f64).powi(2);
                }
                let l = l as usize;
                sq[5] += (angles[l][next[l]] as f64).powi(2);
                next[l] += 1;
            }
        }
        let n = rows.len().max(1) as f64;
        let global = Centroid::fit(rows.iter());
        let mut pooled_std = [0.0; 5];
        for f in 0..5 {
            let m = global.map_or(0.0, |g| g.mean[f]);
            pooled_std[f] = guard_std((sq[f] / n).sqrt() as f32, m, SCALAR_STD_FLOOR);
        }
        TypeModel {
            centroids,
            pooled_std,
            pooled_orientation_std: ((sq[5] / n).sqrt() as f32).max(ANGLE_STD_FLOOR),
            rows: rows.to_vec(),
            labels: labels.to_vec(),
            global,
            k: k.max(1),
        }
    }

    pub fn n_types(&self) -> usize {
        self.centroids.len()
    }

    /// One score per type, lower = more likely; `f32::INFINITY` for a type that cannot win.
    pub fn scores(&self, row: &FeatureRow, scorer: Scorer) -> Vec<f32> {
        match scorer {
            Scorer::Knn => return self.knn_scores(row),
            Scorer::Printed | Scorer::Gaussian | Scorer::Pooled => {}
        }
        self.centroids
            .iter()
            .map(|c| match c {
                None => f32::INFINITY,
                Some(c) => match scorer {
                    Scorer::Printed => c.z_squared(row, &c.std, c.orientation_std),
                    Scorer::Gaussian => {
                        c.z_squared(row, &c.std, c.orientation_std) + c.log_spread()
                    }
                    Scorer::Pooled => {
                        c.z_squared(row, &self.pooled_std, self.pooled_orientation_std)
                    }
                    Scorer::Knn => unreachable!("handled above"),
                },
            })
            .collect()
    }

    /// k-NN as a score: minus the distance-weighted vote share of each type.
    fn knn_scores(&self, row: &FeatureRow) -> Vec<f32> {
        let mut votes = vec![0.0f32; self.n_types()];
        let Some(g) = &self.global else {
            return vec![f32::INFINITY; self.n_types()];
        };
        let mut dist: Vec<(f32, u32)> = self
            .rows
            .iter()
            .zip(&self.labels)
            .map(|(r, &l)| {
                let scalars: f32 = (0..5)
                    .map(|f| ((row.scalars[f] - r.scalars[f]) / g.std[f]).powi(2))
                    .sum();
                let o = angle_between(row.orientation, r.orientation) / g.orientation_std;
                (scalars + o * o, l)
            })
            .collect();
        let k = self.k.min(dist.len());
        if k == 0 {
            return vec![f32::INFINITY; self.n_types()];
        }
        dist.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
        let mut total = 0.0;
        for &(d, l) in &dist[..k] {
            let w = 1.0 / (d.sqrt() + 1e-6);
            if let Some(v) = votes.get_mut(l as usize) {
                *v += w;
                total += w;
            }
        }
        votes
            .iter()
            .map(|v| if *v > 0.0 { -v / total } else { f32::INFINITY })
            .collect()
    }

    /// The best type under `scorer`; `None` when no type has an active segment.
    pub fn classify(&self, row: &FeatureRow, scorer: Scorer) -> Option<TypeDecision> {
        decide_scores(&self.scores(row, scorer), scorer)
    }
}

/// Types with a finite score, best (lowest) first; ties go to the lower label.
pub fn ranking(scores: &[f32]) -> Vec<u32> {
    let mut order: Vec<u32> = (0..scores.len() as u32)
        .filter(|&i| scores[i as usize].is_finite())
        .collect();
    order.sort_by(|&a, &b| {
        scores[a as usize]
            .total_cmp(&scores[b as usize])
            .then(a.cmp(&b))
    });
    order
}

/// Winner and margin of a score vector (lower wins; ties go to the lower label).
pub fn decide(scores: &[f32]) -> Option<TypeDecision> {
    let order = ranking(scores);
    let best = *order.first()? as usize;
    let second = order.get(1).map(|&s| s as usize);
    Some(TypeDecision {
        label: best as u32,
        score: scores[best],
        margin: second.map_or(f32::INFINITY, |s| scores[s] - scores[best]),
        runner_up: second.map(|s| s as u32),
    })
}

/// [`decide`] for the scores of `scorer`. k-NN gives types without a vote no score, so a
/// unanimous vote has no runner-up: its margin is then the winner's whole vote share (1),
/// not +∞ (which JSON cannot hold).
pub fn decide_scores(scores: &[f32], scorer: Scorer) -> Option<TypeDecision> {
    let mut d = decide(scores)?;
    if scorer == Scorer::Knn && d.runner_up.is_none() {
        d.margin = -d.score;
    }
    Some(d)
}

/// Leave-one-out accuracy of each of `scorers` over labelled active rows: each row is
/// classified by a model fitted on all the others (one fit per row, shared by the
/// scorers), and counts as right when its type is among the `top` best-scoring ones; per
/// scorer (that share, the share with the estimate itself right). `held_out` limits which
/// rows are left out (all of them when `None`), to bound the cost on large libraries.
pub fn leave_one_out_accuracies(
    rows: &[FeatureRow],
    labels: &[u32],
    n_types: usize,
    k: usize,
    scorers: &[Scorer],
    top: usize,
    held_out: Option<&[usize]>,
) -> Vec<(f32, f32)> {
    let all: Vec<usize>;
    let held = match held_out {
        Some(h) => h,
        None => {
            all = (0..rows.len()).collect();
            &all
        }
    };
    if held.is_empty() {
        return vec![(0.0, 0.0); scorers.len()];
    }
    let mut correct = vec![(0usize, 0usize); scorers.len()];
    let types = TypeModel::fit_types(rows, labels, n_types);
    for &i in held {
        let model = TypeModel::fit_without(rows, labels, k, &types, i);
        for (&scorer, (in_top, exact)) in scorers.iter().zip(&mut correct) {
            let ranked = ranking(&model.scores(&rows[i], scorer));
            *in_top += usize::from(ranked.iter().take(top.max(1)).any(|&t| t == labels[i]));
            *exact += usize::from(ranked.first() == Some(&labels[i]));
        }
    }
    let share = |n: usize| n as f32 / held.len() as f32;
    correct.iter().map(|&(t, e)| (share(t), share(e))).collect()
}

/// `items` without its entry `i` (the rows of a leave-one-out fit).
pub(crate) fn without<T: Copy>(items: &[T], i: usize) -> Vec<T> {
    let (before, after) = items.split_at(i.min(items.len()));
    before.iter().chain(after.iter().skip(1)).copied().collect()
}

/// The scorer with the best leave-one-out accuracy on this library, and every scorer's
/// accuracy. With `top` > 1 (a type shortlist) a row counts as right when its type is among
/// the `top` best, and ties on that are broken by the plain (top-1) accuracy; remaining
/// ties go to the earlier in [`Scorer::ALL`].
pub fn choose_scorer(
    rows: &[FeatureRow],
    labels: &[u32],
    n_types: usize,
    k: usize,
    top: usize,
    held_out: Option<&[usize]>,
) -> (Scorer, Vec<(Scorer, f32)>) {
    let scored: Vec<(Scorer, f32, f32)> = Scorer::ALL
        .iter()
        .zip(leave_one_out_accuracies(
            rows,
            labels,
            n_types,
            k,
            &Scorer::ALL,
            top,
            held_out,
        ))
        .map(|(&s, (recall, exact))| (s, recall, exact))
        .collect();
    let mut best = scored[0];
    for &c in &scored[1..] {
        if (c.1, c.2) > (best.1, best.2) {
            best = c;
        }
    }
    (best.0, scored.iter().map(|&(s, r, _)| (s, r)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(d: f32, v: f32) -> FeatureRow {
        FeatureRow {
            scalars: [d, v, 1.0, 1.0, 1.0],
            orientation: Quat::IDENTITY,
        }
    }

    #[test]
    fn printed_score_by_hand() {
        // Type 0: d ∈ {1, 3} (μ 2, σ 1), v ∈ {2, 2} (σ 0 → guarded).
        // Type 1: d ∈ {10, 30} (μ 20, σ 10), v ∈ {1, 3} (μ 2, σ 1).
        let rows = [row(1.0, 2.0), row(3.0, 2.0), row(10.0, 1.0), row(30.0, 3.0)];
        let m = TypeModel::fit(&rows, &[0, 0, 1, 1], 2, 1);
        let s = m.scores(&row(4.0, 2.0), Scorer::Printed);
        // Type 0: ((4−2)/1)² = 4, v exact, constants exact → 4.
        assert!((s[0] - 4.0).abs() < 1e-3, "{s:?}");
        // Type 1: ((4−20)/10)² = 2.56, ((2−2)/1)² = 0 → 2.56: the wide type wins (Eq. 9's
        // weakness METHOD.md describes).
        assert!((s[1] - 2.56).abs() < 1e-3, "{s:?}");
        assert_eq!(
            m.classify(&row(4.0, 2.0), Scorer::Printed).unwrap().label,
            1
        );
        // The Gaussian score charges type 1 for σ_d = 10 (2 ln 10 ≈ 4.6) and picks type 0.
        assert_eq!(
            m.classify(&row(4.0, 2.0), Scorer::Gaussian).unwrap().label,
            0
        );
    }

    #[test]
    fn pooled_and_knn_pick_the_near_cluster() {
        let rows = [
            row(1.0, 1.0),
            row(1.2, 1.1),
            row(0.9, 0.9),
            row(5.0, 5.0),
            row(5.5, 4.8),
            row(4.9, 5.2),
        ];
        let labels = [0, 0, 0, 1, 1, 1];
        let m = TypeModel::fit(&rows, &labels, 2, 3);
        for s in [
            Scorer::Pooled,
            Scorer::Knn,
            Scorer::Printed,
            Scorer::Gaussian,
        ] {
            assert_eq!(m.classify(&row(1.1, 1.0), s).unwrap().label, 0, "{s:?}");
            assert_eq!(m.classify(&row(5.1, 5.0), s).unwrap().label, 1, "{s:?}");
        }
        assert_eq!(
            leave_one_out_accuracies(&rows, &labels, 2, 3, &[Scorer::Pooled], 1, None),
            vec![(1.0, 1.0)]
        );
    }

    #[test]
    fn a_leave_one_out_fit_is_the_fit_on_the_remaining_rows() {
        // Seeded random rows of 4 types (one of them a single row, one empty), random
        // orientations: refitting only the held-out row's type must give the very model
        // a whole fit on the other rows gives, to the bit.
        let mut rng = crate::rng::Rng::new(11);
        let mut rows = Vec::new();
        let mut labels = Vec::new();
        for i in 0..40 {
            let q = Quat::from_xyzw(
                rng.range_f32(-1.0, 1.0),
                rng.range_f32(-1.0, 1.0),
                rng.range_f32(-1.0, 1.0),
                rng.range_f32(0.2, 1.0),
            )
            .normalize();
            rows.push(FeatureRow {
                scalars: std::array::from_fn(|_| rng.range_f32(-5.0, 5.0)),
                orientation: q,
            });
            labels.push(if i == 7 { 3 } else { rng.below(3) as u32 });
        }
        let types = TypeModel::fit_types(&rows, &labels, 5);
        for i in 0..rows.len() {
            let shared = TypeModel::fit_without(&rows, &labels, 3, &types, i);
            let whole = TypeModel::fit(&without(&rows, i), &without(&labels, i), 5, 3);
            assert_eq!(format!("{shared:?}"), format!("{whole:?}"), "row {i}");
        }
    }

    #[test]
    fn a_type_without_segments_never_wins_and_margins_are_gaps() {
        let rows = [row(1.0, 1.0), row(2.0, 2.0)];
        let m = TypeModel::fit(&rows, &[0, 2], 3, 1);
        let s = m.scores(&row(1.0, 1.0), Scorer::Printed);
        assert!(s[1].is_infinite());
        let d = decide(&[3.0, f32::INFINITY, 1.0]).unwrap();
        assert_eq!((d.label, d.margin, d.runner_up), (2, 2.0, Some(0)));
        assert!(decide(&[f32::INFINITY]).is_none());
        // A unanimous k-NN vote (share 1, nobody else voted) has margin 1.
        let d = decide_scores(&[f32::INFINITY, -1.0, f32::INFINITY], Scorer::Knn).unwrap();
        assert_eq!((d.label, d.margin, d.runner_up), (1, 1.0, None));
        let d = decide_scores(&[-0.25, -0.75], Scorer::Knn).unwrap();
        assert_eq!((d.label, d.margin, d.runner_up), (1, 0.5, Some(0)));
    }
}
