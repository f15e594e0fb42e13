//! Per-frame estimation over wrist-motion windows (the motion-matching idea, METHOD.md
//! "Per frame beats per segment on real takes"): every frame is described by its wrist's
//! root-relative position, orientation and velocity over a short window around it, the k
//! nearest library frames in that (standardised, weighted) space are found by the
//! backend's nearest-neighbour search, and their finger poses are averaged in quaternion
//! space and lightly smoothed over time. This module holds the host side: the window
//! features, their scaling, pose averaging and smoothing.
use super::stats::{median_quat, normalized_or, slerp};
use crate::engine::{Backend, EngineError, Points};
use crate::library::{Library, LibraryError};
use crate::motion::analysis::HandTake;
use crate::motion::fingers::HandLayout;
use crate::motion::retarget::Retarget;
use crate::motion::Phase;
use glam::{Mat3, Quat, Vec3, Vec4};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Which part of the wrist's motion a feature dimension describes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameChannel {
    /// Root-relative wrist position (arm lengths) at each sample of the window.
    Position,
    /// Wrist orientation at each sample, as the rotated x and y axes (continuous, with no
    /// quaternion sign to resolve).
    Orientation,
    /// Linear and angular wrist velocity at the frame itself.
    Velocity,
}

/// The shape of the window and how much each channel counts.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindowOptions {
    /// The window reaches this far before and after the frame (seconds).
    pub half_width_s: f32,
    /// Samples on each side of the frame (the frame itself is sampled too).
    pub samples_per_side: usize,
    /// Weights of the channels' total contributions to the squared distance.
    pub position_weight: f32,
    pub orientation_weight: f32,
    pub velocity_weight: f32,
}

impl Default for WindowOptions {
    fn default() -> Self {
        WindowOptions {
            half_width_s: 0.5,
            samples_per_side: 2,
            position_weight: 1.0,
            orientation_weight: 1.0,
            velocity_weight: 0.5,
        }
    }
}

impl WindowOptions {
    /// The window's sample offsets, in seconds, earliest first.
    pub fn offsets_s(&self) -> Vec<f32> {
        let n = self.samples_per_side as i32;
        (-n..=n)
            .map(|i| {
                if n == 0 {
                    0.0
                } else {
                    self.half_width_s * i as f32 / n as f32
                }
            })
            .collect()
    }

    /// The channel of every feature dimension, in the order [`window_features`] writes
    /// them: per sample position (3) and orientation axes (6), then velocity (6).
    pub fn channels(&self) -> Vec<FrameChannel> {
        let mut out = Vec::new();
        for _ in self.offsets_s() {
            out.extend([FrameChannel::Position; 3]);
            out.extend([FrameChannel::Orientation; 6]);
        }
        out.extend([FrameChannel::Velocity; 6]);
        out
    }

    pub fn dim(&self) -> usize {
        9 * (2 * self.samples_per_side + 1) + 6
    }

    fn weight(&self, c: FrameChannel) -> f32 {
        match c {
            FrameChannel::Position => self.position_weight,
            FrameChannel::Orientation => self.orientation_weight,
            FrameChannel::Velocity => self.velocity_weight,
        }
        .max(0.0)
    }
}

/// The window features of every frame of a wrist trajectory, `frames × dim` row-major
/// (see [`WindowOptions::channels`]). Samples before the first or after the last frame
/// take the end frames (the wrist held still there).
pub fn window_features(
    positions: &[Vec3],
    rotations: &[Quat],
    fps: f32,
    options: &WindowOptions,
) -> Vec<f32> {
    let n = positions.len().min(rotations.len());
    let dim = options.dim();
    let steps: Vec<i64> = options
        .offsets_s()
        .iter()
        .map(|o| (o * fps).round() as i64)
        .collect();
    let at = |t: i64| t.clamp(0, n as i64 - 1) as usize;
    let mut out = Vec::with_capacity(n * dim);
    for t in 0..n as i64 {
        for &s in &steps {
            let i = at(t + s);
            out.extend(positions[i].to_array());
            let m = Mat3::from_quat(rotations[i].normalize());
            out.extend(m.x_axis.to_array());
            out.extend(m.y_axis.to_array());
        }
        // Central differences (one-sided at the ends), per second.
        let (a, b) = (at(t - 1), at(t + 1));
        let span = (b - a).max(1) as f32 / fps;
        out.extend(((positions[b] - positions[a]) / span).to_array());
        let mut r = rotations[b] * rotations[a].inverse();
        if r.w < 0.0 {
            r = -r;
        }
        let (axis, angle) = r.normalize().to_axis_angle();
        let omega = if axis.is_finite() && angle.is_finite() {
            axis * angle / span
        } else {
            Vec3::ZERO
        };
        out.extend(omega.to_array());
    }
    out
}

/// Per-dimension standardisation and channel weighting: `scaled = (x − mean) · scale`,
/// with `scale = sqrt(w_channel / dims_in_channel) / std`, so each channel's expected
/// contribution to a squared distance is its weight whatever its number of dimensions.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameScaler {
    pub mean: Vec<f32>,
    pub scale: Vec<f32>,
}

impl FrameScaler {
    /// Fits on `rows` (`len × dim`, row-major). A dimension that does not vary gets scale 0
    /// (it cannot tell frames apart).
    pub fn fit(rows: &[f32], options: &WindowOptions) -> FrameScaler {
        let dim = options.dim();
        let mut sums = FeatureSums::new(rows.get(..dim).unwrap_or(&vec![0.0; dim]));
        for row in rows.chunks_exact(dim.max(1)) {
            sums.add_row(row);
        }
        Self::from_sums(&sums, options)
    }

