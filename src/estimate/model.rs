//! The fitted method for one hand of a library: phase centroids, gesture-type statistics,
//! the scorer to use, and the candidate sets retrieval searches. Fitting takes a filter, so
//! cross-validation fits the very same model on the library minus the held-out segments.
use super::candidates::{groups_for, Context, Group, PassiveContext};
use super::gesture_type::{
    choose_scorer, decide_scores, ranking, without, Scorer, TypeDecision, TypeModel,
};
use super::phase::{PhaseDecision, PhaseModel, PhaseRule};
use super::stats::FeatureRow;
use crate::engine::SegmentFeatures;
use crate::library::Library;
use crate::mocap::hand::HandSide;
use crate::motion::Phase;
use serde::Serialize;
use std::collections::BTreeMap;

/// Which scorer decides the gesture type.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ScorerChoice {
    /// The scorer with the best leave-one-out accuracy on the library itself.
    Auto,
    Fixed(Scorer),
}

impl ScorerChoice {
    pub fn parse(name: &str) -> Option<ScorerChoice> {
        match name {
            "auto" => Some(ScorerChoice::Auto),
            _ => Scorer::parse(name).map(ScorerChoice::Fixed),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ScorerChoice::Auto => "auto",
            ScorerChoice::Fixed(s) => s.name(),
        }
    }
}

/// How the phase of a segment is decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PhaseChoice {
    /// Eq. 1–3: travelled distance and mean orientation against the active and passive
    /// centroids, combined by the rule.
    Eq1(PhaseRule),
    /// All six features, active and passive as two classes under a type scorer.
    Features(Scorer),
    /// Whichever of the above has the best leave-one-out accuracy on the library.
    Auto,
}

impl PhaseChoice {
    /// Every concrete choice, the paper's first (ties in `auto` go to the earlier).
    pub fn all() -> Vec<PhaseChoice> {
        let mut v: Vec<PhaseChoice> = PhaseRule::ALL
            .iter()
            .map(|&r| PhaseChoice::Eq1(r))
            .collect();
        v.extend(Scorer::ALL.iter().map(|&s| PhaseChoice::Features(s)));
        v
    }

    pub fn name(self) -> &'static str {
        match self {
            PhaseChoice::Eq1(r) => r.name(),
            PhaseChoice::Features(s) => s.name(),
            PhaseChoice::Auto => "auto",
        }
    }

    /// `or`, `and`, `sum` (Eq. 1), a scorer name (all six features), or `auto`.
    pub fn parse(name: &str) -> Option<PhaseChoice> {
        match name {
            "auto" => Some(PhaseChoice::Auto),
            _ => PhaseRule::parse(name)
                .map(PhaseChoice::Eq1)
                .or_else(|| Scorer::parse(name).map(PhaseChoice::Features)),
        }
    }
}

/// A fitted phase classifier.
#[derive(Clone, Debug)]
pub enum PhaseClassifier {
    Eq1(PhaseModel, PhaseRule),
    /// Class 0 passive, class 1 active.
    Features(TypeModel, Scorer),
}

impl PhaseClassifier {
    /// Fits `choice` (not `Auto`); `None` without both phases among the rows.
    pub fn fit(
        rows: &[FeatureRow],
        phases: &[Phase],
        choice: PhaseChoice,
        k: usize,
    ) -> Option<Self> {
        match choice {
            PhaseChoice::Eq1(rule) => {
                PhaseModel::fit(rows.iter().zip(phases.iter().copied())).map(|m| Self::Eq1(m, rule))
            }
            PhaseChoice::Features(scorer) => {
                let classes: Vec<u32> = phases
                    .iter()
                    .map(|&p| u32::from(p == Phase::Active))
                    .collect();
                let both = classes.contains(&0) && classes.contains(&1);
                both.then(|| Self::Features(TypeModel::fit(rows, &classes, 2, k), scorer))
            }
            PhaseChoice::Auto => None,
        }
    }

    pub fn classify(&self, row: &FeatureRow) -> PhaseDecision {
        match self {
            Self::Eq1(m, rule) => m.classify(row, *rule),
            Self::Features(m, scorer) => match m.classify(row, *scorer) {
                Some(d) => PhaseDecision {
                    phase: if d.label == 1 {
                        Phase::Active
                    } else {
                        Phase::Passive
                    },
                    margin: d.margin,
                },
                None => PhaseDecision {
                    phase: Phase::Passive,
                    margin: 0.0,
                },
            },
        }
    }

