//! Whole takes: a single-gesture clip (rest, gesture, rest) and the free-form takes that
//! chain gestures in a conversation-, debate- or directions-like style with idle motion and
//! partial retractions.
use super::curves::SmoothNoise;
use super::fingers::{HandPose, Shape};
use super::gestures::{
    home_key, is_two_handed, jittered, plan_gesture, pose_jitter, rest_key, stroke_key,
    variant as gesture_variant, GestureRequest, GestureType, Performance, Style,
};
use super::plan::{ArmKey, BodyPlan, HandNoise, HandPlan, MoveKind, TakePlan, Track};
use crate::rng::Rng;
use glam::DVec3;

/// The three free-form styles of the paper's other data sets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FreeformStyle {
    Conversation,
    Debate,
    Directions,
}

impl FreeformStyle {
    pub const ALL: [FreeformStyle; 3] = [
        FreeformStyle::Conversation,
        FreeformStyle::Debate,
        FreeformStyle::Directions,
    ];

    pub fn name(self) -> &'static str {
        match self {
            FreeformStyle::Conversation => "conversation",
            FreeformStyle::Debate => "debate",
            FreeformStyle::Directions => "directions",
        }
    }
}

struct StyleParams {
    style: Style,
    /// Relative frequency of each gesture type, in `GestureType::ALL` order.
    mix: [f64; 8],
    /// Pause between gestures, seconds.
    idle: (f64, f64),
    partial: f64,
    extra: f64,
    duration: (f64, f64),
}

fn params(style: FreeformStyle) -> StyleParams {
    // Mix order: attention, big, small, turn, wipe, doubt_shrug, palm_presentation, ok.
    match style {
        // Conversation: relaxed tempo, mid-sized, presenting and qualifying gestures.
        FreeformStyle::Conversation => StyleParams {
            style: Style {
                tempo: 1.0,
                amplitude: 0.9,
            },
            mix: [1.0, 1.0, 2.0, 2.0, 1.0, 2.0, 3.0, 2.0],
            idle: (0.45, 1.6),
            partial: 0.55,
            extra: 0.12,
            duration: (20.5, 22.5),
        },
        // Debate: quick and emphatic; raised index, rings, big gestures, beats.
        FreeformStyle::Debate => StyleParams {
            style: Style {
                tempo: 0.88,
                amplitude: 1.1,
            },
            mix: [3.0, 2.0, 1.0, 1.0, 2.0, 1.0, 1.0, 2.0],
            idle: (0.35, 1.0),
            partial: 0.7,
            extra: 0.3,
            duration: (20.5, 22.0),
        },
        // Directions: slower, wide, lateral; arcs, presenting to the side, turns.
        FreeformStyle::Directions => StyleParams {
            style: Style {
                tempo: 1.1,
                amplitude: 1.15,
            },
            mix: [1.0, 3.0, 1.0, 2.0, 2.0, 1.0, 3.0, 1.0],
            idle: (0.6, 2.0),
            partial: 0.4,
            extra: 0.1,
            duration: (21.0, 23.0),
        },
    }
}

pub(crate) fn new_body(rng: &mut Rng) -> BodyPlan {
    let mut sway = |amp: f64, lo: f64, hi: f64| SmoothNoise::new(rng, amp, lo, hi);
    let spine_sway = [
        sway(0.5, 0.05, 0.3),
        sway(0.4, 0.05, 0.3),
        sway(0.7, 0.05, 0.25),
    ];
    let head_sway = [
        sway(1.2, 0.1, 0.5),
        sway(1.5, 0.1, 0.5),
        sway(2.0, 0.08, 0.4),
    ];
    BodyPlan {
        root: DVec3::new(rng.range_f64(-6.0, 6.0), 100.0, rng.range_f64(-6.0, 6.0)),
        yaw: rng.range_f64(-20.0, 20.0),
        breath_hz: rng.range_f64(0.22, 0.33),
        breath_deg: rng.range_f64(0.4, 0.7),
        breath_phase: rng.range_f64(0.0, std::f64::consts::TAU),
        spine_sway,
        head_sway,
        lean: Track::new([0.0; 3]),
        head: Track::new([0.0; 3]),
    }
}

