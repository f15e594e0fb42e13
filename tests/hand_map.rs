//! Hand-joint detection on small skeletons in each naming convention, hand-map files, and
//! the errors a user sees when neither works.
use fmgpu::mocap::{
    detect_hands, load_hand_map, Convention, HandMap, HandMapError, HandMapFile, HandPart,
    HandSide, Hands, Joint, Skeleton,
};
use fmgpu::rng::Rng;
use glam::Vec3;
use std::path::{Path, PathBuf};

// ---------------------------------------------------------------------------------------------
// Building skeletons by name.

#[derive(Default)]
struct Rig {
    joints: Vec<Joint>,
}

impl Rig {
    fn add(&mut self, name: &str, parent: Option<&str>, offset: Vec3) -> &mut Self {
        let parent = parent.map(|p| match self.joints.iter().position(|j| j.name == p) {
            Some(i) => i,
            None => panic!("fixture bug: no parent {p:?} for {name:?}"),
        });
        let first_channel = self.joints.iter().map(|j| j.channels.len()).sum();
        self.joints.push(Joint {
            name: name.to_string(),
            parent,
            offset,
            channels: Vec::new(),
            first_channel,
            end_site: None,
        });
        self
    }

    fn skeleton(&self) -> Skeleton {
        Skeleton {
            joints: self.joints.clone(),
        }
    }
}

/// How one convention names the joints of an arm and hand.
struct Naming {
    prefix: &'static str,
    shoulder: fn(HandSide) -> String,
    forearm: fn(HandSide) -> String,
    /// A twist helper between forearm and hand, where the rig has one.
    twist: Option<fn(HandSide) -> String>,
    /// A separate wrist joint above the hand joint.
    wrist: Option<fn(HandSide) -> String>,
    hand: fn(HandSide) -> String,
    /// Finger `f` (0 thumb … 4 little), segment `s` (1-based).
    finger: fn(HandSide, usize, usize) -> String,
    segments: usize,
    /// The metacarpal of finger `f` (1 … 4), between the hand and the finger's first segment.
    palm: Option<fn(HandSide, usize) -> String>,
}

fn sign(side: HandSide) -> f32 {
    match side {
        HandSide::Left => 1.0,
        HandSide::Right => -1.0,
    }
}

/// Rest-pose finger layout of a left hand pointing +x, palm down, thumb towards +z.
fn finger_base(f: usize) -> Vec3 {
    [
        Vec3::new(2.0, 0.0, 3.0),
        Vec3::new(8.0, 0.0, 2.4),
        Vec3::new(8.2, 0.0, 0.8),
        Vec3::new(8.0, 0.0, -0.8),
        Vec3::new(7.5, 0.0, -2.4),
    ][f]
}

fn finger_step(f: usize) -> Vec3 {
    if f == 0 {
        Vec3::new(1.6, 0.0, 1.6)
    } else {
        Vec3::new(3.0, 0.0, 0.0)
    }
}

fn mirror(v: Vec3, side: HandSide) -> Vec3 {
    Vec3::new(v.x * sign(side), v.y, v.z)
}

/// Hips → Spine → Chest, both arms with hands as `naming` says, and two legs. Fingers are
/// added thumb last in file order, so nothing can rely on file order matching finger order.
fn body(naming: &Naming, fingers: bool) -> Rig {
    let p = naming.prefix;
    let mut rig = Rig::default();
    rig.add(&format!("{p}Hips"), None, Vec3::new(0.0, 100.0, 0.0))
        .add(
            &format!("{p}Spine"),
            Some(&format!("{p}Hips")),
            Vec3::new(0.0, 10.0, 0.0),
        )
        .add(
            &format!("{p}Chest"),
            Some(&format!("{p}Spine")),
            Vec3::new(0.0, 20.0, 0.0),
        );
    for side in HandSide::ALL {
        let s = sign(side);
        let sh = (naming.shoulder)(side);
        let fore = (naming.forearm)(side);
        rig.add(
            &sh,
            Some(&format!("{p}Chest")),
            Vec3::new(s * 15.0, 10.0, 0.0),
        );
        rig.add(&fore, Some(&sh), Vec3::new(s * 28.0, 0.0, 0.0));
        let mut above = fore.clone();
        if let Some(twist) = naming.twist {
            // A sibling of the hand, as Unreal and HumanIK put their twist bones.
            rig.add(&twist(side), Some(&fore), Vec3::new(s * 12.0, 0.0, 0.0));
        }
        if let Some(wrist) = naming.wrist {
            rig.add(&wrist(side), Some(&fore), Vec3::new(s * 25.0, 0.0, 0.0));
            above = wrist(side);
        }
        let hand = (naming.hand)(side);
        let hand_offset = if naming.wrist.is_some() {
            Vec3::new(s * 1.0, 0.0, 0.0)
        } else {
            Vec3::new(s * 25.0, 0.0, 0.0)
        };
        rig.add(&hand, Some(&above), hand_offset);
        if !fingers {
            continue;
        }
        for f in (0..5).rev() {
            let mut parent = hand.clone();
            let mut base = mirror(finger_base(f), side);
            if let (Some(palm), true) = (naming.palm, f > 0) {
                rig.add(&palm(side, f), Some(&hand), base * 0.4);
                parent = palm(side, f);
                base *= 0.6;
            }
            for seg in 1..=naming.segments {
                let name = (naming.finger)(side, f, seg);
                let offset = if seg == 1 {
                    base
                } else {
                    mirror(finger_step(f), side)
                };
                rig.add(&name, Some(&parent), offset);
                parent = name;
            }
        }
    }
    for side in HandSide::ALL {
        let s = sign(side);
        let up = format!("{p}{}UpLeg", side_word(side));
        rig.add(
            &up,
            Some(&format!("{p}Hips")),
            Vec3::new(s * 9.0, -5.0, 0.0),
        );
        rig.add(
            &format!("{p}{}Leg", side_word(side)),
            Some(&up),
            Vec3::new(0.0, -42.0, 0.0),
        );
    }
    rig
}

