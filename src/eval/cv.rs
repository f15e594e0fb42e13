//! Leave-one-out cross-validation over a labelled library (paper §6): each segment (or each
//! file's segments) is held out, the method is fitted on the rest exactly as `estimate`
//! fits it on a whole library, and the held-out segment's phase, gesture type and
//! retrieved, time-aligned finger motion are compared with the truth.
use crate::engine::{select_top_k, Backend, EngineError, Neighbor, Trajectories};
use crate::estimate::gesture_type::Scorer;
use crate::estimate::joerg::{self, JoergWeights};
use crate::estimate::model::spread_sample;
use crate::estimate::model::{Model, ModelOptions, ScorerChoice};
use crate::estimate::phase::PhaseRule;
use crate::estimate::pipeline::{finger_jump, fit_joerg_on, EstimateError, EstimateOptions};
use crate::estimate::retrieve::{align, blended_fingers, pairwise_matrix, ResidentSet};
use crate::estimate::stats::{angle_between, FeatureRow};
use crate::library::{Library, LibraryError};
use crate::mocap::hand::HandSide;
use crate::motion::Phase;
use glam::{Quat, Vec4};
use serde::Serialize;
use std::collections::BTreeMap;

/// What is held out together.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum CvMode {
    /// One segment at a time (the paper's protocol).
    Segment,
    /// All segments of one source file at a time (no part of the take stays in).
    File,
}

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    pub cv: CvMode,
    pub sides: Vec<HandSide>,
    pub estimate: EstimateOptions,
    /// Scorer variants of the paper's method to report.
    pub scorers: Vec<ScorerChoice>,
    /// Also compute the finger-pose oracle (every candidate aligned: N² warping paths).
    pub oracle: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        let mut scorers: Vec<ScorerChoice> = Scorer::ALL
            .iter()
            .map(|&s| ScorerChoice::Fixed(s))
            .collect();
        scorers.push(ScorerChoice::Auto);
        EvalOptions {
            cv: CvMode::Segment,
            sides: HandSide::ALL.to_vec(),
            estimate: EstimateOptions::default(),
            scorers,
            oracle: true,
        }
    }
}

/// The figures of one method.
#[derive(Clone, Debug, Default, Serialize)]
pub struct MethodReport {
    pub method: String,
    /// Fraction of held-out segments whose phase was right (`None`: the method has no
    /// phase decision of its own).
    pub phase_accuracy: Option<f32>,
    /// Fraction of truly active, labelled segments whose gesture type was right.
    pub type_accuracy: Option<f32>,
    /// Mean geodesic angle (degrees) between the retrieved, time-aligned finger rotations
    /// and the true ones, over all held-out segments and finger joints.
    pub finger_error_deg: Option<f32>,
    pub segments: usize,
    pub active_labelled: usize,
}

