//! The timeline a take is rendered from: per hand a track of arm keys (wrist target, swivel,
//! forearm roll, wrist angles, clavicle) and a track of finger poses, each a chain of
//! minimum-jerk moves; plus the body's slow motion and the gesture labels, all in seconds.
use super::curves::{bezier, min_jerk, soft_limit, SmoothNoise, SmoothNoise3};
use super::fingers::HandPose;
use super::labels::{PeakKind, Phase};
use crate::rng::Rng;
use glam::DVec3;

/// Designed wrist speed of `hand` (its wrist target in the chest frame, noise included),
/// sampled `n` times at `rate` Hz, by central differences (one-sided at the ends), cm/s.
pub(crate) fn design_speed(hand: &HandPlan, rate: f64, n: usize) -> Vec<f64> {
    let pos: Vec<DVec3> = (0..n)
        .map(|i| {
            let t = i as f64 / rate;
            hand.noise.arm_at(&hand.arm.at(t), t).pos
        })
        .collect();
    (0..n)
        .map(|i| {
            let a = i.saturating_sub(1);
            let b = (i + 1).min(n.saturating_sub(1));
            if a == b {
                0.0
            } else {
                (pos[b] - pos[a]).length() * rate / (b - a) as f64
            }
        })
        .collect()
}

/// Everything the right arm's solver needs at one instant, in the chest frame (for the left
/// arm: the mirror image of what it does).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct ArmKey {
    /// Wrist target, cm.
    pub pos: DVec3,
    /// Elbow swivel, degrees, positive outwards.
    pub swivel: f64,
    /// Forearm roll: supination (palm turning up) positive, pronation negative, degrees
    /// from the neutral "handshake" orientation.
    pub twist: f64,
    /// Wrist flexion towards the palm (+) or extension (−), degrees.
    pub flex: f64,
    /// Radial (+, towards the thumb) or ulnar (−) deviation, degrees.
    pub dev: f64,
    /// Clavicle elevation (shrug), degrees.
    pub elev: f64,
    /// Clavicle protraction, degrees.
    pub prot: f64,
}

/// Anatomical ranges of the arm's controls (degrees): forearm roll from full pronation to
/// full supination, wrist flexion/extension, radial/ulnar deviation, elbow swivel, clavicle.
pub(crate) const TWIST_RANGE: (f64, f64) = (-88.0, 95.0);
pub(crate) const FLEX_RANGE: (f64, f64) = (-65.0, 70.0);
pub(crate) const DEV_RANGE: (f64, f64) = (-32.0, 22.0);
pub(crate) const SWIVEL_RANGE: (f64, f64) = (-45.0, 100.0);
pub(crate) const ELEVATION_RANGE: (f64, f64) = (-6.0, 20.0);

impl ArmKey {
    /// The key with every angle kept inside its range (see [`soft_limit`]).
    pub fn limited(&self) -> ArmKey {
        ArmKey {
            swivel: soft_limit(self.swivel, SWIVEL_RANGE.0, SWIVEL_RANGE.1),
            twist: soft_limit(self.twist, TWIST_RANGE.0, TWIST_RANGE.1),
            flex: soft_limit(self.flex, FLEX_RANGE.0, FLEX_RANGE.1),
            dev: soft_limit(self.dev, DEV_RANGE.0, DEV_RANGE.1),
            elev: soft_limit(self.elev, ELEVATION_RANGE.0, ELEVATION_RANGE.1),
            ..*self
        }
    }

    /// The key moved by `d` (every field added; used for stroke steps and jitter).
    pub fn plus(&self, d: &ArmDelta) -> ArmKey {
        ArmKey {
            pos: self.pos + d.pos,
            swivel: self.swivel + d.swivel,
            twist: self.twist + d.twist,
            flex: self.flex + d.flex,
            dev: self.dev + d.dev,
            elev: self.elev + d.elev,
            prot: self.prot + d.prot,
        }
    }
}

/// A change of an [`ArmKey`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct ArmDelta {
    pub pos: DVec3,
    pub swivel: f64,
    pub twist: f64,
    pub flex: f64,
    pub dev: f64,
    pub elev: f64,
    pub prot: f64,
}

impl ArmDelta {
    pub fn scaled(&self, k: f64) -> ArmDelta {
        ArmDelta {
            pos: self.pos * k,
            swivel: self.swivel * k,
            twist: self.twist * k,
            flex: self.flex * k,
            dev: self.dev * k,
            elev: self.elev * k,
            prot: self.prot * k,
        }
    }
}

