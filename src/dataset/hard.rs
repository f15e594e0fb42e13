//! The hard preset (issue 10): a fixed vocabulary of procedurally made gesture types, each
//! performed as one of 1–4 sub-gestures with distinct hand shapes and somewhat different
//! wrist paths; per-take variation in shape, timing, size and speed; strokes that are often
//! the fastest part of a gesture; fingers that also move on their own clock (idle changes,
//! fidgeting); and long takes chaining many gestures — a difficulty like real captures.
use super::fingers::{HandPose, Shape};
use super::gestures::{
    home_key, jittered, key, plan_gesture, pose_jitter, rest_key, Fingers, GestureRequest, Hands,
    Performance, Step, Style, Variant,
};
use super::ik::ArmGeometry;
use super::plan::{ArmDelta, ArmKey, HandPlan, MoveKind, TakePlan, Track};
use super::skeleton::humanoid_skeleton;
use super::takes::{idle_drift, new_body, new_hand, pick};
use crate::rng::Rng;
use glam::{DQuat, DVec3};
use std::f64::consts::TAU;
use std::sync::LazyLock;

/// The most gesture types a hard set can have, and how many it has unless told.
pub const MAX_TYPES: usize = 40;
pub const DEFAULT_TYPES: usize = 24;

/// The vocabulary is drawn from this seed, not the data set's: hard sets of every seed and
/// size share their types (the first `types` of one list), as takes of one repertoire do.
const VOCABULARY_SEED: u64 = 0x4A52_445F_564F_4341;

/// Hand shapes of one type's sub-gestures differ by at least this mean angle (degrees, over
/// the 21 finger and thumb angles), so that a sub-gesture really is another finger shape.
pub const MIN_SUB_SHAPE_DISTANCE: f64 = 14.0;

/// How the hard preset performs a gesture: wider tempo, size and placement, longer and more
/// varied holds, larger per-take shape variation, hand shapes that form and relax at varied
/// moments (sometimes only in the hold), fingers that reshape during strokes, and boundary
/// moves slow enough that strokes often outrun them.
pub(crate) const HARD: Performance = Performance {
    tempo: (0.7, 1.4),
    amplitude: (0.6, 1.5),
    pre_hold: (0.05, 0.6),
    post_hold: (0.08, 0.7),
    offset: [4.0, 4.0, 3.2],
    key_jitter: 10.0,
    pose_jitter: 9.0,
    boundary_speed: (50.0, 120.0),
    min_transit: 0.3,
    shape_onset: (-0.1, 0.9),
    shape_duration: (0.4, 1.2),
    relax_onset: (-0.3, 0.6),
    relax_duration: (0.5, 1.5),
    stroke_finger_change: 0.35,
    stroke_finger_deg: 14.0,
    vigor: (0.75, 1.3),
    min_finger_move: 0.35,
};

/// One gesture type of the vocabulary.
#[derive(Clone, Debug)]
pub(crate) struct HardType {
    /// `<motion>_<nn>`, e.g. `beat_03`.
    pub name: String,
    pub subs: Vec<SubGesture>,
    /// The type this one was made as a sibling of: the same sub-gestures' wrist motion,
    /// other hand shapes.
    pub sibling_of: Option<usize>,
    motion: Motion,
}

/// One of a type's performed gestures: `<letter>_<shape>`, e.g. `b_curl`.
#[derive(Clone, Debug)]
pub(crate) struct SubGesture {
    pub name: String,
    pub spec: Variant,
}

static VOCABULARY: LazyLock<Vec<HardType>> = LazyLock::new(|| {
    let mut types = Vec::with_capacity(MAX_TYPES);
    for index in 0..MAX_TYPES {
        let t = hard_type(index, &types);
        types.push(t);
    }
    types
});

/// The whole vocabulary, [`MAX_TYPES`] types; a set of `n` types uses the first `n`.
pub(crate) fn vocabulary() -> &'static [HardType] {
    &VOCABULARY
}

/// The stroke's motion, which names the type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Motion {
    Beat,
    Sweep,
    Arc,
    Push,
    Roll,
    Circle,
    Jab,
    Lift,
    Shake,
    Chop,
}