/// The whole evaluation.
#[derive(Clone, Debug, Default, Serialize)]
pub struct EvalReport {
    pub cv: Option<CvMode>,
    pub segments: usize,
    pub files: usize,
    pub methods: Vec<MethodReport>,
    /// Phase accuracy of each of Eq. 1's combination rules.
    pub phase_rules: Vec<(PhaseRule, f32)>,
    /// How often `auto` chose each scorer across the folds.
    pub auto_choices: BTreeMap<String, usize>,
    /// The Jörg weights fitted per hand.
    pub joerg_weights: Vec<(HandSide, JoergWeights)>,
    /// Gesture labels, and the default method's type confusion counts (row: truth).
    pub labels: Vec<String>,
    pub confusion: Vec<Vec<usize>>,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Estimate(#[from] EstimateError),
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error(transparent)]
    Library(#[from] LibraryError),
}

/// Running totals of one method.
#[derive(Default)]
struct Tally {
    phase: (usize, usize),
    gesture: (usize, usize),
    finger: (f64, usize),
    /// Per held-out segment (global index), the retrieval to align.
    retrieved: Vec<(u32, Vec<Neighbor>)>,
}

impl Tally {
    fn report(&self, method: String, has_phase: bool) -> MethodReport {
        let frac = |(a, n): (usize, usize)| (n > 0).then(|| a as f32 / n as f32);
        MethodReport {
            method,
            phase_accuracy: if has_phase { frac(self.phase) } else { None },
            type_accuracy: frac(self.gesture),
            finger_error_deg: (self.finger.1 > 0)
                .then(|| (self.finger.0 / self.finger.1 as f64) as f32),
            segments: self.phase.1,
            active_labelled: self.gesture.1,
        }
    }
}

/// Mean angle in degrees between predicted and true rotations, and how many were compared.
pub fn finger_error(predicted: &[Quat], truth: &[Quat]) -> (f64, usize) {
    let n = predicted.len().min(truth.len());
    let sum: f64 = predicted
        .iter()
        .zip(truth)
        .map(|(a, b)| angle_between(*a, *b).to_degrees() as f64)
        .sum();
    (sum, n)
}

/// Runs the cross-validation of every method over `library`.
pub fn cross_validate<B: Backend>(
    backend: &B,
    library: &Library,
    options: &EvalOptions,
) -> Result<EvalReport, EvalError> {
    let mut report = EvalReport {
        cv: Some(options.cv),
        files: library.sources.len(),
        labels: library.labels.clone(),
        confusion: vec![vec![0; library.labels.len()]; library.labels.len()],
        ..Default::default()
    };
    let mut names: Vec<String> = options
        .scorers
        .iter()
        .map(|s| format!("mousas/{}", s.name()))
        .collect();
    names.push("flat".into());
    names.push("joerg2012".into());
    names.push("mean-pose".into());
    if options.oracle {
        names.push("oracle".into());
    }
    let mut tallies: Vec<Tally> = names.iter().map(|_| Tally::default()).collect();
    let mut rule_tally = [(0usize, 0usize); 3];

    for &side in &options.sides {
        let members: Vec<u32> = (0..library.len() as u32)
            .filter(|&i| library.segments[i as usize].side == side)
            .collect();
        if members.is_empty() {
            continue;
        }
        report.segments += members.len();
        let side_eval = SideEval::new(backend, library, side, members, options)?;
        side_eval.run(&mut tallies, &mut rule_tally, &mut report)?;
        if let Some(w) = side_eval.joerg {
            report.joerg_weights.push((side, w));
        }
    }
    report.phase_rules = PhaseRule::ALL
        .iter()
        .zip(rule_tally)
        .map(|(&r, (a, n))| (r, if n > 0 { a as f32 / n as f32 } else { 0.0 }))
        .collect();
    report.methods = names
        .into_iter()
        .zip(&tallies)
        .map(|(name, t)| {
            let has_phase = name.starts_with("mousas") || name == "flat" || name == "joerg2012";
            t.report(name, has_phase)
        })
        .collect();
    Ok(report)
}

/// Everything the folds of one hand share: its segments, their DTW matrices, the
/// resident set the warping paths are computed on.
struct SideEval<'a, B: Backend> {
    backend: &'a B,
    library: &'a Library,
    side: HandSide,
    options: &'a EvalOptions,
    members: Vec<u32>,
    queries: Trajectories,
    all: ResidentSet<B>,
    /// `n × n` retrieval distances (row: query member, column: reference member).
    orientation: Vec<f32>,
    /// The Jörg kinds' matrices (orientation shared with `orientation`).
    joerg_matrices: Option<[Vec<f32>; 4]>,
    joerg: Option<JoergWeights>,
}

impl<'a, B: Backend> SideEval<'a, B> {
    fn new(
        backend: &'a B,
        library: &'a Library,
        side: HandSide,
        members: Vec<u32>,
        options: &'a EvalOptions,
    ) -> Result<Self, EvalError> {
        let all = ResidentSet::upload(backend, library, &members)?;
        let queries = crate::estimate::retrieve::orientation_set(library, &members)?;
        let mut sets = joerg::empty_sets()?;
        for &i in &members {
            let s = &library.segments[i as usize];
            joerg::push_segment(
                &mut sets,
                library.positions(i as usize),
                library.orientations(i as usize),
                s.fps,
            )?;
        }
        // The Jörg orientation kind uses the retrieval DTW, so one matrix serves both.
        let mut matrices: [Vec<f32>; 4] = Default::default();
        for (kind, m) in matrices.iter_mut().enumerate() {
            *m = pairwise_matrix(backend, &sets[kind], &joerg::kind_dtw(kind))?;
        }
        let orientation = matrices[1].clone();
        // Weights are fitted once per library (METHOD.md), on a sample of it.
        let n = members.len();
        let sample = spread_sample(n, options.estimate.joerg_fit_sample);
        let sub: [Vec<f32>; 4] = std::array::from_fn(|k| {
            let mut m = Vec::with_capacity(sample.len() * sample.len());
            for &a in &sample {
                m.extend(sample.iter().map(|&b| matrices[k][a * n + b]));
            }
            m
        });
        let weights = fit_joerg_on(library, &members, &sample, &sub)?;
        Ok(SideEval {
            backend,
            library,
            side,
            options,
            members,
            queries,
            all,
            orientation,
            joerg_matrices: Some(matrices),
            joerg: Some(weights),
        })
    }

