//! Segmentation at wrist-speed maxima (paper §3.1): smooth the speed, keep the maxima that
//! stand out (prominence, height, spacing), and cut there. The first and last segments of a
//! gesture are its passive phases (preparation, retraction); the ones between are active.
use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Active (the meaningful stroke) or passive (preparation, retraction, rest).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    Active,
    Passive,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Active => "active",
            Phase::Passive => "passive",
        }
    }
}

/// Where a segment sits among its take's segments. For a passive segment it says what it
/// is: the preparation (first), the retraction (last), or the whole take at rest (only).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Only,
    First,
    Middle,
    Last,
}

impl Role {
    /// The role of segment `index` of `count`.
    pub fn of(index: usize, count: usize) -> Role {
        match (index == 0, index + 1 >= count) {
            (true, true) => Role::Only,
            (true, false) => Role::First,
            (false, true) => Role::Last,
            (false, false) => Role::Middle,
        }
    }
}

/// How maxima are found. Speeds are in arm lengths per second, so one set of defaults
/// serves skeletons of any size and any length unit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SegmentOptions {
    /// Standard deviation of the Gaussian smoothing of the speed, in seconds.
    pub smoothing_s: f32,
    /// A maximum must rise this far above the higher of its two flanking minima
    /// (topographic prominence), as a fraction of the take's largest smoothed speed...
    pub min_prominence_rel: f32,
    /// ...and at least this far in absolute terms (arm lengths per second), so that the
    /// sway of an idle hand is never cut.
    pub min_prominence_abs: f32,
    /// Maxima closer than this (seconds) are thinned, keeping the highest.
    pub min_spacing_s: f32,
}

impl Default for SegmentOptions {
    fn default() -> Self {
        SegmentOptions {
            smoothing_s: 0.05,
            min_prominence_rel: 0.2,
            min_prominence_abs: 0.25,
            min_spacing_s: 0.2,
        }
    }
}

/// Frames `start..=end` of a take (consecutive segments share their boundary frame, the
/// speed maximum), with the phase its position implies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Segment {
    pub start: usize,
    pub end: usize,
    /// Passive for the first and last segment, active between maxima.
    pub phase: Phase,
}

impl Segment {
    pub fn len(&self) -> usize {
        self.end + 1 - self.start
    }

    pub fn is_empty(&self) -> bool {
        false
    }
}

/// Wrist speed per frame (central differences, one-sided at the ends), units per second.
pub fn speed(positions: &[Vec3], fps: f32) -> Vec<f32> {
    let n = positions.len();
    (0..n)
        .map(|t| {
            if n < 2 {
                return 0.0;
            }
            let (a, b) = (t.saturating_sub(1), (t + 1).min(n - 1));
            positions[b].distance(positions[a]) * fps / (b - a) as f32
        })
        .collect()
}

/// Gaussian smoothing with reflected borders; `sigma` in frames (≤ 0 or not finite: a
/// copy). The kernel is cut at 3σ, and at four times the signal's length (two periods of
/// its reflections), so the work is bounded by the data however wide σ is (a frame time
/// of 1e-20 s once asked for a kernel of 10^19 taps).
pub fn smooth(signal: &[f32], sigma: f32) -> Vec<f32> {
    if !(sigma > 0.0 && sigma.is_finite()) || signal.len() < 2 {
        return signal.to_vec();
    }
    let radius = (3.0 * sigma).ceil().min(4.0 * signal.len() as f32) as isize;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|k| (-0.5 * (k as f32 / sigma).powi(2)).exp())
        .collect();
    let norm: f32 = kernel.iter().sum();
    let n = signal.len() as isize;
    let reflect = |i: isize| -> usize {
        // Reflect about the end samples; repeat for kernels wider than the signal.
        let period = 2 * (n - 1);
        let m = i.rem_euclid(period);
        (if m < n { m } else { period - m }) as usize
    };
    (0..n)
        .map(|t| {
            kernel
                .iter()
                .zip(-radius..=radius)
                .map(|(w, k)| w * signal[reflect(t + k)])
                .sum::<f32>()
                / norm
        })
        .collect()
}