    /// This fit read as `choice` when that is the same kind of classifier (another Eq. 1
    /// rule of the same model, or another scorer of the same features model).
    fn rechosen(&self, choice: PhaseChoice) -> Option<PhaseClassifier> {
        match (self, choice) {
            (Self::Eq1(m, _), PhaseChoice::Eq1(rule)) => Some(Self::Eq1(*m, rule)),
            (Self::Features(m, _), PhaseChoice::Features(s)) => Some(Self::Features(m.clone(), s)),
            _ => None,
        }
    }

    pub fn choice(&self) -> PhaseChoice {
        match self {
            Self::Eq1(_, r) => PhaseChoice::Eq1(*r),
            Self::Features(_, s) => PhaseChoice::Features(*s),
        }
    }
}

/// Leave-one-out phase accuracy of each of `choices` over the rows at `held` (each row
/// classified by classifiers fitted on all the other rows: one fit per kind of classifier
/// and row, shared by the rules or scorers that only read it differently).
pub fn phase_loo_accuracies(
    rows: &[FeatureRow],
    phases: &[Phase],
    choices: &[PhaseChoice],
    k: usize,
    held: &[usize],
) -> Vec<f32> {
    if held.is_empty() {
        return vec![0.0; choices.len()];
    }
    let mut correct = vec![0usize; choices.len()];
    for &i in held {
        let (r, p) = (without(rows, i), without(phases, i));
        let mut fitted: Vec<PhaseClassifier> = Vec::new();
        for (&choice, n) in choices.iter().zip(&mut correct) {
            let classifier = match fitted.iter().find_map(|f| f.rechosen(choice)) {
                Some(c) => Some(c),
                None => {
                    let c = PhaseClassifier::fit(&r, &p, choice, k);
                    fitted.extend(c.clone());
                    c
                }
            };
            *n += usize::from(classifier.is_some_and(|c| c.classify(&rows[i]).phase == phases[i]));
        }
    }
    correct
        .iter()
        .map(|&n| n as f32 / held.len() as f32)
        .collect()
}

/// Settings of the phase and type stages.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ModelOptions {
    pub phase: PhaseChoice,
    pub scorer: ScorerChoice,
    /// Retrieval searches the active segments of this many best-scoring types (1 = only
    /// the estimated type, as in the paper); the retrieved segment's type is the answer.
    pub type_shortlist: usize,
    /// How a passive segment's retrieval uses its neighbouring stroke.
    pub passive_context: PassiveContext,
    /// Neighbours for the k-NN scorer.
    pub knn_k: usize,
    /// `auto` leaves out at most this many segments when it compares scorers, so the
    /// choice stays cheap on large libraries (spread evenly over the library).
    pub auto_max_held_out: usize,
    /// ... and fits each candidate on at most this many segments (spread evenly), so the
    /// choice costs the same on a library of any size.
    pub auto_max_rows: usize,
}

impl Default for ModelOptions {
    fn default() -> Self {
        ModelOptions {
            phase: PhaseChoice::Features(Scorer::Knn),
            scorer: ScorerChoice::Auto,
            type_shortlist: 2,
            passive_context: PassiveContext::Take,
            knn_k: 5,
            auto_max_held_out: 600,
            auto_max_rows: 3000,
        }
    }
}

/// Why a model cannot be fitted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ModelError {
    #[error("the library has no {side}-hand segments")]
    NoSegments { side: HandSide },
    #[error("the library's {side}-hand segments are all {present}: phase estimation needs both active and passive examples")]
    OnePhaseOnly {
        side: HandSide,
        present: &'static str,
    },
    #[error("the library's {side}-hand active segments carry no gesture labels (give --labels or --label-regex to `fmgpu index`)")]
    NoLabels { side: HandSide },
}