    /// The fit on the rows `sums` sums (the variance as `E(d²) − E(d)²` of the shifted
    /// values d, in f64).
    pub fn from_sums(sums: &FeatureSums, options: &WindowOptions) -> FrameScaler {
        let channels = options.channels();
        let n = sums.rows.max(1) as f64;
        let shifted_mean: Vec<f64> = sums.sum.iter().map(|s| s / n).collect();
        let sq: Vec<f64> = sums
            .squares
            .iter()
            .zip(&shifted_mean)
            .map(|(s, m)| (s - n * m * m).max(0.0))
            .collect();
        let mean = shifted_mean
            .iter()
            .zip(&sums.shift)
            .map(|(m, &k)| k as f64 + m);
        let count = |c: FrameChannel| channels.iter().filter(|&&x| x == c).count() as f32;
        let scale = channels
            .iter()
            .zip(&sq)
            .map(|(&c, &s)| {
                let std = (s / n).sqrt() as f32;
                if std > 1e-6 {
                    (options.weight(c) / count(c)).sqrt() / std
                } else {
                    0.0
                }
            })
            .collect();
        FrameScaler {
            mean: mean.map(|m| m as f32).collect(),
            scale,
        }
    }

    /// Scales `rows` in place.
    pub fn apply(&self, rows: &mut [f32]) {
        let dim = self.mean.len();
        for row in rows.chunks_exact_mut(dim) {
            for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.scale) {
                *x = (*x - m) * s;
            }
        }
    }

    /// One row scaled into `out` (as [`FrameScaler::apply`] scales it).
    pub fn scale_into(&self, row: &[f32], out: &mut [f32]) {
        for (((o, x), m), s) in out.iter_mut().zip(row).zip(&self.mean).zip(&self.scale) {
            *o = (x - m) * s;
        }
    }
}

/// Per-dimension sums of feature rows less a fixed shift (f64): what a [`FrameScaler`] is
/// fitted from, kept per segment by [`LibraryFrames`] so a fit on some of its segments
/// adds a few sums instead of reading every row. The shift (one row of the table) keeps a
/// constant dimension's spread exactly 0 and a near-constant one's free of cancellation.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureSums {
    pub rows: usize,
    pub shift: Vec<f32>,
    pub sum: Vec<f64>,
    pub squares: Vec<f64>,
}

impl FeatureSums {
    pub fn new(shift: &[f32]) -> Self {
        FeatureSums {
            rows: 0,
            shift: shift.to_vec(),
            sum: vec![0.0; shift.len()],
            squares: vec![0.0; shift.len()],
        }
    }

    pub fn add_row(&mut self, row: &[f32]) {
        self.rows += 1;
        for (((s, q), &x), &k) in self
            .sum
            .iter_mut()
            .zip(&mut self.squares)
            .zip(row)
            .zip(&self.shift)
        {
            let d = x as f64 - k as f64;
            *s += d;
            *q += d * d;
        }
    }

    /// Adds sums taken with the same shift.
    pub fn add(&mut self, other: &FeatureSums) {
        debug_assert_eq!(self.shift, other.shift);
        self.rows += other.rows;
        for (s, o) in self.sum.iter_mut().zip(&other.sum) {
            *s += o;
        }
        for (q, o) in self.squares.iter_mut().zip(&other.squares) {
            *q += o;
        }
    }
}

/// The weighted mean of `poses` (each `joints` rotations), joint by joint: each pose's
/// quaternion sign-aligned to the first pose's, summed with its weight and normalised.
pub fn average_pose<'p>(
    poses: impl Iterator<Item = (&'p [Quat], f32)>,
    joints: usize,
    out: &mut [Quat],
) {
    let mut acc = vec![Vec4::ZERO; joints];
    let mut reference: Option<Vec<Vec4>> = None;
    for (pose, w) in poses {
        let r = reference.get_or_insert_with(|| pose.iter().map(|&q| Vec4::from(q)).collect());
        for ((a, &q), &rq) in acc.iter_mut().zip(pose).zip(r.iter()) {
            let v = Vec4::from(q);
            *a += if v.dot(rq) < 0.0 { -v } else { v } * w;
        }
    }
    for (o, a) in out.iter_mut().zip(acc) {
        *o = normalized_or(a, Quat::IDENTITY);
    }
}

/// Joint by joint, the geometric median ([`median_quat`]) of the poses of `rows`, from
/// `mean`: over at most [`MEDIAN_SAMPLE`] of them spread evenly, so a fit over a big
/// library costs no more than one over a small one.
fn median_pose(frames: &LibraryFrames, rows: &[u32], mean: &[Quat]) -> Vec<Quat> {
    let step = rows.len().div_ceil(MEDIAN_SAMPLE).max(1);
    let sample: Vec<usize> = rows.iter().step_by(step).map(|&r| r as usize).collect();
    let mut joint = Vec::with_capacity(sample.len());
    mean.iter()
        .enumerate()
        .map(|(j, &m)| {
            joint.clear();
            joint.extend(sample.iter().map(|&r| frames.pose(r)[j]));
            median_quat(&joint, m, MEDIAN_ITERATIONS)
        })
        .collect()
}

/// The frames [`median_pose`] looks at, and its most reweighting steps (it stops sooner
/// once a step no longer lowers the summed distance).
const MEDIAN_SAMPLE: usize = 1024;
const MEDIAN_ITERATIONS: usize = 16;

/// Gaussian smoothing over time of `frames × joints` rotations (σ in frames; 0 leaves
/// them as they are): each output frame is the normalised, sign-aligned weighted mean of
/// its neighbours within 3σ, the window clipped at the ends.
pub fn smooth_rotations(rotations: &[Quat], joints: usize, sigma_frames: f32) -> Vec<Quat> {
    if joints == 0 || sigma_frames <= 0.0 {
        return rotations.to_vec();
    }
    let frames = rotations.len() / joints;
    let reach = (3.0 * sigma_frames).ceil() as usize;
    let kernel: Vec<f32> = (0..=reach)
        .map(|d| (-0.5 * (d as f32 / sigma_frames).powi(2)).exp())
        .collect();
    let mut out = vec![Quat::IDENTITY; rotations.len()];
    for t in 0..frames {
        let lo = t.saturating_sub(reach);
        let hi = (t + reach).min(frames - 1);
        for j in 0..joints {
            let center = Vec4::from(rotations[t * joints + j]);
            let mut acc = Vec4::ZERO;
            for u in lo..=hi {
                let v = Vec4::from(rotations[u * joints + j]);
                let v = if v.dot(center) < 0.0 { -v } else { v };
                acc += v * kernel[t.abs_diff(u)];
            }
            out[t * joints + j] = normalized_or(acc, rotations[t * joints + j]);
        }
    }
    out
}

