//! One take, analysed per hand: the wrist trajectory, its segments, and (where the take has
//! them) the finger rotations. The same analysis serves library building and estimation, so
//! inputs and library are always cut and measured alike.
use super::fingers::{finger_rotations, HandLayout};
use super::segment::{segment_take, speed, Segment, SegmentOptions};
use super::wrist::{arm_length, wrist_trajectory, WristOptions, WristTrajectory};
use crate::engine::{Backend, FrameRange, SegmentBatch, SegmentFeatures};
use crate::mocap::hand::{HandMap, HandSide};
use crate::mocap::{Bvh, InvalidBvh};
use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

/// How takes are analysed (stored in a library so inputs are analysed the same way).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AnalysisOptions {
    pub wrist: WristOptions,
    pub segment: SegmentOptions,
}

/// One hand of one take.
#[derive(Clone, Debug)]
pub struct HandTake {
    pub side: HandSide,
    pub wrist: WristTrajectory,
    pub segments: Vec<Segment>,
    /// The finger layout and `frames × joints` rotations, when the take has finger joints.
    pub fingers: Option<(HandLayout, Vec<Quat>)>,
}

impl HandTake {
    /// Wrist orientations of one segment.
    pub fn orientations(&self, segment: &Segment) -> &[Quat] {
        &self.wrist.rotations[segment.start..=segment.end]
    }

    /// Wrist positions of one segment.
    pub fn positions(&self, segment: &Segment) -> &[Vec3] {
        &self.wrist.positions[segment.start..=segment.end]
    }

    /// The finger rotations of one segment, `frames × joints`.
    pub fn finger_frames(&self, segment: &Segment) -> Option<&[Quat]> {
        let (layout, rotations) = self.fingers.as_ref()?;
        let j = layout.joints.len();
        Some(&rotations[segment.start * j..(segment.end + 1) * j])
    }
}

/// Why a take cannot be analysed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnalysisError {
    #[error(transparent)]
    Invalid(#[from] InvalidBvh),
    #[error("{frames} frame(s): a take needs at least 2 to have a wrist speed")]
    TooShort { frames: usize },
    #[error("frame time {0} s: the take has no frame rate")]
    NoFrameRate(f64),
    #[error("frame time {frame_time:e} s ({fps:.3e} frames per second): fmgpu reads takes of {MIN_FPS} to {MAX_FPS} frames per second")]
    ImplausibleFrameRate { frame_time: f64, fps: f64 },
    #[error("smoothing of {0} s: it must be between 0 and {MAX_SMOOTHING_S} s")]
    BadSmoothing(f32),
}

/// The frame rates a take may have. Far outside them (a frame time of 1e-8 s, or a
/// minute) the file is broken, and per-frame work sized by the rate would be unbounded.
pub const MIN_FPS: f64 = 0.1;
pub const MAX_FPS: f64 = 10_000.0;
/// The widest speed smoothing (seconds) an analysis accepts.
pub const MAX_SMOOTHING_S: f32 = 10.0;

/// Analyses one hand of a take.
pub fn analyze_hand(
    bvh: &Bvh,
    map: &HandMap,
    options: &AnalysisOptions,
) -> Result<HandTake, AnalysisError> {
    bvh.validate()?;
    if bvh.motion.num_frames < 2 {
        return Err(AnalysisError::TooShort {
            frames: bvh.motion.num_frames,
        });
    }
    let frame_time = bvh.motion.frame_time;
    if frame_time <= 0.0 {
        return Err(AnalysisError::NoFrameRate(frame_time));
    }
    let fps = 1.0 / frame_time;
    if !(MIN_FPS..=MAX_FPS).contains(&fps) {
        return Err(AnalysisError::ImplausibleFrameRate { frame_time, fps });
    }
    let smoothing = options.segment.smoothing_s;
    if !(0.0..=MAX_SMOOTHING_S).contains(&smoothing) {
        return Err(AnalysisError::BadSmoothing(smoothing));
    }
    let wrist = wrist_trajectory(
        &bvh.skeleton,
        &bvh.motion,
        map.wrist(),
        map.forearm(),
        &options.wrist,
    );
    // Thresholds are in arm lengths per second whatever the position units.
    let per_arm = match options.wrist.normalize_scale {
        true => 1.0,
        false => 1.0 / arm_length(&bvh.skeleton, map.wrist(), map.forearm()).max(f32::EPSILON),
    };
    let s: Vec<f32> = speed(&wrist.positions, wrist.fps)
        .into_iter()
        .map(|v| v * per_arm)
        .collect();
    let segments = segment_take(&s, wrist.fps, &options.segment);
    let fingers = map.has_fingers().then(|| {
        (
            HandLayout::of(&bvh.skeleton, map),
            finger_rotations(&bvh.skeleton, &bvh.motion, map),
        )
    });
    Ok(HandTake {
        side: map.side(),
        wrist,
        segments,
        fingers,
    })
}

/// The features of every segment of every hand take, in one backend call.
pub fn take_features<B: Backend + ?Sized>(
    backend: &B,
    takes: &[&HandTake],
) -> crate::engine::Result<Vec<Vec<SegmentFeatures>>> {
    // Takes may differ in frame rate; batch per rate (almost always one batch).
    let mut out: Vec<Vec<SegmentFeatures>> = takes.iter().map(|_| Vec::new()).collect();
    let mut rates: Vec<f32> = takes.iter().map(|t| t.wrist.fps).collect();
    rates.sort_by(f32::total_cmp);
    rates.dedup();
    for fps in rates {
        let mut positions = Vec::new();
        let mut rotations = Vec::new();
        let mut ranges = Vec::new();
        let mut owners = Vec::new();
        for (ti, t) in takes.iter().enumerate().filter(|(_, t)| t.wrist.fps == fps) {
            for s in &t.segments {
                ranges.push(FrameRange {
                    start: positions.len() as u32,
                    len: s.len() as u32,
                });
                positions.extend_from_slice(t.positions(s));
                rotations.extend_from_slice(t.orientations(s));
                owners.push(ti);
            }
        }
        let features = backend.segment_features(&SegmentBatch {
            positions: &positions,
            rotations: &rotations,
            segments: &ranges,
            fps,
        })?;
        for (f, ti) in features.into_iter().zip(owners) {
            out[ti].push(f);
        }
    }
    Ok(out)
}
