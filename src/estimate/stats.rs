//! Small statistics the classifiers share: the feature row they see, quaternion means and
//! geodesic angles, and standard deviations guarded against zero.
use glam::Quat;

/// The scalar wrist features, in a fixed order, and their names.
pub const SCALAR_NAMES: [&str; 5] = [
    "distance",
    "speed",
    "angular_speed",
    "acceleration",
    "angular_acceleration",
];
/// All six feature names as the paper lists them (D, O, V, AV, A, AA).
pub const FEATURE_NAMES: [&str; 6] = [
    "distance",
    "orientation",
    "speed",
    "angular_speed",
    "acceleration",
    "angular_acceleration",
];

/// What a classifier sees of a segment: five scalar features and the mean orientation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureRow {
    /// In [`SCALAR_NAMES`] order.
    pub scalars: [f32; 5],
    /// Unit quaternion.
    pub orientation: Quat,
}

/// Geodesic angle between two unit quaternions' rotations, radians in [0, π].
pub fn angle_between(a: Quat, b: Quat) -> f32 {
    // 4·atan2(|a − b|, |a + b|) after sign alignment: exact near 0, unlike 2·acos(|a·b|).
    let b = if a.dot(b) < 0.0 { -b } else { b };
    4.0 * (a - b).length().atan2((a + b).length())
}

/// The lower bound (degrees) of [`angle_between`] that a chord `c` = |a − b| between
/// sign-aligned unit quaternions gives: the angle 4·asin(c/2) is at least 2c radians.
pub fn chord_bound_deg(c: f32) -> f64 {
    (2.0 * c).to_degrees() as f64
}

/// A sum of (sign-aligned, weighted) unit quaternions as a rotation: normalised, or
/// `fallback` when the sum is (nearly) zero and has no direction.
pub fn normalized_or(sum: glam::Vec4, fallback: Quat) -> Quat {
    if sum.length_squared() > 1e-12 {
        Quat::from_vec4(sum.normalize())
    } else {
        fallback
    }
}

/// The mean rotation of a set of unit quaternions: sign-aligned to a running reference
/// and normalised, refined once against the first estimate so the result does not depend
/// on which member came first. `None` for an empty set.
pub fn mean_quat(quats: impl Iterator<Item = Quat> + Clone) -> Option<Quat> {
    let mut reference = quats.clone().next()?;
    for _ in 0..2 {
        let sum = quats.clone().fold(glam::Vec4::ZERO, |acc, q| {
            let v = glam::Vec4::from(q);
            if v.dot(reference.into()) < 0.0 {
                acc - v
            } else {
                acc + v
            }
        });
        if sum.length_squared() < 1e-12 {
            return Some(reference);
        }
        reference = Quat::from_vec4(sum.normalize());
    }
    Some(reference)
}

/// The rotation nearest `quats` on the whole (their geometric median on the rotation
/// group), by Weiszfeld's reweighting from `start`: each step is the normalised, sign-
/// aligned mean weighted by the inverse distance, and the best point met is kept, so the
/// summed distance never rises above `start`'s. Distances are chords |a − b| of sign-aligned
/// quaternions, 2·sin(θ/4) for an angle θ: no arctangents, and the same order as the angle
/// (proportional to it within 1.2 % up to 60°). Where fingers are uncertain, the median is
/// the static pose the mean-angle error favours: unlike the mean, it is not pulled toward
/// rare poses. `start` for an empty set.
pub fn median_quat(quats: &[Quat], start: Quat, iterations: usize) -> Quat {
    let mut at = glam::Vec4::from(start);
    let mut best = (f32::INFINITY, at);
    for _ in 0..=iterations {
        let mut sum = glam::Vec4::ZERO;
        let mut cost = 0.0f32;
        for &q in quats {
            let v = glam::Vec4::from(q);
            let v = if v.dot(at) < 0.0 { -v } else { v };
            let chord = (v - at).length();
            cost += chord;
            // The floor keeps a member that sits on the point from taking all the weight.
            sum += v / chord.max(1e-6);
        }
        if cost >= best.0 * (1.0 - 1e-6) {
            break;
        }
        best = (cost, at);
        at = normalized_or(sum, Quat::from_vec4(at)).into();
    }
    Quat::from_vec4(best.1)
}

/// A standard deviation that never divides by zero: at least `floor`, and at least a
/// millionth of the mean's size (a constant feature in a one-example class).
pub fn guard_std(std: f32, mean: f32, floor: f32) -> f32 {
    std.max(floor).max(1e-6 * mean.abs())
}

