//! What `fmgpu estimate --json` prints, one record per hand: each segment's frames, phase,
//! gesture type and best library match. Built here so that the CLI and the Python package
//! report the same figures from the same code.
use super::pipeline::{Estimator, Method, TakeEstimate};
use crate::engine::Backend;
use crate::library::Library;
use serde::Serialize;

/// One segment of a hand's estimate (README, "estimate --json").
#[derive(Clone, Debug, Serialize)]
pub struct SegmentRecord {
    /// First and last input frame (inclusive).
    pub start: usize,
    pub end: usize,
    /// "active" or "passive" (the paper's method and the per-frame method; `None` for
    /// flat and joerg2012).
    pub phase: Option<&'static str>,
    /// The phase decision's lead over the other phase, in the decision's own units.
    pub phase_margin: Option<f32>,
    /// Active segments: the gesture type (the retrieved segment's).
    pub gesture: Option<String>,
    /// The type scorer's lead of its best type over the runner-up.
    pub gesture_margin: Option<f32>,
    pub runner_up: Option<String>,
    /// The best library segment: its source file, frames (inclusive), label and phase.
    pub library_source: Option<String>,
    pub library_frames: Option<(u32, u32)>,
    pub library_label: Option<String>,
    pub library_phase: Option<&'static str>,
    /// Its distance to the input segment: mousas and flat the DTW of Eq. 10 (divided by
    /// the input's frames), joerg2012 its weighted multi-trajectory cost.
    pub dtw_distance: Option<f32>,
}

/// One hand's estimate.
#[derive(Clone, Debug, Serialize)]
pub struct HandRecord {
    pub hand: &'static str,
    pub method: &'static str,
    pub scorer: Option<&'static str>,
    /// The per-frame method's settings (tuned on the library, or as given).
    pub frames: Option<String>,
    pub segments: Vec<SegmentRecord>,
}

impl HandRecord {
    /// The record of `estimates`, made by `estimator` (fitted on `library`).
    pub fn new<B: Backend>(
        library: &Library,
        estimator: &Estimator<'_, B>,
        estimates: &TakeEstimate,
    ) -> HandRecord {
        let method = estimator.options.method;
        let segments = estimates
            .segments
            .iter()
            .map(|e| {
                let best = e.retrieved.first();
                let seg = best.map(|b| &library.segments[b.segment as usize]);
                let d = e.decision.as_ref();
                let g = d.and_then(|d| d.gesture);
                let name = |l: u32| library.labels.get(l as usize).cloned();
                SegmentRecord {
                    start: e.start,
                    end: e.end,
                    // The per-frame method's phase is its neighbours' vote.
                    phase: (d.is_some() || method == Method::Frames).then(|| e.phase.name()),
                    phase_margin: d.map(|d| d.phase.margin),
                    gesture: e.gesture.and_then(name),
                    gesture_margin: g.map(|g| g.margin),
                    runner_up: g.and_then(|g| g.runner_up).and_then(name),
                    library_source: seg.map(|s| library.sources[s.source as usize].clone()),
                    library_frames: seg.map(|s| (s.start, s.end)),
                    library_label: best
                        .and_then(|b| library.label_of(b.segment as usize))
                        .map(str::to_string),
                    library_phase: seg.map(|s| s.phase.name()),
                    dtw_distance: best.map(|b| b.distance),
                }
            })
            .collect();
        HandRecord {
            hand: estimator.side().name(),
            method: method.name(),
            scorer: estimator.model.as_ref().map(|m| m.scorer.name()),
            frames: estimator.frames.as_ref().map(|f| f.options.describe()),
            segments,
        }
    }
}
