//! Cross-validation (paper §6) through the one estimation path: each fold fits the
//! [`Estimator`] on the library minus its held-out items, exactly as `estimate` fits a whole
//! library ([`Estimator::with_index`]); the held-out takes, rebuilt from the library
//! ([`Library::hand_take`]), are estimated by [`estimate_folds`]; and the estimates are
//! scored against the truth the library holds: phase, gesture type and finger motion.
use crate::engine::{Backend, EngineError, Neighbor, Trajectories};
use crate::estimate::candidates::Group;
use crate::estimate::frames::{FrameOptions, FrameRestrict};
use crate::estimate::gesture_type::{Scorer, TypeModel};
use crate::estimate::joerg::JoergWeights;
use crate::estimate::model::{PhaseChoice, PhaseClassifier, ScorerChoice};
use crate::estimate::pipeline::{
    estimate_folds, EstimateError, EstimateOptions, Estimator, FrameTune, HandIndex, Method,
    TakeEstimate,
};
use crate::estimate::retrieve::{align, blended_fingers, AlignedRetrieval};
use crate::estimate::stats::{
    chord_bound_deg, finger_error, mean_finger_error_below, normalized_or, turning, FeatureRow,
    FEATURE_NAMES,
};
use crate::estimate::tune::{tune_frames, FrameTuning, TuneOptions};
use crate::library::{Library, LibraryError, LibraryTake};
use crate::mocap::hand::HandSide;
use crate::motion::retarget::Retarget;
use crate::motion::Phase;
use crate::synth::{take_motion, SynthError, SynthOptions};
use glam::{Quat, Vec4};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// What is held out together.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum CvMode {
    /// One segment at a time (the paper's protocol); its take is estimated whole, for
    /// context, and only the held-out segment is scored.
    Segment,
    /// All segments of one source file at a time (no part of the take stays in).
    File,
    /// Every take of one gesture label at a time: what a user gets for a gesture their
    /// library lacks.
    Label,
    /// Contiguous blocks of each take in turn ([`EvalOptions::block_s`] long), with the
    /// segments within [`EvalOptions::guard_s`] of a block left out too, so neighbouring
    /// frames do not leak: for long, unlabelled takes.
    Block,
}

impl CvMode {
    pub fn name(self) -> &'static str {
        match self {
            CvMode::Segment => "segment",
            CvMode::File => "file",
            CvMode::Label => "label",
            CvMode::Block => "block",
        }
    }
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
    /// [`CvMode::Block`]: the length of a held-out block, and the guard on either side of
    /// it (seconds).
    pub block_s: f32,
    pub guard_s: f32,
    /// How a held-out take's motion is put together (as `fmgpu synth` does): its finger
    /// motion is what is scored.
    pub synth: SynthOptions,
    /// The method rows to run (by name, e.g. `mousas/auto`, `frames`); empty: all.
    pub only: Vec<String>,
    /// Score every candidate of the oracle, instead of skipping those whose lower bound of
    /// the error passes the best found: the same figures, slower (the reference the
    /// pruned search is checked against).
    pub oracle_exhaustive: bool,
    /// Keep the default method's synthesised finger motion of every held-out segment
    /// ([`EvalReport::recorded`]), for a report to draw.
    pub record: bool,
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
            block_s: 8.0,
            guard_s: 1.0,
            synth: SynthOptions::default(),
            only: Vec::new(),
            record: false,
            oracle_exhaustive: false,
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
    /// Fraction of truly active, labelled segments whose reported gesture type was right
    /// (a segment estimated passive reports none and counts as wrong).
    pub type_accuracy: Option<f32>,
    /// Mean geodesic angle (degrees) between the synthesised finger rotations of the
    /// held-out takes (assembled as `fmgpu synth` does) and the true ones, over every
    /// finger joint of every frame of the held-out segments.
    pub finger_error_deg: Option<f32>,
    /// The share of the gap between the mean-pose and the oracle errors this method closes:
    /// G = (mean-pose − method) / (mean-pose − oracle); 0 is no better than holding the
    /// library's average hand pose, 1 as good as the nearest segment in finger pose.
    pub gap_closed: Option<f32>,
    /// The estimated finger joints' mean angular speed over the true ones' (1 = as lively
    /// as the real hands; a static pose is 0): a method must not win by freezing the hands.
    pub speed_ratio: Option<f32>,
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
    /// The estimated phase and gesture label (index into the report's labels).
    pub estimated_phase: Option<Phase>,
    pub estimated_label: Option<u32>,
    /// The library segment retrieved first, and its distance.
    pub retrieved: Option<u32>,
    pub retrieved_distance: Option<f32>,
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
    /// The default method's row (its folds give the tuning choices and the confusion).
    pub default_method: String,
    /// Phase accuracy of each phase choice (Eq. 1's rules, and the six-feature scorers),
    /// each fitted on the folds of the paper's method.
    pub phase_choices: Vec<(String, f32)>,
    /// The type stage's accuracy with feature subsets (the paper's Fig. 7/8), on the folds
    /// of the paper's method with its scorer.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feature_accuracy: Option<FeatureAccuracy>,
    /// How often `auto` chose each phase choice across the folds.
    pub auto_phase_choices: BTreeMap<String, usize>,
    /// How often `auto` chose each scorer across the folds.
    pub auto_choices: BTreeMap<String, usize>,
    /// The default method's finger error against its per-frame confidence (the per-frame
    /// method only): held-out frames binned by confidence.
    pub confidence_calibration: Vec<CalibrationBin>,
    /// How often the default method's per-frame tuning chose each setting across the folds
    /// (tuned inside each fold on its kept items only).
    pub frame_tuning_choices: BTreeMap<String, usize>,
    /// The Jörg weights fitted on each whole hand (what `estimate` would use).
    pub joerg_weights: Vec<(HandSide, JoergWeights)>,
    /// The default method's transitions in the held-out takes, per phase pair: the mean
    /// Eq. 12 cost of a global and of a local (per-part) transition (paper §6.3).
    pub transitions: Vec<TransitionCosts>,
    /// Gesture labels, and the default method's type confusion counts (row: truth; a
    /// segment estimated passive is not counted).
    pub labels: Vec<String>,
    pub confusion: Vec<Vec<usize>>,
    /// Every held-out segment (with `EvalOptions::details`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub segment_info: Vec<SegmentInfo>,
    /// Wall-clock seconds of each stage (per hand: the all-pairs DTW, each method row's
    /// folds, the still baselines, the oracle), in the order they ran.
    pub stage_seconds: Vec<(String, f64)>,
    /// With [`EvalOptions::record`]: the default method's held-out segments (not in the
    /// JSON: `eval --out` draws them).
    #[serde(skip)]
    pub recorded: Vec<RecordedSegment>,
    /// The agreement on another set of takes, per phase choice (see `eval::cross_set`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cross_set: Option<Vec<crate::eval::cross_set::CrossSetRow>>,
}