/// The method fitted on (a subset of) one hand of a library.
#[derive(Clone, Debug)]
pub struct Model {
    pub side: HandSide,
    pub phase: PhaseClassifier,
    /// With `auto`, every phase choice's leave-one-out accuracy.
    pub phase_accuracy: Vec<(PhaseChoice, f32)>,
    pub types: TypeModel,
    pub type_shortlist: usize,
    /// The scorer in use, and, when `auto` chose it, every scorer's leave-one-out accuracy.
    pub scorer: Scorer,
    pub scorer_accuracy: Vec<(Scorer, f32)>,
    pub passive_context: PassiveContext,
    /// The library indices (sorted) of every non-empty group.
    pub groups: BTreeMap<Group, Vec<u32>>,
    /// Every segment of this hand the model may use (the `flat` method's candidates).
    pub all: Vec<u32>,
    /// The feature rows and phases the phase stage was fitted on (in `all` order), so other
    /// phase choices can be fitted on the same data.
    pub phase_rows: Vec<FeatureRow>,
    pub phases: Vec<Phase>,
}

/// The phase and type decisions for one segment, and where retrieval should look.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Decision {
    pub phase: PhaseDecision,
    /// For active segments.
    pub gesture: Option<TypeDecision>,
    /// For active segments: the types retrieval searches, best first.
    pub shortlist: Vec<u32>,
}

impl From<&SegmentFeatures> for FeatureRow {
    fn from(f: &SegmentFeatures) -> FeatureRow {
        FeatureRow {
            scalars: [
                f.distance,
                f.mean_speed,
                f.mean_angular_speed,
                f.mean_acceleration,
                f.mean_angular_acceleration,
            ],
            orientation: f.mean_orientation,
        }
    }
}

impl Model {
    /// Fits on the segments of `side` that `allowed` keeps.
    pub fn fit(
        library: &Library,
        side: HandSide,
        allowed: impl Fn(usize) -> bool,
        options: &ModelOptions,
    ) -> Result<Model, ModelError> {
        let n_types = library.labels.len();
        let mut all = Vec::new();
        let mut groups: BTreeMap<Group, Vec<u32>> = BTreeMap::new();
        for (i, s) in library.segments.iter().enumerate() {
            if s.side != side || !allowed(i) {
                continue;
            }
            all.push(i as u32);
            for g in Group::of(s, library.role(i)) {
                groups.entry(g).or_default().push(i as u32);
            }
        }
        let passive = groups.get(&Group::AllPassive).cloned().unwrap_or_default();
        let by_type: Vec<&[u32]> = (0..n_types as u32)
            .map(|t| groups.get(&Group::Type(t)).map_or(&[][..], Vec::as_slice))
            .collect();
        if all.is_empty() {
            return Err(ModelError::NoSegments { side });
        }
        let rows: Vec<(FeatureRow, Phase)> = all
            .iter()
            .map(|&i| {
                let s = &library.segments[i as usize];
                (FeatureRow::from(&s.features), s.phase)
            })
            .collect();
        let (phase_rows, phases): (Vec<FeatureRow>, Vec<Phase>) = rows.into_iter().unzip();
        if !phases.contains(&Phase::Active) || !phases.contains(&Phase::Passive) {
            return Err(ModelError::OnePhaseOnly {
                side,
                present: if passive.is_empty() {
                    "active"
                } else {
                    "passive"
                },
            });
        }
        let (phase_choice, phase_accuracy) = match options.phase {
            PhaseChoice::Auto => {
                let (rows, ph) = sample_rows(&phase_rows, &phases, options.auto_max_rows);
                let held = spread_sample(rows.len(), options.auto_max_held_out);
                let choices = PhaseChoice::all();
                let acc: Vec<(PhaseChoice, f32)> = choices
                    .iter()
                    .copied()
                    .zip(phase_loo_accuracies(
                        &rows,
                        &ph,
                        &choices,
                        options.knn_k,
                        &held,
                    ))
                    .collect();
                (best_of(&acc), acc)
            }
            c => (c, Vec::new()),
        };
        let phase = PhaseClassifier::fit(&phase_rows, &phases, phase_choice, options.knn_k).ok_or(
            ModelError::OnePhaseOnly {
                side,
                present: "passive",
            },
        )?;
        let mut type_rows = Vec::new();
        let mut type_labels = Vec::new();
        for (t, members) in by_type.iter().enumerate() {
            for &i in members.iter() {
                type_rows.push(FeatureRow::from(&library.segments[i as usize].features));
                type_labels.push(t as u32);
            }
        }
        if type_rows.is_empty() {
            return Err(ModelError::NoLabels { side });
        }
        let (scorer, scorer_accuracy) = match options.scorer {
            ScorerChoice::Fixed(s) => (s, Vec::new()),
            ScorerChoice::Auto => {
                let (rows, labels) = sample_rows(&type_rows, &type_labels, options.auto_max_rows);
                let held = spread_sample(rows.len(), options.auto_max_held_out);
                // Judged as the shortlist uses it: is the true type among the shortlisted?
                choose_scorer(
                    &rows,
                    &labels,
                    n_types,
                    options.knn_k,
                    options.type_shortlist.max(1),
                    Some(&held),
                )
            }
        };
        Ok(Model {
            side,
            phase,
            phase_accuracy,
            types: TypeModel::fit(&type_rows, &type_labels, n_types, options.knn_k),
            type_shortlist: options.type_shortlist.max(1),
            scorer,
            scorer_accuracy,
            passive_context: options.passive_context,
            groups,
            all,
            phase_rows,
            phases,
        })
    }

