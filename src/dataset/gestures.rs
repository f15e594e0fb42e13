//! The gesture library: the paper's eight types, each with two or three performed variants,
//! as a wrist path, a wrist-orientation profile and a finger shape and motion, realised per
//! repetition with varied tempo, size, position, holds and noise.
use super::curves::{bezier, min_jerk_peak_speed};
use super::fingers::{close_thumb_on_index, HandPose, Shape};
use super::labels::{PeakKind, Phase};
use super::plan::{ArmDelta, ArmKey, BodyPlan, HandPlan, MoveKind, PlannedGesture};
use super::skeleton::humanoid_skeleton;
use crate::rng::Rng;
use glam::DVec3;
use std::sync::LazyLock;

/// The eight gesture types of the paper's evaluation set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum GestureType {
    Attention,
    Big,
    Small,
    Turn,
    Wipe,
    DoubtShrug,
    PalmPresentation,
    Ok,
}

impl GestureType {
    pub const ALL: [GestureType; 8] = [
        GestureType::Attention,
        GestureType::Big,
        GestureType::Small,
        GestureType::Turn,
        GestureType::Wipe,
        GestureType::DoubtShrug,
        GestureType::PalmPresentation,
        GestureType::Ok,
    ];

    /// The label used in file names and manifests.
    pub fn name(self) -> &'static str {
        match self {
            GestureType::Attention => "attention",
            GestureType::Big => "big",
            GestureType::Small => "small",
            GestureType::Turn => "turn",
            GestureType::Wipe => "wipe",
            GestureType::DoubtShrug => "doubt_shrug",
            GestureType::PalmPresentation => "palm_presentation",
            GestureType::Ok => "ok",
        }
    }

    pub fn from_name(name: &str) -> Option<GestureType> {
        GestureType::ALL.into_iter().find(|g| g.name() == name)
    }

    /// The performed variants of the type.
    pub fn variants(self) -> &'static [&'static str] {
        match self {
            GestureType::Attention => &["raised_index", "wave"],
            GestureType::Big => &["two_hand_spread", "one_hand_arc"],
            GestureType::Small => &["pinch", "two_hand_narrow"],
            GestureType::Turn => &["roll", "knob"],
            GestureType::Wipe => &["sweep", "forehead", "along_palm"],
            GestureType::DoubtShrug => &["palms_up", "low_shrug"],
            GestureType::PalmPresentation => &["offer", "to_the_side"],
            GestureType::Ok => &["ring", "ring_beats"],
        }
    }
}

/// Which hands take part.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Hands {
    Right,
    /// Both hands, mirror images of each other.
    Both,
    /// The right hand gestures onto the left, which holds still.
    RightOntoLeft,
}

/// What the fingers do at a stroke step.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Fingers {
    Pose(HandPose),
    /// Thumb–index gap of a pinch or ring, re-solved (cm).
    Gap(f64),
}

/// One movement of a stroke, relative to the stroke's start key.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Step {
    pub delta: ArmDelta,
    pub dur: f64,
    pub bulge: DVec3,
    pub fingers: Option<Fingers>,
}

impl Step {
    pub fn to(pos: [f64; 3], dur: f64) -> Step {
        Step {
            delta: ArmDelta {
                pos: DVec3::from(pos),
                ..ArmDelta::default()
            },
            dur,
            bulge: DVec3::ZERO,
            fingers: None,
        }
    }
    pub fn swivel(mut self, v: f64) -> Step {
        self.delta.swivel = v;
        self
    }
    pub fn twist(mut self, v: f64) -> Step {
        self.delta.twist = v;
        self
    }
    pub fn flex(mut self, v: f64) -> Step {
        self.delta.flex = v;
        self
    }
    pub fn dev(mut self, v: f64) -> Step {
        self.delta.dev = v;
        self
    }
    pub fn elev(mut self, v: f64) -> Step {
        self.delta.elev = v;
        self
    }
    pub fn bulge(mut self, b: [f64; 3]) -> Step {
        self.bulge = DVec3::from(b);
        self
    }
    pub fn fingers(mut self, f: Fingers) -> Step {
        self.fingers = Some(f);
        self
    }
}

/// One performed gesture before per-repetition variation: who moves, where the stroke
/// starts, the hand shape, the stroke's movements and timing, and the body's part.
#[derive(Clone, Debug)]
pub(crate) struct Variant {
    pub hands: Hands,
    /// Stroke start key of the right hand (chest frame).
    pub key: ArmKey,
    /// The hand shape (before a thumb closure).
    pub shape: HandPose,
    pub thumb_gap: Option<f64>,
    pub steps: Vec<Step>,
    /// How many times the step list is performed: (fewest, most).
    pub cycles: (usize, usize),
    pub prep: f64,
    pub retraction: f64,
    pub prep_bulge: DVec3,
    pub retraction_bulge: DVec3,
    /// Direction of an extra stroke (normalised; its length is set by the speed it needs).
    pub extra: DVec3,
    /// Spine offsets while engaged, and head offsets during the stroke (Z, X, Y degrees).
    pub lean: [f64; 3],
    pub head: [f64; 3],
    /// For `RightOntoLeft`: the left hand's key (as a mirrored right-hand key) and shape.
    pub support: Option<(ArmKey, HandPose)>,
    /// `None`: the stroke is slowed under [`STROKE_BUDGET`] of its boundary peaks (the
    /// paper-like design). `Some(v)`: its fastest movement peaks at about `v` times the
    /// slower boundary peak (scaled by [`Performance::vigor`]), so `v` near or above 1
    /// makes the stroke the fastest part of the gesture, as it often is in real takes.
    pub vigor: Option<f64>,
}