/// Interpolation between two values of a track.
pub(crate) trait Blend: Copy {
    fn blend(a: &Self, b: &Self, s: f64, bulge: DVec3) -> Self;
}

impl Blend for ArmKey {
    fn blend(a: &ArmKey, b: &ArmKey, s: f64, bulge: DVec3) -> ArmKey {
        let l = |x: f64, y: f64| x + (y - x) * s;
        ArmKey {
            pos: bezier(a.pos, b.pos, bulge, s),
            swivel: l(a.swivel, b.swivel),
            twist: l(a.twist, b.twist),
            flex: l(a.flex, b.flex),
            dev: l(a.dev, b.dev),
            elev: l(a.elev, b.elev),
            prot: l(a.prot, b.prot),
        }
    }
}

impl Blend for HandPose {
    fn blend(a: &HandPose, b: &HandPose, s: f64, _: DVec3) -> HandPose {
        a.lerp(b, s)
    }
}

impl<const N: usize> Blend for [f64; N] {
    fn blend(a: &[f64; N], b: &[f64; N], s: f64, _: DVec3) -> [f64; N] {
        let mut out = *a;
        for (o, y) in out.iter_mut().zip(b) {
            *o += (y - *o) * s;
        }
        out
    }
}

/// What a move of the arm is, for labels and for the design checks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum MoveKind {
    /// Idle drift while not gesturing.
    Idle,
    Preparation,
    Hold,
    Stroke,
    ExtraStroke,
    Retraction,
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct Move<T> {
    pub t0: f64,
    pub t1: f64,
    pub from: T,
    pub to: T,
    pub bulge: DVec3,
    pub kind: MoveKind,
}

/// A chain of minimum-jerk moves; between moves the value holds.
#[derive(Clone, Debug)]
pub(crate) struct Track<T> {
    pub start: T,
    pub moves: Vec<Move<T>>,
}

impl<T: Blend> Track<T> {
    pub fn new(start: T) -> Track<T> {
        Track {
            start,
            moves: Vec::new(),
        }
    }

    /// When the last move ends (0 for an empty track).
    pub fn end_time(&self) -> f64 {
        self.moves.last().map_or(0.0, |m| m.t1)
    }

    /// The value after the last move.
    pub fn last(&self) -> T {
        self.moves.last().map_or(self.start, |m| m.to)
    }

    /// Appends a move to `to` over [t0, t0 + dur]; a start before the previous move's end
    /// is pushed back to it, so moves never overlap. Returns the move's index.
    pub fn push(&mut self, t0: f64, dur: f64, to: T, kind: MoveKind, bulge: DVec3) -> usize {
        let t0 = t0.max(self.end_time());
        let from = self.last();
        self.moves.push(Move {
            t0,
            t1: t0 + dur.max(1e-3),
            from,
            to,
            bulge,
            kind,
        });
        self.moves.len() - 1
    }

    pub fn at(&self, t: f64) -> T {
        let i = self.moves.partition_point(|m| m.t0 <= t);
        if i == 0 {
            return self.start;
        }
        let m = &self.moves[i - 1];
        if t >= m.t1 {
            return m.to;
        }
        T::blend(
            &m.from,
            &m.to,
            min_jerk((t - m.t0) / (m.t1 - m.t0)),
            m.bulge,
        )
    }
}

/// Small continuous wander of every control of one hand.
#[derive(Clone, Debug)]
pub(crate) struct HandNoise {
    pub pos: SmoothNoise3,
    pub arm: [SmoothNoise; 4], // swivel, twist, flex, dev
    pub fingers: [[SmoothNoise; 4]; 4],
    pub thumb: [SmoothNoise; 5],
}

impl HandNoise {
    /// `pos` in cm, `angle` and `finger` in degrees (rough peak amplitudes).
    pub fn new(rng: &mut Rng, pos: f64, angle: f64, finger: f64) -> HandNoise {
        let mut n = |a: f64| SmoothNoise::new(rng, a, 0.25, 1.6);
        let arm = [n(angle * 1.5), n(angle), n(angle), n(angle * 0.6)];
        let fingers =
            std::array::from_fn(|_| [n(finger), n(finger * 0.4), n(finger), n(finger * 0.7)]);
        let thumb = std::array::from_fn(|_| n(finger * 0.8));
        HandNoise {
            pos: SmoothNoise3::new(rng, pos, 0.2, 1.4),
            arm,
            fingers,
            thumb,
        }
    }