/// `L` / `R`, as Biped and Rigify write the side.
fn lr(side: HandSide) -> &'static str {
    match side {
        HandSide::Left => "L",
        HandSide::Right => "R",
    }
}

/// `l` / `r`, as Unreal and DAZ write the side.
fn lr_lower(side: HandSide) -> &'static str {
    match side {
        HandSide::Left => "l",
        HandSide::Right => "r",
    }
}

fn side_word(side: HandSide) -> &'static str {
    match side {
        HandSide::Left => "Left",
        HandSide::Right => "Right",
    }
}

const FINGER_WORDS: [&str; 5] = ["Thumb", "Index", "Middle", "Ring", "Pinky"];

fn detect(skeleton: &Skeleton) -> Hands {
    match detect_hands(skeleton) {
        Ok(h) => h,
        Err(e) => panic!("detection failed: {e}"),
    }
}

fn hand(hands: &Hands, side: HandSide) -> &HandMap {
    match hands.get(side) {
        Some(h) => h,
        None => panic!("no {side} hand in {hands}"),
    }
}

fn names(s: &Skeleton, joints: &[usize]) -> Vec<String> {
    joints.iter().map(|&j| s.joints[j].name.clone()).collect()
}

fn name_of(s: &Skeleton, j: usize) -> &str {
    &s.joints[j].name
}

/// Checks one hand against the names `naming` gave it.
fn check_hand(s: &Skeleton, hands: &Hands, naming: &Naming, side: HandSide) {
    let map = hand(hands, side);
    assert_eq!(map.side(), side);
    assert_eq!(name_of(s, map.wrist()), (naming.hand)(side), "{side} wrist");
    let forearm = map.forearm().map(|f| name_of(s, f).to_string());
    assert_eq!(forearm, Some((naming.forearm)(side)), "{side} forearm");
    for (f, part) in HandPart::FINGERS.into_iter().enumerate() {
        let want: Vec<String> = (1..=naming.segments)
            .map(|seg| (naming.finger)(side, f, seg))
            .collect();
        assert_eq!(names(s, map.part(part)), want, "{side} {part}");
    }
    let palm: Vec<String> = match naming.palm {
        Some(p) => (1..5).map(|f| p(side, f)).collect(),
        None => Vec::new(),
    };
    assert_eq!(names(s, map.part(HandPart::Palm)), palm, "{side} palm");
    assert_eq!(map.finger_joints().len(), 5 * naming.segments + palm.len());
    assert!(
        map.unmapped().is_empty(),
        "unmapped: {:?}",
        names(s, map.unmapped())
    );
}

fn check_convention(naming: &Naming, expected: Convention) {
    let s = body(naming, true).skeleton();
    let hands = detect(&s);
    for side in HandSide::ALL {
        check_hand(&s, &hands, naming, side);
        assert_eq!(hand(&hands, side).convention(), expected, "{side}");
    }
}

// ---------------------------------------------------------------------------------------------
// The conventions.

fn humanik(prefix: &'static str, segments: usize) -> Naming {
    Naming {
        prefix,
        shoulder: |s| format!("{}Arm", side_word(s)),
        forearm: |s| format!("{}ForeArm", side_word(s)),
        twist: None,
        wrist: None,
        hand: |s| format!("{}Hand", side_word(s)),
        finger: |s, f, seg| format!("{}Hand{}{seg}", side_word(s), FINGER_WORDS[f]),
        segments,
        palm: None,
    }
}

#[test]
fn humanik_as_in_the_fmgpu_dataset() {
    // LeftHand, LeftHandThumb1..3, …, LeftHandPinky1..3, LeftForeArm.
    check_convention(&humanik("", 3), Convention::HumanIk);
}

#[test]
fn humanik_toes_are_not_fingers() {
    // HumanIK names toes like fingers: LeftFootThumb1, LeftFootIndex1, LeftInFootMiddle.
    let n = humanik("", 3);
    let mut rig = body(&n, true);
    for side in HandSide::ALL {
        let w = side_word(side);
        let leg = format!("{w}Leg");
        let foot = format!("{w}Foot");
        rig.add(&foot, Some(&leg), Vec3::NEG_Y);
        for toe in ["FootThumb1", "FootIndex1", "FootPinky1", "InFootMiddle"] {
            rig.add(&format!("{w}{toe}"), Some(&foot), Vec3::Z);
        }
    }
    let s = rig.skeleton();
    let hands = detect(&s);
    for side in HandSide::ALL {
        check_hand(&s, &hands, &n, side);
    }
}