    fn n(&self) -> usize {
        self.members.len()
    }

    /// Whether member `r` may be used while member `q` is held out.
    fn allowed(&self, q: usize, r: usize) -> bool {
        let (a, b) = (self.members[q] as usize, self.members[r] as usize);
        match self.options.cv {
            CvMode::Segment => a != b,
            CvMode::File => self.library.segments[a].source != self.library.segments[b].source,
        }
    }

    /// Local (member) index of a library segment.
    fn local(&self, global: u32) -> usize {
        self.members.binary_search(&global).unwrap_or(0)
    }

    /// The `k` nearest of `candidates` (global indices) to member `q`.
    fn nearest(&self, q: usize, candidates: &[u32], k: usize) -> Vec<Neighbor> {
        let n = self.n();
        let row = &self.orientation[q * n..(q + 1) * n];
        let d: Vec<f32> = candidates.iter().map(|&c| row[self.local(c)]).collect();
        select_top_k(&d, k)
            .into_iter()
            .map(|x| Neighbor {
                index: candidates[x.index as usize],
                distance: x.distance,
            })
            .collect()
    }

    fn truth(&self, q: usize) -> (Phase, Option<u32>) {
        let s = &self.library.segments[self.members[q] as usize];
        (s.phase, s.label)
    }

    fn run(
        &self,
        tallies: &mut [Tally],
        rules: &mut [(usize, usize); 3],
        report: &mut EvalReport,
    ) -> Result<(), EvalError> {
        let k = self.options.estimate.blend.max(1);
        let n = self.n();
        let n_scorers = self.options.scorers.len();
        let (i_flat, i_joerg, i_mean) = (n_scorers, n_scorers + 1, n_scorers + 2);
        let default_scorer = self.options.estimate.model.scorer;

        // The paper's method, per scorer; fitted per fold exactly as `estimate` fits.
        for q in 0..n {
            let allowed_global = |g: usize| {
                let r = self.local(g as u32);
                self.members.get(r) == Some(&(g as u32)) && self.allowed(q, r)
            };
            let (truth_phase, truth_label) = self.truth(q);
            let features = &self.library.segments[self.members[q] as usize].features;
            for (si, &scorer) in self.options.scorers.iter().enumerate() {
                let model_options = ModelOptions {
                    scorer,
                    ..self.options.estimate.model
                };
                let model =
                    match Model::fit(self.library, self.side, allowed_global, &model_options) {
                        Ok(m) => m,
                        // A fold that leaves no example of a phase cannot be decided.
                        Err(_) => {
                            tallies[si].phase.1 += 1;
                            continue;
                        }
                    };
                if si == 0 {
                    let row = FeatureRow::from(features);
                    for (ri, &rule) in PhaseRule::ALL.iter().enumerate() {
                        let p = model.phase.classify(&row, rule).phase;
                        rules[ri].0 += usize::from(p == truth_phase);
                        rules[ri].1 += 1;
                    }
                }
                if scorer == ScorerChoice::Auto {
                    *report
                        .auto_choices
                        .entry(model.scorer.name().to_string())
                        .or_default() += 1;
                }
                let decision = model.decide(features);
                let t = &mut tallies[si];
                t.phase.0 += usize::from(decision.phase.phase == truth_phase);
                t.phase.1 += 1;
                if let (Phase::Active, Some(label)) = (truth_phase, truth_label) {
                    // The paper's protocol: the type of a segment known to be active.
                    let row = FeatureRow::from(features);
                    let got = model.types.classify(&row, model.scorer).map(|d| d.label);
                    t.gesture.0 += usize::from(got == Some(label));
                    t.gesture.1 += 1;
                    if scorer == default_scorer {
                        if let Some(g) = got {
                            report.confusion[label as usize][g as usize] += 1;
                        }
                    }
                }
                let candidates = model.candidates(&decision);
                t.retrieved
                    .push((self.members[q], self.nearest(q, candidates, k)));
            }

            // Flat: the nearest of every allowed segment decides phase and type too.
            let allowed: Vec<u32> = (0..n)
                .filter(|&r| self.allowed(q, r))
                .map(|r| self.members[r])
                .collect();
            let flat = self.nearest(q, &allowed, k);
            self.score_by_neighbour(&mut tallies[i_flat], q, flat.first().map(|x| x.index));
            tallies[i_flat].retrieved.push((self.members[q], flat));
        }

        self.run_joerg(&mut tallies[i_joerg], k)?;
        self.run_baselines(tallies, i_mean)?;

        // Align every retrieval in one batch per method and score the finger motion.
        for tally in tallies.iter_mut().take(i_mean) {
            self.score_fingers(tally)?;
        }
        Ok(())
    }