/// The median of `values` (reordered); 0 when empty.
fn median(values: &mut [f32]) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f32::total_cmp);
    values[values.len() / 2]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::stats::angle_between;

    #[test]
    fn window_samples_and_velocities_by_hand() {
        // 10 frames at 10 fps moving +x at 1 unit/s, turning about z at 1 rad/s.
        let positions: Vec<Vec3> = (0..10)
            .map(|t| Vec3::new(t as f32 * 0.1, 0.0, 0.0))
            .collect();
        let rotations: Vec<Quat> = (0..10)
            .map(|t| Quat::from_rotation_z(t as f32 * 0.1))
            .collect();
        let options = WindowOptions {
            half_width_s: 0.2,
            samples_per_side: 1,
            ..Default::default()
        };
        assert_eq!(options.offsets_s(), vec![-0.2, 0.0, 0.2]);
        let dim = options.dim();
        assert_eq!(dim, 33);
        assert_eq!(options.channels().len(), dim);
        let f = window_features(&positions, &rotations, 10.0, &options);
        assert_eq!(f.len(), 10 * dim);
        let row = &f[5 * dim..6 * dim];
        // Samples at frames 3, 5, 7: positions 0.3, 0.5, 0.7 on x.
        for (k, x) in [0.3f32, 0.5, 0.7].iter().enumerate() {
            assert!((row[9 * k] - x).abs() < 1e-6, "{row:?}");
            // The rotated x axis of a turn by θ about z is (cos θ, sin θ, 0).
            let theta = (3 + 2 * k) as f32 * 0.1;
            assert!((row[9 * k + 3] - theta.cos()).abs() < 1e-6);
            assert!((row[9 * k + 4] - theta.sin()).abs() < 1e-6);
            // ... and its y axis (−sin θ, cos θ, 0).
            assert!((row[9 * k + 6] + theta.sin()).abs() < 1e-6);
        }
        // Velocity (1, 0, 0) per second, angular velocity (0, 0, 1) rad/s.
        let v = &row[27..];
        for (got, want) in v.iter().zip([1.0, 0.0, 0.0, 0.0, 0.0, 1.0]) {
            assert!((got - want).abs() < 1e-4, "{v:?}");
        }
        // At the first frame the window holds the first frame and differences are one-sided.
        let first = &f[..dim];
        assert!((first[0] - 0.0).abs() < 1e-6 && (first[27] - 1.0).abs() < 1e-4);
    }

    #[test]
    fn scaling_makes_channel_weights_the_expected_contributions() {
        let options = WindowOptions {
            half_width_s: 0.0,
            samples_per_side: 0,
            position_weight: 4.0,
            orientation_weight: 1.0,
            velocity_weight: 0.0,
        };
        let mut rng = crate::rng::Rng::new(5);
        let dim = options.dim();
        let rows: Vec<f32> = (0..2000 * dim)
            .map(|_| rng.normal() as f32 * 3.0 + 1.0)
            .collect();
        let scaler = FrameScaler::fit(&rows, &options);
        let mut scaled = rows.clone();
        scaler.apply(&mut scaled);
        // Per channel, the mean squared scaled value summed over its dimensions is its
        // weight (each dimension has unit variance before weighting).
        let channels = options.channels();
        for (c, want) in [
            (FrameChannel::Position, 4.0),
            (FrameChannel::Orientation, 1.0),
            (FrameChannel::Velocity, 0.0),
        ] {
            let got: f64 = scaled
                .chunks_exact(dim)
                .map(|r| {
                    r.iter()
                        .zip(&channels)
                        .filter(|(_, &k)| k == c)
                        .map(|(x, _)| (*x as f64).powi(2))
                        .sum::<f64>()
                })
                .sum::<f64>()
                / 2000.0;
            assert!((got - want).abs() < 1e-3 * want.max(1.0), "{c:?}: {got}");
        }
    }

    #[test]
    fn sums_of_parts_fit_the_scaler_of_the_whole_and_a_constant_stays_unscaled() {
        let options = WindowOptions {
            half_width_s: 0.0,
            samples_per_side: 0,
            ..WindowOptions::default()
        };
        let dim = options.dim();
        let mut rng = crate::rng::Rng::new(9);
        // Dimension 0 is a constant no float sums exactly (0.7), dimension 1 a small spread
        // about a large mean (where E[x²] − E[x]² would cancel without the shift).
        let rows: Vec<f32> = (0..3000)
            .flat_map(|_| {
                let mut r: Vec<f32> = (0..dim).map(|_| rng.normal() as f32 * 2.0 - 1.0).collect();
                r[0] = 0.7;
                r[1] = 1000.0 + rng.normal() as f32 * 0.01;
                r
            })
            .collect();
        let whole = FrameScaler::fit(&rows, &options);
        let mut parts = FeatureSums::new(&rows[..dim]);
        for part in rows.chunks(dim * 250) {
            let mut sums = FeatureSums::new(&rows[..dim]);
            for row in part.chunks_exact(dim) {
                sums.add_row(row);
            }
            parts.add(&sums);
        }
        let pieced = FrameScaler::from_sums(&parts, &options);
        assert_eq!(whole.scale[0], 0.0);
        assert_eq!(pieced.scale[0], 0.0);
        // The small spread measured right: scale = sqrt(w / dims) / σ with σ ≈ 0.01.
        let expected = (options.position_weight / 3.0).sqrt() / 0.01;
        assert!(
            (whole.scale[1] / expected - 1.0).abs() < 0.05,
            "{}",
            whole.scale[1]
        );
        for (a, b) in whole.scale.iter().zip(&pieced.scale) {
            assert!((a - b).abs() <= 1e-5 * a.abs(), "{a} vs {b}");
        }
        for (a, b) in whole.mean.iter().zip(&pieced.mean) {
            assert!((a - b).abs() <= 1e-6 * a.abs().max(1.0), "{a} vs {b}");
        }
    }

    #[test]
    fn averages_and_smoothing_respect_quaternion_signs() {
        let a = Quat::from_rotation_x(0.2);
        let b = Quat::from_rotation_x(0.4);
        let mut out = [Quat::IDENTITY];
        // −b is the same rotation as b: the mean of a and −b is the rotation by 0.3.
        let nb = -b;
        average_pose(
            [(&[a][..], 1.0), (std::slice::from_ref(&nb), 1.0)].into_iter(),
            1,
            &mut out,
        );
        assert!(
            angle_between(out[0], Quat::from_rotation_x(0.3)) < 1e-5,
            "{out:?}"
        );
        // Weights 3:1 pull the mean to 0.25 (for small angles, nearly linear).
        average_pose([(&[a][..], 3.0), (&[b][..], 1.0)].into_iter(), 1, &mut out);
        assert!(angle_between(out[0], Quat::from_rotation_x(0.25)) < 1e-3);
        // Smoothing a constant rotation (with flipped signs) leaves it; smoothing a step
        // puts the middle halfway.
        let constant: Vec<Quat> = (0..9).map(|t| if t % 2 == 0 { a } else { -a }).collect();
        for q in smooth_rotations(&constant, 1, 1.5) {
            assert!(angle_between(q, a) < 1e-5);
        }
        let step: Vec<Quat> = (0..9)
            .map(|t| {
                if t < 4 {
                    a
                } else if t == 4 {
                    Quat::from_rotation_x(0.3)
                } else {
                    b
                }
            })
            .collect();
        let s = smooth_rotations(&step, 1, 1.0);
        assert!(angle_between(s[4], Quat::from_rotation_x(0.3)) < 1e-4);
        assert!(angle_between(s[0], a) < 0.02 && angle_between(s[8], b) < 0.02);
        assert_eq!(smooth_rotations(&step, 1, 0.0), step);
    }
}