/// Mean and population standard deviation (two-pass).
pub fn mean_std(values: impl Iterator<Item = f32> + Clone) -> (f32, f32, usize) {
    let (sum, n) = values
        .clone()
        .fold((0.0f64, 0usize), |(s, n), v| (s + v as f64, n + 1));
    if n == 0 {
        return (0.0, 0.0, 0);
    }
    let mean = sum / n as f64;
    let var = values.map(|v| (v as f64 - mean).powi(2)).sum::<f64>() / n as f64;
    (mean as f32, var.sqrt() as f32, n)
}

/// Smallest σ for scalar features and for orientation (radians).
pub const SCALAR_STD_FLOOR: f32 = 1e-6;
pub const ANGLE_STD_FLOOR: f32 = 1e-3;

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

/// [`finger_error`]'s mean (the same sum in the same order), or `None` where the mean
/// exceeds `limit`: a search for the smallest error stops measuring a candidate that
/// cannot win. The arctangents are the cost, so a bound without them comes first:
/// [`chord_bound_deg`] (within 0.3 % of the angle up to 30°), which tells most losers
/// apart by their chords alone.
pub fn mean_finger_error_below(predicted: &[Quat], truth: &[Quat], limit: f64) -> Option<f64> {
    let n = predicted.len().min(truth.len()).max(1) as f64;
    let chords: f64 = predicted
        .iter()
        .zip(truth)
        .map(|(a, b)| {
            let b = if a.dot(*b) < 0.0 { -*b } else { *b };
            chord_bound_deg((*a - b).length())
        })
        .sum();
    // Each term is rounded (a few ulps in f32) and the quaternions are unit only to about
    // 1e-6: the margin keeps the bound below the computed angles.
    if chords / n > limit * (1.0 + 1e-4) {
        return None;
    }
    let mut sum = 0.0f64;
    for (i, (a, b)) in predicted.iter().zip(truth).enumerate() {
        sum += angle_between(*a, *b).to_degrees() as f64;
        // The terms are never negative: once the running mean passes the limit, the whole
        // one does. Checked every 16 terms (a division per term would cost more).
        if i % 16 == 15 && sum / n > limit {
            return None;
        }
    }
    (sum / n <= limit).then_some(sum / n)
}

/// The summed frame-to-frame turn (radians) of every joint of `frames × joints` rotations.
pub fn turning(rotations: &[Quat], joints: usize) -> f64 {
    if joints == 0 {
        return 0.0;
    }
    rotations
        .iter()
        .zip(rotations.iter().skip(joints))
        .map(|(a, b)| angle_between(*a, *b) as f64)
        .sum()
}