const MOTIONS: [Motion; 10] = [
    Motion::Beat,
    Motion::Sweep,
    Motion::Arc,
    Motion::Push,
    Motion::Roll,
    Motion::Circle,
    Motion::Jab,
    Motion::Lift,
    Motion::Shake,
    Motion::Chop,
];

impl Motion {
    fn name(self) -> &'static str {
        match self {
            Motion::Beat => "beat",
            Motion::Sweep => "sweep",
            Motion::Arc => "arc",
            Motion::Push => "push",
            Motion::Roll => "roll",
            Motion::Circle => "circle",
            Motion::Jab => "jab",
            Motion::Lift => "lift",
            Motion::Shake => "shake",
            Motion::Chop => "chop",
        }
    }

    /// How many times its movements repeat in one stroke.
    fn cycles(self) -> (usize, usize) {
        match self {
            Motion::Beat | Motion::Shake => (2, 4),
            Motion::Roll | Motion::Circle | Motion::Jab | Motion::Chop => (1, 2),
            Motion::Sweep | Motion::Arc | Motion::Push | Motion::Lift => (1, 1),
        }
    }
}

/// The shapes a sub-gesture's hand shape starts from (then varied by up to 8° an angle).
const SHAPES: [(Shape, &str); 10] = [
    (Shape::Relaxed, "relaxed"),
    (Shape::Point, "point"),
    (Shape::Flat, "flat"),
    (Shape::FlatOpen, "open"),
    (Shape::Spread, "spread"),
    (Shape::SpreadRelaxed, "soft"),
    (Shape::Curl, "curl"),
    (Shape::Pinch, "pinch"),
    (Shape::Ok, "ring"),
    (Shape::Hook, "hook"),
];

/// The forearm roll (degrees, + turns the palm up) each of [`SHAPES`] is most often made
/// at. Real gestures come in families of hand shape and forearm orientation (open hands
/// palm up to offer or ask, palm down to flatten or stop; a pointing index pronated;
/// precision grips near neutral), so a gesture the library lacks often shares its hand
/// with gestures of a similar wrist: with gesture types held out, per-frame nearest
/// neighbours then do about as well as the mean pose, as they do on real captures (issue
/// 10: G −11 % and +8 % on its two held-out real sets), not far worse.
const PREFERRED_TWIST: [f64; 10] = [
    15.0, -35.0, -45.0, 70.0, 90.0, 45.0, -15.0, 5.0, 25.0, -60.0,
];

/// How tightly a hand shape follows the forearm roll (σ of [`random_shape`]'s weights,
/// degrees): 30° puts the per-frame method without its fallback at G −5.7 % / −7.7 % on the
/// default set (seeds 1 / 2) with gesture types held out; 25° gives +6.5 / +9.3 %, 35°
/// −22 / −36 %, no tie at all (uniform shapes) −34 / −26 %.
const SHAPE_TWIST_SIGMA: f64 = 30.0;

/// Mean absolute difference of the 21 finger and thumb angles, degrees.
pub(crate) fn shape_distance(a: &HandPose, b: &HandPose) -> f64 {
    let fingers = a
        .fingers
        .iter()
        .flatten()
        .zip(b.fingers.iter().flatten())
        .chain(a.thumb.iter().zip(&b.thumb));
    let (sum, n) = fingers.fold((0.0, 0), |(s, n), (x, y)| (s + (x - y).abs(), n + 1));
    sum / n as f64
}

fn uniform3(rng: &mut Rng, half: [f64; 3]) -> DVec3 {
    DVec3::new(
        rng.range_f64(-half[0], half[0]),
        rng.range_f64(-half[1], half[1]),
        rng.range_f64(-half[2], half[2]),
    )
}

/// A random unit vector within `deg` degrees of `axis`.
fn cone(rng: &mut Rng, axis: [f64; 3], deg: f64) -> DVec3 {
    let a = DVec3::from(axis).normalize();
    let (u, v) = a.any_orthonormal_pair();
    let tilt = rng.range_f64(0.0, deg).to_radians();
    let azimuth = rng.range_f64(0.0, TAU);
    a * tilt.cos() + (u * azimuth.cos() + v * azimuth.sin()) * tilt.sin()
}

