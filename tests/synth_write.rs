//! Writing synthesised fingers back: the body channels come back bit for bit after writing
//! and re-reading, the finger channels carry the given rotations, a hand-less take gets
//! hands (named in its rig's convention) that `detect_hands` finds and that put the
//! fingertips where the original's were, and an independent reader (bvhio) reads the result.
mod synth_support;

use fmgpu::dataset::{generate_take, DatasetConfig, GestureType, TakeSpec};
use fmgpu::estimate::stats::angle_between;
use fmgpu::mocap::fk::EulerOrder;
use fmgpu::mocap::{
    bvh_to_string, detect_hands, global_poses, parse_bvh, remove_subtrees, write_bvh, Bvh,
    HandPart, HandSide, Hands, WriteOptions,
};
use fmgpu::motion::fingers::{finger_joint_indices, finger_rotations, HandLayout};
use fmgpu::synth::{write_fingers, HandFingers};
use std::path::PathBuf;
use synth_support::{hand_points, moving_take};

fn gesture(g: GestureType) -> Bvh {
    let spec = TakeSpec::Gesture {
        gesture: g,
        rep: 1,
        variant: 0,
        extra_stroke: false,
    };
    generate_take(&DatasetConfig::default(), "take.bvh", &spec)
        .expect("take")
        .bvh
}

/// Both hands' finger motion of `bvh`, as a library would hold it.
fn fingers_of(bvh: &Bvh) -> Vec<HandFingers> {
    let hands = detect_hands(&bvh.skeleton).expect("hands");
    HandSide::ALL
        .iter()
        .map(|&side| {
            let map = hands.get(side).expect("hand");
            HandFingers {
                side,
                layout: HandLayout::of(&bvh.skeleton, map),
                rotations: finger_rotations(&bvh.skeleton, &bvh.motion, map),
            }
        })
        .collect()
}

fn reread(bvh: &Bvh) -> Bvh {
    let text = bvh_to_string(bvh, &WriteOptions::default()).expect("write");
    parse_bvh(text.as_bytes()).expect("read back")
}

/// `bvh` without its finger joints (both hands), as a body-only capture.
fn strip_fingers(bvh: &Bvh) -> Bvh {
    let hands = detect_hands(&bvh.skeleton).expect("hands");
    let roots: Vec<usize> = hands
        .iter()
        .flat_map(|m| m.finger_joints())
        .filter(|&j| {
            bvh.skeleton.joints[j]
                .parent
                .is_some_and(|p| !hands.iter().any(|m| m.part_of(p).is_some()))
        })
        .collect();
    remove_subtrees(bvh, &roots).expect("strip")
}

/// The (joint, channel) values of every channel of `a` not among `skip` joints' rotations,
/// found by joint name in `b`, as bits.
fn body_bits(a: &Bvh, b: &Bvh, skip: &[usize]) -> (Vec<u32>, Vec<u32>) {
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for (i, ja) in a.skeleton.joints.iter().enumerate() {
        let k = b.skeleton.find(&ja.name).expect("joint kept");
        let jb = &b.skeleton.joints[k];
        assert_eq!(ja.channels, jb.channels, "{}", ja.name);
        for (c, ch) in ja.channels.iter().enumerate() {
            if skip.contains(&i) && ch.is_rotation() {
                continue;
            }
            for f in 0..a.motion.num_frames {
                x.push(a.motion.frame(f)[ja.first_channel + c].to_bits());
                y.push(b.motion.frame(f)[jb.first_channel + c].to_bits());
            }
        }
    }
    (x, y)
}

