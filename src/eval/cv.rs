//! Leave-one-out cross-validation over a labelled library (paper §6): each segment (or each
//! file's segments) is held out, the method is fitted on the rest exactly as `estimate`
//! fits it on a whole library, and the held-out segment's phase, gesture type and
//! retrieved, time-aligned finger motion are compared with the truth.
use crate::engine::{select_top_k, Backend, EngineError, Neighbor, Trajectories};
use crate::estimate::gesture_type::Scorer;
use crate::estimate::joerg::{self, JoergWeights};
use crate::estimate::model::spread_sample;
use crate::estimate::model::{
    adjacent_passives, contexts, groups_for, Decision, Group, Model, PassiveContext, PhaseChoice,
    PhaseClassifier, ScorerChoice,
};
use crate::estimate::pipeline::{finger_jump, fit_joerg_on, EstimateError, EstimateOptions};
use crate::estimate::retrieve::{
    align, blended_fingers, pairwise_matrix, ResidentSet, RetrievalSpace,
};
use crate::estimate::stats::{angle_between, FeatureRow};
use crate::library::{Library, LibraryError};
use crate::mocap::hand::HandSide;
use crate::motion::{Phase, Role};
use glam::{Quat, Vec4};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};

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
    /// Keep every held-out segment's outcome in the report.
    pub details: bool,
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
            details: false,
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
    /// Per held-out segment (with `EvalOptions::details`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub outcomes: Vec<Outcome>,
}

/// What one method made of one held-out segment.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Outcome {
    /// The held-out library segment.
    pub segment: u32,
    pub phase_ok: Option<bool>,
    /// For truly active, labelled segments.
    pub type_ok: Option<bool>,
    /// The estimated gesture label (index into the report's labels).
    pub estimated_label: Option<u32>,
    /// The library segment retrieved first.
    pub retrieved: Option<u32>,
    pub finger_error_deg: Option<f32>,
}

/// A held-out segment as the details list it.
#[derive(Clone, Debug, Serialize)]
pub struct SegmentInfo {
    pub segment: u32,
    pub source: String,
    pub side: HandSide,
    pub start: u32,
    pub end: u32,
    pub phase: Phase,
    pub label: Option<String>,
}

/// The whole evaluation.
#[derive(Clone, Debug, Default, Serialize)]
pub struct EvalReport {
    pub cv: Option<CvMode>,
    pub segments: usize,
    pub files: usize,
    pub methods: Vec<MethodReport>,
    /// Phase accuracy of each phase choice (Eq. 1's rules, and the six-feature scorers).
    pub phase_choices: Vec<(String, f32)>,
    /// How often `auto` chose each phase choice across the folds.
    pub auto_phase_choices: BTreeMap<String, usize>,
    /// How often `auto` chose each scorer across the folds.
    pub auto_choices: BTreeMap<String, usize>,
    /// The Jörg weights fitted per hand.
    pub joerg_weights: Vec<(HandSide, JoergWeights)>,
    /// Gesture labels, and the default method's type confusion counts (row: truth).
    pub labels: Vec<String>,
    pub confusion: Vec<Vec<usize>>,
    /// Every held-out segment (with `EvalOptions::details`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub segment_info: Vec<SegmentInfo>,
    /// The agreement on another set of takes, per phase choice (see `eval::cross_set`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cross_set: Option<Vec<crate::eval::cross_set::CrossSetRow>>,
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
    /// Per held-out segment, in the order they were scored.
    outcomes: BTreeMap<u32, Outcome>,
    /// Summed angle (degrees) and count over every finger joint of every frame.
    finger: (f64, usize),
    /// Per held-out segment (global index), the retrieval to align.
    retrieved: Vec<(u32, Vec<Neighbor>)>,
}

impl Tally {
    fn outcome(&mut self, segment: u32) -> &mut Outcome {
        self.outcomes.entry(segment).or_insert_with(|| Outcome {
            segment,
            ..Default::default()
        })
    }

    fn add_finger_error(&mut self, segment: u32, (sum, count): (f64, usize)) {
        self.finger.0 += sum;
        self.finger.1 += count;
        if count > 0 {
            self.outcome(segment).finger_error_deg = Some((sum / count as f64) as f32);
        }
    }