/// Which library frames a frame's neighbours may come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameRestrict {
    /// Any frame of the hand.
    None,
    /// The paper's hierarchy per frame: a frame of a segment decided active takes its
    /// neighbours from the active frames of the segment's estimated gesture type, a
    /// passive one from the passive frames.
    Type,
}

impl FrameRestrict {
    pub fn name(self) -> &'static str {
        match self {
            FrameRestrict::None => "none",
            FrameRestrict::Type => "type",
        }
    }

    pub fn parse(name: &str) -> Option<FrameRestrict> {
        [FrameRestrict::None, FrameRestrict::Type]
            .into_iter()
            .find(|r| r.name() == name)
    }
}

/// Settings of the per-frame method.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameOptions {
    pub window: WindowOptions,
    /// Neighbours averaged per frame.
    pub k: usize,
    /// σ of the temporal smoothing of the averaged poses, seconds.
    pub smoothing_s: f32,
    pub restrict: FrameRestrict,
    /// Every n-th library frame is a reference (neighbouring frames are near copies).
    pub stride: usize,
    /// How far a frame's nearest neighbour may be before its pose is drawn toward the
    /// library's median pose (a gesture the library lacks).
    #[serde(default = "Confidence::off")]
    pub confidence: Confidence,
    /// How far a fully confident frame's pose goes from the median pose toward its
    /// neighbours' (1: all the way). Less hedges where a library's neighbours are noisy,
    /// as the tuning finds on some real captures; applies only while the confidence is on.
    #[serde(default = "full_pull")]
    pub pull: f32,
}

/// [`FrameOptions::pull`] (and a tuning trial's) of libraries stored before it existed.
pub(crate) fn full_pull() -> f32 {
    1.0
}

/// A frame's confidence from its nearest neighbour's distance d, in units of the fit's
/// typical held-out nearest distance (a frame of a take the library does not hold, but
/// whose gestures it does): 1 up to `near`, falling linearly to 0 at `far`; the pose is
/// slerped from [`FrameFit::fallback_pose`] toward the neighbours' by the confidence.
/// `far` ≤ `near` turns it off.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Confidence {
    pub near: f32,
    pub far: f32,
}

impl Default for Confidence {
    /// Measured against the class-wise distance scales of [`FrameFit`] on the hard
    /// generated set (seeds 1–4, right hand): 0.8,5 gives G 4.0 / 2.2 / −0.4 / 1.2 % with
    /// its gesture types held out (`--cv label`; −5.7 / −7.7 / −8.4 / −6.1 % with no
    /// fallback) and 55.3 / 55.2 / 46.0 / 53.4 % leave-one-file-out, against 1.9 / −0.3 /
    /// −4.6 / −1.9 % and 54.7 / 53.9 / 44.9 / 53.3 % for the earlier 1.5,3, at no cost on
    /// the easy set (4.14° both hands, as 1.5,3); see README.
    fn default() -> Self {
        Confidence {
            near: 0.8,
            far: 5.0,
        }
    }
}

impl Confidence {
    /// No fallback (what libraries tuned before it existed stored).
    pub fn off() -> Confidence {
        Confidence {
            near: 0.0,
            far: 0.0,
        }
    }

    pub fn is_on(&self) -> bool {
        self.far > self.near
    }

    /// The confidence of a nearest distance `ratio` times the typical one.
    pub fn of(&self, ratio: f32) -> f32 {
        if !self.is_on() {
            return 1.0;
        }
        ((self.far - ratio) / (self.far - self.near)).clamp(0.0, 1.0)
    }
}