pub(crate) fn key(pos: [f64; 3], swivel: f64, twist: f64, flex: f64, dev: f64) -> ArmKey {
    ArmKey {
        pos: DVec3::from(pos),
        swivel,
        twist,
        flex,
        dev,
        elev: 0.0,
        prot: 0.0,
    }
}

/// The paper-like gesture library: variant `v` of type `g`.
pub(crate) fn variant(g: GestureType, v: usize) -> Variant {
    let base = Variant {
        hands: Hands::Right,
        key: key([-15.0, -8.0, 30.0], 15.0, 0.0, 0.0, 0.0),
        shape: Shape::Relaxed.pose(),
        thumb_gap: None,
        steps: Vec::new(),
        cycles: (1, 1),
        prep: 0.45,
        retraction: 0.55,
        prep_bulge: DVec3::new(0.0, -3.0, 5.0),
        retraction_bulge: DVec3::new(0.0, -2.0, 4.0),
        extra: DVec3::new(0.0, 0.0, 1.0),
        lean: [0.0, 1.0, -1.0],
        head: [0.0, 0.0, 0.0],
        support: None,
        vigor: None,
    };
    use GestureType as G;
    // Keys and stroke changes below were set by solving, per key, the forearm roll and wrist
    // angles that give the intended palm normal and finger direction (noted per variant,
    // chest frame of the right hand: +X towards the body's left, +Y up, +Z forward).
    match (g, v) {
        // Attention: the index raised at face height, palm forward-inwards, lifted once more.
        (G::Attention, 0) => Variant {
            key: key([-24.0, 19.0, 20.0], 15.0, -45.0, -25.0, -15.0),
            shape: Shape::Point.pose(),
            steps: vec![
                Step::to([-0.5, 4.5, 2.0], 0.4).flex(-6.0),
                Step::to([0.0, 2.5, 1.5], 0.34).flex(-3.0),
            ],
            prep: 0.5,
            prep_bulge: DVec3::new(-4.0, -2.0, 7.0),
            retraction_bulge: DVec3::new(-3.0, 0.0, 6.0),
            extra: DVec3::new(0.0, 0.6, 0.8),
            lean: [0.0, -1.0, -2.0],
            head: [0.0, -3.0, 0.0],
            ..base
        },
        // Attention as a beckoning wave: the open hand raised the same way, waving side to
        // side from the wrist.
        (G::Attention, _) => Variant {
            key: key([-24.0, 19.0, 20.0], 15.0, -45.0, -30.0, -15.0),
            shape: Shape::FlatOpen.pose(),
            steps: vec![
                Step::to([1.5, 0.0, 0.0], 0.24).dev(18.0),
                Step::to([-1.0, 0.3, 0.0], 0.24).dev(-10.0),
            ],
            cycles: (2, 3),
            prep: 0.5,
            prep_bulge: DVec3::new(-4.0, -2.0, 7.0),
            retraction_bulge: DVec3::new(-3.0, 0.0, 6.0),
            extra: DVec3::new(0.0, 0.6, 0.8),
            lean: [0.0, -1.0, -2.0],
            head: [0.0, -3.0, 0.0],
            ..base
        },
        // Big: both hands, palms facing and fingers forward, spread apart from the middle.
        (G::Big, 0) => Variant {
            hands: Hands::Both,
            key: key([-10.0, -4.0, 30.0], 15.0, 15.0, -35.0, -10.0),
            shape: Shape::SpreadRelaxed.pose(),
            steps: vec![Step::to([-15.0, 3.0, -4.0], 1.0)
                .dev(-5.0)
                .bulge([-1.0, 2.5, 3.0])
                .fingers(Fingers::Pose(Shape::Spread.pose()))],
            extra: DVec3::new(-1.0, 0.2, 0.0),
            lean: [0.0, -1.5, 0.0],
            head: [0.0, -2.0, 0.0],
            ..base
        },
        // Big with one hand: the open hand, palm inwards and fingers forward, sweeps out in
        // a wide arc, opening to face forward.
        (G::Big, _) => Variant {
            key: key([-12.0, -2.0, 30.0], 20.0, 5.0, -35.0, -15.0),
            shape: Shape::Spread.pose(),
            steps: vec![Step::to([-15.0, 3.0, -6.0], 1.0)
                .twist(-5.0)
                .flex(-10.0)
                .dev(-10.0)
                .bulge([-1.5, 4.0, 4.0])],
            extra: DVec3::new(-0.8, 0.4, -0.4),
            lean: [0.0, 0.0, -3.0],
            ..base
        },
        // Small: thumb and index nearly touching, palm up-inwards, shaken twice or thrice.
        (G::Small, 0) => Variant {
            key: key([-13.0, 0.0, 29.0], 15.0, 65.0, -30.0, 15.0),
            shape: Shape::Pinch.pose(),
            thumb_gap: Some(2.2),
            steps: vec![
                Step::to([0.0, -1.5, 2.5], 0.22).fingers(Fingers::Gap(1.6)),
                Step::to([0.0, -0.3, 0.5], 0.22),
            ],
            cycles: (2, 3),
            extra: DVec3::new(0.0, -0.5, 0.85),
            ..base
        },
        // Small with two flat hands, palms facing, closing a narrow gap.
        (G::Small, _) => Variant {
            hands: Hands::Both,
            key: key([-6.5, -6.0, 30.0], 10.0, 10.0, -35.0, 5.0),
            shape: Shape::Flat.pose(),
            steps: vec![
                Step::to([2.5, 0.0, 0.0], 0.45),
                Step::to([2.0, -1.2, 1.2], 0.28),
                Step::to([2.3, -0.4, 0.4], 0.25),
            ],
            extra: DVec3::new(0.3, -0.5, 0.8),
            ..base
        },
        // Turn: palm inwards-down, the forearm rolls back and forth, fingers curled.
        (G::Turn, 0) => Variant {
            key: key([-16.0, -6.0, 31.0], 15.0, -15.0, -20.0, -15.0),
            shape: Shape::Curl.pose(),
            steps: vec![
                Step::to([-1.0, 1.0, 1.0], 0.28).twist(45.0).flex(-8.0),
                Step::to([0.5, -1.0, 0.0], 0.3).twist(-25.0).flex(6.0),
            ],
            cycles: (2, 2),
            extra: DVec3::new(-0.6, 0.5, 0.6),
            ..base
        },
        // Turn as a knob: palm down, one wide supination to palm-inwards, a small return.
        (G::Turn, _) => Variant {
            key: key([-13.0, -9.0, 33.0], 25.0, -65.0, -10.0, -20.0),
            shape: Shape::Curl.pose(),
            steps: vec![
                Step::to([0.5, 0.5, 0.0], 0.55).twist(85.0).dev(8.0),
                Step::to([0.3, 0.3, 0.0], 0.3).twist(70.0).dev(5.0),
            ],
            extra: DVec3::new(0.0, 0.4, 0.9),
            ..base
        },
        // Wipe: flat hand, palm down, fingers forward-inwards, sweeping out sideways.
        (G::Wipe, 0) => Variant {
            key: key([-3.0, -13.0, 30.0], 40.0, -55.0, -15.0, -20.0),
            shape: Shape::Flat.pose(),
            steps: vec![Step::to([-16.0, -1.0, -2.5], 1.0)
                .twist(5.0)
                .flex(-5.0)
                .dev(-4.0)
                .bulge([0.0, 0.0, 2.0])],
            prep: 0.42,
            extra: DVec3::new(-1.0, 0.0, -0.2),
            lean: [0.0, 1.5, 2.0],
            ..base
        },
        // Wipe across the forehead: elbow raised out, palm against the brow, fingers
        // pointing across, wiping out to the temple.
        (G::Wipe, 1) => Variant {
            key: key([-12.0, 42.0, 13.0], 50.0, 88.0, -10.0, -20.0),
            shape: Shape::Flat.pose(),
            steps: vec![Step::to([-12.0, 1.0, -2.0], 0.85)
                .flex(30.0)
                .dev(20.0)
                .bulge([0.0, 1.5, 1.5])],
            prep: 0.6,
            retraction: 0.65,
            // The hand comes up in front, well clear of the shoulder.
            prep_bulge: DVec3::new(-2.0, 0.0, 28.0),
            retraction_bulge: DVec3::new(-2.0, 0.0, 24.0),
            extra: DVec3::new(-1.0, 0.2, -0.3),
            lean: [0.0, 2.0, 0.0],
            head: [0.0, 6.0, 0.0],
            ..base
        },
        // Wipe along the other, upturned palm: the right hand, palm down, brushes forward
        // over the left.
        (G::Wipe, _) => Variant {
            hands: Hands::RightOntoLeft,
            key: key([-2.0, -7.0, 23.0], 35.0, -60.0, 5.0, -25.0),
            shape: Shape::Flat.pose(),
            steps: vec![Step::to([2.5, -1.0, 14.0], 0.75).bulge([0.0, -1.0, 0.0])],
            extra: DVec3::new(0.2, 0.0, 1.0),
            head: [0.0, 4.0, 0.0],
            support: Some((
                key([-4.0, -14.0, 27.0], -10.0, 85.0, 10.0, 5.0),
                Shape::FlatOpen.pose(),
            )),
            ..base
        },
        // Doubt shrug: elbows at the sides, forearms forward and out, palms up; the
        // shoulders rise as the hands open outwards.
        (G::DoubtShrug, 0) => Variant {
            hands: Hands::Both,
            key: key([-27.0, -19.0, 24.0], -15.0, 88.0, 15.0, 15.0),
            shape: Shape::SpreadRelaxed.pose(),
            steps: vec![Step::to([-3.5, 3.5, 1.0], 0.6)
                .elev(10.0)
                .flex(-10.0)
                .fingers(Fingers::Pose(Shape::Spread.pose()))],
            prep: 0.42,
            prep_bulge: DVec3::new(-3.0, 0.0, 3.0),
            retraction_bulge: DVec3::new(-2.0, 0.0, 2.0),
            extra: DVec3::new(-0.7, 0.7, 0.0),
            lean: [0.0, -1.0, 0.0],
            head: [6.0, -2.0, 0.0],
            ..base
        },
        // A low, quick shrug: palms up, the hands barely leave the hips.
        (G::DoubtShrug, _) => Variant {
            hands: Hands::Both,
            key: key([-26.0, -26.0, 18.0], -15.0, 88.0, 25.0, 15.0),
            shape: Shape::SpreadRelaxed.pose(),
            steps: vec![Step::to([-2.0, 2.2, 0.5], 0.5).elev(7.0)],
            prep: 0.36,
            retraction: 0.5,
            prep_bulge: DVec3::new(-2.0, 0.0, 2.0),
            retraction_bulge: DVec3::new(-1.0, 0.0, 1.5),
            extra: DVec3::new(-0.6, 0.8, 0.0),
            lean: [0.0, -0.5, 0.0],
            head: [-5.0, 0.0, 0.0],
            ..base
        },
        // Palm presentation: the flat hand, palm inwards, turns palm-up while offering
        // forward (the elbow tucks in to help the forearm's roll).
        (G::PalmPresentation, 0) => Variant {
            key: key([-15.0, -12.0, 30.0], 10.0, 20.0, -20.0, 5.0),
            shape: Shape::FlatOpen.pose(),
            steps: vec![Step::to([-4.0, 1.0, 7.0], 0.75)
                .swivel(-20.0)
                .twist(70.0)
                .flex(20.0)
                .dev(-5.0)],
            extra: DVec3::new(-0.3, 0.2, 0.9),
            lean: [0.0, 2.0, -1.0],
            ..base
        },
        // Presenting to the side: from palm inwards to palm up, out and forward.
        (G::PalmPresentation, _) => Variant {
            key: key([-27.0, -13.0, 20.0], 10.0, -10.0, -20.0, -20.0),
            shape: Shape::FlatOpen.pose(),
            steps: vec![Step::to([-7.0, 3.0, 4.0], 0.8)
                .swivel(-20.0)
                .twist(98.0)
                .flex(10.0)
                .dev(35.0)],
            extra: DVec3::new(-0.9, 0.2, 0.4),
            lean: [0.0, 1.0, -4.0],
            ..base
        },
        // OK: the ring held up, palm inwards-forward, fingers up; one precise beat.
        (G::Ok, 0) => Variant {
            key: key([-15.0, 2.0, 28.0], 20.0, -10.0, -50.0, 15.0),
            shape: Shape::Ok.pose(),
            thumb_gap: Some(1.3),
            steps: vec![
                Step::to([0.0, -3.0, 2.0], 0.3),
                Step::to([0.0, -0.5, 0.5], 0.3),
            ],
            extra: DVec3::new(0.0, -0.6, 0.8),
            ..base
        },
        // OK beating the rhythm, held the same way a little lower.
        (G::Ok, _) => Variant {
            key: key([-13.0, -3.0, 30.0], 15.0, -10.0, -50.0, 15.0),
            shape: Shape::Ok.pose(),
            thumb_gap: Some(1.3),
            steps: vec![
                Step::to([0.0, -2.5, 1.5], 0.2),
                Step::to([0.0, -0.3, 0.3], 0.21),
            ],
            cycles: (2, 3),
            extra: DVec3::new(0.0, -0.7, 0.7),
            ..base
        },
    }
}