/// Gesture-type accuracy of the type stage alone (truly active, labelled held-out
/// segments) with some of the six features: each alone, and the first 1, 2, … 6 of them in
/// the paper's order ([`FEATURE_NAMES`]).
#[derive(Clone, Debug, Default, Serialize)]
pub struct FeatureAccuracy {
    pub features: Vec<String>,
    /// `alone[f]`: with feature f only.
    pub alone: Vec<f32>,
    /// `cumulative[f]`: with features 0..=f.
    pub cumulative: Vec<f32>,
    /// Held-out segments each figure is over.
    pub segments: usize,
}

/// Hit and count tallies the reference method's folds add to: per phase choice, and per
/// feature subset (see [`SideEval::score_feature_subsets`]).
struct StageTally {
    phase: Vec<(usize, usize)>,
    features: Vec<(usize, usize)>,
}

/// `row` with the features `keep` leaves out held constant (zero, the identity rotation).
fn mask_features(row: &FeatureRow, keep: &[bool]) -> FeatureRow {
    let mut out = *row;
    if !keep[1] {
        out.orientation = Quat::IDENTITY;
    }
    // FEATURE_NAMES puts the orientation second; the scalars keep their order around it.
    for (s, f) in [0, 2, 3, 4, 5].into_iter().enumerate() {
        if !keep[f] {
            out.scalars[s] = 0.0;
        }
    }
    out
}

fn feature_accuracy(tally: &[(usize, usize)]) -> Option<FeatureAccuracy> {
    let n = FEATURE_NAMES.len();
    let segments = tally.first().map_or(0, |t| t.1);
    let rate = |(hit, total): (usize, usize)| hit as f32 / total.max(1) as f32;
    (segments > 0).then(|| FeatureAccuracy {
        features: FEATURE_NAMES.iter().map(|f| f.to_string()).collect(),
        alone: tally[..n].iter().copied().map(rate).collect(),
        cumulative: tally[n..].iter().copied().map(rate).collect(),
        segments,
    })
}

/// One held-out segment as the default method synthesised it.
#[derive(Clone, Debug)]
pub struct RecordedSegment {
    /// The library segment (its source, side, frames, layout and truth).
    pub segment: u32,
    /// Mean finger joint angle to the truth, degrees.
    pub error_deg: f32,
    pub estimated_phase: Phase,
    pub estimated_label: Option<u32>,
    /// `frames × joints` local rotations in the segment's own layout: synthesised, true.
    pub predicted: Vec<Quat>,
    pub truth: Vec<Quat>,
}

/// Mean Eq. 12 costs of the transitions of one phase pair.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TransitionCosts {
    /// "passive→active" and the like.
    pub phases: String,
    pub count: usize,
    pub global_cost: f64,
    pub local_cost: f64,
}

/// Held-out frames whose confidence lies in `[from, to)` (the last bin: exactly 1).
#[derive(Clone, Debug, Default, Serialize)]
pub struct CalibrationBin {
    pub from: f32,
    pub to: f32,
    pub frames: usize,
    /// Mean finger joint angle to the truth over those frames, degrees.
    pub error_deg: f32,
}

/// The confidence bins of [`EvalReport::confidence_calibration`]: quarters, then exactly 1.
const CONFIDENCE_BINS: [(f32, f32); 5] = [
    (0.0, 0.25),
    (0.25, 0.5),
    (0.5, 0.75),
    (0.75, 1.0),
    (1.0, 1.0),
];