    fn report(&self, method: String, details: bool) -> MethodReport {
        let rate = |f: fn(&Outcome) -> Option<bool>| {
            let (hit, n) = self
                .outcomes
                .values()
                .filter_map(f)
                .fold((0, 0), |(h, n), ok| (h + usize::from(ok), n + 1));
            ((n > 0).then(|| hit as f32 / n as f32), n)
        };
        let (phase_accuracy, segments) = rate(|o| o.phase_ok);
        let (type_accuracy, active_labelled) = rate(|o| o.type_ok);
        MethodReport {
            method,
            phase_accuracy,
            type_accuracy,
            finger_error_deg: (self.finger.1 > 0)
                .then(|| (self.finger.0 / self.finger.1 as f64) as f32),
            segments,
            active_labelled,
            outcomes: if details {
                self.outcomes.values().cloned().collect()
            } else {
                Vec::new()
            },
        }
    }
}

/// What one fold found.
struct Fold {
    variants: Vec<Variant>,
    /// Per [`PhaseChoice::all`], whether it got the held-out segment's phase right.
    phase_choices: Vec<bool>,
    auto_scorer: Option<Scorer>,
    auto_phase: Option<PhaseChoice>,
    flat: Vec<Neighbor>,
}

/// What one scorer variant of the paper's method made of the held-out segment.
#[derive(Default)]
struct Variant {
    phase: Option<Phase>,
    label: Option<u32>,
    /// The type it gives when told the segment is active (the paper's protocol).
    type_if_active: Option<u32>,
    retrieved: Vec<Neighbor>,
    decision: Option<Decision>,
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

/// Told how a long evaluation goes: `(stage, done, total)`; called from any thread.
pub type Progress<'a> = &'a (dyn Fn(&str, usize, usize) + Sync);

/// Runs the cross-validation of every method over `library`.
pub fn cross_validate<B: Backend>(
    backend: &B,
    library: &Library,
    options: &EvalOptions,
) -> Result<EvalReport, EvalError> {
    cross_validate_with_progress(backend, library, options, &|_, _, _| {})
}

/// [`cross_validate`], reporting each stage's progress (the folds, the baselines and the
/// oracle grow with the square of the library).
pub fn cross_validate_with_progress<B: Backend>(
    backend: &B,
    library: &Library,
    options: &EvalOptions,
    progress: Progress<'_>,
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
    let mut phase_tally = vec![(0usize, 0usize); PhaseChoice::all().len()];

    for &side in &options.sides {
        let members: Vec<u32> = (0..library.len() as u32)
            .filter(|&i| library.segments[i as usize].side == side)
            .collect();
        if members.is_empty() {
            continue;
        }
        report.segments += members.len();
        progress(&format!("{side} hand: DTW of every pair"), 0, 1);
        let side_eval = SideEval::new(backend, library, side, members, options)?;
        side_eval.run(&mut tallies, &mut phase_tally, &mut report, progress)?;
        if let Some(w) = side_eval.joerg {
            report.joerg_weights.push((side, w));
        }
    }
    report.phase_choices = PhaseChoice::all()
        .iter()
        .zip(phase_tally)
        .map(|(p, (a, n))| {
            (
                p.name().to_string(),
                if n > 0 { a as f32 / n as f32 } else { 0.0 },
            )
        })
        .collect();
    report.methods = names
        .into_iter()
        .zip(&tallies)
        .map(|(name, t)| t.report(name, options.details))
        .collect();
    if options.details {
        report.segment_info = (0..library.len())
            .filter(|&i| options.sides.contains(&library.segments[i].side))
            .map(|i| {
                let s = &library.segments[i];
                SegmentInfo {
                    segment: i as u32,
                    source: library.sources[s.source as usize].clone(),
                    side: s.side,
                    start: s.start,
                    end: s.end,
                    phase: s.phase,
                    label: library.label_of(i).map(str::to_string),
                }
            })
            .collect();
    }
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
    /// Each member's role in its take.
    roles: Vec<Role>,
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
        let space = RetrievalSpace::for_hand(library, &members, options.estimate.position_weight);
        let all = ResidentSet::upload(backend, library, &members, space)?;
        let queries = space.library_set(library, &members)?;
        let sets = joerg::library_sets(library, &members)?;
        let mut matrices: [Vec<f32>; 4] = Default::default();
        for (kind, m) in matrices.iter_mut().enumerate() {
            *m = pairwise_matrix(backend, &sets[kind], &joerg::kind_dtw(kind))?;
        }
        // In the paper's space the Jörg orientation kind is the retrieval DTW itself.
        let orientation = if space.position_weight > 0.0 {
            pairwise_matrix(backend, &queries, &space.dtw())?
        } else {
            matrices[1].clone()
        };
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
            roles: members.iter().map(|&g| library.role(g as usize)).collect(),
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
        phase_choices: &mut [(usize, usize)],
        report: &mut EvalReport,
        progress: Progress<'_>,
    ) -> Result<(), EvalError> {
        let k = self.options.estimate.blend.max(1);
        let n_scorers = self.options.scorers.len();
        let (i_flat, i_joerg, i_mean) = (n_scorers, n_scorers + 1, n_scorers + 2);
        let default_scorer = self.options.estimate.model.scorer;

        // Folds are independent: fit and decide them in parallel, tally in order.
        let n = self.n();
        let stage = |what: &str| format!("{} hand: {what}", self.side);
        let (folds_stage, done) = (stage("folds"), AtomicUsize::new(0));
        progress(&folds_stage, 0, n);
        let mut folds: Vec<Fold> = (0..n)
            .into_par_iter()
            .map(|q| {
                let fold = self.fold(q, k);
                progress(&folds_stage, done.fetch_add(1, Ordering::Relaxed) + 1, n);
                fold
            })
            .collect();
        // Passive segments search in their context: the type decided for the stroke they
        // prepare or retract from, in that segment's own fold.
        self.retrieve_passive(&mut folds, k);
        for (q, fold) in folds.into_iter().enumerate() {
            let g = self.members[q];
            let (truth_phase, truth_label) = self.truth(q);
            for (c, ok) in phase_choices.iter_mut().zip(&fold.phase_choices) {
                c.0 += usize::from(*ok);
                c.1 += 1;
            }
            if let Some(s) = fold.auto_scorer {
                *report.auto_choices.entry(s.name().to_string()).or_default() += 1;
            }
            if let Some(p) = fold.auto_phase {
                *report
                    .auto_phase_choices
                    .entry(p.name().to_string())
                    .or_default() += 1;
            }
            for (si, v) in fold.variants.into_iter().enumerate() {
                let o = tallies[si].outcome(g);
                o.phase_ok = Some(v.phase == Some(truth_phase));
                o.estimated_label = v.label;
                o.retrieved = v.retrieved.first().map(|n| n.index);
                if let (Phase::Active, Some(label)) = (truth_phase, truth_label) {
                    o.type_ok = Some(v.type_if_active == Some(label));
                    if self.options.scorers[si] == default_scorer {
                        if let Some(t) = v.type_if_active {
                            report.confusion[label as usize][t as usize] += 1;
                        }
                    }
                }
                tallies[si].retrieved.push((g, v.retrieved));
            }
            self.score_by_neighbour(&mut tallies[i_flat], q, fold.flat.first().map(|x| x.index));
            tallies[i_flat].retrieved.push((g, fold.flat));
        }

        progress(&stage("joerg2012"), 0, 1);
        self.run_joerg(&mut tallies[i_joerg], k)?;
        self.run_baselines(tallies, i_mean, &|done| progress(&stage("oracle"), done, n))?;

        // Align every retrieval in one batch per method and score the finger motion.
        let fingers_stage = stage("finger error");
        for (m, tally) in tallies.iter_mut().take(i_mean).enumerate() {
            progress(&fingers_stage, m, i_mean);
            self.score_fingers(tally)?;
        }
        Ok(())
    }