fn relaxed(rng: &mut Rng) -> HandPose {
    pose_jitter(rng, Shape::Relaxed.pose(), 5.0)
}

/// A hand at `rest` with its relaxed pose and noise (finger noise amplitude drawn from
/// `finger`, degrees).
pub(crate) fn new_hand(rng: &mut Rng, rest: ArmKey, finger: (f64, f64)) -> HandPlan {
    let pose = relaxed(rng);
    let (pos, angle, finger) = (
        rng.range_f64(0.15, 0.3),
        rng.range_f64(0.8, 1.5),
        rng.range_f64(finger.0, finger.1),
    );
    let noise = HandNoise::new(rng, pos, angle, finger);
    HandPlan {
        arm: Track::new(rest),
        fingers: Track::new(pose),
        fidgets: Track::new(HandPose::ZERO),
        noise,
        gestures: Vec::new(),
    }
}

/// A not-quite-frozen hand: in a pause longer than about 1.4 s, maybe one slow drift of a
/// centimetre or two (under 3 cm/s) and a change of the relaxed finger pose.
pub(crate) fn idle_drift(rng: &mut Rng, hand: &mut HandPlan, until: f64) {
    let from = hand.arm.end_time().max(hand.fingers.end_time());
    let gap = until - from;
    if gap < 1.4 || rng.next_f64() < 0.35 {
        return;
    }
    let dur = (gap - 0.4).min(rng.range_f64(1.2, 2.0));
    let t0 = from + 0.15 + rng.range_f64(0.0, gap - dur - 0.4);
    let here = hand.arm.last();
    let dist = rng.range_f64(0.6, 1.8);
    let dir = DVec3::new(
        rng.range_f64(-1.0, 1.0),
        rng.range_f64(-1.0, 1.0),
        rng.range_f64(-1.0, 1.0),
    )
    .normalize_or(DVec3::Y);
    let to = ArmKey {
        pos: here.pos + dir * dist,
        twist: here.twist + rng.range_f64(-6.0, 6.0),
        ..here
    };
    hand.arm.push(t0, dur, to, MoveKind::Idle, DVec3::ZERO);
    let pose = pose_jitter(rng, hand.fingers.last(), 4.0);
    hand.fingers
        .push(t0, dur, pose, MoveKind::Idle, DVec3::ZERO);
}

/// One clip: rest, one gesture of `gesture`/`variant`, rest.
pub(crate) fn plan_clip(
    rng: &mut Rng,
    gesture: GestureType,
    variant: usize,
    extra_stroke: bool,
) -> TakePlan {
    let mut body = new_body(rng);
    let rests = [
        jittered(rng, rest_key(), 1.0, 8.0),
        jittered(rng, rest_key(), 1.0, 8.0),
    ];
    let mut hands = [
        new_hand(rng, rests[0], EASY_FINGER_NOISE),
        new_hand(rng, rests[1], EASY_FINGER_NOISE),
    ];
    let start = rng.range_f64(0.2, 0.45);
    let spec = gesture_variant(gesture, variant);
    let req = GestureRequest {
        spec: &spec,
        label: gesture.name(),
        variant: gesture.variants()[variant],
        start,
        // The arm comes back to nearly, not exactly, where it started.
        retract_to: [
            jittered(rng, rests[0], 0.8, 4.0),
            jittered(rng, rests[1], 0.8, 4.0),
        ],
        retract_pose: [relaxed(rng), relaxed(rng)],
        rest: rests,
        partial: false,
        extra_stroke,
        style: Style {
            tempo: 1.0,
            amplitude: 1.0,
        },
    };
    let end = plan_gesture(rng, &req, &Performance::EASY, &mut hands, &mut body);
    let duration = end + rng.range_f64(0.15, 0.4);
    for h in hands.iter_mut().filter(|h| h.gestures.is_empty()) {
        idle_drift(rng, h, duration);
    }
    TakePlan {
        duration,
        hands,
        body,
    }
}