fn confidence_bin(c: f32) -> usize {
    if c >= 1.0 {
        4
    } else {
        ((c.max(0.0) * 4.0) as usize).min(3)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Estimate(#[from] EstimateError),
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error(transparent)]
    Library(#[from] LibraryError),
    #[error(transparent)]
    Synth(#[from] SynthError),
}

/// Told how a long evaluation goes: `(stage, done, total)`; called from any thread.
pub type Progress<'a> = &'a (dyn Fn(&str, usize, usize) + Sync);

/// Running totals of one method.
#[derive(Default)]
struct Tally {
    outcomes: BTreeMap<u32, Outcome>,
    /// Summed angle (degrees) and count over every finger joint of every frame.
    finger: (f64, usize),
    /// Summed frame-to-frame turn (radians) of every finger joint: estimated, true.
    speed: (f64, f64),
}

impl Tally {
    fn outcome(&mut self, segment: u32) -> &mut Outcome {
        self.outcomes.entry(segment).or_insert_with(|| Outcome {
            segment,
            ..Default::default()
        })
    }

    /// Adds one held-out segment's predicted finger motion (`frames × joints`) against
    /// the truth: its error and both motions' speeds.
    fn add_fingers(&mut self, segment: u32, predicted: &[Quat], truth: &[Quat], joints: usize) {
        self.add_finger_error(segment, finger_error(predicted, truth));
        self.speed.0 += turning(predicted, joints);
        self.speed.1 += turning(truth, joints);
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
            gap_closed: None,
            speed_ratio: (self.speed.1 > 0.0).then(|| (self.speed.0 / self.speed.1) as f32),
            segments: segments.max(self.outcomes.len()),
            active_labelled,
            outcomes: if details {
                self.outcomes.values().cloned().collect()
            } else {
                Vec::new()
            },
        }
    }
}

impl EvalReport {
    /// The running transition costs of a phase pair, added when first seen.
    fn transition_costs(&mut self, phases: String) -> &mut TransitionCosts {
        let i = match self.transitions.iter().position(|c| c.phases == phases) {
            Some(i) => i,
            None => {
                self.transitions.push(TransitionCosts {
                    phases,
                    ..Default::default()
                });
                self.transitions.len() - 1
            }
        };
        &mut self.transitions[i]
    }
}

/// G for every method row, from the mean-pose and oracle rows.
fn fill_gaps(methods: &mut [MethodReport]) {
    let error = |name: &str| {
        methods
            .iter()
            .find(|m| m.method == name)
            .and_then(|m| m.finger_error_deg)
    };
    let (Some(mean), Some(oracle)) = (error("mean-pose"), error("oracle")) else {
        return;
    };
    if mean - oracle <= f32::EPSILON {
        return;
    }
    for m in methods.iter_mut() {
        m.gap_closed = m.finger_error_deg.map(|e| (mean - e) / (mean - oracle));
    }
}

/// Runs the cross-validation of every method over `library`.
pub fn cross_validate<B: Backend>(
    backend: &B,
    library: &Library,
    options: &EvalOptions,
) -> Result<EvalReport, EvalError> {
    cross_validate_with_progress(backend, library, options, &|_, _, _| {})
}

/// A method row of the report: its name and the estimator options it runs with.
struct Variant {
    name: String,
    options: EstimateOptions,
    /// The default method (its folds give the phase-choice and confusion figures).
    is_default: bool,
    /// The segment method whose transitions and phase choices are reported (the paper's,
    /// with the chosen scorer: the per-frame method has neither).
    segment_reference: bool,
}

fn variants(options: &EvalOptions) -> Vec<Variant> {
    let base = options.estimate;
    let mut out: Vec<Variant> = options
        .scorers
        .iter()
        .map(|&scorer| {
            let mut o = base;
            o.method = Method::Mousas;
            o.model.scorer = scorer;
            Variant {
                name: format!("mousas/{}", scorer.name()),
                options: o,
                is_default: base.method == Method::Mousas && scorer == base.model.scorer,
                segment_reference: scorer == base.model.scorer,
            }
        })
        .collect();
    for method in [Method::Flat, Method::Joerg2012] {
        out.push(Variant {
            name: method.name().into(),
            options: EstimateOptions { method, ..base },
            is_default: base.method == method,
            segment_reference: false,
        });
    }
    for restrict in [FrameRestrict::None, FrameRestrict::Type] {
        let mut o = EstimateOptions {
            method: Method::Frames,
            ..base
        };
        o.frames.restrict = restrict;
        out.push(Variant {
            name: match restrict {
                FrameRestrict::None => "frames".into(),
                r => format!("frames/{}", r.name()),
            },
            options: o,
            is_default: base.method == Method::Frames && base.frames.restrict == restrict,
            segment_reference: false,
        });
    }
    // The per-frame method with its untuned settings, next to the tuned default.
    if base.frames_tune != FrameTune::Off {
        let mut o = EstimateOptions {
            method: Method::Frames,
            frames_tune: FrameTune::Off,
            ..base
        };
        o.frames.restrict = FrameRestrict::None;
        out.push(Variant {
            name: "frames/untuned".into(),
            options: o,
            is_default: false,
            segment_reference: false,
        });
    }
    out
}

/// [`cross_validate`], reporting each stage's progress.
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
    let mut variants = variants(options);
    if !options.only.is_empty() {
        variants.retain(|v| options.only.contains(&v.name));
    }
    report.default_method = variants
        .iter()
        .find(|v| v.is_default)
        .map_or_else(String::new, |v| v.name.clone());
    let mut names: Vec<String> = variants.iter().map(|v| v.name.clone()).collect();
    names.push("rest-pose".into());
    names.push("mean-pose".into());
    if options.oracle {
        names.push("oracle".into());
    }
    let mut tallies: Vec<Tally> = names.iter().map(|_| Tally::default()).collect();
    let mut phase_tally = StageTally {
        phase: vec![(0, 0); PhaseChoice::all().len()],
        features: vec![(0, 0); 2 * FEATURE_NAMES.len()],
    };

    for &side in &options.sides {
        if !library.segments.iter().any(|s| s.side == side) {
            continue;
        }
        progress(&format!("{side} hand: DTW of every pair"), 0, 1);
        let mut clock = std::time::Instant::now();
        let mut lap = |report: &mut EvalReport, what: &str| {
            let now = std::time::Instant::now();
            let seconds = (now - clock).as_secs_f64();
            report
                .stage_seconds
                .push((format!("{side} hand: {what}"), seconds));
            clock = now;
        };
        let index = Arc::new(HandIndex::new(
            backend,
            library,
            side,
            options.estimate.position_weight,
        )?);
        // Every fold of joerg2012 fits its weights on a sample of its library and warps its
        // held-out segments against every segment: warp all pairs once and let the folds
        // read them (when a joerg2012 row runs at all).
        if variants
            .iter()
            .any(|v| v.options.method == Method::Joerg2012)
        {
            index.precompute_pairs()?;
        }
        progress(&format!("{side} hand: DTW of every pair"), 1, 1);
        lap(&mut report, "DTW of every pair");
        let side_eval = SideEval::new(&index, options);
        report.segments += side_eval.index.members().len();
        for (v, variant) in variants.iter().enumerate() {
            side_eval.run_variant(
                variant,
                &mut tallies[v],
                &mut phase_tally,
                &mut report,
                progress,
            )?;
            lap(&mut report, &variant.name);
        }
        side_eval.run_baselines(&mut tallies, variants.len(), progress)?;
        lap(&mut report, "baselines and oracle");
        let whole = EstimateOptions {
            method: Method::Joerg2012,
            ..options.estimate
        };
        if let Some(w) = Estimator::with_index(Arc::clone(&index), whole, |_| true)?.joerg {
            report.joerg_weights.push((side, w));
        }
    }
    report.feature_accuracy = feature_accuracy(&phase_tally.features);
    report.phase_choices = PhaseChoice::all()
        .iter()
        .zip(phase_tally.phase)
        .filter(|(_, (_, n))| *n > 0)
        .map(|(p, (a, n))| (p.name().to_string(), a as f32 / n as f32))
        .collect();
    report.methods = names
        .into_iter()
        .zip(&tallies)
        .map(|(name, t)| t.report(name, options.details))
        .collect();
    fill_gaps(&mut report.methods);
    for c in &mut report.transitions {
        c.global_cost /= c.count.max(1) as f64;
        c.local_cost /= c.count.max(1) as f64;
    }
    report.transitions.sort_by(|a, b| a.phases.cmp(&b.phases));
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

/// What one fold holds out, and which takes it estimates to score them.
struct Fold {
    /// Library segments left out of the fold's fit (sorted).
    held_out: Vec<u32>,
    /// Indices into [`SideEval::takes`] of the takes to estimate, and per take the
    /// positions (in the take's segments) that are scored.
    takes: Vec<(usize, Vec<usize>)>,
}

impl Fold {
    fn keeps(&self, segment: u32) -> bool {
        self.held_out.binary_search(&segment).is_err()
    }
}

/// One fold per gesture label: every segment of every take with that label held out, and
/// those takes estimated. Unlabelled takes are never held out.
fn label_folds(library: &Library, takes: &[LibraryTake]) -> Vec<Fold> {
    let label_of = |t: &LibraryTake| library.segments[t.segments[0] as usize].label;
    let mut labels: Vec<u32> = takes.iter().filter_map(label_of).collect();
    labels.sort_unstable();
    labels.dedup();
    labels
        .into_iter()
        .map(|label| {
            let mine: Vec<usize> = (0..takes.len())
                .filter(|&t| label_of(&takes[t]) == Some(label))
                .collect();
            let mut held_out: Vec<u32> = mine
                .iter()
                .flat_map(|&t| takes[t].segments.iter().copied())
                .collect();
            held_out.sort_unstable();
            Fold {
                held_out,
                takes: mine
                    .iter()
                    .map(|&t| (t, (0..takes[t].segments.len()).collect()))
                    .collect(),
            }
        })
        .collect()
}

/// One fold per block of consecutive segments of a take (about `block_s` long): the
/// block's segments are estimated as a take of their own and scored; they and every
/// segment of the same take within `guard_s` of the block are held out. Returns the folds
/// and the block takes they index.
fn block_folds(
    library: &Library,
    takes: &[LibraryTake],
    options: &EvalOptions,
) -> (Vec<Fold>, Vec<LibraryTake>) {
    let mut folds = Vec::new();
    let mut blocks = Vec::new();
    for take in takes {
        let fps = take.take.wrist.fps.max(1.0);
        let block = ((options.block_s.max(0.1) * fps) as u32).max(1);
        let guard = (options.guard_s.max(0.0) * fps) as u32;
        let segs = &take.segments;
        let mut i = 0;
        while i < segs.len() {
            let start = library.segments[segs[i] as usize].start;
            let mut j = i + 1;
            while j < segs.len() && library.segments[segs[j] as usize].end - start < block {
                j += 1;
            }
            let end = library.segments[segs[j - 1] as usize].end;
            let Some(sub) = library.segments_take(&segs[i..j]) else {
                i = j;
                continue;
            };
            let mut held_out: Vec<u32> = segs
                .iter()
                .copied()
                .filter(|&g| {
                    let s = &library.segments[g as usize];
                    s.end + guard >= start && s.start <= end + guard
                })
                .collect();
            held_out.sort_unstable();
            folds.push(Fold {
                held_out,
                takes: vec![(blocks.len(), (0..j - i).collect())],
            });
            blocks.push(sub);
            i = j;
        }
    }
    (folds, blocks)
}

/// Folds are estimated this many at a time: one batched search per group for all of them,
/// and a progress report after each.
const FOLDS_PER_BATCH: usize = 64;

/// Groups of folds the per-frame tuning runs once for (see `SideEval::run_variant`).
const TUNING_GROUPS: usize = 10;

/// One hand of the library under cross-validation.
struct SideEval<'i, 'a, B: Backend> {
    index: &'i Arc<HandIndex<'a, B>>,
    library: &'a Library,
    options: &'i EvalOptions,
    /// Every take of this hand, rebuilt from the library.
    takes: Vec<LibraryTake>,
    folds: Vec<Fold>,
    /// Per-frame tunings by group of folds and untuned settings (see
    /// [`SideEval::tune_group`]).
    tunings: Mutex<Vec<(usize, FrameOptions, FrameTuning)>>,
}

impl<'i, 'a, B: Backend> SideEval<'i, 'a, B> {
    fn new(index: &'i Arc<HandIndex<'a, B>>, options: &'i EvalOptions) -> Self {
        let library = index.library();
        let side = index.side();
        let mut sources: Vec<u32> = index
            .members()
            .iter()
            .map(|&g| library.segments[g as usize].source)
            .collect();
        sources.sort_unstable();
        sources.dedup();
        let mut takes: Vec<LibraryTake> = sources
            .iter()
            .filter_map(|&s| library.hand_take(s, side))
            .collect();
        let folds = match options.cv {
            CvMode::Label => label_folds(library, &takes),
            CvMode::Block => {
                let (folds, blocks) = block_folds(library, &takes, options);
                takes = blocks;
                folds
            }
            CvMode::File => takes
                .iter()
                .enumerate()
                .map(|(t, take)| {
                    let mut held_out = take.segments.clone();
                    held_out.sort_unstable();
                    Fold {
                        held_out,
                        takes: vec![(t, (0..take.segments.len()).collect())],
                    }
                })
                .collect(),
            CvMode::Segment => takes
                .iter()
                .enumerate()
                .flat_map(|(t, take)| {
                    take.segments.iter().enumerate().map(move |(p, &g)| Fold {
                        held_out: vec![g],
                        takes: vec![(t, vec![p])],
                    })
                })
                .collect(),
        };
        SideEval {
            index,
            library,
            options,
            takes,
            folds,
            tunings: Mutex::new(Vec::new()),
        }
    }

    fn stage(&self, what: &str) -> String {
        format!("{} hand: {what}", self.index.side())
    }

    /// Fits every fold under one method's options, estimates its takes, and scores the
    /// held-out segments.
    fn run_variant(
        &self,
        variant: &Variant,
        tally: &mut Tally,
        phase_tally: &mut StageTally,
        report: &mut EvalReport,
        progress: Progress<'_>,
    ) -> Result<(), EvalError> {
        progress(&self.stage(&variant.name), 0, self.folds.len());
        let done = AtomicUsize::new(0);
        // The per-frame tuning runs once per group of folds, holding out everything any
        // fold of the group holds out: no fold's choice sees its own held-out items, and a
        // cross-validation of hundreds of files tunes a handful of times, not per file.
        let tuned = variant.options.method == Method::Frames
            && variant.options.frames_tune != FrameTune::Off;
        let group_size = if tuned {
            self.folds.len().div_ceil(TUNING_GROUPS).max(1)
        } else {
            self.folds.len().max(1)
        };
        for (g, group) in self.folds.chunks(group_size).enumerate() {
            let options = if tuned {
                let tuning = self.tune_group(g, group, &variant.options)?;
                if variant.is_default {
                    *report
                        .frame_tuning_choices
                        .entry(tuning.describe_choice())
                        .or_default() += group.len();
                }
                EstimateOptions {
                    frames: tuning.chosen,
                    frames_tune: FrameTune::Off,
                    ..variant.options
                }
            } else {
                variant.options
            };
            self.run_folds(
                group,
                options,
                variant,
                tally,
                phase_tally,
                report,
                progress,
                &done,
            )?;
        }
        Ok(())
    }

    /// The per-frame tuning of group `g` of folds, on what none of them holds out. The
    /// tuning searches every kept frame whatever the restriction (it fits with
    /// [`FrameRestrict::None`] and only passes the restriction through to its choice), so
    /// `frames` and `frames/type` share one tuning per group instead of each running it.
    fn tune_group(
        &self,
        g: usize,
        group: &[Fold],
        options: &EstimateOptions,
    ) -> Result<FrameTuning, EvalError> {
        let key = FrameOptions {
            restrict: FrameRestrict::None,
            ..options.frames
        };
        let mut cache = self.tunings.lock().unwrap_or_else(|p| p.into_inner());
        let tuning = match cache.iter().find(|(i, k, _)| *i == g && *k == key) {
            Some((_, _, t)) => t.clone(),
            None => {
                let mut held_out: Vec<u32> =
                    group.iter().flat_map(|f| f.held_out.clone()).collect();
                held_out.sort_unstable();
                held_out.dedup();
                let t = tune_frames(
                    self.index,
                    key,
                    |g| held_out.binary_search(&g).is_err(),
                    &TuneOptions::default(),
                )?;
                cache.push((g, key, t.clone()));
                t
            }
        };
        Ok(FrameTuning {
            chosen: FrameOptions {
                restrict: options.frames.restrict,
                ..tuning.chosen
            },
            ..tuning
        })
    }

    /// Fits each of `folds` under `options`, estimates its takes, and scores them.
    #[allow(clippy::too_many_arguments)]
    fn run_folds(
        &self,
        folds: &[Fold],
        options: EstimateOptions,
        variant: &Variant,
        tally: &mut Tally,
        phase_tally: &mut StageTally,
        report: &mut EvalReport,
        progress: Progress<'_>,
        done: &AtomicUsize,
    ) -> Result<(), EvalError> {
        let stage = self.stage(&variant.name);
        let total = self.folds.len();
        for batch in folds.chunks(FOLDS_PER_BATCH) {
            let estimators: Vec<Estimator<'a, B>> = batch
                .par_iter()
                .map(|fold| {
                    Estimator::with_index(Arc::clone(self.index), options, |g| fold.keeps(g))
                })
                .collect::<Result<_, _>>()?;
            let inputs: Vec<Vec<_>> = batch
                .iter()
                .map(|fold| {
                    fold.takes
                        .iter()
                        .map(|(t, _)| {
                            let lt = &self.takes[*t];
                            (&lt.take, &lt.features[..])
                        })
                        .collect()
                })
                .collect();
            let work: Vec<_> = estimators
                .iter()
                .zip(&inputs)
                .map(|(e, i)| (e, &i[..]))
                .collect();
            let estimates = estimate_folds(&work)?;
            for ((fold, estimator), fold_estimates) in batch.iter().zip(&estimators).zip(estimates)
            {
                self.score_fold(fold, estimator, &fold_estimates, variant, tally, report)?;
                if variant.segment_reference {
                    self.score_phase_choices(fold, estimator, &mut phase_tally.phase);
                    self.score_feature_subsets(fold, estimator, &mut phase_tally.features);
                }
            }
            let n = done.fetch_add(batch.len(), Ordering::Relaxed) + batch.len();
            progress(&stage, n, total);
        }
        Ok(())
    }

    /// Scores the held-out segments of one fold.
    fn score_fold(
        &self,
        fold: &Fold,
        estimator: &Estimator<'a, B>,
        estimates: &[TakeEstimate],
        variant: &Variant,
        tally: &mut Tally,
        report: &mut EvalReport,
    ) -> Result<(), EvalError> {
        if let Some(model) = &estimator.model {
            if !model.scorer_accuracy.is_empty() {
                *report
                    .auto_choices
                    .entry(model.scorer.name().to_string())
                    .or_default() += 1;
            }
            if !model.phase_accuracy.is_empty() {
                *report
                    .auto_phase_choices
                    .entry(model.phase.choice().name().to_string())
                    .or_default() += 1;
            }
        }
        for ((t, scored), take_estimates) in fold.takes.iter().zip(estimates) {
            let take = &self.takes[*t];
            let wrist = &take.take.wrist;
            let motion = take_motion(
                self.library,
                self.index.side(),
                take_estimates,
                wrist.positions.len(),
                wrist.fps,
                &self.options.synth,
            )?;
            if variant.segment_reference {
                for tr in &motion.transitions {
                    let c = report.transition_costs(tr.phase_pair());
                    c.count += 1;
                    c.global_cost += tr.global_cost as f64;
                    c.local_cost += tr.local_cost as f64;
                }
            }
            let joints = motion.layout.joints.len();
            for &p in scored {
                let g = take.segments[p];
                let e = &take_estimates.segments[p];
                let truth = &self.library.segments[g as usize];
                let o = tally.outcome(g);
                o.phase_ok = Some(e.phase == truth.phase);
                o.estimated_phase = Some(e.phase);
                o.estimated_label = e.gesture;
                o.retrieved = e.retrieved.first().map(|r| r.segment);
                o.retrieved_distance = e.retrieved.first().map(|r| r.distance);
                if let (Phase::Active, Some(label)) = (truth.phase, truth.label) {
                    o.type_ok = Some(e.gesture == Some(label));
                    if variant.is_default {
                        if let Some(got) = e.gesture {
                            report.confusion[label as usize][got as usize] += 1;
                        }
                    }
                }
                // The synthesised motion over the segment's frames, in the truth's rig.
                let seg = &take.take.segments[p];
                let mut predicted =
                    motion.rotations[seg.start * joints..(seg.end + 1) * joints].to_vec();
                let layout = &self.library.layouts[truth.layout as usize];
                if *layout != motion.layout {
                    predicted = Retarget::new(&motion.layout, layout).apply_frames(&predicted);
                }
                let real = self.library.fingers(g as usize)?;
                let j = layout.joints.len();
                tally.add_fingers(g, &predicted, &real, j);
                if variant.is_default && self.options.record {
                    let (sum, n) = finger_error(&predicted, &real);
                    report.recorded.push(RecordedSegment {
                        segment: g,
                        error_deg: (sum / n.max(1) as f64) as f32,
                        estimated_phase: e.phase,
                        estimated_label: e.gesture,
                        predicted: predicted.clone(),
                        truth: real.to_vec(),
                    });
                }
                if let (true, Some(confidence), true) =
                    (variant.is_default, &take_estimates.confidence, j > 0)
                {
                    let bins = &mut report.confidence_calibration;
                    if bins.is_empty() {
                        *bins = CONFIDENCE_BINS
                            .iter()
                            .map(|&(from, to)| CalibrationBin {
                                from,
                                to,
                                ..Default::default()
                            })
                            .collect();
                    }
                    for (f, (p, r)) in predicted.chunks(j).zip(real.chunks(j)).enumerate() {
                        let c = confidence.get(seg.start + f).copied().unwrap_or(1.0);
                        let bin = &mut bins[confidence_bin(c)];
                        let (sum, n) = finger_error(p, r);
                        // Running mean, so the report needs no second pass.
                        bin.frames += 1;
                        bin.error_deg +=
                            ((sum / n.max(1) as f64) as f32 - bin.error_deg) / bin.frames as f32;
                    }
                }
            }
        }
        Ok(())
    }

    /// The phase stage alone under every phase choice, each fitted on the rows the fold's
    /// model was fitted on (the paper's Fig. 6 and Eq. 1's rules side by side).
    fn score_phase_choices(
        &self,
        fold: &Fold,
        estimator: &Estimator<'a, B>,
        phase_tally: &mut [(usize, usize)],
    ) {
        let Some(model) = &estimator.model else {
            return;
        };
        let classifiers: Vec<Option<PhaseClassifier>> = PhaseChoice::all()
            .into_iter()
            .map(|c| PhaseClassifier::fit(&model.phase_rows, &model.phases, c, model.types.k))
            .collect();
        for (t, scored) in &fold.takes {
            for &p in scored {
                let s = &self.library.segments[self.takes[*t].segments[p] as usize];
                let row = FeatureRow::from(&s.features);
                for (tally, c) in phase_tally.iter_mut().zip(&classifiers) {
                    tally.0 += usize::from(
                        c.as_ref()
                            .is_some_and(|c| c.classify(&row).phase == s.phase),
                    );
                    tally.1 += 1;
                }
            }
        }
    }

    /// The type stage alone with feature subsets (Fig. 7/8): each of [`FEATURE_NAMES`]
    /// alone, then the first 1, 2, … of them, fitted on the fold model's typed rows and
    /// scored with its scorer on the held-out, truly active, labelled segments. A feature
    /// left out is held constant in every row, so it adds nothing to any score.
    fn score_feature_subsets(
        &self,
        fold: &Fold,
        estimator: &Estimator<'a, B>,
        tally: &mut [(usize, usize)],
    ) {
        let Some(model) = &estimator.model else {
            return;
        };
        let (mut rows, mut labels) = (Vec::new(), Vec::new());
        for (group, members) in &model.groups {
            if let Group::Type(t) = group {
                for &g in members {
                    rows.push(FeatureRow::from(
                        &self.library.segments[g as usize].features,
                    ));
                    labels.push(*t);
                }
            }
        }
        let held: Vec<(FeatureRow, u32)> = fold
            .takes
            .iter()
            .flat_map(|(t, scored)| scored.iter().map(move |&p| self.takes[*t].segments[p]))
            .filter_map(|g| {
                let s = &self.library.segments[g as usize];
                let label = s.label.filter(|_| s.phase == Phase::Active)?;
                Some((FeatureRow::from(&s.features), label))
            })
            .collect();
        if held.is_empty() || rows.is_empty() {
            return;
        }
        let n = FEATURE_NAMES.len();
        for (i, slot) in tally.iter_mut().enumerate() {
            let mask: Vec<bool> = (0..n)
                .map(|f| if i < n { f == i } else { f <= i - n })
                .collect();
            let masked: Vec<FeatureRow> = rows.iter().map(|r| mask_features(r, &mask)).collect();
            let types = TypeModel::fit(&masked, &labels, model.types.n_types(), model.types.k);
            for (row, label) in &held {
                let got = types.classify(&mask_features(row, &mask), model.scorer);
                slot.0 += usize::from(got.is_some_and(|d| d.label == *label));
                slot.1 += 1;
            }
        }
    }

    /// The scored segments of every fold, with the fold that scores them.
    fn scored(&self) -> Vec<(usize, u32)> {
        self.folds
            .iter()
            .enumerate()
            .flat_map(|(f, fold)| {
                fold.takes.iter().flat_map(move |(t, scored)| {
                    scored.iter().map(move |&p| (f, self.takes[*t].segments[p]))
                })
            })
            .collect()
    }

    /// The still baselines — the rig's rest pose (every finger rotation zero) and the
    /// fold's library average hand pose — and the oracle (the fold's library segment
    /// nearest in finger pose, DTW-aligned), at `tallies[first..first + 3]`.
    fn run_baselines(
        &self,
        tallies: &mut [Tally],
        first: usize,
        progress: Progress<'_>,
    ) -> Result<(), EvalError> {
        let (i_rest, i_mean, i_oracle) = (first, first + 1, first + 2);
        let members = self.index.members();
        // Per layout, the sum of every frame's rotations (w ≥ 0 hemisphere), so that a
        // fold's mean is the total minus its held-out part.
        let mut totals: BTreeMap<u32, Vec<Vec4>> = BTreeMap::new();
        let mut own: BTreeMap<u32, Vec<Vec4>> = BTreeMap::new();
        for &g in members {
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
            own.insert(g, sum);
        }
        let scored = self.scored();
        for &(f, g) in &scored {
            let s = &self.library.segments[g as usize];
            let truth = self.library.fingers(g as usize)?;
            let j = self.library.layouts[s.layout as usize].joints.len();
            let mut mean = totals[&s.layout].clone();
            for h in &self.folds[f].held_out {
                if self.library.segments[*h as usize].layout == s.layout {
                    for (m, v) in mean.iter_mut().zip(&own[h]) {
                        *m -= *v;
                    }
                }
            }
            let pose: Vec<Quat> = mean
                .iter()
                .map(|v| normalized_or(*v, Quat::IDENTITY))
                .collect();
            let predicted: Vec<Quat> = (0..truth.len()).map(|x| pose[x % j]).collect();
            tallies[i_mean].add_fingers(g, &predicted, &truth, j);
            let rest = vec![Quat::IDENTITY; truth.len()];
            tallies[i_rest].add_fingers(g, &rest, &truth, j);
        }
        if !self.options.oracle {
            return Ok(());
        }
        let stage = self.stage("oracle");
        let resident = self.index.resident();
        let queries = resident
            .space
            .library_set(self.library, members)
            .map_err(EvalError::Engine)?;
        let bounds = OracleBounds::new(self.library, members)?;
        progress(&stage, 0, scored.len());
        let done = AtomicUsize::new(0);
        // Each scored segment's search is independent: in parallel, then tallied in order
        // (the sums are the same as one by one).
        let found = scored
            .par_iter()
            .map(|&(f, g)| {
                let best = self.oracle(&self.folds[f], g, &queries, &bounds);
                let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                progress(&stage, n, scored.len());
                best
            })
            .collect::<Result<Vec<_>, EvalError>>()?;
        for (&(_, g), best) in scored.iter().zip(found) {
            if let Some(p) = best {
                let truth = self.library.fingers(g as usize)?;
                let layout =
                    &self.library.layouts[self.library.segments[g as usize].layout as usize];
                tallies[i_oracle].add_fingers(g, &p, &truth, layout.joints.len());
            }
        }
        Ok(())
    }

    /// The oracle's pick for held-out segment `g`: among the fold's kept segments, the
    /// one whose DTW-aligned finger motion is nearest the truth (the first such in library
    /// order), as `frames × joints` rotations. Candidates are aligned and scored in order
    /// of a lower bound of their error ([`OracleBounds`]), and the search stops where the
    /// bound passes the best error found: the same pick as scoring every candidate
    /// ([`EvalOptions::oracle_exhaustive`] does that), without aligning most of them.
    fn oracle(
        &self,
        fold: &Fold,
        g: u32,
        queries: &Trajectories,
        bounds: &OracleBounds,
    ) -> Result<Option<Vec<Quat>>, EvalError> {
        let members = self.index.members();
        let resident = self.index.resident();
        let q = members.binary_search(&g).unwrap_or(0);
        let mut one = Trajectories::new(queries.dim()).map_err(EvalError::Engine)?;
        one.push(queries.get(q))?;
        let truth = self.library.fingers(g as usize)?;
        let layout = &self.library.layouts[self.library.segments[g as usize].layout as usize];
        // (position among the members, lower bound), for every kept candidate.
        let query = bounds.query(q, &truth);
        let mut candidates: Vec<(usize, f64)> = (0..members.len())
            .filter(|&i| fold.keeps(members[i]))
            .map(|i| {
                let lb = if self.options.oracle_exhaustive {
                    0.0
                } else {
                    query.as_ref().map_or(0.0, |qb| bounds.coarse(qb, i))
                };
                (i, lb)
            })
            .collect();
        candidates.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        // (error, position, rotations) of the best so far.
        let mut best: Option<(f64, usize, Vec<Quat>)> = None;
        let beaten = |lb: f64, best: &Option<(f64, usize, Vec<Quat>)>| {
            best.as_ref().is_some_and(|b| lb > b.0 + ORACLE_SLACK_DEG)
        };
        let mut batch: Vec<usize> = Vec::with_capacity(ORACLE_BATCH);
        let mut next = 0;
        while next < candidates.len() || !batch.is_empty() {
            while batch.len() < ORACLE_BATCH && next < candidates.len() {
                let (i, coarse) = candidates[next];
                if beaten(coarse, &best) {
                    // Sorted by the coarse bound: every later candidate is beaten too.
                    next = candidates.len();
                    break;
                }
                next += 1;
                let fine = match (&query, self.options.oracle_exhaustive) {
                    (Some(qb), false) => bounds.fine(qb, i),
                    _ => 0.0,
                };
                if !beaten(fine, &best) {
                    batch.push(i);
                }
            }
            if batch.is_empty() {
                break;
            }
            let row: Vec<Neighbor> = batch
                .iter()
                .map(|&i| Neighbor {
                    index: members[i],
                    distance: 1.0,
                })
                .collect();
            let aligned = align(self.index.backend(), resident, &one, &[row])?;
            for (a, &i) in aligned.into_iter().flatten().zip(&batch) {
                let single = AlignedRetrieval { weight: 1.0, ..a };
                let p = blended_fingers(self.library, std::slice::from_ref(&single), layout)?;
                // Measured only as far as it can still beat (or tie) the best.
                let limit = best.as_ref().map_or(f64::INFINITY, |b| b.0);
                let Some(e) = mean_finger_error_below(&p, &truth, limit) else {
                    continue;
                };
                if best
                    .as_ref()
                    .is_none_or(|b| e < b.0 || (e == b.0 && i < b.1))
                {
                    best = Some((e, i, p));
                }
            }
            batch.clear();
        }
        Ok(best.map(|(_, _, p)| p))
    }
}

/// Candidates the oracle aligns at a time before it checks its bounds again.
const ORACLE_BATCH: usize = 16;

/// How far (degrees) a candidate's lower bound must pass the best error before it is
/// skipped: the bound and the error are summed in a different order, so they may differ
/// by rounding; this keeps a skipped candidate truly worse.
const ORACLE_SLACK_DEG: f64 = 1e-3;

/// Lower bounds of the oracle's finger error. Each joint's rotations of a segment, as unit
/// quaternions on the w ≥ 0 side, lie in a box of R⁴; a candidate's aligned frames are some
/// of its own frames, so a true rotation's error on that joint is at least the one to the
/// nearest point of the candidate's box (or of its mirror, since q and −q are one
/// rotation). The error [`angle_between`](crate::estimate::stats::angle_between) is 4·asin(c/2) ≥ 2c for the chord c = |a − b|,
/// so twice the distance to the box bounds it. Only candidates of the query's own layout
/// are bounded (others are retargeted first); they get 0 and are always scored.
struct OracleBounds {
    /// Per member: its layout, and per joint its rotations' box (low, high corners).
    boxes: Vec<(u32, Vec<[Vec4; 2]>)>,
}

/// A query's side of the bounds: its layout, its true rotations (w ≥ 0), and the boxes of
/// each run of [`ORACLE_CHUNK`] frames with the run's length.
struct QueryBounds {
    layout: u32,
    joints: usize,
    rotations: Vec<Vec4>,
    chunks: Vec<(usize, Vec<[Vec4; 2]>)>,
}

/// Frames per box of a query's coarse bound: shorter runs bound tighter, and cost more.
const ORACLE_CHUNK: usize = 4;

impl OracleBounds {
    fn new(library: &Library, members: &[u32]) -> Result<Self, LibraryError> {
        let boxes = members
            .par_iter()
            .map(|&g| {
                let s = &library.segments[g as usize];
                let joints = library.layouts[s.layout as usize].joints.len();
                let f = library.fingers(g as usize)?;
                Ok((s.layout, joint_boxes(&canonical(&f), joints)))
            })
            .collect::<Result<Vec<_>, LibraryError>>()?;
        Ok(OracleBounds { boxes })
    }

    /// The query side for member `q` with true fingers `truth`.
    fn query(&self, q: usize, truth: &[Quat]) -> Option<QueryBounds> {
        let (layout, own) = self.boxes.get(q)?;
        let joints = own.len();
        if joints == 0 {
            return None;
        }
        let rotations = canonical(truth);
        let chunks = rotations
            .chunks(ORACLE_CHUNK * joints)
            .map(|run| (run.len() / joints, joint_boxes(run, joints)))
            .collect();
        Some(QueryBounds {
            layout: *layout,
            joints,
            rotations,
            chunks,
        })
    }

    /// A bound from the boxes alone (every frame of the query lies in its run's box).
    fn coarse(&self, q: &QueryBounds, i: usize) -> f64 {
        let (layout, boxes) = &self.boxes[i];
        if *layout != q.layout {
            return 0.0;
        }
        let mut sum = 0.0f64;
        for (frames, run) in &q.chunks {
            let run_sum: f64 = run
                .iter()
                .zip(boxes)
                .map(|(&[ql, qh], &[cl, ch])| {
                    // Box to box, and the mirrored query box [−qh, −ql] to the candidate's.
                    let gap = |l: Vec4, h: Vec4| (cl - h).max(l - ch).max(Vec4::ZERO).length();
                    chord_bound_deg(gap(ql, qh).min(gap(-qh, -ql)))
                })
                .sum();
            sum += *frames as f64 * run_sum;
        }
        sum / q.rotations.len().max(1) as f64
    }

    /// The per-frame bound (the mean over frames and joints, as the error is).
    fn fine(&self, q: &QueryBounds, i: usize) -> f64 {
        let (layout, boxes) = &self.boxes[i];
        if *layout != q.layout {
            return 0.0;
        }
        let mut sum = 0.0f64;
        for frame in q.rotations.chunks(q.joints) {
            for (&a, &[lo, hi]) in frame.iter().zip(boxes) {
                let gap = |a: Vec4| (lo - a).max(a - hi).max(Vec4::ZERO).length_squared();
                // The mirror −a (w ≤ 0) is at least lo.w + a.w from the box in w alone,
                // which is usually far more than `a` is: then it need not be measured.
                let mut d = gap(a);
                if d > (lo.w + a.w).max(0.0).powi(2) {
                    d = d.min(gap(-a));
                }
                sum += chord_bound_deg(d.sqrt());
            }
        }
        sum / q.rotations.len().max(1) as f64
    }
}

/// Rotations as 4-vectors on the w ≥ 0 side.
fn canonical(rotations: &[Quat]) -> Vec<Vec4> {
    rotations
        .iter()
        .map(|q| {
            let v = Vec4::from(*q);
            if v.w < 0.0 {
                -v
            } else {
                v
            }
        })
        .collect()
}

/// Per joint, the box (low, high corners) of `frames × joints` 4-vectors.
fn joint_boxes(rotations: &[Vec4], joints: usize) -> Vec<[Vec4; 2]> {
    let mut out = vec![[Vec4::splat(f32::INFINITY), Vec4::splat(f32::NEG_INFINITY)]; joints];
    for frame in rotations.chunks(joints.max(1)) {
        for ([lo, hi], &v) in out.iter_mut().zip(frame) {
            *lo = lo.min(v);
            *hi = hi.max(v);
        }
    }
    out
}
