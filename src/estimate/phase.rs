//! Phase estimation (paper §4.1, Eq. 1–3): is a segment active or passive? Its travelled
//! distance and mean orientation are compared, in units of each class's spread, with the
//! centroids of the library's active and passive segments.
use super::stats::{angle_between, guard_std, mean_quat, mean_std, FeatureRow};
use super::stats::{ANGLE_STD_FLOOR, SCALAR_STD_FLOOR};
use crate::motion::Phase;
use glam::Quat;
use serde::Serialize;

/// How the distance test and the orientation test combine.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PhaseRule {
    /// Eq. 1 as printed: active if closer to the active centroid in distance OR orientation.
    /// Biased towards "active", since either test suffices.
    Or,
    /// Active only if closer in both.
    And,
    /// Active if g_d^a + g_o^a < g_d^p + g_o^p.
    Sum,
}

impl PhaseRule {
    pub const ALL: [PhaseRule; 3] = [PhaseRule::Or, PhaseRule::And, PhaseRule::Sum];

    pub fn name(self) -> &'static str {
        match self {
            PhaseRule::Or => "or",
            PhaseRule::And => "and",
            PhaseRule::Sum => "sum",
        }
    }

    pub fn parse(name: &str) -> Option<PhaseRule> {
        Self::ALL.into_iter().find(|r| r.name() == name)
    }
}

/// One phase's centroid and spread for the two features Eq. 2–3 use.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PhaseCentroid {
    pub count: usize,
    pub distance_mean: f32,
    pub distance_std: f32,
    #[serde(skip)]
    pub orientation_mean: Quat,
    /// Root-mean-square geodesic angle (radians) to `orientation_mean`.
    pub orientation_std: f32,
}

impl PhaseCentroid {
    fn fit<'a>(rows: impl Iterator<Item = &'a FeatureRow> + Clone) -> Option<PhaseCentroid> {
        let (distance_mean, distance_std, count) = mean_std(rows.clone().map(|r| r.scalars[0]));
        let orientation_mean = mean_quat(rows.clone().map(|r| r.orientation))?;
        let sq: f32 = rows
            .map(|r| angle_between(r.orientation, orientation_mean).powi(2))
            .sum();
        Some(PhaseCentroid {
            count,
            distance_mean,
            distance_std: guard_std(distance_std, distance_mean, SCALAR_STD_FLOOR),
            orientation_mean,
            orientation_std: (sq / count as f32).sqrt().max(ANGLE_STD_FLOOR),
        })
    }

    /// Eq. 2: g_d = (d − D̄)² / σ_D².
    pub fn g_distance(&self, row: &FeatureRow) -> f32 {
        ((row.scalars[0] - self.distance_mean) / self.distance_std).powi(2)
    }

    /// Eq. 3 with the squared geodesic angle in place of (ō − Ō)².
    pub fn g_orientation(&self, row: &FeatureRow) -> f32 {
        (angle_between(row.orientation, self.orientation_mean) / self.orientation_std).powi(2)
    }
}

/// The active and passive centroids of a library.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PhaseModel {
    pub active: PhaseCentroid,
    pub passive: PhaseCentroid,
}

/// A phase decision with its margin: how far the winning side won, in the rule's own
/// units (0 = a tie).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PhaseDecision {
    pub phase: Phase,
    pub margin: f32,
}

impl PhaseModel {
    /// Fits the centroids; `None` when the rows hold no active or no passive segment.
    pub fn fit<'a>(rows: impl Iterator<Item = (&'a FeatureRow, Phase)> + Clone) -> Option<Self> {
        let of = |p: Phase| rows.clone().filter(move |r| r.1 == p).map(|r| r.0);
        Some(PhaseModel {
            active: PhaseCentroid::fit(of(Phase::Active))?,
            passive: PhaseCentroid::fit(of(Phase::Passive))?,
        })
    }

    pub fn classify(&self, row: &FeatureRow, rule: PhaseRule) -> PhaseDecision {
        // Positive = the active centroid is closer.
        let by_distance = self.passive.g_distance(row) - self.active.g_distance(row);
        let by_orientation = self.passive.g_orientation(row) - self.active.g_orientation(row);
        let margin = match rule {
            PhaseRule::Or => by_distance.max(by_orientation),
            PhaseRule::And => by_distance.min(by_orientation),
            PhaseRule::Sum => by_distance + by_orientation,
        };
        // Eq. 1 uses ≤: a tie counts as active.
        let active = match rule {
            PhaseRule::Sum => margin > 0.0,
            _ => margin >= 0.0,
        };
        PhaseDecision {
            phase: if active {
                Phase::Active
            } else {
                Phase::Passive
            },
            margin: margin.abs(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(d: f32, yaw: f32) -> FeatureRow {
        FeatureRow {
            scalars: [d, 0.0, 0.0, 0.0, 0.0],
            orientation: Quat::from_rotation_y(yaw),
        }
    }

    fn model() -> PhaseModel {
        // Active: d ∈ {1, 3} (mean 2, σ 1), yaw ∈ {0.9, 1.1} (mean 1.0, σ 0.1 rad).
        // Passive: d ∈ {5, 7} (mean 6, σ 1), yaw ∈ {-0.2, 0.2} (mean 0, σ 0.2 rad).
        let rows = [
            (row(1.0, 0.9), Phase::Active),
            (row(3.0, 1.1), Phase::Active),
            (row(5.0, -0.2), Phase::Passive),
            (row(7.0, 0.2), Phase::Passive),
        ];
        PhaseModel::fit(rows.iter().map(|(r, p)| (r, *p))).unwrap()
    }

    #[test]
    fn centroids_by_hand() {
        let m = model();
        assert!((m.active.distance_mean - 2.0).abs() < 1e-6);
        assert!((m.active.distance_std - 1.0).abs() < 1e-6);
        assert!((m.passive.distance_mean - 6.0).abs() < 1e-6);
        assert!((m.active.orientation_std - 0.1).abs() < 1e-3);
        assert!((m.passive.orientation_std - 0.2).abs() < 1e-3);
        assert!(angle_between(m.active.orientation_mean, Quat::from_rotation_y(1.0)) < 1e-3);
    }

    #[test]
    fn rules_disagree_exactly_where_they_should() {
        let m = model();
        // d = 5.5: g_d^a = 12.25, g_d^p = 0.25 → passive by distance.
        // yaw = 0.95: g_o^a = 0.25, g_o^p = 22.56 → active by orientation.
        let r = row(5.5, 0.95);
        assert_eq!(m.classify(&r, PhaseRule::Or).phase, Phase::Active);
        assert_eq!(m.classify(&r, PhaseRule::And).phase, Phase::Passive);
        // Sum: 12.5 (active) vs 22.81 (passive) → active, margin ≈ 10.31.
        let s = m.classify(&r, PhaseRule::Sum);
        assert_eq!(s.phase, Phase::Active);
        assert!((s.margin - 10.31).abs() < 0.05, "{}", s.margin);
        // Clearly passive on both counts.
        for rule in PhaseRule::ALL {
            assert_eq!(m.classify(&row(6.5, 0.05), rule).phase, Phase::Passive);
        }
    }

    #[test]
    fn a_library_without_passive_segments_gives_no_model() {
        let rows = [(row(1.0, 0.0), Phase::Active)];
        assert!(PhaseModel::fit(rows.iter().map(|(r, p)| (r, *p))).is_none());
    }
}