fn step(pos: DVec3, dur: f64) -> Step {
    Step {
        delta: ArmDelta {
            pos,
            ..ArmDelta::default()
        },
        dur,
        bulge: DVec3::ZERO,
        fingers: None,
    }
}

/// The type's stroke movements, relative to its stroke key (right hand, chest frame: +X
/// towards the body's left, +Y up, +Z forward).
fn motion_steps(rng: &mut Rng, motion: Motion) -> Vec<Step> {
    match motion {
        Motion::Beat => {
            let d = cone(rng, [0.0, -0.8, 0.6], 35.0) * rng.range_f64(3.0, 7.0);
            let flex = rng.range_f64(-8.0, 8.0);
            vec![
                step(d, rng.range_f64(0.18, 0.28)).flex(flex),
                step(d * 0.1, rng.range_f64(0.2, 0.3)),
            ]
        }
        Motion::Sweep => {
            let outwards = if rng.next_f64() < 0.6 { -1.0 } else { 1.0 };
            let d = cone(rng, [outwards, 0.0, 0.2], 30.0) * rng.range_f64(12.0, 24.0);
            let bulge = cone(rng, [0.0, 0.3, 1.0], 40.0) * rng.range_f64(1.0, 4.0);
            let (twist, dev) = (rng.range_f64(-15.0, 15.0), rng.range_f64(-10.0, 10.0));
            vec![step(d, rng.range_f64(0.45, 0.8))
                .twist(twist)
                .dev(dev)
                .bulge(bulge.into())]
        }
        Motion::Arc => {
            let d = cone(rng, [-0.7, 0.5, 0.3], 35.0) * rng.range_f64(14.0, 26.0);
            let bulge = cone(rng, [0.0, 0.6, 0.8], 30.0) * rng.range_f64(3.0, 6.0);
            let (twist, flex) = (rng.range_f64(-20.0, 20.0), rng.range_f64(-15.0, 5.0));
            vec![step(d, rng.range_f64(0.6, 1.0))
                .twist(twist)
                .flex(flex)
                .bulge(bulge.into())]
        }
        Motion::Push => {
            let d = cone(rng, [0.0, 0.1, 1.0], 25.0) * rng.range_f64(8.0, 15.0);
            let flex = rng.range_f64(-25.0, -10.0);
            vec![
                step(d, rng.range_f64(0.35, 0.5)).flex(flex),
                step(d * 0.7, rng.range_f64(0.25, 0.35)).flex(flex * 0.8),
            ]
        }
        Motion::Roll => {
            let twist = rng.range_f64(40.0, 80.0) * if rng.next_f64() < 0.5 { -1.0 } else { 1.0 };
            let d = uniform3(rng, [1.5, 1.5, 1.5]);
            let back = rng.range_f64(0.2, 0.5);
            vec![
                step(d, rng.range_f64(0.3, 0.5)).twist(twist),
                step(d * 0.5, rng.range_f64(0.3, 0.4)).twist(twist * back),
            ]
        }
        Motion::Circle => {
            let normal = cone(rng, [0.0, 0.0, 1.0], 40.0);
            let (a, b) = normal.any_orthonormal_pair();
            let r = rng.range_f64(4.0, 9.0);
            let turn = if rng.next_f64() < 0.5 { -1.0 } else { 1.0 };
            (1..=4)
                .map(|k| {
                    let th = turn * k as f64 * TAU / 4.0;
                    let p = (a * (th.cos() - 1.0) + b * th.sin()) * r;
                    step(p, rng.range_f64(0.15, 0.25))
                })
                .collect()
        }
        Motion::Jab => {
            let d = cone(rng, [0.0, -0.2, 1.0], 30.0) * rng.range_f64(6.0, 12.0);
            vec![
                step(d, rng.range_f64(0.15, 0.22)),
                step(d * 0.15, rng.range_f64(0.22, 0.3)),
            ]
        }
        Motion::Lift => {
            let d = cone(rng, [0.0, 1.0, 0.3], 30.0) * rng.range_f64(6.0, 14.0);
            let flex = rng.range_f64(-15.0, 0.0);
            vec![
                step(d, rng.range_f64(0.35, 0.6)).flex(flex),
                step(d * 1.08, 0.3).flex(flex),
            ]
        }
        Motion::Shake => {
            let d = cone(rng, [1.0, 0.0, 0.0], 20.0) * rng.range_f64(2.0, 4.0);
            let (dev, back) = (rng.range_f64(8.0, 15.0), rng.range_f64(5.0, 10.0));
            vec![
                step(d, rng.range_f64(0.15, 0.22)).dev(dev),
                step(-d * 0.6, rng.range_f64(0.15, 0.22)).dev(-back),
            ]
        }
        Motion::Chop => {
            let d = cone(rng, [0.0, -1.0, 0.3], 25.0) * rng.range_f64(10.0, 18.0);
            let flex = rng.range_f64(8.0, 18.0);
            vec![
                step(d, rng.range_f64(0.25, 0.4)).flex(flex),
                step(d * 0.6, rng.range_f64(0.3, 0.4)).flex(flex * 0.5),
            ]
        }
    }
}