    pub fn arm_at(&self, key: &ArmKey, t: f64) -> ArmKey {
        ArmKey {
            pos: key.pos + self.pos.at(t),
            swivel: key.swivel + self.arm[0].at(t),
            twist: key.twist + self.arm[1].at(t),
            flex: key.flex + self.arm[2].at(t),
            dev: key.dev + self.arm[3].at(t),
            ..*key
        }
    }

    pub fn fingers_at(&self, pose: &HandPose, t: f64) -> HandPose {
        let mut d = HandPose::ZERO;
        for (df, nf) in d.fingers.iter_mut().zip(&self.fingers) {
            for (a, n) in df.iter_mut().zip(nf) {
                *a = n.at(t);
            }
        }
        for (a, n) in d.thumb.iter_mut().zip(&self.thumb) {
            *a = n.at(t);
        }
        pose.offset(&d)
    }
}

/// One gesture as planned, in seconds; the renderer turns it into frame labels.
#[derive(Clone, Debug)]
pub(crate) struct PlannedGesture {
    /// The gesture type's and the variant's names.
    pub label: String,
    pub variant: String,
    /// Preparation … retraction, contiguous.
    pub phases: Vec<(Phase, f64, f64)>,
    /// The moves whose speed maximum is a designed segmentation boundary.
    pub peaks: Vec<(PeakKind, usize)>,
    pub extra_strokes: usize,
    pub partial_retraction: bool,
    pub two_handed: bool,
}

/// One hand's whole take.
#[derive(Clone, Debug)]
pub(crate) struct HandPlan {
    pub arm: Track<ArmKey>,
    pub fingers: Track<HandPose>,
    /// Finger motion on its own clock (idle changes, fidgeting), added to `fingers` as
    /// angle offsets; empty in the paper-like preset.
    pub fidgets: Track<HandPose>,
    pub noise: HandNoise,
    pub gestures: Vec<PlannedGesture>,
}

impl HandPlan {
    /// The hand's finger pose at `t`: its track, fidgets and noise, inside the limits.
    pub fn finger_pose(&self, t: f64) -> HandPose {
        let pose = self.fingers.at(t);
        // Without fidgets the offset is skipped, not added as zeros: `-0.0 + 0.0` is
        // `+0.0`, and the paper-like data must stay bit for bit what it was.
        let pose = if self.fidgets.moves.is_empty() {
            pose
        } else {
            pose.offset(&self.fidgets.at(t))
        };
        self.noise.fingers_at(&pose, t).limited()
    }
}

/// The body's own motion: a fixed stance per take, breathing, sway, and gesture-driven lean
/// and head movement.
#[derive(Clone, Debug)]
pub(crate) struct BodyPlan {
    pub root: DVec3,
    pub yaw: f64,
    pub breath_hz: f64,
    pub breath_deg: f64,
    pub breath_phase: f64,
    /// Slow sway of Spine and Spine1 (Z, X, Y) and of Neck and Head, degrees.
    pub spine_sway: [SmoothNoise; 3],
    pub head_sway: [SmoothNoise; 3],
    /// Spine offsets (Z bend, X lean, Y turn) that follow the gestures, degrees.
    pub lean: Track<[f64; 3]>,
    /// Head offsets (Z tilt, X nod, Y turn), degrees.
    pub head: Track<[f64; 3]>,
}

/// A whole take before rendering. Hands are `[left, right]`.
#[derive(Clone, Debug)]
pub(crate) struct TakePlan {
    pub duration: f64,
    pub hands: [HandPlan; 2],
    pub body: BodyPlan,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn track_holds_between_moves_and_eases_within() {
        let mut t = Track::new([0.0]);
        t.push(1.0, 1.0, [10.0], MoveKind::Stroke, DVec3::ZERO);
        t.push(3.0, 2.0, [4.0], MoveKind::Stroke, DVec3::ZERO);
        assert_eq!(t.at(0.5), [0.0]);
        assert_eq!(t.at(1.5), [5.0]);
        assert_eq!(t.at(2.5), [10.0]);
        assert_eq!(t.at(4.0), [7.0]);
        assert_eq!(t.at(9.0), [4.0]);
        // A move asked to start early waits for the previous one.
        let i = t.push(4.0, 1.0, [0.0], MoveKind::Hold, DVec3::ZERO);
        assert_eq!(t.moves[i].t0, 5.0);
    }
}