/// How a gesture is performed, per repetition: the ranges its random variation is drawn
/// from and the speed design it follows. [`Performance::EASY`] is the paper-like data set.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Performance {
    /// Tempo factor (every duration) and stroke size factor, on top of the [`Style`].
    pub tempo: (f64, f64),
    pub amplitude: (f64, f64),
    /// Pre- and post-stroke holds, seconds (× tempo).
    pub pre_hold: (f64, f64),
    pub post_hold: (f64, f64),
    /// Where the gesture is placed: ± this many cm on each axis.
    pub offset: [f64; 3],
    /// Orientation variation of the stroke key (see [`jittered`]), degrees.
    pub key_jitter: f64,
    /// Hand shape variation per angle, degrees (see [`pose_jitter`]).
    pub pose_jitter: f64,
    /// Band of peak wrist speeds of preparations and retractions (cm/s), and the shortest.
    pub boundary_speed: (f64, f64),
    pub min_transit: f64,
    /// When the hand shape starts forming and how long it takes, as fractions of the
    /// preparation; when the fingers relax and for how long, of the retraction.
    pub shape_onset: (f64, f64),
    pub shape_duration: (f64, f64),
    pub relax_onset: (f64, f64),
    pub relax_duration: (f64, f64),
    /// Chance per stroke movement that the fingers change shape during it (by up to
    /// `stroke_finger_deg` per angle), on top of the variant's own finger moves.
    pub stroke_finger_change: f64,
    pub stroke_finger_deg: f64,
    /// Per-repetition factor on a [`Variant::vigor`].
    pub vigor: (f64, f64),
    /// No change of hand shape is quicker than this (s).
    pub min_finger_move: f64,
}