/// Indices of the strict local maxima of `signal` (plateaus count once, at their middle)
/// with their topographic prominence.
pub fn peaks_with_prominence(signal: &[f32]) -> Vec<(usize, f32)> {
    let n = signal.len();
    let mut peaks = Vec::new();
    let mut i = 1;
    while i + 1 < n {
        if signal[i] > signal[i - 1] {
            let mut j = i;
            while j + 1 < n && signal[j + 1] == signal[i] {
                j += 1;
            }
            if j + 1 < n && signal[j + 1] < signal[i] {
                peaks.push((i + j) / 2);
            }
            i = j + 1;
        } else {
            i += 1;
        }
    }
    peaks
        .into_iter()
        .map(|p| (p, prominence(signal, p)))
        .collect()
}

/// The height of `signal[p]` above the higher of the lowest points reached on each side
/// before the signal rises above `signal[p]` again (or the border).
fn prominence(signal: &[f32], p: usize) -> f32 {
    let h = signal[p];
    let mut left_min = h;
    for &v in signal[..p].iter().rev() {
        if v > h {
            break;
        }
        left_min = left_min.min(v);
    }
    let mut right_min = h;
    for &v in &signal[p + 1..] {
        if v > h {
            break;
        }
        right_min = right_min.min(v);
    }
    h - left_min.max(right_min)
}

/// The speed maxima to cut at, in frame order.
///
/// `speed` is in arm lengths per second (divide by the arm length first when positions are
/// in file units).
pub fn cut_points(speed: &[f32], fps: f32, options: &SegmentOptions) -> Vec<usize> {
    let smoothed = smooth(speed, options.smoothing_s * fps);
    let top = smoothed.iter().copied().fold(0.0f32, f32::max);
    let min_prominence = (options.min_prominence_rel * top).max(options.min_prominence_abs);
    let mut candidates: Vec<(usize, f32)> = peaks_with_prominence(&smoothed)
        .into_iter()
        .filter(|&(_, prom)| prom >= min_prominence)
        .collect();
    // Thin close maxima, highest first (scipy's `distance` rule).
    let spacing = (options.min_spacing_s * fps).round() as usize;
    candidates.sort_by(|a, b| smoothed[b.0].total_cmp(&smoothed[a.0]).then(a.0.cmp(&b.0)));
    let mut kept: Vec<usize> = Vec::new();
    for (p, _) in candidates {
        if kept.iter().all(|&k| k.abs_diff(p) >= spacing.max(1)) {
            kept.push(p);
        }
    }
    kept.sort_unstable();
    kept
}

/// Segments of a take of `frames` frames cut at `cuts` (sorted, inside the take).
/// No cut: one passive segment. Otherwise the first and last are passive, the rest active.
pub fn segments_from_cuts(frames: usize, cuts: &[usize]) -> Vec<Segment> {
    if frames == 0 {
        return Vec::new();
    }
    let mut bounds = Vec::with_capacity(cuts.len() + 2);
    bounds.push(0);
    bounds.extend(cuts.iter().copied().filter(|&c| c > 0 && c < frames - 1));
    bounds.push(frames - 1);
    bounds.dedup();
    let n = bounds.len() - 1;
    if n == 0 {
        return vec![Segment {
            start: 0,
            end: 0,
            phase: Phase::Passive,
        }];
    }
    (0..n)
        .map(|k| Segment {
            start: bounds[k],
            end: bounds[k + 1],
            phase: if k == 0 || k == n - 1 {
                Phase::Passive
            } else {
                Phase::Active
            },
        })
        .collect()
}