impl FrameOptions {
    /// The tunable settings in a few words, e.g. `window 0.25 s, P/O/V 1/0.5/1, k 8, σ 0.05 s`
    /// (and `, pull 0.75` where the pull is less than 1).
    pub fn describe(&self) -> String {
        let w = &self.window;
        let pull = if self.pull < 1.0 {
            format!(", pull {}", self.pull)
        } else {
            String::new()
        };
        format!(
            "window {} s, P/O/V {}/{}/{}, k {}, σ {} s{pull}",
            w.half_width_s,
            w.position_weight,
            w.orientation_weight,
            w.velocity_weight,
            self.k,
            self.smoothing_s
        )
    }
}

impl Default for FrameOptions {
    fn default() -> Self {
        FrameOptions {
            window: WindowOptions::default(),
            k: 8,
            smoothing_s: 0.05,
            restrict: FrameRestrict::None,
            stride: 2,
            confidence: Confidence::default(),
            pull: 1.0,
        }
    }
}

/// Every frame of one hand of a library: its window features (unscaled), where it comes
/// from, and its finger pose in the hand's working layout. Consecutive segments of a take
/// share their boundary frame; it is kept once, with the later segment.
#[derive(Debug)]
pub struct LibraryFrames {
    /// The window shape the features were computed with: half width (s), samples per side.
    pub shape: (f32, usize),
    pub dim: usize,
    /// `rows × dim`.
    pub features: Vec<f32>,
    /// Per row: the library segment and its source take.
    pub segment: Vec<u32>,
    pub source: Vec<u32>,
    pub layout: HandLayout,
    /// `rows × layout.joints.len()`.
    pub fingers: Vec<Quat>,
    /// Per source take, where its rows are (a take's rows are consecutive and in frame
    /// order).
    pub takes: std::collections::BTreeMap<u32, FramesTake>,
    /// Per segment (in row order, its rows consecutive): the segment and its rows' sums,
    /// all less `sum_shift` (the first row; zeros while there is none).
    pub segment_sums: Vec<(u32, FeatureSums)>,
    pub sum_shift: Vec<f32>,
}

/// Where a source take's frames sit among the rows of [`LibraryFrames`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FramesTake {
    pub first_row: usize,
    /// The take frame the first row holds.
    pub first_frame: u32,
    pub fps: f32,
}

impl LibraryFrames {
    pub fn rows(&self) -> usize {
        self.segment.len()
    }

    /// The finger pose of row `r`.
    pub fn pose(&self, r: usize) -> &[Quat] {
        let j = self.layout.joints.len();
        &self.fingers[r * j..(r + 1) * j]
    }

    /// The frames of `members` (sorted library segments of one hand), take by take.
    pub fn build(
        library: &Library,
        members: &[u32],
        window: &WindowOptions,
    ) -> Result<LibraryFrames, LibraryError> {
        let side = members.first().map_or(crate::mocap::HandSide::Right, |&g| {
            library.segments[g as usize].side
        });
        let layout = library
            .working_layout(side)
            .cloned()
            .unwrap_or_else(|| HandLayout {
                side,
                wrist: String::new(),
                forearm: None,
                joints: Vec::new(),
            });
        let mut out = LibraryFrames {
            shape: (window.half_width_s, window.samples_per_side),
            dim: window.dim(),
            features: Vec::new(),
            segment: Vec::new(),
            source: Vec::new(),
            layout,
            fingers: Vec::new(),
            takes: Default::default(),
            segment_sums: Vec::new(),
            sum_shift: vec![0.0; window.dim()],
        };
        let mut sources: Vec<u32> = members
            .iter()
            .map(|&g| library.segments[g as usize].source)
            .collect();
        sources.sort_unstable();
        sources.dedup();
        let mut retargets: Vec<Option<Option<Retarget>>> = vec![None; library.layouts.len()];
        for source in sources {
            let segments: Vec<u32> = library
                .take_segments(source, side)
                .into_iter()
                .filter(|g| members.binary_search(g).is_ok())
                .collect();
            let Some(take) = library.segments_take(&segments) else {
                continue;
            };
            let w = &take.take.wrist;
            let features = window_features(&w.positions, &w.rotations, w.fps, window);
            out.takes.insert(
                source,
                FramesTake {
                    first_row: out.rows(),
                    first_frame: take.origin,
                    fps: w.fps,
                },
            );
            let last = segments.len() - 1;
            for (i, (&g, s)) in segments.iter().zip(&take.take.segments).enumerate() {
                let seg = &library.segments[g as usize];
                let retarget = retargets[seg.layout as usize].get_or_insert_with(|| {
                    let from = &library.layouts[seg.layout as usize];
                    (*from != out.layout).then(|| Retarget::new(from, &out.layout))
                });
                let fingers = library.fingers(g as usize)?;
                let fingers = match retarget {
                    Some(r) => std::borrow::Cow::Owned(r.apply_frames(&fingers)),
                    None => fingers,
                };
                let joints = out.layout.joints.len();
                let end = if i == last { s.end } else { s.end - 1 };
                if out.features.is_empty() {
                    out.sum_shift = features[s.start * out.dim..(s.start + 1) * out.dim].to_vec();
                }
                let mut sums = FeatureSums::new(&out.sum_shift);
                for t in s.start..=end {
                    let row = &features[t * out.dim..(t + 1) * out.dim];
                    sums.add_row(row);
                    out.features.extend_from_slice(row);
                    out.segment.push(g);
                    out.source.push(source);
                    let f = t - s.start;
                    out.fingers
                        .extend_from_slice(&fingers[f * joints..(f + 1) * joints]);
                }
                out.segment_sums.push((g, sums));
            }
        }
        Ok(out)
    }
}