impl Performance {
    /// The paper-like set behind `datasets_mini/`: fixed, so that it regenerates exactly.
    pub const EASY: Performance = Performance {
        tempo: (0.8, 1.25),
        amplitude: (0.8, 1.2),
        pre_hold: (0.1, 0.28),
        post_hold: (0.12, 0.35),
        offset: [3.0, 3.5, 3.0],
        key_jitter: 7.0,
        pose_jitter: 4.0,
        boundary_speed: (100.0, 220.0),
        min_transit: 0.3,
        shape_onset: (0.1, 0.3),
        shape_duration: (0.55, 0.8),
        relax_onset: (0.1, 0.3),
        relax_duration: (0.7, 1.1),
        stroke_finger_change: 0.0,
        stroke_finger_deg: 0.0,
        vigor: (1.0, 1.0),
        min_finger_move: 0.0,
    };
}

/// The rest pose of a hand (right-hand key; the left mirrors it).
pub(crate) fn rest_key() -> ArmKey {
    ArmKey {
        pos: DVec3::new(-20.5, -34.0, 6.0),
        swivel: 0.0,
        twist: -10.0,
        flex: 8.0,
        dev: -3.0,
        elev: 0.0,
        prot: 0.0,
    }
}

/// The partial rest ("home") between gestures of a free-form take: hands low in front.
pub(crate) fn home_key() -> ArmKey {
    ArmKey {
        pos: DVec3::new(-10.0, -22.0, 19.0),
        swivel: 12.0,
        twist: 5.0,
        flex: 5.0,
        dev: 0.0,
        elev: 0.0,
        prot: 0.0,
    }
}