    /// Phase and type of a method that answers with a library segment.
    fn score_by_neighbour(&self, t: &mut Tally, q: usize, chosen: Option<u32>) {
        let (truth_phase, truth_label) = self.truth(q);
        let got = chosen.map(|c| &self.library.segments[c as usize]);
        t.phase.0 += usize::from(got.is_some_and(|s| s.phase == truth_phase));
        t.phase.1 += 1;
        if let (Phase::Active, Some(label)) = (truth_phase, truth_label) {
            t.gesture.0 += usize::from(
                got.is_some_and(|s| s.phase == Phase::Active && s.label == Some(label)),
            );
            t.gesture.1 += 1;
        }
    }

    /// The Jörg baseline: per take, dynamic programming over its held-out segments.
    fn run_joerg(&self, t: &mut Tally, k: usize) -> Result<(), EvalError> {
        let (Some(w), Some(m)) = (&self.joerg, &self.joerg_matrices) else {
            return Ok(());
        };
        let n = self.n();
        let mut by_take: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for q in 0..n {
            let s = &self.library.segments[self.members[q] as usize];
            by_take.entry(s.source).or_default().push(q);
        }
        for (_, mut take) in by_take {
            take.sort_by_key(|&q| self.library.segments[self.members[q] as usize].start);
            let data: Vec<Vec<(u32, f32)>> = take
                .iter()
                .map(|&q| {
                    let cands: Vec<usize> = (0..n).filter(|&r| self.allowed(q, r)).collect();
                    let costs: Vec<f32> = cands
                        .iter()
                        .map(|&r| w.cost(std::array::from_fn(|kind| m[kind][q * n + r])))
                        .collect();
                    select_top_k(&costs, self.options.estimate.joerg_candidates)
                        .into_iter()
                        .map(|x| (self.members[cands[x.index as usize]], x.distance))
                        .collect()
                })
                .collect();
            let choice = joerg::choose_sequence(&data, w, |a, b| {
                finger_jump(self.library, a, b).unwrap_or(0.0)
            });
            for ((&q, c), cands) in take.iter().zip(choice).zip(&data) {
                self.score_by_neighbour(t, q, c);
                let mut row: Vec<Neighbor> = Vec::new();
                if let Some(c) = c {
                    let d = cands.iter().find(|x| x.0 == c).map_or(0.0, |x| x.1);
                    row.push(Neighbor {
                        index: c,
                        distance: d,
                    });
                }
                row.extend(
                    cands
                        .iter()
                        .filter(|x| Some(x.0) != c)
                        .take(k.saturating_sub(row.len()))
                        .map(|&(index, distance)| Neighbor { index, distance }),
                );
                t.retrieved.push((self.members[q], row));
            }
        }
        Ok(())
    }