/// Finger noise amplitude of the paper-like takes, degrees.
const EASY_FINGER_NOISE: (f64, f64) = (0.5, 1.0);

/// Preparations shorter than this (cm) are avoided in free-form takes.
const MIN_PREPARATION: f64 = 22.0;

/// An index drawn with probability proportional to `weights`.
pub(crate) fn pick(rng: &mut Rng, weights: &[f64]) -> usize {
    let total: f64 = weights.iter().sum();
    let mut x = rng.next_f64() * total;
    for (i, w) in weights.iter().enumerate() {
        if x < *w {
            return i;
        }
        x -= w;
    }
    weights.len() - 1
}

/// A free-form take in `style`, 20–28 s long.
pub(crate) fn plan_freeform(rng: &mut Rng, style: FreeformStyle) -> TakePlan {
    let p = params(style);
    let mut body = new_body(rng);
    let rests = [
        jittered(rng, rest_key(), 1.0, 8.0),
        jittered(rng, rest_key(), 1.0, 8.0),
    ];
    let homes = [
        jittered(rng, home_key(), 2.0, 8.0),
        jittered(rng, home_key(), 2.0, 8.0),
    ];
    let mut hands = [
        new_hand(rng, rests[0], EASY_FINGER_NOISE),
        new_hand(rng, rests[1], EASY_FINGER_NOISE),
    ];
    let target = rng.range_f64(p.duration.0, p.duration.1);
    let mut t = rng.range_f64(0.5, 1.2);
    loop {
        // From a partial rest, a gesture whose stroke starts close by would have a weak
        // preparation peak: pick again (a few times, then take what comes).
        let mut gesture = GestureType::ALL[pick(rng, &p.mix)];
        let mut variant = rng.below(gesture.variants().len());
        for _ in 0..6 {
            let here = hands[1].arm.last().pos;
            if (stroke_key(gesture, variant).pos - here).length() >= MIN_PREPARATION {
                break;
            }
            gesture = GestureType::ALL[pick(rng, &p.mix)];
            variant = rng.below(gesture.variants().len());
        }
        let two = is_two_handed(gesture, variant);
        let involved: &[usize] = if two { &[0, 1] } else { &[1] };
        let start = involved
            .iter()
            .map(|&s| hands[s].arm.end_time())
            .fold(t, f64::max);
        // The last gesture of the take always retracts fully.
        let last = start > target - 5.0;
        let partial = !last && rng.next_f64() < p.partial;
        for h in hands.iter_mut() {
            idle_drift(rng, h, start);
        }
        let mut retract_to = [hands[0].arm.last(), hands[1].arm.last()];
        let mut retract_pose = [hands[0].fingers.last(), hands[1].fingers.last()];
        for &s in involved {
            let base = if partial { homes[s] } else { rests[s] };
            retract_to[s] = jittered(rng, base, 1.0, 5.0);
            retract_pose[s] = relaxed(rng);
        }
        let spec = gesture_variant(gesture, variant);
        let req = GestureRequest {
            spec: &spec,
            label: gesture.name(),
            variant: gesture.variants()[variant],
            start,
            retract_to,
            retract_pose,
            rest: rests,
            partial,
            extra_stroke: rng.next_f64() < p.extra,
            style: p.style,
        };
        let end = plan_gesture(rng, &req, &Performance::EASY, &mut hands, &mut body);
        t = end + rng.range_f64(p.idle.0, p.idle.1);
        if last {
            break;
        }
    }
    // Free-form takes are at least 20 s long, the last seconds at rest if need be.
    let duration = t.max(20.0);
    for h in hands.iter_mut() {
        idle_drift(rng, h, duration);
    }
    TakePlan {
        duration,
        hands,
        body,
    }
}