#[test]
fn humanik_with_a_character_prefix() {
    let mut n = humanik("Character1_", 4);
    n.shoulder = |s| format!("Character1_{}Arm", side_word(s));
    n.forearm = |s| format!("Character1_{}ForeArm", side_word(s));
    n.hand = |s| format!("Character1_{}Hand", side_word(s));
    n.finger = |s, f, seg| format!("Character1_{}Hand{}{seg}", side_word(s), FINGER_WORDS[f]);
    n.twist = Some(|s| format!("Character1_{}ForeArmRoll", side_word(s)));
    check_convention(&n, Convention::HumanIk);
}

#[test]
fn mixamo() {
    let n = Naming {
        prefix: "mixamorig:",
        shoulder: |s| format!("mixamorig:{}Arm", side_word(s)),
        forearm: |s| format!("mixamorig:{}ForeArm", side_word(s)),
        twist: None,
        wrist: None,
        hand: |s| format!("mixamorig:{}Hand", side_word(s)),
        finger: |s, f, seg| format!("mixamorig:{}Hand{}{seg}", side_word(s), FINGER_WORDS[f]),
        segments: 4,
        palm: None,
    };
    check_convention(&n, Convention::Mixamo);
}

#[test]
fn optitrack_motive_with_hand_or_wrist() {
    // LeftFinger0, LeftFinger01, LeftFinger02 (thumb), LeftFinger1, LeftFinger11, … LeftFinger42.
    let finger = |s: HandSide, f: usize, seg: usize| {
        if seg == 1 {
            format!("{}Finger{f}", side_word(s))
        } else {
            format!("{}Finger{f}{}", side_word(s), seg - 1)
        }
    };
    let mut n = Naming {
        finger,
        ..humanik("", 3)
    };
    check_convention(&n, Convention::Motive);
    n.hand = |s| format!("{}Wrist", side_word(s));
    check_convention(&n, Convention::Motive);
}

#[test]
fn fingers_numbered_from_one_with_named_segments() {
    // LeftFinger1… is the thumb when a Finger5 exists: LeftFinger1Metacarpal,
    // LeftFinger1Proximal, LeftFinger1Distal; fingers 2–5 have a metacarpal (the palm), then
    // Proximal, Medial, Distal. The thumb's metacarpal moves with the thumb.
    let mut rig = Rig::default();
    rig.add("Hips", None, Vec3::ZERO)
        .add("LeftForeArm", Some("Hips"), Vec3::X)
        .add("LeftHand", Some("LeftForeArm"), Vec3::X);
    for f in (1..=5).rev() {
        let mut parent = "LeftHand".to_string();
        let segments: &[&str] = if f == 1 {
            &["Metacarpal", "Proximal", "Distal"]
        } else {
            &["Metacarpal", "Proximal", "Medial", "Distal"]
        };
        for seg in segments {
            let name = format!("LeftFinger{f}{seg}");
            rig.add(&name, Some(&parent), finger_base(f - 1) * 0.3);
            parent = name;
        }
    }
    let s = rig.skeleton();
    let hands = detect(&s);
    let map = hand(&hands, HandSide::Left);
    assert_eq!(
        names(&s, map.part(HandPart::Thumb)),
        [
            "LeftFinger1Metacarpal",
            "LeftFinger1Proximal",
            "LeftFinger1Distal"
        ]
    );
    assert_eq!(
        names(&s, map.part(HandPart::Index)),
        [
            "LeftFinger2Proximal",
            "LeftFinger2Medial",
            "LeftFinger2Distal"
        ]
    );
    assert_eq!(
        names(&s, map.part(HandPart::Little)),
        [
            "LeftFinger5Proximal",
            "LeftFinger5Medial",
            "LeftFinger5Distal"
        ]
    );
    assert_eq!(
        names(&s, map.part(HandPart::Palm)),
        [
            "LeftFinger2Metacarpal",
            "LeftFinger3Metacarpal",
            "LeftFinger4Metacarpal",
            "LeftFinger5Metacarpal"
        ]
    );
}

#[test]
fn vicon_speech_gesture_style_where_the_wrist_is_the_hand() {
    // RightWrist carries the fingers directly: there is no separate hand joint.
    let n = Naming {
        hand: |s| format!("{}Wrist", side_word(s)),
        ..humanik("", 4)
    };
    check_convention(&n, Convention::Vicon);
}

#[test]
fn a_wrist_joint_above_the_hand_joint() {
    // LeftForeArm → LeftWrist → LeftHand → fingers: the hand, the deepest, is the wrist the
    // method reads, and the forearm skips the wrist helper.
    let mut n = humanik("", 3);
    n.wrist = Some(|s| format!("{}Wrist", side_word(s)));
    check_convention(&n, Convention::HumanIk);
}

#[test]
fn perception_neuron_palm_joints() {
    // LeftInHandIndex … LeftInHandPinky between the hand and the fingers.
    let n = Naming {
        palm: Some(|s, f| format!("{}InHand{}", side_word(s), FINGER_WORDS[f])),
        ..humanik("", 3)
    };
    check_convention(&n, Convention::PerceptionNeuron);
}

#[test]
fn smplx() {
    let n = Naming {
        prefix: "",
        shoulder: |s| format!("{}_shoulder", s.name()),
        forearm: |s| format!("{}_elbow", s.name()),
        twist: None,
        wrist: None,
        hand: |s| format!("{}_wrist", s.name()),
        finger: |s, f, seg| format!("{}_{}{seg}", s.name(), FINGER_WORDS[f].to_lowercase()),
        segments: 3,
        palm: None,
    };
    check_convention(&n, Convention::SmplX);
}