/// A random hand shape for a gesture made at forearm roll `twist` (degrees): one of
/// [`SHAPES`], chosen with weights that fall off as a Gaussian of σ [`SHAPE_TWIST_SIGMA`]
/// around each shape's [`PREFERRED_TWIST`], then varied by up to 8° an angle; its name, and
/// the thumb–index gap it closes to (rings and pinches).
fn random_shape(rng: &mut Rng, twist: f64) -> (HandPose, &'static str, Option<f64>) {
    let weights = PREFERRED_TWIST.map(|p| (-0.5 * ((twist - p) / SHAPE_TWIST_SIGMA).powi(2)).exp());
    let (shape, name) = SHAPES[pick(rng, &weights)];
    let pose = pose_jitter(rng, shape.pose(), 8.0);
    let gap = matches!(shape, Shape::Ok | Shape::Pinch).then(|| rng.range_f64(1.2, 2.4));
    (pose, name, gap)
}

/// The type's base stroke key: anywhere in the gesture space in front of the body, in any
/// comfortable orientation.
fn base_key(rng: &mut Rng) -> ArmKey {
    key(
        [
            rng.range_f64(-28.0, -5.0),
            rng.range_f64(-20.0, 18.0),
            rng.range_f64(18.0, 34.0),
        ],
        rng.range_f64(5.0, 35.0),
        rng.range_f64(-60.0, 85.0),
        rng.range_f64(-35.0, 20.0),
        rng.range_f64(-20.0, 12.0),
    )
}

/// Whether every wrist target of `v` (its key, and each stroke target at the smallest and
/// largest size the preset draws) lies well inside the arm's reach and in front of the body.
fn reachable(geom: &ArmGeometry, v: &Variant) -> bool {
    let shoulder = geom.clavicle + geom.shoulder;
    let (lo, hi) = (geom.min_reach() + 6.0, geom.max_reach() - 7.0);
    let ok = |p: DVec3| {
        let d = (p - shoulder).length();
        d >= lo && d <= hi && p.z >= 12.0 && p.x <= 3.0 && p.y <= 38.0
    };
    ok(v.key.pos)
        && [HARD.amplitude.0, HARD.amplitude.1 * 1.1].iter().all(|&a| {
            v.steps
                .iter()
                .all(|s| ok(v.key.pos + (s.delta.pos + s.bulge * 0.5) * a))
        })
}