    /// One fold: the model fitted without held-out member `q`, exactly as `estimate` fits
    /// a library, and what each scorer variant and the flat search make of `q`.
    fn fold(&self, q: usize, k: usize) -> Fold {
        let allowed_global = |g: usize| {
            let r = self.local(g as u32);
            self.members.get(r) == Some(&(g as u32)) && self.allowed(q, r)
        };
        let features = &self.library.segments[self.members[q] as usize].features;
        let row = FeatureRow::from(features);
        let allowed: Vec<u32> = (0..self.n())
            .filter(|&r| self.allowed(q, r))
            .map(|r| self.members[r])
            .collect();
        let flat = self.nearest(q, &allowed, k);
        let model = match Model::fit(
            self.library,
            self.side,
            allowed_global,
            &self.options.estimate.model,
        ) {
            Ok(m) => m,
            // A fold that leaves no example of a phase (or no label) cannot be decided.
            Err(_) => {
                return Fold {
                    variants: self
                        .options
                        .scorers
                        .iter()
                        .map(|_| Variant::default())
                        .collect(),
                    phase_choices: vec![false; PhaseChoice::all().len()],
                    auto_scorer: None,
                    auto_phase: None,
                    flat,
                }
            }
        };
        let truth_phase = self.truth(q).0;
        let phase_choices = PhaseChoice::all()
            .into_iter()
            .map(|c| {
                let fitted =
                    PhaseClassifier::fit(&model.phase_rows, &model.phases, c, model.types.k);
                fitted.is_some_and(|p| p.classify(&row).phase == truth_phase)
            })
            .collect();
        let variants = self
            .options
            .scorers
            .iter()
            .map(|&choice| {
                let scorer = match choice {
                    ScorerChoice::Auto => model.scorer,
                    ScorerChoice::Fixed(s) => s,
                };
                let decision = model.decide_with(features, scorer);
                // Passive retrieval waits for the neighbours' decisions.
                let retrieved = match decision.phase.phase {
                    Phase::Active => self.nearest(q, &model.candidates(&decision, None), k),
                    Phase::Passive => Vec::new(),
                };
                // The paper's protocol for the type: the segment is known to be active.
                let as_active = model.decide_active(features, scorer);
                let type_if_active = if model.type_shortlist > 1 {
                    self.nearest(q, &model.candidates(&as_active, None), 1)
                        .first()
                        .and_then(|n| self.library.segments[n.index as usize].label)
                } else {
                    as_active.shortlist.first().copied()
                };
                Variant {
                    phase: Some(decision.phase.phase),
                    label: decision.gesture.map(|g| g.label),
                    type_if_active,
                    retrieved,
                    decision: Some(decision),
                }
            })
            .collect();
        Fold {
            variants,
            phase_choices,
            auto_scorer: (!model.scorer_accuracy.is_empty()).then_some(model.scorer),
            auto_phase: (!model.phase_accuracy.is_empty()).then(|| model.phase.choice()),
            flat,
        }
    }