#[test]
fn unreal_mannequin_with_metacarpals_and_twist() {
    let n = Naming {
        prefix: "",
        shoulder: |s| format!("upperarm_{}", lr_lower(s)),
        forearm: |s| format!("lowerarm_{}", lr_lower(s)),
        twist: Some(|s| format!("lowerarm_twist_01_{}", lr_lower(s))),
        wrist: None,
        hand: |s| format!("hand_{}", lr_lower(s)),
        finger: |s, f, seg| {
            let side = lr_lower(s);
            format!("{}_0{seg}_{side}", FINGER_WORDS[f].to_lowercase())
        },
        segments: 3,
        palm: Some(|s, f| {
            let side = lr_lower(s);
            format!("{}_metacarpal_{side}", FINGER_WORDS[f].to_lowercase())
        }),
    };
    let mut rig = body(&n, true);
    // Unreal's IK bones live under the root and are named like hands: not wrists.
    rig.add("ik_hand_root", Some("Hips"), Vec3::ZERO);
    for s in HandSide::ALL {
        rig.add(
            &format!("ik_hand_{}", lr_lower(s)),
            Some("ik_hand_root"),
            Vec3::ONE,
        );
    }
    let s = rig.skeleton();
    let hands = detect(&s);
    for side in HandSide::ALL {
        check_hand(&s, &hands, &n, side);
        assert_eq!(hand(&hands, side).convention(), Convention::Unreal);
    }
}

#[test]
fn biped_with_nubs() {
    // Bip01 L Finger0, Bip01 L Finger01, Bip01 L Finger02, Bip01 L Finger0Nub; finger 0 = thumb.
    let n = Naming {
        prefix: "Bip01 ",
        shoulder: |s| format!("Bip01 {} UpperArm", lr(s)),
        forearm: |s| format!("Bip01 {} Forearm", lr(s)),
        twist: None,
        wrist: None,
        hand: |s| format!("Bip01 {} Hand", lr(s)),
        finger: |s, f, seg| {
            let l = lr(s);
            match seg {
                1 => format!("Bip01 {l} Finger{f}"),
                4 => format!("Bip01 {l} Finger{f}Nub"),
                _ => format!("Bip01 {l} Finger{f}{}", seg - 1),
            }
        },
        segments: 4,
        palm: None,
    };
    let s = body(&n, true).skeleton();
    let hands = detect(&s);
    for side in HandSide::ALL {
        check_hand(&s, &hands, &n, side);
        let map = hand(&hands, side);
        assert_eq!(map.convention(), Convention::Biped);
        assert_eq!(
            name_of(&s, map.part(HandPart::Thumb)[0]),
            format!("Bip01 {} Finger0", lr(side))
        );
    }
}

#[test]
fn rigify_and_daz() {
    let rigify = Naming {
        prefix: "DEF-",
        shoulder: |s| format!("DEF-upper_arm.{}", lr(s)),
        forearm: |s| format!("DEF-forearm.{}", lr(s)),
        twist: None,
        wrist: None,
        hand: |s| format!("DEF-hand.{}", lr(s)),
        finger: |s, f, seg| {
            let l = lr(s);
            if f == 0 {
                format!("DEF-thumb.0{seg}.{l}")
            } else {
                format!("DEF-f_{}.0{seg}.{l}", FINGER_WORDS[f].to_lowercase())
            }
        },
        segments: 3,
        palm: Some(|s, f| format!("DEF-palm.0{f}.{}", lr(s))),
    };
    check_convention(&rigify, Convention::Rigify);
    let daz = Naming {
        prefix: "",
        shoulder: |s| format!("{}Shldr", lr_lower(s)),
        forearm: |s| format!("{}ForearmBend", lr_lower(s)),
        twist: Some(|s| format!("{}ForearmTwist", lr_lower(s))),
        wrist: None,
        hand: |s| format!("{}Hand", lr_lower(s)),
        finger: |s, f, seg| {
            let l = lr_lower(s);
            format!("{l}{}{seg}", ["Thumb", "Index", "Mid", "Ring", "Pinky"][f])
        },
        segments: 3,
        palm: Some(|s, f| format!("{}Carpal{f}", lr_lower(s))),
    };
    check_convention(&daz, Convention::Daz);
}

#[test]
fn run_together_lowercase_names() {
    let n = Naming {
        prefix: "",
        shoulder: |s| format!("{}arm", s.name()),
        forearm: |s| format!("{}forearm", s.name()),
        twist: None,
        wrist: None,
        hand: |s| format!("{}hand", s.name()),
        finger: |s, f, seg| format!("{}hand{}{seg}", s.name(), FINGER_WORDS[f].to_lowercase()),
        segments: 3,
        palm: None,
    };
    let s = body(&n, true).skeleton();
    let hands = detect(&s);
    for side in HandSide::ALL {
        check_hand(&s, &hands, &n, side);
    }
}

// ---------------------------------------------------------------------------------------------
// Body-only, one hand, geometry, ordering.

#[test]
fn body_only_skeleton_has_wrists_and_no_fingers() {
    let s = body(&humanik("", 3), false).skeleton();
    let hands = detect(&s);
    assert!(!hands.has_fingers());
    for side in HandSide::ALL {
        let map = hand(&hands, side);
        assert_eq!(name_of(&s, map.wrist()), format!("{}Hand", side_word(side)));
        assert_eq!(
            map.forearm().map(|f| name_of(&s, f)),
            Some(format!("{}ForeArm", side_word(side)).as_str())
        );
        assert!(map.finger_joints().is_empty());
        assert!(map.to_string().contains("no finger joints"), "{map}");
    }
    // With a separate wrist joint, the deepest hand-like joint is the wrist.
    let mut n = humanik("", 3);
    n.wrist = Some(|s| format!("{}Wrist", side_word(s)));
    let s = body(&n, false).skeleton();
    let hands = detect(&s);
    assert_eq!(
        name_of(&s, hand(&hands, HandSide::Right).wrist()),
        "RightHand"
    );
}