    /// Phase, then (for an active segment) gesture type.
    pub fn decide(&self, features: &SegmentFeatures) -> Decision {
        self.decide_with(features, self.scorer)
    }

    /// As [`Model::decide`], with another type scorer.
    pub fn decide_with(&self, features: &SegmentFeatures, scorer: Scorer) -> Decision {
        let row = FeatureRow::from(features);
        let phase = self.phase.classify(&row);
        match phase.phase {
            Phase::Active => self.type_stage(&row, scorer, phase),
            Phase::Passive => Decision {
                phase,
                gesture: None,
                shortlist: Vec::new(),
            },
        }
    }

    /// The type stage alone, for a segment known to be active (the paper's protocol for
    /// evaluating gesture types).
    pub fn decide_active(&self, features: &SegmentFeatures, scorer: Scorer) -> Decision {
        let known = PhaseDecision {
            phase: Phase::Active,
            margin: f32::INFINITY,
        };
        self.type_stage(&FeatureRow::from(features), scorer, known)
    }

    fn type_stage(&self, row: &FeatureRow, scorer: Scorer, phase: PhaseDecision) -> Decision {
        let scores = self.types.scores(row, scorer);
        let mut shortlist = ranking(&scores);
        shortlist.truncate(self.type_shortlist);
        Decision {
            phase,
            gesture: decide_scores(&scores, scorer),
            shortlist,
        }
    }

    /// The groups retrieval searches for a decision in its context.
    pub fn groups_for(&self, decision: &Decision, context: Option<&Context>) -> Vec<Group> {
        groups_for(decision, context, self.passive_context, |g| {
            self.groups.contains_key(&g)
        })
    }

    /// The library segments of a group (sorted; empty if the group has none).
    pub fn members(&self, group: Group) -> &[u32] {
        self.groups.get(&group).map_or(&[], Vec::as_slice)
    }

    /// The library segments retrieval searches for a decision in its context (sorted).
    pub fn candidates(&self, decision: &Decision, context: Option<&Context>) -> Vec<u32> {
        let mut set: Vec<u32> = self
            .groups_for(decision, context)
            .into_iter()
            .flat_map(|g| self.members(g).iter().copied())
            .collect();
        set.sort_unstable();
        set.dedup();
        set
    }
}

/// The choice with the highest accuracy; ties go to the earlier.
fn best_of<T: Copy>(accuracies: &[(T, f32)]) -> T {
    let mut best = accuracies[0];
    for &(c, a) in &accuracies[1..] {
        if a > best.1 {
            best = (c, a);
        }
    }
    best.0
}

/// At most `max` rows (with their classes) spread evenly over `rows`.
fn sample_rows<T: Copy>(
    rows: &[FeatureRow],
    classes: &[T],
    max: usize,
) -> (Vec<FeatureRow>, Vec<T>) {
    spread_sample(rows.len(), max)
        .into_iter()
        .map(|i| (rows[i], classes[i]))
        .unzip()
}

/// At most `max` indices spread evenly over `0..n` (all of them when n ≤ max).
pub fn spread_sample(n: usize, max: usize) -> Vec<usize> {
    if n <= max {
        return (0..n).collect();
    }
    (0..max).map(|k| k * n / max).collect()
}