/// Segments a take from its wrist speed (arm lengths per second).
pub fn segment_take(speed: &[f32], fps: f32, options: &SegmentOptions) -> Vec<Segment> {
    segments_from_cuts(speed.len(), &cut_points(speed, fps, options))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prominence_matches_hand_computed_values() {
        // Peaks at 2 (height 5) and 6 (height 3); the valley between is 1.
        let s = [0.0, 2.0, 5.0, 1.0, 1.0, 2.0, 3.0, 0.5, 0.0];
        let p = peaks_with_prominence(&s);
        assert_eq!(p, vec![(2, 5.0), (6, 2.0)]);
    }

    #[test]
    fn plateau_peak_counts_once_at_its_middle() {
        let s = [0.0, 1.0, 4.0, 4.0, 4.0, 1.0, 0.0];
        assert_eq!(peaks_with_prominence(&s), vec![(3, 4.0)]);
    }

    #[test]
    fn smoothing_keeps_constants_and_mass() {
        let c = vec![2.5f32; 40];
        assert!(smooth(&c, 3.0).iter().all(|v| (v - 2.5).abs() < 1e-5));
        let mut impulse = vec![0.0f32; 101];
        impulse[50] = 1.0;
        let s = smooth(&impulse, 4.0);
        let sum: f32 = s.iter().sum();
        assert!((sum - 1.0).abs() < 1e-4, "{sum}");
        assert!(s[50] > s[45] && s[45] > s[40]);
    }

    #[test]
    fn absurdly_wide_kernels_are_bounded_by_the_data() {
        let c = vec![1.5f32; 50];
        // 3σ = 3e18 taps uncut; cut at 200 the result is still the constant.
        let s = smooth(&c, 1e18);
        assert!(s.iter().all(|v| (v - 1.5).abs() < 1e-4), "{s:?}");
        // Below the cut nothing changes: σ = 60 frames on 50 (3σ = 180 ≤ 200) equals the
        // kernel written out in full here.
        let x: Vec<f32> = (0..50).map(|i| (i as f32 * 0.3).sin()).collect();
        let sigma = 60.0f32;
        let reflect = |i: isize| -> usize {
            let m = i.rem_euclid(98);
            (if m < 50 { m } else { 98 - m }) as usize
        };
        let w = |k: isize| (-0.5 * (k as f32 / sigma).powi(2)).exp();
        let norm: f32 = (-180..=180).map(w).sum();
        let got = smooth(&x, sigma);
        for t in 0..50isize {
            let want: f32 = (-180..=180).map(|k| w(k) * x[reflect(t + k)]).sum::<f32>() / norm;
            assert!((got[t as usize] - want).abs() < 1e-5, "{t}");
        }
    }

    #[test]
    fn two_bumps_give_three_segments_passive_active_passive() {
        let fps = 60.0;
        // Speed bumps (arm lengths / s) centred at frames 40 and 120.
        let speed: Vec<f32> = (0..160)
            .map(|t| {
                let b = |c: f32| 2.0 * (-0.5 * ((t as f32 - c) / 8.0).powi(2)).exp();
                b(40.0) + b(120.0) + 0.2 * (-0.5 * ((t as f32 - 80.0) / 6.0).powi(2)).exp()
            })
            .collect();
        let segs = segment_take(&speed, fps, &SegmentOptions::default());
        let phases: Vec<Phase> = segs.iter().map(|s| s.phase).collect();
        assert_eq!(phases, vec![Phase::Passive, Phase::Active, Phase::Passive]);
        assert_eq!((segs[0].start, segs[0].end), (0, 40));
        assert_eq!((segs[1].start, segs[1].end), (40, 120));
        assert_eq!((segs[2].start, segs[2].end), (120, 159));
    }

    #[test]
    fn idle_jitter_is_never_cut() {
        let speed: Vec<f32> = (0..300)
            .map(|t| 0.05 * (t as f32 * 0.7).sin().abs())
            .collect();
        let segs = segment_take(&speed, 60.0, &SegmentOptions::default());
        assert_eq!(segs.len(), 1);
        assert_eq!(segs[0].phase, Phase::Passive);
        assert_eq!((segs[0].start, segs[0].end), (0, 299));
    }

    #[test]
    fn close_maxima_are_thinned_to_the_highest() {
        let fps = 60.0;
        let speed: Vec<f32> = (0..200)
            .map(|t| {
                let b = |c: f32, h: f32| h * (-0.5 * ((t as f32 - c) / 3.0).powi(2)).exp();
                b(50.0, 1.0) + b(58.0, 1.5) + b(150.0, 1.2)
            })
            .collect();
        let opts = SegmentOptions {
            smoothing_s: 0.0,
            ..SegmentOptions::default()
        };
        assert_eq!(cut_points(&speed, fps, &opts), vec![58, 150]);
    }

    #[test]
    fn speed_of_uniform_motion() {
        let p: Vec<Vec3> = (0..5)
            .map(|t| Vec3::new(t as f32 * 0.5, 0.0, 0.0))
            .collect();
        let s = speed(&p, 60.0);
        assert!(s.iter().all(|v| (v - 30.0).abs() < 1e-4), "{s:?}");
        assert_eq!(speed(&p[..1], 60.0), vec![0.0]);
    }
}
