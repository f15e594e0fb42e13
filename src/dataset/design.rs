//! The speed design a plan must meet before it is rendered, checked on the plan itself at a
//! fixed rate (so the verdict, and hence the data, is the same at every output frame rate):
//! boundary peaks that stand out, slow strokes and holds, still rests, targets in reach.
use super::ik::{solve_arm, ArmGeometry, ArmTarget};
use super::labels::Phase;
use super::plan::{design_speed, HandPlan, MoveKind, TakePlan};

/// Rate the plan is analysed at, Hz.
const RATE: f64 = 120.0;
/// Every stroke and hold stays under this fraction of the hand's fastest speed. The
/// reference segmentation keeps maxima of prominence ≥ 0.3 of it, so strokes are ignored...
pub(crate) const STROKE_MAX_RATIO: f64 = 0.2;
/// ...and every designed peak (preparation, retraction, extra stroke) rises above this
/// fraction of it, so each is found.
pub(crate) const PEAK_MIN_RATIO: f64 = 0.42;
/// Fastest wrist speed at rest, cm/s.
pub(crate) const REST_MAX_CM_S: f64 = 8.0;
/// Fastest wrist speed of a hand that never gestures, cm/s (the reference segmentation
/// ignores maxima under 20 cm/s).
pub(crate) const IDLE_MAX_CM_S: f64 = 10.0;
/// Closest two designed peaks may be, s.
pub(crate) const MIN_PEAK_SPACING_S: f64 = 0.2;

struct Profile {
    speed: Vec<f64>,
}

impl Profile {
    fn new(hand: &HandPlan, duration: f64) -> Profile {
        let n = (duration * RATE).ceil() as usize + 1;
        let speed = design_speed(hand, RATE, n);
        Profile { speed }
    }

    fn index(&self, t: f64) -> usize {
        ((t * RATE).round().max(0.0) as usize).min(self.speed.len() - 1)
    }

    /// Highest speed in [t0, t1] and when.
    fn max_in(&self, t0: f64, t1: f64) -> (f64, f64) {
        let (a, b) = (self.index(t0), self.index(t1));
        (a..=b)
            .map(|i| (self.speed[i], i as f64 / RATE))
            .fold((0.0, t0), |m, x| if x.0 > m.0 { x } else { m })
    }
}

/// How much of the speed design a plan must meet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum SpeedDesign {
    /// Everything: boundary peaks stand out and strokes stay slow, so the reference
    /// segmentation finds exactly the designed peaks (the paper-like preset).
    Clean,
    /// Still rests, slow idle hands, spaced peaks and reachable targets only: strokes may
    /// be the fastest part of a gesture, as in real takes (the hard preset).
    Loose,
}

/// Why `plan` misses its design, or `None` when it meets it.
pub(crate) fn problem(plan: &TakePlan, geom: &ArmGeometry, design: SpeedDesign) -> Option<String> {
    let clean = design == SpeedDesign::Clean;
    for (side, hand) in ["left", "right"].iter().zip(&plan.hands) {
        let p = Profile::new(hand, plan.duration);
        let max = p.speed.iter().copied().fold(0.0, f64::max);
        if hand.gestures.is_empty() && max > IDLE_MAX_CM_S {
            return Some(format!("idle {side} hand moves at {max:.1} cm/s"));
        }
        let mut peak_times = Vec::new();
        for g in &hand.gestures {
            for &(_, m) in &g.peaks {
                let mv = &hand.arm.moves[m];
                let (v, t) = p.max_in(mv.t0, mv.t1);
                if clean && v < PEAK_MIN_RATIO * max {
                    return Some(format!("{side} {} peak {v:.1} of {max:.1} cm/s", g.label));
                }
                peak_times.push(t);
            }
            let extras: Vec<(f64, f64)> = g
                .peaks
                .iter()
                .map(|&(_, m)| &hand.arm.moves[m])
                .filter(|mv| mv.kind == MoveKind::ExtraStroke)
                .map(|mv| (mv.t0, mv.t1))
                .collect();
            for &(phase, t0, t1) in g.phases.iter().filter(|_| clean) {
                if !matches!(
                    phase,
                    Phase::PreStrokeHold | Phase::Stroke | Phase::PostStrokeHold
                ) {
                    continue;
                }
                for i in p.index(t0)..=p.index(t1) {
                    let t = i as f64 / RATE;
                    if extras.iter().any(|&(a, b)| t >= a && t <= b) {
                        continue;
                    }
                    if p.speed[i] > STROKE_MAX_RATIO * max {
                        return Some(format!(
                            "{side} {} stroke at {:.1} of {max:.1} cm/s",
                            g.label, p.speed[i]
                        ));
                    }
                }
            }
        }
        peak_times.sort_by(f64::total_cmp);
        if peak_times
            .windows(2)
            .any(|w| w[1] - w[0] < MIN_PEAK_SPACING_S)
        {
            return Some(format!("{side} peaks closer than {MIN_PEAK_SPACING_S} s"));
        }
        // Rest: outside every gesture's phases.
        let busy: Vec<(f64, f64)> = hand
            .gestures
            .iter()
            .filter_map(|g| Some((g.phases.first()?.1, g.phases.last()?.2)))
            .collect();
        for (i, &v) in p.speed.iter().enumerate() {
            let t = i as f64 / RATE;
            if v > REST_MAX_CM_S && !busy.iter().any(|&(a, b)| t >= a && t <= b) {
                return Some(format!("{side} rest at {v:.1} cm/s, {t:.2} s"));
            }
        }
        // Reach, on the controls the renderer will solve for.
        for i in 0..p.speed.len() {
            let t = i as f64 / RATE;
            let key = hand.noise.arm_at(&hand.arm.at(t), t).limited();
            let target = ArmTarget {
                wrist: key.pos,
                swivel: key.swivel,
                clavicle_elevation: key.elev,
                clavicle_protraction: key.prot,
            };
            if solve_arm(geom, &target).clamped {
                return Some(format!("{side} wrist target out of reach at {t:.2} s"));
            }
        }
    }
    None
}
