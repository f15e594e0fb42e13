//! Time profiles the generator builds motion from: the minimum-jerk transition (Flash and
//! Hogan 1985), a quadratic Bézier path, and smooth band-limited noise.
use crate::rng::Rng;
use glam::DVec3;
use std::f64::consts::TAU;

/// Minimum-jerk progress 10u³ − 15u⁴ + 6u⁵ for u in [0, 1] (clamped outside): zero velocity
/// and acceleration at both ends, one speed peak of 1.875× the mean speed at u = ½.
#[inline]
pub fn min_jerk(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
}

/// The peak speed of a minimum-jerk move over `distance` in `duration`.
#[inline]
pub fn min_jerk_peak_speed(distance: f64, duration: f64) -> f64 {
    1.875 * distance / duration
}

/// Keeps `x` inside `[lo, hi]` without a kink: identity in the middle 80 % of the range,
/// then an exponential approach to the limit (value and slope continuous), so a joint that
/// is pushed against its limit slows down instead of stopping dead.
#[inline]
pub fn soft_limit(x: f64, lo: f64, hi: f64) -> f64 {
    let m = 0.1 * (hi - lo);
    if x < lo + m {
        lo + m * ((x - lo - m) / m).exp()
    } else if x > hi - m {
        hi - m * ((hi - m - x) / m).exp()
    } else {
        x
    }
}

/// Point at parameter `s` of the quadratic Bézier from `a` to `b` whose control point is
/// the chord's midpoint pushed by `bulge` (so `bulge = 0` is the straight line).
#[inline]
pub fn bezier(a: DVec3, b: DVec3, bulge: DVec3, s: f64) -> DVec3 {
    let c = (a + b) * 0.5 + bulge;
    let r = 1.0 - s;
    a * (r * r) + c * (2.0 * r * s) + b * (s * s)
}

/// A smooth random signal: a few sinusoids with random frequencies and phases. Unlike
/// white noise it has bounded derivatives, so it adds the small wander of a real capture
/// without making speed profiles jagged.
#[derive(Clone, Debug)]
pub struct SmoothNoise {
    terms: Vec<(f64, f64, f64)>, // (amplitude, angular frequency, phase)
}

impl SmoothNoise {
    /// `amplitude` is roughly the signal's peak; frequencies are drawn in `[f_lo, f_hi]` Hz,
    /// higher terms weaker (1/k), as in physiological sway.
    pub fn new(rng: &mut Rng, amplitude: f64, f_lo: f64, f_hi: f64) -> SmoothNoise {
        const TERMS: usize = 3;
        let norm: f64 = (1..=TERMS).map(|k| 1.0 / k as f64).sum();
        let terms = (1..=TERMS)
            .map(|k| {
                let a = amplitude / (k as f64 * norm);
                let f = rng.range_f64(f_lo, f_hi);
                let phase = rng.range_f64(0.0, TAU);
                (a, TAU * f, phase)
            })
            .collect();
        SmoothNoise { terms }
    }

    #[inline]
    pub fn at(&self, t: f64) -> f64 {
        self.terms
            .iter()
            .map(|&(a, w, p)| a * (w * t + p).sin())
            .sum()
    }
}

/// Three independent noise signals, one per axis.
#[derive(Clone, Debug)]
pub struct SmoothNoise3 {
    axes: [SmoothNoise; 3],
}

impl SmoothNoise3 {
    pub fn new(rng: &mut Rng, amplitude: f64, f_lo: f64, f_hi: f64) -> SmoothNoise3 {
        SmoothNoise3 {
            axes: [
                SmoothNoise::new(rng, amplitude, f_lo, f_hi),
                SmoothNoise::new(rng, amplitude, f_lo, f_hi),
                SmoothNoise::new(rng, amplitude, f_lo, f_hi),
            ],
        }
    }

    #[inline]
    pub fn at(&self, t: f64) -> DVec3 {
        DVec3::new(self.axes[0].at(t), self.axes[1].at(t), self.axes[2].at(t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_jerk_ends_and_peak() {
        assert_eq!(min_jerk(0.0), 0.0);
        assert_eq!(min_jerk(1.0), 1.0);
        assert!((min_jerk(0.5) - 0.5).abs() < 1e-12);
        // Peak velocity by finite differences equals 1.875 (the closed form 30u²(1-u)² at ½).
        let h = 1e-6;
        let v = (min_jerk(0.5 + h) - min_jerk(0.5 - h)) / (2.0 * h);
        assert!((v - 1.875).abs() < 1e-6, "{v}");
        assert!((min_jerk_peak_speed(10.0, 0.5) - 37.5).abs() < 1e-12);
    }

    #[test]
    fn soft_limit_is_continuous_and_bounded() {
        let mut prev = soft_limit(-100.0, -10.0, 30.0);
        for i in -1000..=1000 {
            let x = i as f64 * 0.1;
            let y = soft_limit(x, -10.0, 30.0);
            assert!(y > -10.0 && y < 30.0, "{x} -> {y}");
            // Slope never exceeds 1, so a step of 0.1 moves the output by at most 0.1.
            assert!(y >= prev && y - prev <= 0.1 + 1e-12, "{x}: {prev} -> {y}");
            prev = y;
        }
        assert_eq!(soft_limit(10.0, -10.0, 30.0), 10.0);
        assert_eq!(soft_limit(-6.0, -10.0, 30.0), -6.0);
    }

    #[test]
    fn bezier_passes_through_ends_and_bulges() {
        let a = DVec3::new(0.0, 0.0, 0.0);
        let b = DVec3::new(10.0, 0.0, 0.0);
        let bulge = DVec3::new(0.0, 4.0, 0.0);
        assert_eq!(bezier(a, b, bulge, 0.0), a);
        assert_eq!(bezier(a, b, bulge, 1.0), b);
        // At s = ½ the curve reaches half the control point's offset.
        let m = bezier(a, b, bulge, 0.5);
        assert!((m - DVec3::new(5.0, 2.0, 0.0)).length() < 1e-12);
    }

    #[test]
    fn noise_is_bounded_and_smooth() {
        let mut rng = Rng::new(11);
        let n = SmoothNoise::new(&mut rng, 1.0, 0.5, 2.0);
        let mut max = 0.0f64;
        let mut max_step = 0.0f64;
        let mut prev = n.at(0.0);
        for i in 1..6000 {
            let x = n.at(i as f64 / 600.0);
            max = max.max(x.abs());
            max_step = max_step.max((x - prev).abs());
            prev = x;
        }
        // The amplitudes sum to exactly 1; the steepest slope is at most Σ a·ω ≤ 2π·2.
        assert!(max <= 1.0 + 1e-12, "{max}");
        assert!(max_step <= TAU * 2.0 / 600.0 + 1e-12, "{max_step}");
        assert!(max > 0.2, "noise too weak: {max}");
    }
}