/// One sub-gesture of a type: the type's stroke moved and turned a little, its movements
/// re-aimed and re-sized, its own hand shape, sometimes reshaping during the stroke.
fn sub_gesture(
    rng: &mut Rng,
    base: &ArmKey,
    steps: &[Step],
    hands: Hands,
    motion: Motion,
    vigor: f64,
) -> (Variant, &'static str) {
    let key = ArmKey {
        pos: base.pos + uniform3(rng, [12.0, 10.0, 10.0]),
        swivel: base.swivel + rng.range_f64(-16.0, 16.0),
        twist: base.twist + rng.range_f64(-50.0, 50.0),
        flex: base.flex + rng.range_f64(-24.0, 24.0),
        dev: base.dev + rng.range_f64(-16.0, 16.0),
        ..*base
    };
    let axis = cone(rng, [0.0, 1.0, 0.0], 180.0);
    let aim = DQuat::from_axis_angle(axis, rng.range_f64(0.0, 25.0).to_radians());
    let size = rng.range_f64(0.7, 1.3);
    let tempo = rng.range_f64(0.8, 1.25);
    let turn = rng.range_f64(0.6, 1.4);
    let mut steps: Vec<Step> = steps
        .iter()
        .map(|s| Step {
            delta: ArmDelta {
                pos: aim * s.delta.pos * size,
                twist: s.delta.twist * turn,
                flex: s.delta.flex * turn,
                dev: s.delta.dev * turn,
                ..s.delta
            },
            dur: s.dur * tempo,
            bulge: aim * s.bulge * size,
            fingers: None,
        })
        .collect();
    let (shape, name, gap) = random_shape(rng, key.twist);
    if rng.next_f64() < 0.3 {
        // The hand opens, closes or turns into another shape during the stroke.
        let at = rng.below(steps.len());
        let other = random_shape(rng, key.twist).0;
        let mid = shape.lerp(&other, rng.range_f64(0.4, 0.9));
        steps[at].fingers = Some(Fingers::Pose(mid));
    }
    let (c0, c1) = motion.cycles();
    let cycles = match rng.below(3) {
        0 if c1 > c0 => (c0, c1 - 1),
        1 if c1 > c0 => (c0 + 1, c1),
        _ => (c0, c1),
    };
    let v = Variant {
        hands,
        key,
        shape,
        thumb_gap: gap,
        steps,
        cycles,
        prep: rng.range_f64(0.38, 0.6),
        retraction: rng.range_f64(0.42, 0.7),
        prep_bulge: DVec3::new(
            rng.range_f64(-4.0, 2.0),
            rng.range_f64(-4.0, 1.0),
            rng.range_f64(3.0, 9.0),
        ),
        retraction_bulge: DVec3::new(
            rng.range_f64(-3.0, 2.0),
            rng.range_f64(-3.0, 1.0),
            rng.range_f64(2.0, 7.0),
        ),
        extra: cone(rng, [0.0, 0.0, 1.0], 50.0),
        lean: [
            rng.range_f64(-1.0, 1.0),
            rng.range_f64(-2.0, 2.0),
            rng.range_f64(-3.0, 3.0),
        ],
        head: [
            rng.range_f64(-4.0, 4.0),
            rng.range_f64(-4.0, 4.0),
            rng.range_f64(-3.0, 3.0),
        ],
        support: None,
        vigor: Some(vigor * rng.range_f64(0.85, 1.15)),
    };
    (v, name)
}

/// Type `index` of the vocabulary: every fifth a sibling of an earlier fresh type, the
/// others fresh.
fn hard_type(index: usize, earlier: &[HardType]) -> HardType {
    let geom = ArmGeometry::from_skeleton(&humanoid_skeleton());
    let mut rng = Rng::new(super::mix(VOCABULARY_SEED, 0x7E, index as u64));
    // Parents: earlier fresh types that have no sibling yet.
    let free: Vec<usize> = (0..earlier.len())
        .filter(|&p| earlier[p].sibling_of.is_none())
        .filter(|&p| earlier.iter().all(|t| t.sibling_of != Some(p)))
        .collect();
    let parent = (index % SIBLING_EVERY == SIBLING_EVERY - 1 && !free.is_empty())
        .then(|| free[rng.below(free.len())])
        .and_then(|p| earlier.get(p).map(|t| (p, t)));
    let fits = |v: &Variant| geom.as_ref().is_some_and(|g| reachable(g, v));
    let (motion, subs) = match parent {
        Some((_, p)) => (p.motion, sibling_subs(&mut rng, p, &fits)),
        None => fresh_subs(&mut rng, &fits),
    };
    HardType {
        name: format!("{}_{:02}", motion.name(), index + 1),
        subs,
        sibling_of: parent.map(|(p, _)| p),
        motion,
    }
}

/// Every fifth type is a sibling of an earlier fresh type (one sibling each at most).
const SIBLING_EVERY: usize = 5;

const LETTERS: [&str; 4] = ["a", "b", "c", "d"];

/// Whether `shape` differs by at least [`MIN_SUB_SHAPE_DISTANCE`] from every one of
/// `others`.
fn distinct(shape: &HandPose, others: &[&HandPose]) -> bool {
    others
        .iter()
        .all(|o| shape_distance(o, shape) >= MIN_SUB_SHAPE_DISTANCE)
}