    /// Mean-pose and oracle baselines.
    fn run_baselines(&self, tallies: &mut [Tally], i_mean: usize) -> Result<(), EvalError> {
        let n = self.n();
        // Per layout, the sum of every frame's rotations (w ≥ 0 hemisphere), so that a
        // fold's mean is the total minus the held-out part.
        let mut totals: BTreeMap<u32, Vec<Vec4>> = BTreeMap::new();
        let mut own: Vec<Vec<Vec4>> = Vec::with_capacity(n);
        for &g in &self.members {
            let s = &self.library.segments[g as usize];
            let j = self.library.layouts[s.layout as usize].joints.len();
            let f = self.library.fingers(g as usize)?;
            let mut sum = vec![Vec4::ZERO; j];
            for (x, q) in f.iter().enumerate() {
                let v = Vec4::from(*q);
                sum[x % j] += if v.w < 0.0 { -v } else { v };
            }
            let total = totals
                .entry(s.layout)
                .or_insert_with(|| vec![Vec4::ZERO; j]);
            for (t, v) in total.iter_mut().zip(&sum) {
                *t += *v;
            }
            own.push(sum);
        }
        for q in 0..n {
            let g = self.members[q] as usize;
            let s = &self.library.segments[g];
            let truth = self.library.fingers(g)?;
            let j = self.library.layouts[s.layout as usize].joints.len();
            // The fold's library: everything allowed (same layout, for the mean pose).
            let mut mean = totals[&s.layout].clone();
            for r in (0..n).filter(|&r| !self.allowed(q, r)) {
                if self.library.segments[self.members[r] as usize].layout == s.layout {
                    for (m, v) in mean.iter_mut().zip(&own[r]) {
                        *m -= *v;
                    }
                }
            }
            let pose: Vec<Quat> = mean
                .iter()
                .map(|v| {
                    if v.length_squared() > 1e-12 {
                        Quat::from_vec4(v.normalize())
                    } else {
                        Quat::IDENTITY
                    }
                })
                .collect();
            let predicted: Vec<Quat> = (0..truth.len()).map(|x| pose[x % j]).collect();
            let (sum, count) = finger_error(&predicted, &truth);
            tallies[i_mean].finger.0 += sum;
            tallies[i_mean].finger.1 += count;
        }
        if self.options.oracle {
            let i_oracle = i_mean + 1;
            for q in 0..n {
                let allowed: Vec<u32> = (0..n)
                    .filter(|&r| self.allowed(q, r))
                    .map(|r| self.members[r])
                    .collect();
                let row: Vec<Neighbor> = allowed
                    .iter()
                    .map(|&index| Neighbor {
                        index,
                        distance: 1.0,
                    })
                    .collect();
                let one = subset_one(&self.queries, q)?;
                let aligned = align(self.backend, &self.all, &one, &[row])?;
                let g = self.members[q] as usize;
                let truth = self.library.fingers(g)?;
                let layout = &self.library.layouts[self.library.segments[g].layout as usize];
                let mut best: Option<(f64, usize)> = None;
                for a in aligned.into_iter().flatten() {
                    let single = crate::estimate::retrieve::AlignedRetrieval { weight: 1.0, ..a };
                    let p = blended_fingers(self.library, std::slice::from_ref(&single), layout)?;
                    let e = finger_error(&p, &truth);
                    if best.is_none_or(|b| e.0 / (e.1.max(1) as f64) < b.0 / (b.1.max(1) as f64)) {
                        best = Some(e);
                    }
                }
                if let Some((sum, count)) = best {
                    tallies[i_oracle].finger.0 += sum;
                    tallies[i_oracle].finger.1 += count;
                }
            }
        }
        Ok(())
    }

    /// Aligns a method's retrievals and adds their finger-pose error to its tally.
    fn score_fingers(&self, t: &mut Tally) -> Result<(), EvalError> {
        let retrieved = std::mem::take(&mut t.retrieved);
        if retrieved.is_empty() {
            return Ok(());
        }
        let mut queries = Trajectories::new(4).map_err(EvalError::Engine)?;
        for (g, _) in &retrieved {
            queries.push(self.queries.get(self.local(*g)))?;
        }
        let rows: Vec<Vec<Neighbor>> = retrieved.iter().map(|(_, r)| r.clone()).collect();
        let aligned = align(self.backend, &self.all, &queries, &rows)?;
        for ((g, _), a) in retrieved.iter().zip(aligned) {
            if a.is_empty() {
                continue;
            }
            let s = &self.library.segments[*g as usize];
            let layout = &self.library.layouts[s.layout as usize];
            let predicted = blended_fingers(self.library, &a, layout)?;
            let truth = self.library.fingers(*g as usize)?;
            let (sum, count) = finger_error(&predicted, &truth);
            t.finger.0 += sum;
            t.finger.1 += count;
        }
        Ok(())
    }
}

fn subset_one(set: &Trajectories, q: usize) -> Result<Trajectories, EngineError> {
    let mut t = Trajectories::new(set.dim())?;
    t.push(set.get(q))?;
    Ok(t)
}