/// The per-frame method fitted on the frames a fit may use: their scaling and the
/// reference sets resident on the backend (all frames, and with [`FrameRestrict::Type`]
/// one set per gesture type's active frames and one of the passive frames).
pub struct FrameFit<B: Backend> {
    pub options: FrameOptions,
    pub frames: Arc<LibraryFrames>,
    pub scaler: FrameScaler,
    /// Per reference set: which frames it holds (rows of `frames`), and the resident set.
    sets: Vec<(FrameSet, Vec<u32>, B::PointRefs)>,
    /// The mean finger pose of the fit's frames.
    pub mean_pose: Vec<Quat>,
    /// What an unconfident frame falls back to: joint by joint, the rotation nearest the
    /// fit's frames on the whole (their geometric median, [`median_quat`]), which the
    /// finger error favours over the mean when the gesture is unknown (on the hard set with
    /// its gesture types held out, G −20.7 % / −13.7 % against −21.7 % / −15.8 % for the
    /// mean, see README). The mean pose while [`FrameOptions::confidence`] is off.
    pub fallback_pose: Vec<Quat>,
    /// The typical nearest-neighbour distance (unsquared) of a reference frame among the
    /// references of other groups: the unit of [`Confidence`]; 0 when there is no other
    /// group.
    pub distance_scale: f32,
    /// The same per class of frame (passive, or active of a gesture type), where the class
    /// has enough references to tell: a frame is judged against the density of the class
    /// its nearest neighbour belongs to, since idle frames lie much closer together than
    /// gesture strokes (one scale for all made confident strokes look like outliers).
    class_scales: std::collections::BTreeMap<FrameClass, f32>,
    /// Each library segment's class.
    segment_class: Vec<FrameClass>,
}

/// What [`FrameFit`]'s per-class distance scales are kept by: passive frames, active ones
/// of a gesture type, and active unlabelled ones (`All`).
type FrameClass = FrameSet;

/// A reference set of the per-frame method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum FrameSet {
    All,
    Type(u32),
    Passive,
}

impl<B: Backend> FrameFit<B> {
    /// Fits on the rows of `frames` whose segment `keeps` keeps. `group_of` names each
    /// row's group, the unit a search may leave out (the source take for users; tuning's
    /// held-out units).
    pub fn new(
        backend: &B,
        library: &Library,
        frames: Arc<LibraryFrames>,
        options: FrameOptions,
        keeps: impl Fn(u32) -> bool,
        group_of: impl Fn(usize) -> u32,
    ) -> Result<Self, EngineError> {
        // The segments in row order, each its rows' sums: `keeps` asked once per segment
        // gives both the kept rows and the scaler's sums.
        let mut kept: Vec<u32> = Vec::new();
        let mut sums = FeatureSums::new(&frames.sum_shift);
        let mut first_row = 0u32;
        for (g, s) in &frames.segment_sums {
            let rows = first_row..first_row + s.rows as u32;
            if keeps(*g) {
                sums.add(s);
                kept.extend(rows.clone());
            }
            first_row = rows.end;
        }
        debug_assert_eq!(first_row as usize, frames.rows());
        let dim = frames.dim;
        let row = |r: u32| &frames.features[r as usize * dim..(r as usize + 1) * dim];
        let scaler = FrameScaler::from_sums(&sums, &options.window);
        let stride = options.stride.max(1);
        let references: Vec<u32> = kept.iter().copied().step_by(stride).collect();
        let mut wanted: Vec<(FrameSet, Vec<u32>)> = vec![(FrameSet::All, references.clone())];
        if options.restrict == FrameRestrict::Type {
            let mut by_set: std::collections::BTreeMap<FrameSet, Vec<u32>> = Default::default();
            for &r in &references {
                let s = &library.segments[frames.segment[r as usize] as usize];
                let set = match (s.phase, s.label) {
                    (Phase::Active, Some(l)) => FrameSet::Type(l),
                    (Phase::Active, None) => continue,
                    (Phase::Passive, _) => FrameSet::Passive,
                };
                by_set.entry(set).or_default().push(r);
            }
            wanted.extend(by_set);
        }
        let mut sets = Vec::with_capacity(wanted.len());
        for (set, members) in wanted {
            let mut data = vec![0.0; members.len() * dim];
            for (out, &r) in data.chunks_exact_mut(dim).zip(&members) {
                scaler.scale_into(row(r), out);
            }
            let groups: Vec<u32> = members.iter().map(|&r| group_of(r as usize)).collect();
            let refs = backend.upload_points(&Points::from_vec(dim, data)?, &groups)?;
            sets.push((set, members, refs));
        }
        let joints = frames.layout.joints.len();
        let mut mean_pose = vec![Quat::IDENTITY; joints];
        average_pose(
            kept.iter().map(|&r| (frames.pose(r as usize), 1.0)),
            joints,
            &mut mean_pose,
        );
        // Nothing falls back while the confidence is off: no median to find then.
        let fallback_pose = if options.confidence.is_on() {
            median_pose(&frames, &kept, &mean_pose)
        } else {
            mean_pose.clone()
        };
        let mut fit = FrameFit {
            options,
            frames,
            scaler,
            sets,
            mean_pose,
            fallback_pose,
            distance_scale: 0.0,
            class_scales: Default::default(),
            segment_class: library
                .segments
                .iter()
                .map(|s| match (s.phase, s.label) {
                    (Phase::Passive, _) => FrameSet::Passive,
                    (Phase::Active, Some(l)) => FrameSet::Type(l),
                    (Phase::Active, None) => FrameSet::All,
                })
                .collect(),
        };
        if options.confidence.is_on() {
            fit.typical_distances(backend, &references, &group_of)?;
        }
        Ok(fit)
    }