/// A fresh type: its motion, hands and speed, and 1–4 sub-gestures around one base key,
/// with distinct hand shapes, all in reach.
fn fresh_subs(rng: &mut Rng, fits: &dyn Fn(&Variant) -> bool) -> (Motion, Vec<SubGesture>) {
    let motion = MOTIONS[rng.below(MOTIONS.len())];
    let hands = if rng.next_f64() < 0.25 {
        Hands::Both
    } else {
        Hands::Right
    };
    let n = [1, 2, 2, 2, 3, 3, 3, 4, 4, 2][rng.below(10)];
    // How fast the stroke is against the preparation and retraction: near or above 1 the
    // stroke holds the take's speed maxima, as strokes of real takes often do.
    let vigor = rng.range_f64(0.7, 1.6);
    let mut subs: Vec<SubGesture> = Vec::new();
    // A base that leaves no room for its sub-gestures is drawn again (a bounded number of
    // times: the vocabulary test proves every type is made within it).
    for _ in 0..100 {
        subs.clear();
        let base = base_key(rng);
        let steps = motion_steps(rng, motion);
        for letter in LETTERS.iter().take(n) {
            for _ in 0..60 {
                let (spec, shape) = sub_gesture(rng, &base, &steps, hands, motion, vigor);
                let shapes: Vec<&HandPose> = subs.iter().map(|s| &s.spec.shape).collect();
                if fits(&spec) && distinct(&spec.shape, &shapes) {
                    subs.push(SubGesture {
                        name: format!("{letter}_{shape}"),
                        spec,
                    });
                    break;
                }
            }
        }
        if subs.len() == n {
            break;
        }
    }
    (motion, subs)
}

/// A sibling's sub-gestures: the parent's, performed from within 7.5 cm and 20° of the same
/// keys along nearly the same paths, with related but other hand shapes (half to four
/// fifths of the way to another shape, and distinct from the parent's for that sub-gesture
/// too), so that the wrist alone tells the two types apart only partly.
fn sibling_subs(
    rng: &mut Rng,
    parent: &HardType,
    fits: &dyn Fn(&Variant) -> bool,
) -> Vec<SubGesture> {
    let mut subs: Vec<SubGesture> = Vec::new();
    for (letter, own) in LETTERS.iter().zip(&parent.subs) {
        for _ in 0..60 {
            let mut spec = own.spec.clone();
            let k = &mut spec.key;
            k.pos += uniform3(rng, [7.5, 7.5, 7.5]);
            k.twist += rng.range_f64(-20.0, 20.0);
            k.flex += rng.range_f64(-12.5, 12.5);
            k.dev += rng.range_f64(-10.0, 10.0);
            let axis = cone(rng, [0.0, 1.0, 0.0], 180.0);
            let aim = DQuat::from_axis_angle(axis, rng.range_f64(0.0, 10.0).to_radians());
            let size = rng.range_f64(0.9, 1.1);
            for s in spec.steps.iter_mut() {
                s.delta.pos = aim * s.delta.pos * size;
                s.bulge = aim * s.bulge * size;
                s.dur *= rng.range_f64(0.9, 1.1);
                s.fingers = None;
            }
            let (shape, name, gap) = random_shape(rng, spec.key.twist);
            // Half to four fifths of the way to another shape: a related hand, not the same.
            spec.shape = own.spec.shape.lerp(&shape, rng.range_f64(0.5, 0.8));
            spec.thumb_gap = gap;
            spec.vigor = spec.vigor.map(|v| v * rng.range_f64(0.9, 1.1));
            let mut others: Vec<&HandPose> = subs.iter().map(|s| &s.spec.shape).collect();
            others.push(&own.spec.shape);
            if fits(&spec) && distinct(&spec.shape, &others) {
                subs.push(SubGesture {
                    name: format!("{letter}_{name}"),
                    spec,
                });
                break;
            }
        }
    }
    subs
}

/// A hand of a hard take: as the paper-like one, with livelier finger noise (1.2–2.5°).
fn hard_hand(rng: &mut Rng, rest: ArmKey) -> HandPlan {
    new_hand(rng, rest, (1.2, 2.5))
}