#[test]
fn body_channels_come_back_bit_for_bit_and_fingers_carry_the_rotations() {
    let input = gesture(GestureType::Turn);
    let frames = input.motion.num_frames;
    // Other fingers than the take's own: a seeded motion on the same rig.
    let other = fingers_of(&moving_take(11, frames));
    let hands = detect_hands(&input.skeleton).expect("hands");
    let out = write_fingers(&input, &hands, &other).expect("synth");
    assert!(out.added.is_empty());
    let back = reread(&out.bvh);
    let fingers: Vec<usize> = hands
        .iter()
        .flat_map(|m| finger_joint_indices(&input.skeleton, m))
        .collect();
    let (a, b) = body_bits(&input, &back, &fingers);
    assert!(a.len() > 10_000, "{} body values", a.len());
    assert_eq!(a, b, "a body channel changed");
    for f in &other {
        let map = hands.get(f.side).unwrap();
        let got = finger_rotations(&back.skeleton, &back.motion, map);
        let before = finger_rotations(&input.skeleton, &input.motion, map);
        let worst = got
            .iter()
            .zip(&f.rotations)
            .map(|(p, q)| angle_between(*p, *q))
            .fold(0.0f32, f32::max);
        // Euler angles in f32 and back: about 1e-6 rad.
        assert!(worst < 1e-4, "{}: off by {worst} rad", f.side);
        let changed = got
            .iter()
            .zip(&before)
            .filter(|(p, q)| angle_between(**p, **q) > 0.01)
            .count();
        assert!(changed > got.len() / 2, "the fingers were not replaced");
    }
}

#[test]
fn written_finger_channels_stay_continuous() {
    // Every finger joint of the generator's rig (YZX order, Z in the middle) turns by
    // Ry(w) Rz(θ) with w sweeping 0 → 270° (past the ±180° wrap of an outer angle) and θ
    // 0 → 120° → 0 (past the ±90° limit of the middle angle). Written frame by frame
    // nearest the previous angles, the channels read (w, θ, 0) throughout, where the
    // principal angles would jump by 180° or 360°.
    let input = moving_take(4, 240);
    let hands = detect_hands(&input.skeleton).expect("hands");
    let frames = input.motion.num_frames;
    let sweep = |f: usize| {
        let u = f as f32 / (frames - 1) as f32;
        (270.0 * u, 120.0 * (std::f32::consts::PI * u).sin())
    };
    let mut out = input.clone();
    for m in hands.iter() {
        let layout = HandLayout::of(&input.skeleton, m);
        let rotations: Vec<glam::Quat> = (0..frames)
            .flat_map(|f| {
                let (w, th) = sweep(f);
                let q = glam::Quat::from_rotation_y(w.to_radians())
                    * glam::Quat::from_rotation_z(th.to_radians());
                std::iter::repeat_n(q, layout.joints.len())
            })
            .collect();
        fmgpu::synth::write_rotations(&mut out, m, &layout, &rotations).expect("write");
    }
    let mut checked = 0;
    for m in hands.iter() {
        for j in finger_joint_indices(&out.skeleton, m) {
            let joint = &out.skeleton.joints[j];
            assert_eq!(EulerOrder::of_joint(joint), Some(EulerOrder::Yzx));
            for f in 0..frames {
                let (w, th) = sweep(f);
                // Within 2° of gimbal lock f32 cannot split the outer angles well.
                if (th - 90.0).abs() < 2.0 {
                    continue;
                }
                let got = &out.motion.frame(f)[joint.first_channel..joint.first_channel + 3];
                for (g, want) in got.iter().zip([w, th, 0.0]) {
                    assert!(
                        (g - want).abs() < 0.1,
                        "{} frame {f}: {got:?}, want ({w}, {th}, 0)",
                        joint.name
                    );
                }
                checked += 1;
            }
        }
    }
    assert!(checked > 5000, "{checked}");
}