    /// The median nearest distance, among the references of other groups, of references
    /// spread evenly over each class (at least 128 in all): overall, and per class with
    /// at least `MIN_CLASS` of them.
    fn typical_distances(
        &mut self,
        backend: &B,
        references: &[u32],
        group_of: &impl Fn(usize) -> u32,
    ) -> Result<(), EngineError> {
        const SAMPLE: usize = 128;
        const PER_CLASS: usize = 32;
        const MIN_CLASS: usize = 8;
        let mut by_class: std::collections::BTreeMap<FrameClass, Vec<usize>> = Default::default();
        for &r in references {
            by_class
                .entry(self.class_of_row(r as usize))
                .or_default()
                .push(r as usize);
        }
        let per_class = PER_CLASS.max(SAMPLE.div_ceil(by_class.len().max(1)));
        let mut rows = Vec::new();
        let mut classes = Vec::new();
        for (&class, members) in &by_class {
            let step = members.len().div_ceil(per_class).max(1);
            for &r in members.iter().step_by(step) {
                rows.push(r);
                classes.push(class);
            }
        }
        let groups: Vec<u32> = rows.iter().map(|&r| group_of(r)).collect();
        let found = self.neighbours_of_rows(backend, &rows, &groups, 1)?;
        let mut all = Vec::new();
        let mut per: std::collections::BTreeMap<FrameClass, Vec<f32>> = Default::default();
        for (row, class) in found.found.iter().zip(classes) {
            if let Some(&(_, sq)) = row.first() {
                let d = sq.max(0.0).sqrt();
                all.push(d);
                per.entry(class).or_default().push(d);
            }
        }
        self.distance_scale = median(&mut all);
        self.class_scales = per
            .into_iter()
            .filter(|(_, d)| d.len() >= MIN_CLASS)
            .map(|(c, mut d)| (c, median(&mut d)))
            .filter(|&(_, m)| m > 0.0)
            .collect();
        Ok(())
    }

    fn class_of_row(&self, row: usize) -> FrameClass {
        self.segment_class[self.frames.segment[row] as usize]
    }

    /// The confidence of a frame whose nearest reference is `row` at squared distance
    /// `squared` (1 when the fallback is off or the fit has no scale).
    fn confidence_of(&self, row: u32, squared: f32) -> f32 {
        if !self.options.confidence.is_on() || self.distance_scale <= 0.0 {
            return 1.0;
        }
        let scale = self
            .class_scales
            .get(&self.class_of_row(row as usize))
            .copied()
            .unwrap_or(self.distance_scale);
        self.options.confidence.of(squared.max(0.0).sqrt() / scale)
    }

    /// The set a frame searches: its class's when the fit has one for it, else all.
    fn set_index(&self, wanted: FrameSet) -> usize {
        self.sets
            .iter()
            .position(|(s, _, _)| *s == wanted)
            .unwrap_or(0)
    }

    /// The `k` nearest reference frames (rows of `frames`, squared distances) of every
    /// frame of a take. `classes[s]` is the set segment `s` searches (with
    /// [`FrameRestrict::Type`]).
    pub fn neighbours(
        &self,
        backend: &B,
        take: &HandTake,
        classes: Option<&[FrameSet]>,
        k: usize,
    ) -> Result<FrameNeighbours, EngineError> {
        let w = &take.wrist;
        let n = w.positions.len();
        let dim = self.frames.dim;
        let mut features = window_features(&w.positions, &w.rotations, w.fps, &self.options.window);
        self.scaler.apply(&mut features);
        // Each frame's segment: the later one at a shared boundary.
        let mut owner = vec![0usize; n];
        for (s, seg) in take.segments.iter().enumerate() {
            for o in owner.iter_mut().take(seg.end + 1).skip(seg.start) {
                *o = s;
            }
        }
        let mut by_set: Vec<Vec<usize>> = vec![Vec::new(); self.sets.len()];
        for (t, &s) in owner.iter().enumerate() {
            let set = classes.map_or(0, |c| self.set_index(c[s]));
            by_set[set].push(t);
        }
        let mut found: Vec<Vec<(u32, f32)>> = vec![Vec::new(); n];
        for (set, frames) in by_set.iter().enumerate() {
            if frames.is_empty() {
                continue;
            }
            let mut q = Vec::with_capacity(frames.len() * dim);
            for &t in frames {
                q.extend_from_slice(&features[t * dim..(t + 1) * dim]);
            }
            for (&t, row) in frames.iter().zip(self.search(backend, set, q, None, k)?) {
                found[t] = row;
            }
        }
        Ok(FrameNeighbours {
            owner,
            found,
            fps: w.fps,
        })
    }

    /// The `k` nearest reference frames of library rows `rows` (runs of consecutive frames)
    /// among the references outside each row's group `exclude[i]`: tuning's held-out
    /// searches. Read a run's part with [`FrameNeighbours::slice`].
    pub fn neighbours_of_rows(
        &self,
        backend: &B,
        rows: &[usize],
        exclude: &[u32],
        k: usize,
    ) -> Result<FrameNeighbours, EngineError> {
        let dim = self.frames.dim;
        let mut q = Vec::with_capacity(rows.len() * dim);
        for &r in rows {
            q.extend_from_slice(&self.frames.features[r * dim..(r + 1) * dim]);
        }
        self.scaler.apply(&mut q);
        let fps = rows
            .first()
            .and_then(|&r| self.frames.takes.get(&self.frames.source[r]))
            .map_or(30.0, |t| t.fps);
        Ok(FrameNeighbours {
            owner: vec![0; rows.len()],
            found: self.search(backend, 0, q, Some(exclude), k)?,
            fps,
        })
    }

    /// One k-NN search of scaled query rows in reference set `set`, answers as rows of
    /// `frames`; `exclude[i]` leaves one group out of query `i`'s answer.
    fn search(
        &self,
        backend: &B,
        set: usize,
        queries: Vec<f32>,
        exclude: Option<&[u32]>,
        k: usize,
    ) -> Result<Vec<Vec<(u32, f32)>>, EngineError> {
        let (_, members, refs) = &self.sets[set];
        let queries = Points::from_vec(self.frames.dim, queries)?;
        let k = k.clamp(1, crate::engine::MAX_KNN_K);
        Ok(backend
            .knn(&queries, refs, k, exclude)?
            .into_iter()
            .map(|row| {
                row.iter()
                    .map(|nb| (members[nb.index as usize], nb.distance))
                    .collect()
            })
            .collect())
    }

