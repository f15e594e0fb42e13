//! CPU mirror of `shaders/features.wgsl`: the six wrist features of each segment, one
//! segment per task (rayon), written step for step like the shader so the two agree.
use glam::{Quat, Vec3};
use rayon::prelude::*;

use crate::engine::{FrameRange, SegmentBatch, SegmentFeatures};

/// Below this |r.xyz| the rotation angle is treated as 2·|r.xyz|/w (the limit of
/// 2·atan2(s, w)/s), avoiding 0/0. Shared with the shader.
pub const SMALL_ANGLE: f32 = 1e-7;

fn normalized(q: Quat) -> Quat {
    let l = q.length();
    if l > 0.0 {
        q * (1.0 / l)
    } else {
        Quat::IDENTITY
    }
}

/// r = a · b⁻¹ for unit quaternions (b⁻¹ = conjugate), flipped to w ≥ 0.
fn relative(a: Quat, b: Quat) -> Quat {
    let r = a * b.conjugate();
    if r.w < 0.0 {
        -r
    } else {
        r
    }
}

/// Angular velocity vector (axis · angle) of a relative rotation with w ≥ 0, per frame.
fn rotation_vector(r: Quat) -> Vec3 {
    let v = Vec3::new(r.x, r.y, r.z);
    let s = v.length();
    let scale = if s > SMALL_ANGLE {
        2.0 * s.atan2(r.w) / s
    } else {
        2.0
    };
    v * scale
}

/// The features of one segment (see [`SegmentFeatures`] for the definitions).
pub fn segment_features(
    positions: &[Vec3],
    rotations: &[Quat],
    seg: FrameRange,
    fps: f32,
) -> SegmentFeatures {
    let n = seg.len as usize;
    let s = seg.start as usize;
    let mut out = SegmentFeatures {
        distance: 0.0,
        mean_orientation: Quat::IDENTITY,
        mean_speed: 0.0,
        mean_angular_speed: 0.0,
        mean_acceleration: 0.0,
        mean_angular_acceleration: 0.0,
    };
    if n == 0 {
        return out;
    }
    let p = |t: usize| positions[s + t];
    let q = |t: usize| normalized(rotations[s + t]);

    let q0 = q(0);
    let mut qsum = q0;
    let mut dist = 0.0f32;
    let mut ang = 0.0f32;
    let mut acc = 0.0f32;
    let mut ang_acc = 0.0f32;
    let mut prev_q = q0;
    let mut prev_w = Vec3::ZERO;
    for t in 1..n {
        let qt = q(t);
        qsum += if qt.dot(q0) < 0.0 { -qt } else { qt };
        dist += (p(t) - p(t - 1)).length();
        let r = relative(qt, prev_q);
        let xyz = Vec3::new(r.x, r.y, r.z).length();
        ang += 2.0 * xyz.atan2(r.w);
        let w = rotation_vector(r) * fps;
        if t >= 2 {
            acc += (p(t) - 2.0 * p(t - 1) + p(t - 2)).length();
            ang_acc += (w - prev_w).length();
        }
        prev_q = qt;
        prev_w = w;
    }
    out.distance = dist;
    let len = qsum.length();
    out.mean_orientation = if len > 1e-6 { qsum * (1.0 / len) } else { q0 };
    if n >= 2 {
        let k = (n - 1) as f32;
        out.mean_speed = dist * fps / k;
        out.mean_angular_speed = ang * fps / k;
    }
    if n >= 3 {
        let k = (n - 2) as f32;
        out.mean_acceleration = acc * fps * fps / k;
        out.mean_angular_acceleration = ang_acc * fps / k;
    }
    out
}

/// Features of every segment of a validated batch, segments in parallel.
pub fn batch_features(batch: &SegmentBatch<'_>) -> Vec<SegmentFeatures> {
    batch
        .segments
        .par_iter()
        .map(|&seg| segment_features(batch.positions, batch.rotations, seg, batch.fps))
        .collect()
}