/// Spherical interpolation along the shorter arc (q and −q are one rotation).
pub fn slerp(a: Quat, b: Quat, t: f32) -> Quat {
    let b = if a.dot(b) < 0.0 { -b } else { b };
    let dot = a.dot(b).min(1.0);
    if dot > 0.9995 {
        return a.lerp(b, t).normalize();
    }
    let theta = dot.acos();
    let s = theta.sin();
    let (wa, wb) = (((1.0 - t) * theta).sin() / s, (t * theta).sin() / s);
    Quat::from_vec4(glam::Vec4::from(a) * wa + glam::Vec4::from(b) * wb).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::FRAC_PI_2;

    #[test]
    fn angle_ignores_quaternion_sign() {
        let a = Quat::from_rotation_y(0.3);
        let b = Quat::from_rotation_y(0.8);
        assert!((angle_between(a, b) - 0.5).abs() < 1e-5);
        assert!((angle_between(a, -b) - 0.5).abs() < 1e-5);
        assert!(angle_between(a, a).abs() < 1e-6);
    }

    #[test]
    fn mean_of_symmetric_rotations_is_the_middle_even_with_flipped_signs() {
        let qs = [
            Quat::from_rotation_z(FRAC_PI_2 - 0.2),
            -Quat::from_rotation_z(FRAC_PI_2 + 0.2),
        ];
        let m = mean_quat(qs.iter().copied()).unwrap();
        assert!(angle_between(m, Quat::from_rotation_z(FRAC_PI_2)) < 1e-4);
        assert!(mean_quat(std::iter::empty()).is_none());
    }

    #[test]
    fn the_median_rotation_is_a_minimum_of_the_mean_angle_below_the_mean_and_every_member() {
        let mut rng = crate::rng::Rng::new(11);
        let total = |m: Quat, qs: &[Quat]| -> f64 {
            qs.iter().map(|&q| angle_between(m, q) as f64).sum::<f64>() / qs.len() as f64
        };
        for case in 0..20 {
            // A skewed set: most members near one pose, the rest near another far away,
            // with random signs.
            let a = Quat::from_rotation_x(rng.range_f32(-1.0, 1.0))
                * Quat::from_rotation_y(rng.range_f32(-1.0, 1.0));
            let b = a * Quat::from_rotation_z(rng.range_f32(0.6, 1.4));
            let n = 5 + case * 3;
            let qs: Vec<Quat> = (0..n)
                .map(|i| {
                    let centre = if i % 10 < 7 { a } else { b };
                    let jitter = Quat::from_rotation_x(rng.range_f32(-0.15, 0.15))
                        * Quat::from_rotation_z(rng.range_f32(-0.15, 0.15));
                    let q = centre * jitter;
                    if rng.next_f32() < 0.5 {
                        -q
                    } else {
                        q
                    }
                })
                .collect();
            let mean = mean_quat(qs.iter().copied()).unwrap();
            let median = median_quat(&qs, mean, 32);
            let at_median = total(median, &qs);
            assert!(at_median <= total(mean, &qs) + 1e-6, "case {case}");
            // Below the best member (the medoid: an exhaustive reference over the set)...
            let medoid = qs
                .iter()
                .map(|&q| total(q, &qs))
                .fold(f64::INFINITY, f64::min);
            assert!(
                at_median <= medoid + 1e-5,
                "case {case}: {at_median} > {medoid}"
            );
            // ...and no small turn about any axis improves it by more than rounding.
            for axis in [glam::Vec3::X, glam::Vec3::Y, glam::Vec3::Z] {
                for step in [-2e-3f32, 2e-3] {
                    let moved = (median * Quat::from_axis_angle(axis, step)).normalize();
                    assert!(at_median <= total(moved, &qs) + 2e-5, "case {case}");
                }
            }
        }
        assert_eq!(median_quat(&[], Quat::IDENTITY, 8), Quat::IDENTITY);
        let one = Quat::from_rotation_y(0.4);
        assert!(angle_between(median_quat(&[one], Quat::IDENTITY, 8), one) < 1e-3);
    }

    #[test]
    fn the_bounded_error_is_the_mean_error_or_none_above_the_limit() {
        let mut rng = crate::rng::Rng::new(7);
        let quat = |rng: &mut crate::rng::Rng| {
            Quat::from_rotation_x(rng.next_f32() * 3.0)
                * Quat::from_rotation_z(rng.next_f32() * 3.0)
        };
        for len in [0usize, 1, 15, 16, 17, 40, 100] {
            let a: Vec<Quat> = (0..len).map(|_| quat(&mut rng)).collect();
            let b: Vec<Quat> = (0..len).map(|_| quat(&mut rng)).collect();
            let (sum, n) = finger_error(&a, &b);
            let mean = sum / n.max(1) as f64;
            assert_eq!(mean_finger_error_below(&a, &b, f64::INFINITY), Some(mean));
            assert_eq!(
                mean_finger_error_below(&a, &b, mean),
                Some(mean),
                "at the limit"
            );
            if len > 0 {
                assert_eq!(mean_finger_error_below(&a, &b, mean * 0.999), None);
                assert_eq!(mean_finger_error_below(&a, &b, 0.0), None);
            }
            // Near neighbours (a few degrees apart, where the chord bound is tightest):
            // never rejected at their own mean, always just below it.
            let near: Vec<Quat> = a
                .iter()
                .map(|q| *q * Quat::from_rotation_y(0.01 + 0.05 * rng.next_f32()))
                .collect();
            let (sum, n) = finger_error(&a, &near);
            let mean = sum / n.max(1) as f64;
            assert_eq!(mean_finger_error_below(&a, &near, mean), Some(mean));
            if len > 0 {
                assert_eq!(
                    mean_finger_error_below(&a, &near, mean * (1.0 - 1e-9)),
                    None
                );
            }
        }
    }

    #[test]
    fn mean_std_by_hand() {
        let (m, s, n) = mean_std([2.0f32, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0].into_iter());
        assert_eq!((m, s, n), (5.0, 2.0, 8));
        assert_eq!(mean_std(std::iter::empty()), (0.0, 0.0, 0));
    }

    #[test]
    fn guarded_std_is_never_zero() {
        assert_eq!(guard_std(0.0, 0.0, 1e-6), 1e-6);
        assert_eq!(guard_std(0.0, 1e3, 1e-6), 1e-3);
        assert_eq!(guard_std(0.5, 1.0, 1e-6), 0.5);
    }
}