    /// The finger motion the first `k` neighbours of every frame give (averaged, weighted
    /// by inverse distance, drawn toward the median pose by the frame's confidence and
    /// `pull` ([`FrameOptions::pull`]), then smoothed over `smoothing_s`), `frames × joints`
    /// in the working layout.
    pub fn poses(
        &self,
        neighbours: &FrameNeighbours,
        k: usize,
        smoothing_s: f32,
        pull: f32,
    ) -> Vec<Quat> {
        self.poses_at(
            neighbours,
            k,
            smoothing_s,
            pull,
            &self.confidences(neighbours),
        )
    }

    /// [`FrameFit::poses`] with the frames' [`FrameFit::confidences`] given.
    fn poses_at(
        &self,
        neighbours: &FrameNeighbours,
        k: usize,
        smoothing_s: f32,
        pull: f32,
        confidences: &[f32],
    ) -> Vec<Quat> {
        let joints = self.frames.layout.joints.len();
        let n = neighbours.found.len();
        let mut rotations = vec![Quat::IDENTITY; n * joints];
        // Without a distance scale every frame is confident, but the pull still applies.
        let fall_back = self.options.confidence.is_on();
        for (t, row) in neighbours.found.iter().enumerate() {
            let pose = &mut rotations[t * joints..(t + 1) * joints];
            average_pose(
                row.iter()
                    .take(k.max(1))
                    .map(|&(r, d)| (self.frames.pose(r as usize), inverse_distance(d))),
                joints,
                pose,
            );
            let c = confidences[t] * pull.clamp(0.0, 1.0);
            if fall_back && !row.is_empty() && c < 1.0 {
                for (q, &m) in pose.iter_mut().zip(&self.fallback_pose) {
                    *q = slerp(m, *q, c);
                }
            }
        }
        smooth_rotations(&rotations, joints, smoothing_s.max(0.0) * neighbours.fps)
    }

    /// Per frame, the confidence of its nearest neighbour's distance (1 for every frame
    /// when [`FrameOptions::confidence`] is off or the fit has no distance scale).
    pub fn confidences(&self, neighbours: &FrameNeighbours) -> Vec<f32> {
        neighbours
            .found
            .iter()
            .map(|row| row.first().map_or(1.0, |&(r, d)| self.confidence_of(r, d)))
            .collect()
    }

    /// Per segment, how its frames' first `k` neighbours voted for phase and label.
    pub fn votes(&self, library: &Library, neighbours: &FrameNeighbours, k: usize) -> Vec<Votes> {
        let segments = neighbours.owner.iter().copied().max().map_or(0, |m| m + 1);
        let mut votes = vec![Votes::default(); segments];
        for (t, row) in neighbours.found.iter().enumerate() {
            for &(r, d) in row.iter().take(k.max(1)) {
                let s = &library.segments[self.frames.segment[r as usize] as usize];
                votes[neighbours.owner[t]].add(s.phase, s.label, inverse_distance(d));
            }
        }
        votes
    }

    /// The finger motion of a take with this fit's own settings, and its segments' votes.
    pub fn estimate(
        &self,
        backend: &B,
        library: &Library,
        take: &HandTake,
        classes: Option<&[FrameSet]>,
    ) -> Result<FrameEstimate, EngineError> {
        let k = self.options.k;
        let neighbours = self.neighbours(backend, take, classes, k)?;
        let mut votes = self.votes(library, &neighbours, k);
        votes.resize(take.segments.len(), Votes::default());
        let confidence = self.confidences(&neighbours);
        Ok(FrameEstimate {
            rotations: self.poses_at(
                &neighbours,
                k,
                self.options.smoothing_s,
                self.options.pull,
                &confidence,
            ),
            confidence,
            votes,
        })
    }
}

/// A neighbour's weight in the average: the inverse of its (unsquared) distance.
fn inverse_distance(squared: f32) -> f32 {
    1.0 / (squared.max(0.0).sqrt() + 1e-3)
}

/// Every frame's nearest library frames, found once and read with several `k`.
#[derive(Clone, Debug)]
pub struct FrameNeighbours {
    /// The segment each frame belongs to.
    pub owner: Vec<usize>,
    /// Per frame, (row of the library frames, squared distance), nearest first.
    pub found: Vec<Vec<(u32, f32)>>,
    pub fps: f32,
}

impl FrameNeighbours {
    /// Frames `at..at + len` on their own (one run of a search over several).
    pub fn slice(&self, at: usize, len: usize) -> FrameNeighbours {
        FrameNeighbours {
            owner: self.owner[at..at + len].to_vec(),
            found: self.found[at..at + len].to_vec(),
            fps: self.fps,
        }
    }
}

/// What the per-frame method gives a take.
#[derive(Clone, Debug)]
pub struct FrameEstimate {
    /// `frames × joints` in the library's working layout for the hand.
    pub rotations: Vec<Quat>,
    /// Per frame, its confidence ([`FrameFit::confidences`]).
    pub confidence: Vec<f32>,
    /// Per segment, how its frames' neighbours voted.
    pub votes: Vec<Votes>,
}

/// Weighted votes of neighbours for a phase and, among active ones, a gesture label.
#[derive(Clone, Debug, Default)]
pub struct Votes {
    pub active: f32,
    pub passive: f32,
    pub labels: std::collections::BTreeMap<u32, f32>,
}

impl Votes {
    fn add(&mut self, phase: Phase, label: Option<u32>, w: f32) {
        match phase {
            Phase::Active => {
                self.active += w;
                if let Some(l) = label {
                    *self.labels.entry(l).or_default() += w;
                }
            }
            Phase::Passive => self.passive += w,
        }
    }

    /// The phase most of the weight voted for (active on a tie).
    pub fn phase(&self) -> Phase {
        if self.active >= self.passive {
            Phase::Active
        } else {
            Phase::Passive
        }
    }

    /// The label with the most weight among active neighbours (the lower on a tie).
    pub fn label(&self) -> Option<u32> {
        self.labels
            .iter()
            .fold(None, |best: Option<(u32, f32)>, (&l, &w)| match best {
                Some((_, bw)) if bw >= w => best,
                _ => Some((l, w)),
            })
            .map(|b| b.0)
    }
}