/// A relaxed hand that differs more from take to take.
fn relaxed(rng: &mut Rng) -> HandPose {
    pose_jitter(rng, Shape::Relaxed.pose(), 5.0)
}

/// A random offset of every finger and thumb angle by up to `deg` (abduction by less).
fn offset_pose(rng: &mut Rng, deg: f64) -> HandPose {
    pose_jitter(rng, HandPose::ZERO, deg)
}

/// One digit (0 thumb, 1–4 index … little) curled by `deg` as a whole.
fn digit_bump(digit: usize, deg: f64) -> HandPose {
    let mut p = HandPose::ZERO;
    match digit {
        0 => {
            p.thumb[0] = 0.6 * deg;
            p.thumb[3] = 0.8 * deg;
            p.thumb[4] = deg;
        }
        d => {
            let f = &mut p.fingers[(d - 1).min(3)];
            f[0] = deg;
            f[2] = 1.2 * deg;
            f[3] = 0.6 * deg;
        }
    }
    p
}

/// Finger motion on its own clock over `[0, duration]`, as offsets to the gesture's
/// fingers: events arrive at random (0.5–1.1 a second); about half are idle changes (every
/// angle drifts by up to 4–10° and stays, or settles back), the others fidgets (a digit
/// curls by 8–22° and back, one to three times, like a tap or a thumb rub).
pub(crate) fn plan_fidgets(rng: &mut Rng, duration: f64) -> Track<HandPose> {
    let mut track = Track::new(HandPose::ZERO);
    let rate = rng.range_f64(0.5, 1.1);
    let wait = |rng: &mut Rng| -(1.0 - rng.next_f64()).ln() / rate;
    let mut t = wait(rng);
    while t < duration {
        let held = track.last();
        if rng.next_f64() < 0.55 {
            let to = if rng.next_f64() < 0.3 {
                HandPose::ZERO
            } else {
                let deg = rng.range_f64(4.0, 10.0);
                offset_pose(rng, deg)
            };
            let dur = rng.range_f64(0.5, 1.4);
            track.push(t, dur, to, MoveKind::Idle, DVec3::ZERO);
        } else {
            let digit = rng.below(5);
            let deg = rng.range_f64(8.0, 22.0) * if rng.next_f64() < 0.8 { 1.0 } else { -0.5 };
            let bump = held.offset(&digit_bump(digit, deg));
            let mut at = t;
            for _ in 0..1 + rng.below(3) {
                let (down, up) = (rng.range_f64(0.22, 0.35), rng.range_f64(0.25, 0.4));
                track.push(at, down, bump, MoveKind::Idle, DVec3::ZERO);
                track.push(at + down, up, held, MoveKind::Idle, DVec3::ZERO);
                at = track.end_time() + rng.range_f64(0.0, 0.15);
            }
        }
        t = track.end_time() + wait(rng);
    }
    track
}

fn style() -> Style {
    Style {
        tempo: 1.0,
        amplitude: 1.0,
    }
}

/// One clip: rest, one gesture of `ty`'s sub-gesture `sub`, rest; fidgets throughout.
pub(crate) fn plan_clip(rng: &mut Rng, ty: &HardType, sub: usize, extra_stroke: bool) -> TakePlan {
    let mut body = new_body(rng);
    let rests = [
        jittered(rng, rest_key(), 1.5, 10.0),
        jittered(rng, rest_key(), 1.5, 10.0),
    ];
    let mut hands = [hard_hand(rng, rests[0]), hard_hand(rng, rests[1])];
    let start = rng.range_f64(0.25, 0.7);
    let s = &ty.subs[sub.min(ty.subs.len().saturating_sub(1))];
    let req = GestureRequest {
        spec: &s.spec,
        label: &ty.name,
        variant: &s.name,
        start,
        retract_to: [
            jittered(rng, rests[0], 1.2, 6.0),
            jittered(rng, rests[1], 1.2, 6.0),
        ],
        retract_pose: [relaxed(rng), relaxed(rng)],
        rest: rests,
        partial: false,
        extra_stroke,
        style: style(),
    };
    let end = plan_gesture(rng, &req, &HARD, &mut hands, &mut body);
    let duration = end + rng.range_f64(0.25, 0.6);
    finish(rng, hands, body, duration)
}

