//! Per-frame estimation over wrist-motion windows (the motion-matching idea, METHOD.md
//! "Per frame beats per segment on real takes"): every frame is described by its wrist's
//! root-relative position, orientation and velocity over a short window around it, the k
//! nearest library frames in that (standardised, weighted) space are found by the
//! backend's nearest-neighbour search, and their finger poses are averaged in quaternion
//! space and lightly smoothed over time. This module holds the host side: the window
//! features, their scaling, pose averaging and smoothing.
use glam::{Mat3, Quat, Vec3, Vec4};
use serde::{Deserialize, Serialize};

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
        let channels = options.channels();
        let dim = channels.len();
        let n = rows.len() / dim.max(1);
        let mut mean = vec![0f64; dim];
        let mut sq = vec![0f64; dim];
        for row in rows.chunks_exact(dim) {
            for (m, &x) in mean.iter_mut().zip(row) {
                *m += x as f64;
            }
        }
        for m in mean.iter_mut() {
            *m /= n.max(1) as f64;
        }
        for row in rows.chunks_exact(dim) {
            for ((s, &x), m) in sq.iter_mut().zip(row).zip(&mean) {
                *s += (x as f64 - m).powi(2);
            }
        }
        let count = |c: FrameChannel| channels.iter().filter(|&&x| x == c).count() as f32;
        let scale = channels
            .iter()
            .zip(&sq)
            .map(|(&c, &s)| {
                let std = (s / n.max(1) as f64).sqrt() as f32;
                if std > 1e-6 {
                    (options.weight(c) / count(c)).sqrt() / std
                } else {
                    0.0
                }
            })
            .collect();
        FrameScaler {
            mean: mean.into_iter().map(|m| m as f32).collect(),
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
        *o = if a.length_squared() > 1e-12 {
            Quat::from_vec4(a.normalize())
        } else {
            Quat::IDENTITY
        };
    }
}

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
            out[t * joints + j] = if acc.length_squared() > 1e-12 {
                Quat::from_vec4(acc.normalize())
            } else {
                rotations[t * joints + j]
            };
        }
    }
    out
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
