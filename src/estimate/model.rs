//! The fitted method for one hand of a library: phase centroids, gesture-type statistics,
//! the scorer to use, and the candidate sets retrieval searches. Fitting takes a filter, so
//! cross-validation fits the very same model on the library minus the held-out segments.
use super::gesture_type::{choose_scorer, Scorer, TypeDecision, TypeModel};
use super::phase::{PhaseDecision, PhaseModel, PhaseRule};
use super::stats::FeatureRow;
use crate::engine::SegmentFeatures;
use crate::library::Library;
use crate::mocap::hand::HandSide;
use crate::motion::Phase;
use serde::Serialize;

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

/// Settings of the phase and type stages.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ModelOptions {
    pub phase_rule: PhaseRule,
    pub scorer: ScorerChoice,
    /// Neighbours for the k-NN scorer.
    pub knn_k: usize,
    /// `auto` leaves out at most this many segments when it compares scorers, so the
    /// choice stays cheap on large libraries (spread evenly over the library).
    pub auto_max_held_out: usize,
}

impl Default for ModelOptions {
    fn default() -> Self {
        ModelOptions {
            phase_rule: PhaseRule::Sum,
            scorer: ScorerChoice::Auto,
            knn_k: 5,
            auto_max_held_out: 600,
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
    pub phase: PhaseModel,
    pub types: TypeModel,
    pub phase_rule: PhaseRule,
    /// The scorer in use, and, when `auto` chose it, every scorer's leave-one-out accuracy.
    pub scorer: Scorer,
    pub scorer_accuracy: Vec<(Scorer, f32)>,
    /// Library indices of the passive segments retrieval searches for a passive input.
    pub passive: Vec<u32>,
    /// Per label, the library indices of its active segments.
    pub by_type: Vec<Vec<u32>>,
    /// Every segment of this hand the model may use (the `flat` method's candidates).
    pub all: Vec<u32>,
}

/// The phase and type decisions for one segment, and where retrieval should look.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Decision {
    pub phase: PhaseDecision,
    /// For active segments.
    pub gesture: Option<TypeDecision>,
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
        let mut passive = Vec::new();
        let mut by_type = vec![Vec::new(); n_types];
        for (i, s) in library.segments.iter().enumerate() {
            if s.side != side || !allowed(i) {
                continue;
            }
            all.push(i as u32);
            match (s.phase, s.label) {
                (Phase::Passive, _) => passive.push(i as u32),
                (Phase::Active, Some(l)) => by_type[l as usize].push(i as u32),
                (Phase::Active, None) => {}
            }
        }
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
        let phase = PhaseModel::fit(rows.iter().map(|(r, p)| (r, *p))).ok_or({
            ModelError::OnePhaseOnly {
                side,
                present: if passive.is_empty() {
                    "active"
                } else {
                    "passive"
                },
            }
        })?;
        let mut type_rows = Vec::new();
        let mut type_labels = Vec::new();
        for (t, members) in by_type.iter().enumerate() {
            for &i in members {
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
                let held = spread_sample(type_rows.len(), options.auto_max_held_out);
                choose_scorer(
                    &type_rows,
                    &type_labels,
                    n_types,
                    options.knn_k,
                    Some(&held),
                )
            }
        };
        Ok(Model {
            side,
            phase,
            types: TypeModel::fit(&type_rows, &type_labels, n_types, options.knn_k),
            phase_rule: options.phase_rule,
            scorer,
            scorer_accuracy,
            passive,
            by_type,
            all,
        })
    }

    /// Phase, then (for an active segment) gesture type.
    pub fn decide(&self, features: &SegmentFeatures) -> Decision {
        let row = FeatureRow::from(features);
        let phase = self.phase.classify(&row, self.phase_rule);
        let gesture = match phase.phase {
            Phase::Active => self.types.classify(&row, self.scorer),
            Phase::Passive => None,
        };
        Decision { phase, gesture }
    }

    /// The library segments retrieval searches for a decision: the estimated type's active
    /// segments, or the passive set. Falls back to every segment when that set is empty.
    pub fn candidates(&self, decision: &Decision) -> &[u32] {
        let set = match (decision.phase.phase, decision.gesture) {
            (Phase::Active, Some(g)) => &self.by_type[g.label as usize],
            (Phase::Active, None) => &self.all,
            (Phase::Passive, _) => &self.passive,
        };
        if set.is_empty() {
            &self.all
        } else {
            set
        }
    }
}

/// At most `max` indices spread evenly over `0..n` (all of them when n ≤ max).
pub fn spread_sample(n: usize, max: usize) -> Vec<usize> {
    if n <= max {
        return (0..n).collect();
    }
    (0..max).map(|k| k * n / max).collect()
}