    /// Fills in the retrieval of every passive decision, in its take's context.
    fn retrieve_passive(&self, folds: &mut [Fold], k: usize) {
        let use_context = self.options.estimate.model.passive_context;
        for take in self.takes() {
            for si in 0..self.options.scorers.len() {
                let decisions: Option<Vec<Decision>> = take
                    .iter()
                    .map(|&q| folds[q].variants[si].decision.clone())
                    .collect();
                let Some(decisions) = decisions else { continue };
                let contexts = contexts(&decisions);
                let strokes = |j: usize| -> Vec<u32> {
                    folds[take[j]].variants[si]
                        .retrieved
                        .iter()
                        .map(|n| n.index)
                        .collect()
                };
                let found: Vec<(usize, Vec<Neighbor>)> = take
                    .par_iter()
                    .zip(&decisions)
                    .zip(&contexts)
                    .filter(|((_, d), _)| d.phase.phase == Phase::Passive)
                    .map(|((&q, d), ctx)| {
                        let allowed_global = |g: u32| {
                            let r = self.local(g);
                            self.members.get(r) == Some(&g) && self.allowed(q, r)
                        };
                        if use_context == PassiveContext::Take {
                            let own = ctx.neighbour.map(strokes).unwrap_or_default();
                            let adjacent =
                                adjacent_passives(self.library, &own, ctx, allowed_global);
                            if !adjacent.is_empty() {
                                return (q, self.nearest(q, &adjacent, k));
                            }
                        }
                        let in_group = |g: Group, r: usize| {
                            let s = &self.library.segments[self.members[r] as usize];
                            self.allowed(q, r) && g.contains(s, self.roles[r])
                        };
                        let groups = groups_for(d, Some(ctx), use_context, |g| {
                            (0..self.n()).any(|r| in_group(g, r))
                        });
                        let candidates: Vec<u32> = (0..self.n())
                            .filter(|&r| groups.iter().any(|&g| in_group(g, r)))
                            .map(|r| self.members[r])
                            .collect();
                        (q, self.nearest(q, &candidates, k))
                    })
                    .collect();
                for (q, row) in found {
                    folds[q].variants[si].retrieved = row;
                }
            }
        }
    }