/// A rest key varied for one take.
pub(crate) fn jittered(rng: &mut Rng, k: ArmKey, pos: f64, angle: f64) -> ArmKey {
    let mut r = |s: f64| rng.range_f64(-s, s);
    ArmKey {
        pos: k.pos + DVec3::new(r(pos), r(pos * 0.6), r(pos)),
        swivel: k.swivel + r(angle * 0.6),
        twist: k.twist + r(angle),
        flex: k.flex + r(angle * 0.5),
        dev: k.dev + r(angle * 0.3),
        ..k
    }
}

/// A hand pose with every angle moved by up to `deg` (abduction by less).
pub(crate) fn pose_jitter(rng: &mut Rng, p: HandPose, deg: f64) -> HandPose {
    let mut d = HandPose::ZERO;
    for f in d.fingers.iter_mut() {
        for (i, a) in f.iter_mut().enumerate() {
            let s = if i == 1 { deg * 0.4 } else { deg };
            *a = rng.range_f64(-s, s);
        }
    }
    for a in d.thumb.iter_mut() {
        *a = rng.range_f64(-deg * 0.6, deg * 0.6);
    }
    p.offset(&d).clamped()
}

/// How one repetition is performed.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Style {
    /// Multiplies every duration (1 = the library's tempo).
    pub tempo: f64,
    /// Multiplies stroke sizes.
    pub amplitude: f64,
}

/// The gesture to plan into a take.
pub(crate) struct GestureRequest<'a> {
    pub spec: &'a Variant,
    /// The type's and the variant's names, for the labels.
    pub label: &'a str,
    pub variant: &'a str,
    /// When the preparation starts, seconds.
    pub start: f64,
    /// Where each hand retracts to (`[left, right]`, right-hand keys) and with which fingers.
    pub retract_to: [ArmKey; 2],
    pub retract_pose: [HandPose; 2],
    /// Full rest keys, used instead of a partial rest that lies too close to the stroke's
    /// end for a clear retraction peak.
    pub rest: [ArmKey; 2],
    pub partial: bool,
    pub extra_stroke: bool,
    pub style: Style,
}

/// The right hand's stroke key of a variant (before per-repetition variation).
pub(crate) fn stroke_key(g: GestureType, v: usize) -> ArmKey {
    variant(g, v).key
}

/// Whether the variant uses the left hand too.
pub(crate) fn is_two_handed(g: GestureType, v: usize) -> bool {
    variant(g, v).hands != Hands::Right
}

/// Shorter movements are quicker: the library's durations are for a move of about 38 cm
/// (rest to the gesture space), and peak speed grows with amplitude (as in Fitts's law).
fn reach_scale(distance: f64) -> f64 {
    (distance / 38.0).sqrt().clamp(0.75, 1.15)
}

/// The right shoulder joint in the chest frame (rest pose, clavicle at rest).
static SHOULDER: LazyLock<DVec3> = LazyLock::new(|| {
    let s = humanoid_skeleton();
    let offset = |n: &str| {
        s.find(n)
            .map_or(DVec3::ZERO, |j| s.joints[j].offset.as_dvec3())
    };
    offset("RightShoulder") + offset("RightArm")
});

/// Wrist targets farther than this from the shoulder (cm) leave the elbow nearly straight.
const MAX_COMFORTABLE_REACH: f64 = 52.0;

/// A partial retraction shorter than this (cm) would barely peak; such a gesture retracts
/// fully instead.
const MIN_PARTIAL_RETRACTION: f64 = 20.0;

/// Extra strokes peak at about this fraction of the faster boundary peak's designed speed:
/// far above the stroke's own movements, clearly below the preparation and retraction.
const EXTRA_PEAK_RATIO: f64 = 0.55;

/// Stroke movements peak below this fraction of their gesture's slower boundary peak.
const STROKE_BUDGET: f64 = 0.18;

/// No stroke movement of a [`Variant::vigor`] gesture is quicker than this (s).
const MIN_STROKE_MOVE: f64 = 0.1;

