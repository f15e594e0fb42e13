//! Cross-set evaluation (paper §6.1, Fig. 6: trained on the gesture clips, tested on other
//! sets): takes the library has never seen are estimated, and each estimated segment is
//! compared with the labels manifest's segment it overlaps most, for phase and gesture type.
use crate::dataset::labels::{FileLabels, SegmentPhase};
use crate::engine::Backend;
use crate::estimate::model::PhaseChoice;
use crate::estimate::pipeline::{EstimateError, EstimateOptions, Estimator};
use crate::library::Library;
use crate::mocap::hand::HandSide;
use crate::motion::analysis::{take_features, HandTake};
use crate::motion::Phase;
use serde::Serialize;

/// The agreement of one phase choice on the test takes.
#[derive(Clone, Debug, Serialize)]
pub struct CrossSetRow {
    pub phase: String,
    pub phase_agreement: f32,
    pub segments: usize,
    /// Over segments both the truth and the estimate call active.
    pub type_agreement: Option<f32>,
    pub active_both: usize,
}

/// One test take: its hands, analysed, and its ground truth.
pub struct TestTake<'a> {
    pub hands: Vec<HandTake>,
    pub truth: &'a FileLabels,
}

/// Estimates every test take under each phase choice (the rest of `options` as given) and
/// scores it against the manifest.
pub fn cross_set<B: Backend>(
    backend: &B,
    library: &Library,
    takes: &[TestTake<'_>],
    options: &EstimateOptions,
    choices: &[PhaseChoice],
) -> Result<Vec<CrossSetRow>, EstimateError> {
    let mut rows = Vec::new();
    for &choice in choices {
        let mut opts = *options;
        opts.model.phase = choice;
        let (mut phase_ok, mut n, mut type_ok, mut both) = (0, 0, 0, 0);
        for side in HandSide::ALL {
            let hands: Vec<(&HandTake, &FileLabels)> = takes
                .iter()
                .flat_map(|t| t.hands.iter().map(move |h| (h, t.truth)))
                .filter(|(h, _)| h.side == side)
                .collect();
            if hands.is_empty() || !library.segments.iter().any(|s| s.side == side) {
                continue;
            }
            let estimator = Estimator::new(backend, library, side, opts)?;
            for (hand, truth) in hands {
                let Some(labels) = truth.hands.iter().find(|h| h.hand == side) else {
                    continue;
                };
                let features = take_features(backend, &[hand])?.remove(0);
                for e in estimator.estimate(hand, &features)?.segments {
                    let overlap = |s: &crate::dataset::labels::SegmentLabel| {
                        e.end.min(s.end) as i64 - e.start.max(s.start) as i64
                    };
                    let Some(t) = labels.segments.iter().max_by_key(|s| overlap(s)) else {
                        continue;
                    };
                    let truth_active = t.phase == SegmentPhase::Active;
                    n += 1;
                    phase_ok += usize::from((e.phase == Phase::Active) == truth_active);
                    if truth_active && e.phase == Phase::Active {
                        both += 1;
                        let got = e.gesture.and_then(|g| library.labels.get(g as usize));
                        type_ok += usize::from(
                            got.is_some() && got.map(String::as_str) == t.gesture_type.as_deref(),
                        );
                    }
                }
            }
        }
        rows.push(CrossSetRow {
            phase: choice.name().to_string(),
            phase_agreement: if n > 0 {
                phase_ok as f32 / n as f32
            } else {
                0.0
            },
            segments: n,
            type_agreement: (both > 0).then(|| type_ok as f32 / both as f32),
            active_both: both,
        });
    }
    Ok(rows)
}