#[test]
fn a_hand_less_take_gets_hands_where_the_original_had_them() {
    let original = gesture(GestureType::Ok);
    let input = strip_fingers(&original);
    let hands = detect_hands(&input.skeleton).expect("hands");
    assert!(!hands.has_fingers());
    let fingers = fingers_of(&original);
    let out = write_fingers(&input, &hands, &fingers).expect("synth");
    assert_eq!(out.added, vec![HandSide::Left, HandSide::Right]);
    let back = reread(&out.bvh);
    let found = detect_hands(&back.skeleton).expect("hands in the output");
    let original_hands = detect_hands(&original.skeleton).unwrap();
    for side in HandSide::ALL {
        let (got, want) = (found.get(side).unwrap(), original_hands.get(side).unwrap());
        for part in HandPart::ALL {
            let names = |s: &Bvh, m: &fmgpu::mocap::HandMap| -> Vec<String> {
                m.part(part)
                    .iter()
                    .map(|&j| s.skeleton.joints[j].name.clone())
                    .collect()
            };
            // The generator's rig is HumanIK-named: the added joints get its very names.
            assert_eq!(names(&back, got), names(&original, want), "{side} {part}");
        }
        // Fingertips and joints where the original's are, relative to the wrist.
        let length = fingers[side as usize].layout.hand_length();
        let a = hand_points(&original, want);
        let b = hand_points(&back, got);
        for (pa, pb) in a.iter().zip(&b) {
            assert_eq!(pa.len(), pb.len());
            for (p, q) in pa.iter().zip(pb) {
                assert!((*p - *q).length() <= 1e-3 * length, "{side}: {p} vs {q}");
            }
        }
    }
    let (a, b) = body_bits(&input, &back, &[]);
    assert_eq!(a, b, "a body channel changed");
}

/// A rig in another naming convention: the generator's body with its fingers stripped and
/// the joints above them renamed.
fn renamed(bvh: &Bvh, rename: impl Fn(&str) -> String) -> Bvh {
    let mut out = bvh.clone();
    for j in &mut out.skeleton.joints {
        j.name = rename(&j.name);
    }
    out
}

#[test]
fn added_hands_are_named_in_the_rigs_convention() {
    let original = gesture(GestureType::Wipe);
    let body = strip_fingers(&original);
    let fingers = fingers_of(&original);
    let side_of = |n: &str| {
        if n.starts_with("Left") {
            ("Left", "L", "l")
        } else {
            ("Right", "R", "r")
        }
    };
    let part = |n: &str| {
        n.trim_start_matches("Left")
            .trim_start_matches("Right")
            .to_string()
    };
    type Rename = Box<dyn Fn(&str) -> String>;
    let cases: Vec<(&str, Rename, &str)> = vec![
        (
            "mixamo",
            Box::new(|n: &str| format!("mixamorig:{n}")),
            "mixamorig:RightHandIndex1",
        ),
        (
            "humanik",
            Box::new(|n: &str| format!("Character1_{n}")),
            "Character1_RightHandIndex1",
        ),
        (
            "vicon",
            Box::new(|n: &str| n.replace("Hand", "Wrist")),
            "RightHandIndex1",
        ),
        (
            "unreal",
            Box::new(move |n: &str| {
                let (_, _, l) = side_of(n);
                match part(n).as_str() {
                    "Shoulder" => format!("clavicle_{l}"),
                    "Arm" => format!("upperarm_{l}"),
                    "ForeArm" => format!("lowerarm_{l}"),
                    "Hand" => format!("hand_{l}"),
                    _ => n.to_string(),
                }
            }),
            "index_01_r",
        ),
        (
            "smplx",
            Box::new(move |n: &str| {
                let (s, _, _) = side_of(n);
                let s = s.to_lowercase();
                match part(n).as_str() {
                    "Shoulder" => format!("{s}_collar"),
                    "Arm" => format!("{s}_shoulder"),
                    "ForeArm" => format!("{s}_elbow"),
                    "Hand" => format!("{s}_wrist"),
                    _ => n.to_string(),
                }
            }),
            "right_index1",
        ),
        (
            "rigify",
            Box::new(move |n: &str| {
                let (_, l, _) = side_of(n);
                match part(n).as_str() {
                    "Shoulder" => format!("DEF-shoulder.{l}"),
                    "Arm" => format!("DEF-upper_arm.{l}"),
                    "ForeArm" => format!("DEF-forearm.{l}"),
                    "Hand" => format!("DEF-hand.{l}"),
                    _ => n.to_string(),
                }
            }),
            "DEF-f_index.01.R",
        ),
        (
            "daz",
            Box::new(move |n: &str| {
                let (_, _, l) = side_of(n);
                match part(n).as_str() {
                    "Shoulder" => format!("{l}Collar"),
                    "Arm" => format!("{l}Shldr"),
                    "ForeArm" => format!("{l}ForearmBend"),
                    "Hand" => format!("{l}Hand"),
                    _ => n.to_string(),
                }
            }),
            "rIndex1",
        ),
        (
            "biped",
            Box::new(move |n: &str| {
                let (_, l, _) = side_of(n);
                match part(n).as_str() {
                    "Shoulder" => format!("Bip01 {l} Clavicle"),
                    "Arm" => format!("Bip01 {l} UpperArm"),
                    "ForeArm" => format!("Bip01 {l} Forearm"),
                    "Hand" => format!("Bip01 {l} Hand"),
                    _ => n.to_string(),
                }
            }),
            "Bip01 R Finger1",
        ),
    ];
    for (label, rename, index1) in cases {
        let input = renamed(&body, rename);
        let hands = detect_hands(&input.skeleton).unwrap_or_else(|e| panic!("{label}: {e}"));
        assert!(!hands.has_fingers(), "{label}");
        let out =
            write_fingers(&input, &hands, &fingers).unwrap_or_else(|e| panic!("{label}: {e}"));
        let back = reread(&out.bvh);
        let found: Hands = detect_hands(&back.skeleton).unwrap_or_else(|e| panic!("{label}: {e}"));
        for side in HandSide::ALL {
            let map = found
                .get(side)
                .unwrap_or_else(|| panic!("{label}: no {side} hand"));
            for p in HandPart::FINGERS {
                assert_eq!(map.part(p).len(), 3, "{label} {side} {p}: {map}");
            }
            // Rotation channels in the order the rig's wrist uses.
            let wrist = EulerOrder::of_joint(&back.skeleton.joints[map.wrist()]);
            for j in map.finger_joints() {
                assert_eq!(
                    EulerOrder::of_joint(&back.skeleton.joints[j]),
                    wrist,
                    "{label}"
                );
            }
        }
        let right = found.get(HandSide::Right).unwrap();
        let name = &back.skeleton.joints[right.part(HandPart::Index)[0]].name;
        assert_eq!(name, index1, "{label}");
    }
}