fn shortest_step(steps: &[Step]) -> f64 {
    steps
        .iter()
        .map(|s| s.dur)
        .fold(f64::INFINITY, f64::min)
        .max(1e-3)
}

/// Length of the Bézier path a move follows.
fn path_length(a: DVec3, b: DVec3, bulge: DVec3) -> f64 {
    const N: usize = 24;
    (0..N)
        .map(|i| {
            let s0 = i as f64 / N as f64;
            let s1 = (i + 1) as f64 / N as f64;
            (bezier(a, b, bulge, s1) - bezier(a, b, bulge, s0)).length()
        })
        .sum()
}

/// A move's duration: the library's `base`, pulled into the boundary speed band
/// ([`Performance::boundary_speed`]; real preparations peak at about 1–2.5 m/s, and take
/// at least [`Performance::min_transit`], 0.3–0.8 s).
fn boundary_duration(perf: &Performance, base: f64, length: f64) -> f64 {
    let band = perf.boundary_speed;
    let fastest = (min_jerk_peak_speed(length, 1.0) / band.1).max(perf.min_transit);
    let slowest = (min_jerk_peak_speed(length, 1.0) / band.0).max(fastest);
    base.clamp(fastest, slowest)
}

/// One hand's part of a gesture before it is put on the timeline.
struct Draft {
    side: usize,
    support: bool,
    lag: f64,
    key: ArmKey,
    pose: HandPose,
    gap: Option<f64>,
    prep: f64,
    prep_bulge: DVec3,
    /// Stroke targets, one per step.
    targets: Vec<ArmKey>,
    dest: ArmKey,
    partial: bool,
    retraction: f64,
    retraction_bulge: DVec3,
    /// Designed peak speeds of the preparation and the retraction.
    boundary: (f64, f64),
}