    /// The members of each take (source file) of this hand, in frame order.
    fn takes(&self) -> Vec<Vec<usize>> {
        let mut by_take: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for q in 0..self.n() {
            let s = &self.library.segments[self.members[q] as usize];
            by_take.entry(s.source).or_default().push(q);
        }
        by_take
            .into_values()
            .map(|mut t| {
                t.sort_by_key(|&q| self.library.segments[self.members[q] as usize].start);
                t
            })
            .collect()
    }

    /// Phase and type of a method that answers with a library segment.
    fn score_by_neighbour(&self, t: &mut Tally, q: usize, chosen: Option<u32>) {
        let (truth_phase, truth_label) = self.truth(q);
        let got = chosen.map(|c| &self.library.segments[c as usize]);
        let o = t.outcome(self.members[q]);
        o.retrieved = chosen;
        o.estimated_label = got.and_then(|s| s.label);
        o.phase_ok = Some(got.is_some_and(|s| s.phase == truth_phase));
        if let (Phase::Active, Some(label)) = (truth_phase, truth_label) {
            o.type_ok =
                Some(got.is_some_and(|s| s.phase == Phase::Active && s.label == Some(label)));
        }
    }

    /// The Jörg baseline: per take, dynamic programming over its held-out segments.
    fn run_joerg(&self, t: &mut Tally, k: usize) -> Result<(), EvalError> {
        let (Some(w), Some(m)) = (&self.joerg, &self.joerg_matrices) else {
            return Ok(());
        };
        let n = self.n();
        for take in self.takes() {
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
    /// The mean-pose baseline and the oracle (`oracle_done` is told how many segments the
    /// oracle has scored).
    fn run_baselines(
        &self,
        tallies: &mut [Tally],
        i_mean: usize,
        oracle_done: &dyn Fn(usize),
    ) -> Result<(), EvalError> {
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
            tallies[i_mean].add_finger_error(g as u32, finger_error(&predicted, &truth));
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
                // Every candidate's error in parallel (the angles dominate), the first
                // smallest kept.
                let errors = aligned
                    .into_par_iter()
                    .flatten()
                    .map(|a| {
                        let single =
                            crate::estimate::retrieve::AlignedRetrieval { weight: 1.0, ..a };
                        let p =
                            blended_fingers(self.library, std::slice::from_ref(&single), layout)?;
                        Ok(finger_error(&p, &truth))
                    })
                    .collect::<Result<Vec<_>, LibraryError>>()?;
                let mut best: Option<(f64, usize)> = None;
                for e in errors {
                    if best.is_none_or(|b| e.0 / (e.1.max(1) as f64) < b.0 / (b.1.max(1) as f64)) {
                        best = Some(e);
                    }
                }
                if let Some(e) = best {
                    tallies[i_oracle].add_finger_error(g as u32, e);
                }
                oracle_done(q + 1);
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
        let mut queries = Trajectories::new(self.queries.dim()).map_err(EvalError::Engine)?;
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
            t.add_finger_error(*g, finger_error(&predicted, &truth));
        }
        Ok(())
    }
}

fn subset_one(set: &Trajectories, q: usize) -> Result<Trajectories, EngineError> {
    let mut t = Trajectories::new(set.dim())?;
    t.push(set.get(q))?;
    Ok(t)
}