/// A long take (20–40 s) of one type: gesture after gesture, each a random sub-gesture,
/// most retracting only to a partial rest in front of the body, with pauses of 0.2–1.8 s.
pub(crate) fn plan_long_take(rng: &mut Rng, ty: &HardType) -> TakePlan {
    let mut body = new_body(rng);
    let rests = [
        jittered(rng, rest_key(), 1.5, 10.0),
        jittered(rng, rest_key(), 1.5, 10.0),
    ];
    let homes = [
        jittered(rng, home_key(), 3.0, 10.0),
        jittered(rng, home_key(), 3.0, 10.0),
    ];
    let mut hands = [hard_hand(rng, rests[0]), hard_hand(rng, rests[1])];
    let target = rng.range_f64(20.0, 40.0);
    let mut t = rng.range_f64(0.5, 1.5);
    let involved: &[usize] = match ty.subs.first().map(|s| s.spec.hands) {
        Some(Hands::Right) | None => &[1],
        Some(_) => &[0, 1],
    };
    while !ty.subs.is_empty() {
        let s = &ty.subs[rng.below(ty.subs.len())];
        let start = involved
            .iter()
            .map(|&h| hands[h].arm.end_time())
            .fold(t, f64::max);
        // The last gesture of the take always retracts fully.
        let last = start > target - 4.0;
        let partial = !last && rng.next_f64() < 0.6;
        for h in hands.iter_mut() {
            idle_drift(rng, h, start);
        }
        let mut retract_to = [hands[0].arm.last(), hands[1].arm.last()];
        let mut retract_pose = [hands[0].fingers.last(), hands[1].fingers.last()];
        for &h in involved {
            let base = if partial { homes[h] } else { rests[h] };
            retract_to[h] = jittered(rng, base, 1.5, 6.0);
            retract_pose[h] = relaxed(rng);
        }
        let req = GestureRequest {
            spec: &s.spec,
            label: &ty.name,
            variant: &s.name,
            start,
            retract_to,
            retract_pose,
            rest: rests,
            partial,
            extra_stroke: rng.next_f64() < 0.1,
            style: style(),
        };
        let end = plan_gesture(rng, &req, &HARD, &mut hands, &mut body);
        t = end + rng.range_f64(0.2, 1.8);
        if last {
            break;
        }
    }
    let duration = t.max(20.0);
    finish(rng, hands, body, duration)
}

/// Idle drift for hands that never gesture, and fidgets for both.
fn finish(
    rng: &mut Rng,
    mut hands: [HandPlan; 2],
    body: super::plan::BodyPlan,
    duration: f64,
) -> TakePlan {
    for h in hands.iter_mut().filter(|h| h.gestures.is_empty()) {
        idle_drift(rng, h, duration);
    }
    for h in hands.iter_mut() {
        h.fidgets = plan_fidgets(rng, duration);
    }
    TakePlan {
        duration,
        hands,
        body,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The mean forearm roll of the vocabulary's sub-gestures whose shape is one of `names`.
    fn mean_twist(names: &[&str]) -> (f64, usize) {
        let twists: Vec<f64> = vocabulary()
            .iter()
            .flat_map(|t| &t.subs)
            .filter(|s| names.iter().any(|n| s.name.ends_with(&format!("_{n}"))))
            .map(|s| s.spec.key.twist)
            .collect();
        (
            twists.iter().sum::<f64>() / twists.len().max(1) as f64,
            twists.len(),
        )
    }

    #[test]
    fn hand_shapes_follow_the_forearm_roll_in_families() {
        // Open hands are made palm up far more than pointing and flat palm-down hands.
        let (supine, n_supine) = mean_twist(&["open", "spread", "soft"]);
        let (prone, n_prone) = mean_twist(&["point", "flat", "hook"]);
        assert!(
            n_supine >= 8 && n_prone >= 8,
            "{n_supine} / {n_prone} sub-gestures"
        );
        eprintln!("mean roll: palm-up shapes {supine:.1}°, palm-down shapes {prone:.1}°");
        assert!(
            supine - prone >= 40.0,
            "palm-up shapes at {supine:.1}°, palm-down ones at {prone:.1}°"
        );
    }
}