#[test]
fn a_one_handed_skeleton() {
    let mut rig = Rig::default();
    rig.add("Hips", None, Vec3::ZERO)
        .add("RightArm", Some("Hips"), Vec3::X)
        .add("RightForeArm", Some("RightArm"), Vec3::X)
        .add("RightHand", Some("RightForeArm"), Vec3::X)
        .add("RightHandIndex1", Some("RightHand"), Vec3::X)
        .add("RightHandIndex2", Some("RightHandIndex1"), Vec3::X);
    let s = rig.skeleton();
    let hands = detect(&s);
    assert!(hands.left.is_none());
    let right = hand(&hands, HandSide::Right);
    assert_eq!(
        names(&s, right.part(HandPart::Index)),
        ["RightHandIndex1", "RightHandIndex2"]
    );
    assert!(right.part(HandPart::Thumb).is_empty());
    assert!(
        hands.to_string().contains("left hand: not found"),
        "{hands}"
    );
}

#[test]
fn unnamed_fingers_are_told_apart_by_geometry() {
    // Hands named, fingers not ("j0", "j1", …): five chains, thumb splayed towards +z.
    let mut rig = Rig::default();
    rig.add("Hips", None, Vec3::ZERO);
    let mut counter = 0;
    let mut expected: Vec<(HandSide, Vec<Vec<String>>)> = Vec::new();
    for side in HandSide::ALL {
        let hand = format!("{}Hand", side_word(side));
        rig.add(
            &format!("{}ForeArm", side_word(side)),
            Some("Hips"),
            Vec3::X,
        )
        .add(
            &hand,
            Some(&format!("{}ForeArm", side_word(side))),
            mirror(Vec3::new(25.0, 0.0, 0.0), side),
        );
        let mut chains = vec![Vec::new(); 5];
        // File order: middle, little, thumb, ring, index.
        for f in [2, 4, 0, 3, 1] {
            let mut parent = hand.clone();
            for seg in 0..3 {
                let name = format!("j{counter}");
                counter += 1;
                let offset = if seg == 0 {
                    finger_base(f)
                } else {
                    finger_step(f)
                };
                rig.add(&name, Some(&parent), mirror(offset, side));
                chains[f].push(name.clone());
                parent = name;
            }
        }
        expected.push((side, chains));
    }
    let s = rig.skeleton();
    let hands = detect(&s);
    for (side, chains) in expected {
        let map = hand(&hands, side);
        assert_eq!(map.convention(), Convention::Geometry);
        for (f, part) in HandPart::FINGERS.into_iter().enumerate() {
            assert_eq!(names(&s, map.part(part)), chains[f], "{side} {part}");
        }
    }
}

#[test]
fn flat_finger_joints_are_ordered_by_digits_then_distance() {
    // All finger joints direct children of the hand, listed in scrambled order: the digits
    // order the named ones, and rest distance orders two unnumbered little-finger joints.
    let mut rig = Rig::default();
    rig.add("Hips", None, Vec3::ZERO)
        .add("LeftForeArm", Some("Hips"), Vec3::X)
        .add("LeftHand", Some("LeftForeArm"), Vec3::X)
        .add("LeftHandIndex3", Some("LeftHand"), Vec3::new(9.0, 0.0, 0.0))
        .add("LeftHandIndex1", Some("LeftHand"), Vec3::new(3.0, 0.0, 0.0))
        .add("LeftHandIndex2", Some("LeftHand"), Vec3::new(6.0, 0.0, 0.0))
        .add("LeftPinkyTip", Some("LeftHand"), Vec3::new(8.0, 0.0, -2.0))
        .add("LeftPinkyBase", Some("LeftHand"), Vec3::new(4.0, 0.0, -2.0));
    let s = rig.skeleton();
    let map = detect(&s).left.unwrap_or_else(|| panic!("no left hand"));
    assert_eq!(
        names(&s, map.part(HandPart::Index)),
        ["LeftHandIndex1", "LeftHandIndex2", "LeftHandIndex3"]
    );
    assert_eq!(
        names(&s, map.part(HandPart::Little)),
        ["LeftPinkyBase", "LeftPinkyTip"]
    );
}

#[test]
fn props_and_unnamed_extras_below_the_wrist() {
    let mut rig = Rig::default();
    rig.add("Hips", None, Vec3::ZERO)
        .add("LeftForeArm", Some("Hips"), Vec3::X)
        .add("LeftHand", Some("LeftForeArm"), Vec3::X)
        .add("LeftHandThumb1", Some("LeftHand"), Vec3::X)
        .add("LeftHandThumb2", Some("LeftHandThumb1"), Vec3::X)
        .add("Site", Some("LeftHandThumb2"), Vec3::X)
        .add("LeftHandProp", Some("LeftHand"), Vec3::Y)
        .add("RightHandIndex1", Some("LeftHand"), Vec3::Z);
    let s = rig.skeleton();
    let hands = detect(&s);
    let map = hand(&hands, HandSide::Left);
    // An unnamed joint below a finger continues it; a prop, and a joint that says it belongs to
    // the other hand, are listed as not mapped.
    assert_eq!(
        names(&s, map.part(HandPart::Thumb)),
        ["LeftHandThumb1", "LeftHandThumb2", "Site"]
    );
    assert_eq!(
        names(&s, map.unmapped()),
        ["LeftHandProp", "RightHandIndex1"]
    );
    assert!(
        map.to_string()
            .contains("not mapped below the wrist: LeftHandProp"),
        "{map}"
    );
}