/// Plans one gesture into `hands` (`[left, right]`) and `body`, starting at `req.start`,
/// performed as `perf` says. Returns the time the last involved hand finishes (fingers
/// included).
///
/// Speeds are set by construction: preparation and retraction peak inside
/// [`Performance::boundary_speed`]; stroke movements are slowed until they peak under
/// [`STROKE_BUDGET`] of the slower of the two (or, with a [`Variant::vigor`], timed so the
/// fastest peaks at that multiple of it); extra strokes peak at [`EXTRA_PEAK_RATIO`] of the
/// faster. The two hands of a two-handed gesture share the timing.
pub(crate) fn plan_gesture(
    rng: &mut Rng,
    req: &GestureRequest,
    perf: &Performance,
    hands: &mut [HandPlan; 2],
    body: &mut BodyPlan,
) -> f64 {
    let spec = req.spec;
    let two = spec.hands != Hands::Right;
    let k = req.style.tempo * rng.range_f64(perf.tempo.0, perf.tempo.1);
    let amp = req.style.amplitude * rng.range_f64(perf.amplitude.0, perf.amplitude.1);
    let cycles = spec.cycles.0 + rng.below(spec.cycles.1 - spec.cycles.0 + 1);
    let prep_jitter = rng.range_f64(0.92, 1.08);
    let pre_hold = k * rng.range_f64(perf.pre_hold.0, perf.pre_hold.1);
    let post_hold = k * rng.range_f64(perf.post_hold.0, perf.post_hold.1);
    let retraction_jitter = rng.range_f64(0.92, 1.12);
    let bulge_scale = rng.range_f64(0.7, 1.3);
    let [ox, oy, oz] = perf.offset;
    let offset = DVec3::new(
        rng.range_f64(-ox, ox),
        rng.range_f64(-oy, oy),
        rng.range_f64(-oz, oz),
    );
    let mut steps: Vec<Step> = Vec::new();
    for _ in 0..cycles {
        for s in &spec.steps {
            let mut s = *s;
            s.dur *= k * rng.range_f64(0.9, 1.1);
            s.bulge *= amp;
            steps.push(s);
        }
    }
    let extra_lead = k * rng.range_f64(0.12, 0.18);
    // A jab is quick whatever the tempo.
    let extra_dur = rng.range_f64(0.16, 0.2);
    let drift = |rng: &mut Rng, s: f64| {
        DVec3::new(
            rng.range_f64(-s, s),
            rng.range_f64(-s, s),
            rng.range_f64(-s, s),
        )
    };

    // Where each hand goes and how far.
    let mut drafts: Vec<Draft> = Vec::new();
    for side in [1usize, 0] {
        let is_right = side == 1;
        if !is_right && !two {
            continue;
        }
        let support = !is_right && spec.hands == Hands::RightOntoLeft;
        let hand = &hands[side];
        let (spec_key, spec_shape) = match (support, spec.support) {
            (true, Some((k, s))) => (k, s),
            _ => (spec.key, spec.shape),
        };
        let mut key = jittered(rng, spec_key, 0.0, perf.key_jitter);
        key.pos += offset
            * if is_right {
                1.0
            } else {
                rng.range_f64(0.6, 1.0)
            };
        let mut pose = pose_jitter(rng, spec_shape, perf.pose_jitter);
        let gap = spec.thumb_gap.map(|g| g * rng.range_f64(0.85, 1.15));
        if let Some(g) = gap {
            pose = close_thumb_on_index(&pose, g).0;
        }
        let from = hand.arm.last();
        let prep_bulge = spec.prep_bulge * bulge_scale;
        let prep_len = path_length(from.pos, key.pos, prep_bulge);
        let prep = boundary_duration(
            perf,
            spec.prep * k * prep_jitter * reach_scale(prep_len),
            prep_len,
        );

        let start_key = ArmKey {
            pos: key.pos + drift(rng, 0.25),
            ..key
        };
        let targets: Vec<ArmKey> = steps
            .iter()
            .map(|s| {
                let delta = if support {
                    // The supporting palm gives a little under the other hand, nothing more.
                    ArmDelta {
                        pos: s.delta.pos * 0.05,
                        ..ArmDelta::default()
                    }
                } else {
                    s.delta.scaled(amp)
                };
                start_key.plus(&delta)
            })
            .collect();
        let stroke_end = targets.last().copied().unwrap_or(start_key);
        let mut dest = req.retract_to[side];
        let mut partial = req.partial;
        if partial && (dest.pos - stroke_end.pos).length() < MIN_PARTIAL_RETRACTION {
            dest = req.rest[side];
            partial = false;
        }
        let retraction_bulge = spec.retraction_bulge * bulge_scale;
        let retr_len = path_length(stroke_end.pos, dest.pos, retraction_bulge);
        let retraction = boundary_duration(
            perf,
            spec.retraction * k * retraction_jitter * reach_scale(retr_len),
            retr_len,
        );
        drafts.push(Draft {
            side,
            support,
            // The two hands are never perfectly in sync.
            lag: if is_right {
                0.0
            } else {
                rng.range_f64(-0.04, 0.06)
            },
            key,
            pose,
            gap,
            prep,
            prep_bulge,
            targets: std::iter::once(start_key).chain(targets).collect(),
            dest,
            partial,
            retraction,
            retraction_bulge,
            boundary: (
                min_jerk_peak_speed(prep_len, prep),
                min_jerk_peak_speed(retr_len, retraction),
            ),
        });
    }

    // Shared timing: the hands prepare together, and every stroke step is slowed until no
    // hand's stroke outruns its budget.
    let mut stretch = 1.0f64;
    for d in &drafts {
        let budget = STROKE_BUDGET * d.boundary.0.min(d.boundary.1);
        for (w, s) in d.targets.windows(2).zip(&steps) {
            let v = min_jerk_peak_speed(path_length(w[0].pos, w[1].pos, s.bulge), s.dur);
            stretch = stretch.max(v / budget);
        }
    }
    if let Some(vigor) = spec.vigor {
        // Timed instead so that the fastest stroke movement of any hand peaks at the vigor
        // times its slower boundary peak (quicker or slower than the library's durations),
        // no movement quicker than a beat.
        let mut fastest = 0.0f64;
        for d in &drafts {
            let slower = d.boundary.0.min(d.boundary.1);
            for (w, s) in d.targets.windows(2).zip(&steps) {
                let v = min_jerk_peak_speed(path_length(w[0].pos, w[1].pos, s.bulge), s.dur);
                fastest = fastest.max(v / slower);
            }
        }
        let want = vigor * rng.range_f64(perf.vigor.0, perf.vigor.1);
        stretch = (fastest / want).max(MIN_STROKE_MOVE / shortest_step(&steps));
        // A stroke too small to get that quick makes the preparation and retraction
        // lazier instead (down to the band's lowest speed).
        let reached = fastest / stretch;
        if reached < want {
            for d in drafts.iter_mut() {
                let slow = (want / reached)
                    .min(d.boundary.0 / perf.boundary_speed.0)
                    .min(d.boundary.1 / perf.boundary_speed.0)
                    .max(1.0);
                d.prep *= slow;
                d.retraction *= slow;
                d.boundary = (d.boundary.0 / slow, d.boundary.1 / slow);
            }
        }
    }
    let prep = drafts.iter().map(|d| d.prep).fold(0.0, f64::max);

    let mut end = req.start;
    for d in drafts {
        let is_right = d.side == 1;
        let hand = &mut hands[d.side];
        let t0 = (req.start + d.lag).max(hand.arm.end_time());
        let mut phases = Vec::new();
        let mut peaks = Vec::new();

        let prep_move = hand
            .arm
            .push(t0, prep, d.key, MoveKind::Preparation, d.prep_bulge);
        peaks.push((PeakKind::Preparation, prep_move));
        let shape_at = t0 + prep * rng.range_f64(perf.shape_onset.0, perf.shape_onset.1);
        hand.fingers.push(
            shape_at,
            (prep * rng.range_f64(perf.shape_duration.0, perf.shape_duration.1))
                .max(perf.min_finger_move),
            d.pose,
            MoveKind::Preparation,
            DVec3::ZERO,
        );
        let mut t = t0 + prep;
        phases.push((Phase::Preparation, t0, t));

        hand.arm
            .push(t, pre_hold, d.targets[0], MoveKind::Hold, DVec3::ZERO);
        phases.push((Phase::PreStrokeHold, t, t + pre_hold));
        t += pre_hold;

        let stroke_start = t;
        for (target, s) in d.targets[1..].iter().zip(&steps) {
            let dur = s.dur * stretch;
            hand.arm.push(t, dur, *target, MoveKind::Stroke, s.bulge);
            if let (Some(f), false) = (s.fingers, d.support) {
                let target_pose = match f {
                    Fingers::Pose(sh) => {
                        let p = pose_jitter(rng, sh, 3.0);
                        match d.gap {
                            Some(g) => close_thumb_on_index(&p, g).0,
                            None => p,
                        }
                    }
                    Fingers::Gap(g) => {
                        close_thumb_on_index(&d.pose, g * rng.range_f64(0.85, 1.15)).0
                    }
                };
                let span = dur.max(perf.min_finger_move);
                hand.fingers
                    .push(t, span, target_pose, MoveKind::Stroke, DVec3::ZERO);
            } else if s.fingers.is_none() && d.gap.is_some() && !d.support {
                // Between beats a ring or pinch relaxes back to its own gap.
                let span = dur.max(perf.min_finger_move);
                hand.fingers
                    .push(t, span, d.pose, MoveKind::Stroke, DVec3::ZERO);
            } else if perf.stroke_finger_change > 0.0
                && !d.support
                && rng.next_f64() < perf.stroke_finger_change
            {
                // The fingers reshape a little in the middle of the movement, on their own.
                let p = pose_jitter(rng, d.pose, perf.stroke_finger_deg);
                let p = d.gap.map_or(p, |g| close_thumb_on_index(&p, g).0);
                let lead = dur * rng.range_f64(0.0, 0.4);
                let span = (dur - lead).max(perf.min_finger_move);
                hand.fingers
                    .push(t + lead, span, p, MoveKind::Stroke, DVec3::ZERO);
            }
            t += dur;
        }
        let mut extra_strokes = 0;
        if req.extra_stroke && is_right {
            let here = hand.arm.last();
            hand.arm
                .push(t, extra_lead, here, MoveKind::Hold, DVec3::ZERO);
            t += extra_lead;
            // The distance whose minimum-jerk peak speed is the wanted one.
            let dist = EXTRA_PEAK_RATIO * d.boundary.0.max(d.boundary.1) * extra_dur / 1.875;
            let mut dir = spec.extra.normalize_or(DVec3::Z);
            // A jab that would overreach goes the other way.
            if (here.pos + dir * dist - *SHOULDER).length() > MAX_COMFORTABLE_REACH {
                dir = -dir;
            }
            let jab = ArmKey {
                pos: here.pos + dir * dist,
                ..here
            };
            let i = hand
                .arm
                .push(t, extra_dur, jab, MoveKind::ExtraStroke, DVec3::ZERO);
            peaks.push((PeakKind::ExtraStroke, i));
            t += extra_dur;
            extra_strokes = 1;
        } else if req.extra_stroke {
            // The other hand holds through its partner's extra stroke.
            let here = hand.arm.last();
            hand.arm
                .push(t, extra_lead + extra_dur, here, MoveKind::Hold, DVec3::ZERO);
            t += extra_lead + extra_dur;
        }
        phases.push((Phase::Stroke, stroke_start, t));

        let here = hand.arm.last();
        let settle = ArmKey {
            pos: here.pos + drift(rng, 0.3),
            ..here
        };
        // The supporting hand waits for the other to leave before it retracts.
        let hold = post_hold
            + if d.support {
                rng.range_f64(0.1, 0.2)
            } else {
                0.0
            };
        hand.arm.push(t, hold, settle, MoveKind::Hold, DVec3::ZERO);
        phases.push((Phase::PostStrokeHold, t, t + hold));
        t += hold;

        let r = hand.arm.push(
            t,
            d.retraction,
            d.dest,
            MoveKind::Retraction,
            d.retraction_bulge,
        );
        peaks.push((PeakKind::Retraction, r));
        let relax_at = t + d.retraction * rng.range_f64(perf.relax_onset.0, perf.relax_onset.1);
        hand.fingers.push(
            relax_at,
            (d.retraction * rng.range_f64(perf.relax_duration.0, perf.relax_duration.1))
                .max(perf.min_finger_move),
            req.retract_pose[d.side],
            MoveKind::Retraction,
            DVec3::ZERO,
        );
        phases.push((Phase::Retraction, t, t + d.retraction));
        t += d.retraction;
        end = end.max(t).max(hand.fingers.end_time());

        hand.gestures.push(PlannedGesture {
            label: req.label.to_string(),
            variant: req.variant.to_string(),
            phases,
            peaks,
            extra_strokes,
            partial_retraction: d.partial,
            two_handed: two,
        });

        if is_right {
            // The body leans into the gesture with the preparation and back with the
            // retraction, so its motion adds to those speed peaks and not to the holds.
            let lean = spec.lean.map(|x| x * rng.range_f64(0.4, 0.8));
            body.lean
                .push(t0, prep, lean, MoveKind::Preparation, DVec3::ZERO);
            let retraction_start = t - d.retraction;
            body.lean.push(
                retraction_start,
                d.retraction,
                [0.0; 3],
                MoveKind::Retraction,
                DVec3::ZERO,
            );
            let head = spec.head.map(|x| x * rng.range_f64(0.6, 1.4));
            body.head.push(
                stroke_start,
                (retraction_start - stroke_start) * 0.5,
                head,
                MoveKind::Stroke,
                DVec3::ZERO,
            );
            body.head.push(
                retraction_start,
                d.retraction * 1.2,
                [0.0; 3],
                MoveKind::Retraction,
                DVec3::ZERO,
            );
        }
    }
    end
}
