//! How well the speed-maxima segmentation finds the designed cut points of a labelled
//! dataset: each true cut is matched to the nearest found one within a tolerance, and the
//! boundary error, misses, extra cuts and segment-count agreement are reported.
use serde::Serialize;

/// The matching of one hand-take's found cuts against its true ones.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CutMatch {
    /// (true frame, found frame) pairs.
    pub matched: Vec<(usize, usize)>,
    pub missed: Vec<usize>,
    pub extra: Vec<usize>,
}

/// Matches found cuts to true ones greedily by distance (each used once), within
/// `tolerance` frames.
pub fn match_cuts(truth: &[usize], found: &[usize], tolerance: usize) -> CutMatch {
    let mut pairs: Vec<(usize, usize, usize)> = Vec::new();
    for (i, &t) in truth.iter().enumerate() {
        for (j, &f) in found.iter().enumerate() {
            let d = t.abs_diff(f);
            if d <= tolerance {
                pairs.push((d, i, j));
            }
        }
    }
    pairs.sort_unstable();
    let mut used_t = vec![false; truth.len()];
    let mut used_f = vec![false; found.len()];
    let mut m = CutMatch::default();
    for (_, i, j) in pairs {
        if !used_t[i] && !used_f[j] {
            used_t[i] = true;
            used_f[j] = true;
            m.matched.push((truth[i], found[j]));
        }
    }
    m.matched.sort_unstable();
    m.missed = truth
        .iter()
        .zip(&used_t)
        .filter(|(_, u)| !**u)
        .map(|(t, _)| *t)
        .collect();
    m.extra = found
        .iter()
        .zip(&used_f)
        .filter(|(_, u)| !**u)
        .map(|(f, _)| *f)
        .collect();
    m
}

/// Totals over many hand-takes.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SegmentationScore {
    pub takes: usize,
    /// Hand-takes cut into exactly as many segments as the truth says.
    pub count_agreement: usize,
    pub true_cuts: usize,
    pub matched: usize,
    pub missed: usize,
    pub extra: usize,
    /// Mean and largest |found − true| over matched cuts, frames.
    pub mean_error_frames: f64,
    pub max_error_frames: usize,
}

impl SegmentationScore {
    pub fn add(&mut self, m: &CutMatch) {
        let errors: Vec<usize> = m.matched.iter().map(|(t, f)| t.abs_diff(*f)).collect();
        let before = self.mean_error_frames * self.matched as f64;
        self.takes += 1;
        self.count_agreement += usize::from(m.missed.len() == m.extra.len());
        self.true_cuts += m.matched.len() + m.missed.len();
        self.matched += m.matched.len();
        self.missed += m.missed.len();
        self.extra += m.extra.len();
        if self.matched > 0 {
            self.mean_error_frames =
                (before + errors.iter().sum::<usize>() as f64) / self.matched as f64;
        }
        self.max_error_frames = self
            .max_error_frames
            .max(errors.into_iter().max().unwrap_or(0));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_first_matching_by_hand() {
        // 40 and 45 compete for truth 42 and the nearer (40) wins, so 45 is extra; 150 is
        // missed (170 is 20 frames away), and 170 is extra.
        let m = match_cuts(&[42, 120, 150], &[40, 45, 118, 170], 10);
        assert_eq!(m.matched, vec![(42, 40), (120, 118)]);
        assert_eq!(m.missed, vec![150]);
        assert_eq!(m.extra, vec![45, 170]);
        let mut s = SegmentationScore::default();
        s.add(&m);
        assert_eq!(
            (s.matched, s.missed, s.extra, s.count_agreement),
            (2, 1, 2, 0)
        );
        assert!((s.mean_error_frames - 2.0).abs() < 1e-12);
        s.add(&match_cuts(&[10], &[13], 5));
        assert_eq!((s.takes, s.count_agreement, s.max_error_frames), (2, 1, 3));
        assert!((s.mean_error_frames - 7.0 / 3.0).abs() < 1e-12);
    }
}