// ---------------------------------------------------------------------------------------------
// Detection errors.

#[test]
fn no_hands_lists_candidates_and_suggests_a_hand_map() {
    let mut rig = Rig::default();
    rig.add("Hips", None, Vec3::ZERO)
        .add("Spine", Some("Hips"), Vec3::Y)
        .add("HandleBar", Some("Spine"), Vec3::Y)
        .add("Hand", Some("Spine"), Vec3::X);
    let s = rig.skeleton();
    let err = detect_hands(&s).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, HandMapError::NotFound { .. }), "{msg}");
    assert!(
        msg.contains("joints that mention hands or fingers: Hand"),
        "{msg}"
    );
    assert!(msg.contains("--hand-map FILE"), "{msg}");
    assert!(msg.contains("[left]") && msg.contains("wrist = "), "{msg}");
    // The example is a valid hand-map file (with placeholders for what was not found).
    let example: String = msg
        .lines()
        .skip_while(|l| !l.trim_start().starts_with("[left]"))
        .map(|l| format!("{}\n", l.trim_start()))
        .collect();
    let parsed = HandMapFile::from_toml_str(&example, "example");
    assert!(parsed.is_ok(), "{example}\n{parsed:?}");
    let bare = Skeleton {
        joints: rig.joints[..2].to_vec(),
    };
    let msg = detect_hands(&bare).unwrap_err().to_string();
    assert!(msg.contains("none of its 2 joints"), "{msg}");
}

#[test]
fn fingers_without_a_wrist() {
    // Left finger joints hang off different parents and nothing is named like a hand.
    let mut rig = Rig::default();
    rig.add("Hips", None, Vec3::ZERO)
        .add("Spine", Some("Hips"), Vec3::Y)
        .add("LeftIndex1", Some("Spine"), Vec3::X)
        .add("LeftThumb1", Some("Hips"), Vec3::X);
    let err = detect_hands(&rig.skeleton()).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(&err, HandMapError::NoWrist { side: HandSide::Left, fingers, .. } if fingers.len() == 2),
        "{msg}"
    );
    assert!(
        msg.contains("LeftIndex1, LeftThumb1") && msg.contains("--hand-map"),
        "{msg}"
    );
    // The same fingers under one unnamed joint: that joint is the hand by structure.
    let mut rig = Rig::default();
    rig.add("Hips", None, Vec3::ZERO)
        .add("L_Arm_end", Some("Hips"), Vec3::X)
        .add("LeftIndex1", Some("L_Arm_end"), Vec3::X)
        .add("LeftIndex2", Some("LeftIndex1"), Vec3::X)
        .add("LeftThumb1", Some("L_Arm_end"), Vec3::X);
    let s = rig.skeleton();
    let hands = detect(&s);
    assert_eq!(
        name_of(&s, hand(&hands, HandSide::Left).wrist()),
        "L_Arm_end"
    );
}

#[test]
fn ambiguous_and_misplaced_joints() {
    let mut rig = Rig::default();
    rig.add("Hips", None, Vec3::ZERO)
        .add("LeftHand", Some("Hips"), Vec3::X)
        .add("LeftWrist", Some("Hips"), Vec3::Y);
    let err = detect_hands(&rig.skeleton()).unwrap_err();
    assert!(
        matches!(&err, HandMapError::AmbiguousWrist { side: HandSide::Left, candidates, .. }
            if candidates == &["LeftHand", "LeftWrist"]),
        "{err}"
    );
    // One stray finger-named joint elsewhere (an earring) is not part of the hand ...
    let mut rig = Rig::default();
    rig.add("Hips", None, Vec3::ZERO)
        .add("Head", Some("Hips"), Vec3::Y)
        .add("LeftEarRing", Some("Head"), Vec3::X)
        .add("LeftHand", Some("Hips"), Vec3::X)
        .add("LeftHandIndex1", Some("LeftHand"), Vec3::X);
    let s = rig.skeleton();
    let hands = detect(&s);
    let left = hand(&hands, HandSide::Left);
    assert_eq!(names(&s, &left.finger_joints()), ["LeftHandIndex1"]);
    // ... but two different fingers outside the wrist look like a hand detection missed.
    rig.add("LeftHandThumb1", Some("Hips"), Vec3::X);
    let err = detect_hands(&rig.skeleton()).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(&err, HandMapError::FingersOutsideWrist { wrist, joints, .. }
            if wrist == "LeftHand" && joints == &["LeftEarRing", "LeftHandThumb1"]),
        "{msg}"
    );
    assert!(msg.contains("--hand-map"), "{msg}");
}