/// Runs `tests/synth_support/bvhio_check.py` on `file` against `expect`; `false` (after
/// saying so) when python3 or bvhio is missing.
fn bvhio_check(file: &PathBuf, expect: &PathBuf) -> bool {
    let probe = std::process::Command::new("python3")
        .args(["-c", "import bvhio"])
        .output();
    match probe {
        Ok(o) if o.status.success() => {}
        _ => {
            eprintln!(
                "SKIPPED the bvhio check: python3 with bvhio is not installed here \
                 (pip install bvhio to run it)"
            );
            return false;
        }
    }
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/synth_support/bvhio_check.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(file)
        .arg(expect)
        .output()
        .expect("run python3");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "bvhio check failed:\n{text}");
    eprintln!("{text}");
    true
}

#[test]
fn an_independent_reader_reads_the_synthesised_file() {
    let original = gesture(GestureType::PalmPresentation);
    let input = strip_fingers(&original);
    let hands = detect_hands(&input.skeleton).expect("hands");
    let out = write_fingers(&input, &hands, &fingers_of(&original)).expect("synth");
    let dir = std::env::temp_dir().join(format!("fmgpu-synth-bvhio-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("synth.bvh");
    write_bvh(&file, &out.bvh, &WriteOptions::default()).expect("write");
    // What bvhio must see: the joints, frames, frame time, and world positions of every
    // joint below the wrists at a few frames, from fmgpu's own FK.
    let s = &out.bvh.skeleton;
    let n = s.joints.len();
    let poses = global_poses(s, &out.bvh.motion);
    let mut checks = Vec::new();
    for f in [
        0,
        out.bvh.motion.num_frames / 2,
        out.bvh.motion.num_frames - 1,
    ] {
        for m in out.hands.iter() {
            for j in std::iter::once(m.wrist()).chain(m.finger_joints()) {
                let p = poses[f * n + j].translation;
                checks.push(serde_json::json!({"joint": s.joints[j].name, "frame": f, "position": [p.x, p.y, p.z]}));
            }
        }
    }
    let expect = serde_json::json!({
        "joints": s.joints.iter().map(|j| j.name.clone()).collect::<Vec<_>>(),
        "frames": out.bvh.motion.num_frames,
        "frame_time": out.bvh.motion.frame_time,
        "check": checks,
    });
    let expect_file = dir.join("expect.json");
    std::fs::write(&expect_file, expect.to_string()).unwrap();
    bvhio_check(&file, &expect_file);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn fingers_that_do_not_fit_the_input_are_refused_with_a_clear_error() {
    let input = gesture(GestureType::Big);
    let mut fingers = fingers_of(&input);
    let mut hands = detect_hands(&input.skeleton).expect("hands");
    hands.right = None;
    let err = write_fingers(&input, &hands, &fingers).expect_err("no right hand");
    assert_eq!(
        err.to_string(),
        "the input has no right hand (no wrist found for it)"
    );
    let hands = detect_hands(&input.skeleton).expect("hands");
    let mut mirrored = fingers.clone();
    mirrored[0].side = HandSide::Right;
    let err = write_fingers(&input, &hands, &mirrored[..1]).expect_err("a left hand's motion");
    assert_eq!(
        err.to_string(),
        "right hand: the finger motion given is of a left hand (fingers are not mirrored)"
    );
    fingers[0].rotations.pop();
    let err = write_fingers(&input, &hands, &fingers).expect_err("a rotation short");
    assert!(err.to_string().starts_with("left hand: "), "{err}");
    assert!(err.to_string().contains("finger rotations given"), "{err}");
}

#[test]
fn added_hands_continue_a_turned_and_longer_forearm() {
    // An A-pose-like rig: the right forearm's rest vector to the wrist turned 40° down and
    // 1.2 times longer than the library's. The added hand is the library's turned and
    // scaled alike, and its fingers take the library's shapes turned and scaled alike.
    let original = gesture(GestureType::Small);
    let mut input = strip_fingers(&original);
    let turn = glam::Quat::from_rotation_z(40f32.to_radians());
    let wrist = input.skeleton.find("RightHand").expect("wrist");
    input.skeleton.joints[wrist].offset = turn * input.skeleton.joints[wrist].offset * 1.2;
    let hands = detect_hands(&input.skeleton).expect("hands");
    let fingers = fingers_of(&original);
    let out = write_fingers(&input, &hands, &fingers).expect("synth");
    let right = out.hands.get(HandSide::Right).expect("right");
    let s = &out.bvh.skeleton;
    let o = &original.skeleton;
    for part in HandPart::FINGERS {
        let (got, want) = (
            right.part(part),
            detect_hands(o)
                .unwrap()
                .get(HandSide::Right)
                .unwrap()
                .part(part)
                .to_vec(),
        );
        for (&g, &w) in got.iter().zip(&want) {
            let expect = turn * o.joints[w].offset * 1.2;
            assert!(
                (s.joints[g].offset - expect).length() < 1e-4,
                "{}: {} vs {expect}",
                s.joints[g].name,
                s.joints[g].offset
            );
        }
    }
    let length = fingers[1].layout.hand_length();
    let a = hand_points(
        &original,
        detect_hands(o).unwrap().get(HandSide::Right).unwrap(),
    );
    let b = hand_points(&out.bvh, right);
    for (pa, pb) in a.iter().zip(&b) {
        for (p, q) in pa.iter().zip(pb) {
            assert!(
                (turn * *p * 1.2 - *q).length() <= 1e-3 * length * 1.2,
                "{p} vs {q}"
            );
        }
    }
}