#[test]
fn random_skeletons_never_panic() {
    // Names built from hand words, sides, digits and junk, on random (sometimes malformed)
    // hierarchies: detection answers Ok or a typed error, and an Ok map passes its own checks.
    let words = [
        "Left",
        "Right",
        "L",
        "R",
        "l",
        "r",
        "Hand",
        "hand",
        "Wrist",
        "Thumb",
        "Index",
        "Mid",
        "Ring",
        "Pinky",
        "Finger",
        "In",
        "Palm",
        "Carpal",
        "Fore",
        "Arm",
        "Twist",
        "_",
        " ",
        ":",
        ".",
        "0",
        "1",
        "2",
        "01",
        "5",
        "Nub",
        "End",
        "ik",
        "é",
        "",
        "mixamorig:",
    ];
    let (mut ran, mut found) = (0, 0);
    for seed in 0..2000u64 {
        let mut rng = Rng::new(seed);
        let n = 1 + rng.below(30);
        let joints: Vec<Joint> = (0..n)
            .map(|i| {
                let parts = 1 + rng.below(5);
                let name: String = (0..parts).map(|_| words[rng.below(words.len())]).collect();
                let parent = match rng.below(8) {
                    0 => None,
                    1 => Some(rng.below(n + 2)), // possibly after itself or out of range
                    _ if i > 0 => Some(rng.below(i)),
                    _ => None,
                };
                Joint {
                    name,
                    parent,
                    offset: Vec3::new(rng.range_f32(-5.0, 5.0), rng.range_f32(-5.0, 5.0), 0.0),
                    channels: Vec::new(),
                    first_channel: 0,
                    end_site: None,
                }
            })
            .collect();
        let s = Skeleton { joints };
        if let Ok(hands) = detect_hands(&s) {
            found += 1;
            for map in hands.iter() {
                let again = HandMap::new(
                    &s,
                    map.side(),
                    map.wrist(),
                    map.forearm(),
                    map.parts().clone(),
                );
                assert!(
                    again.is_ok(),
                    "seed {seed}: detected map fails its checks: {again:?}"
                );
                let _ = map.to_string();
            }
        }
        ran += 1;
    }
    assert_eq!(ran, 2000);
    eprintln!("random skeletons: {found} of {ran} gave hands");
    assert!(
        found > 100,
        "only {found} of {ran} random skeletons gave hands: weak test"
    );
}

// ---------------------------------------------------------------------------------------------
// Hand-map files.

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/hand_maps")
        .join(name)
}

/// A rig no detector could read: hands and fingers called by plain numbers.
fn opaque_rig() -> Skeleton {
    let mut rig = Rig::default();
    rig.add("root", None, Vec3::ZERO)
        .add("b1", Some("root"), Vec3::Y)
        .add("b2", Some("b1"), Vec3::X)
        .add("b3", Some("b2"), Vec3::X)
        .add("b4", Some("b3"), Vec3::X)
        .add("b5", Some("b4"), Vec3::X)
        .add("b6", Some("b3"), Vec3::Z)
        .add("b7", Some("b1"), -Vec3::X)
        .add("b8", Some("b7"), -Vec3::X);
    rig.skeleton()
}

#[test]
fn hand_map_files_in_toml_and_json_give_the_same_hands() {
    let s = opaque_rig();
    let from_toml = load_hand_map(&fixture("opaque.toml"), &s);
    let from_json = load_hand_map(&fixture("opaque.json"), &s);
    let (toml, json) = match (from_toml, from_json) {
        (Ok(t), Ok(j)) => (t, j),
        (t, j) => panic!("toml: {t:?}\njson: {j:?}"),
    };
    assert_eq!(toml, json);
    let left = hand(&toml, HandSide::Left);
    assert_eq!(name_of(&s, left.wrist()), "b3");
    assert_eq!(left.forearm().map(|f| name_of(&s, f)), Some("b2"));
    assert_eq!(names(&s, left.part(HandPart::Index)), ["b4", "b5"]);
    assert_eq!(names(&s, left.part(HandPart::Thumb)), ["b6"]);
    assert!(left.part(HandPart::Ring).is_empty());
    assert_eq!(left.convention(), Convention::File);
    // The right hand is body-only: a wrist and nothing else. `pinky` reads as `little`.
    let right = hand(&toml, HandSide::Right);
    assert_eq!(name_of(&s, right.wrist()), "b8");
    assert!(!right.has_fingers());
}

fn file_error(text: &str, toml: bool, s: &Skeleton) -> String {
    let parsed = if toml {
        HandMapFile::from_toml_str(text, "hands.toml")
    } else {
        HandMapFile::from_json_str(text, "hands.json")
    };
    match parsed.and_then(|f| f.resolve(s, "hands.toml")) {
        Ok(h) => panic!("expected an error for {text}, got {h}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn hand_map_file_errors_name_the_file_and_the_joint() {
    let s = opaque_rig();
    let msg = file_error("[left]\nwrist = \"B3\"\n", true, &s);
    assert!(
        msg.contains("hands.toml") && msg.contains("\"B3\"") && msg.contains("did you mean \"b3\""),
        "{msg}"
    );
    let msg = file_error(
        "[left]\nwrist = \"b3\"\nindex = [\"b4\", \"b9x\"]\n",
        true,
        &s,
    );
    assert!(
        msg.contains("left index") && msg.contains("\"b9x\""),
        "{msg}"
    );
    let msg = file_error("[left]\nwrist = \"b3\"\nindex = [\"b8\"]\n", true, &s);
    assert!(
        msg.contains("\"b8\" is not below the wrist \"b3\""),
        "{msg}"
    );
    let msg = file_error(
        "[left]\nwrist = \"b3\"\nindex = [\"b5\", \"b4\"]\n",
        true,
        &s,
    );
    assert!(msg.contains("\"b4\" is listed after \"b5\""), "{msg}");
    let msg = file_error(
        "[left]\nwrist = \"b3\"\nindex = [\"b4\"]\nthumb = [\"b4\"]\n",
        true,
        &s,
    );
    assert!(
        msg.contains("\"b4\" is given twice, as left thumb and as left index"),
        "{msg}"
    );
    let msg = file_error("[left]\nwrist = \"b3\"\nforearm = \"b6\"\n", true, &s);
    assert!(
        msg.contains("forearm \"b6\" is not above the wrist"),
        "{msg}"
    );
    let msg = file_error("[left]\nwrist = \"b3\"\nindx = [\"b4\"]\n", true, &s);
    assert!(msg.contains("hands.toml") && msg.contains("indx"), "{msg}");
    let msg = file_error("[left]\nforearm = \"b2\"\n", true, &s);
    assert!(msg.contains("wrist"), "{msg}");
    let msg = file_error("{}", false, &s);
    assert!(msg.contains("names neither"), "{msg}");
    let msg = file_error(
        "{\"left\": {\"wrist\": \"b3\"}, \"right\": {\"wrist\": \"b3\"}}",
        false,
        &s,
    );
    assert!(msg.contains("given twice"), "{msg}");
    let msg = file_error("{\"left\": {\"wrist\": 3}}", false, &s);
    assert!(
        msg.contains("hands.json") && msg.contains("line 1"),
        "{msg}"
    );
}

#[test]
fn hand_map_files_are_read_by_extension() {
    let s = opaque_rig();
    let err = load_hand_map(Path::new("hands.yaml"), &s).unwrap_err();
    assert!(matches!(err, HandMapError::UnknownFormat { .. }), "{err}");
    assert!(err.to_string().contains(".json or .toml"), "{err}");
    let err = load_hand_map(&fixture("does-not-exist.toml"), &s).unwrap_err();
    assert!(matches!(err, HandMapError::Io { .. }), "{err}");
    assert!(err.to_string().contains("does-not-exist.toml"), "{err}");
    let err = load_hand_map(&fixture("missing_joint.json"), &s).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("missing_joint.json") && msg.contains("\"LeftHand\""),
        "{msg}"
    );
}

#[test]
fn detected_hands_round_trip_through_a_file() {
    let n = humanik("mixamorig:", 3);
    let s = body(&n, true).skeleton();
    let hands = detect(&s);
    let file = HandMapFile::from_hands(&hands);
    for (text, toml) in [(file.to_toml(), true), (file.to_json(), false)] {
        let parsed = if toml {
            HandMapFile::from_toml_str(&text, "saved")
        } else {
            HandMapFile::from_json_str(&text, "saved")
        };
        let back = match parsed.and_then(|f| f.resolve(&s, "saved")) {
            Ok(b) => b,
            Err(e) => panic!("{e}\n{text}"),
        };
        for side in HandSide::ALL {
            let (a, b) = (hand(&hands, side), hand(&back, side));
            assert_eq!(a.wrist(), b.wrist());
            assert_eq!(a.forearm(), b.forearm());
            assert_eq!(a.parts(), b.parts());
        }
    }
}

#[test]
fn hands_serialise_with_names_and_print_readably() {
    let s = body(&humanik("", 3), true).skeleton();
    let hands = detect(&s);
    let json = match serde_json::to_value(&hands) {
        Ok(v) => v,
        Err(e) => panic!("{e}"),
    };
    let left = &json["left"];
    assert_eq!(left["side"], "left");
    assert_eq!(left["convention"], "human-ik");
    assert_eq!(left["wrist"]["name"], "LeftHand");
    assert_eq!(
        left["wrist"]["index"],
        s.find("LeftHand").map_or(-1, |i| i as i64)
    );
    assert_eq!(left["forearm"]["name"], "LeftForeArm");
    assert_eq!(left["parts"]["little"][2]["name"], "LeftHandPinky3");
    assert_eq!(left["parts"]["palm"].as_array().map(Vec::len), Some(0));
    assert_eq!(left["finger_joints"], 15);
    let text = hands.to_string();
    assert!(
        text.starts_with(
            "left hand (HumanIK/MotionBuilder names): wrist LeftHand, forearm LeftForeArm"
        ),
        "{text}"
    );
    assert!(
        text.contains("  thumb   LeftHandThumb1 → LeftHandThumb2 → LeftHandThumb3"),
        "{text}"
    );
    assert!(text.contains("right hand"), "{text}");
}

#[test]
fn hand_map_new_checks_indices() {
    let s = opaque_rig();
    let mut parts: [Vec<usize>; 6] = Default::default();
    parts[HandPart::Index.index()] = vec![4, 5];
    let map = HandMap::new(&s, HandSide::Left, 3, Some(2), parts.clone());
    assert!(map.is_ok(), "{map:?}");
    let map = map.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(map.part_of(5), Some(HandPart::Index));
    assert_eq!(map.part_of(6), None);
    assert_eq!(map.joint_name(4), Some("b4"));
    parts[HandPart::Ring.index()] = vec![42];
    let err = HandMap::new(&s, HandSide::Left, 3, None, parts).unwrap_err();
    assert!(
        err.to_string()
            .contains("joint index 42 is past the last joint (9)"),
        "{err}"
    );
}
