//! Retargeting between hand rigs whose rest bone directions differ: the target's finger
//! joints and tips land where the source's are, relative to the wrist and in hand lengths,
//! after writing the rotations into the target's channels and running its FK; a rig onto
//! itself gives back its rotations.
mod synth_support;

use fmgpu::estimate::stats::angle_between;
use fmgpu::mocap::{detect_hands, Bvh, HandSide};
use fmgpu::motion::fingers::{finger_rotations, HandLayout};
use fmgpu::synth::{write_fingers, HandFingers, Retarget};
use glam::{Quat, Vec3};
use synth_support::{curled_rest, hand_points, moving_take, turned_hand};

/// Positions agree within this many hand lengths (hand length: wrist to the farthest tip
/// at rest, 19 cm here); float32 FK and the Euler round trip leave about 1e-6.
const TOLERANCE_HAND_LENGTHS: f32 = 1e-3;

/// The source take's finger motion for `side`, as a library would hold it.
fn source_fingers(bvh: &Bvh, side: HandSide) -> HandFingers {
    let hands = detect_hands(&bvh.skeleton).expect("hands");
    let map = hands.get(side).expect("hand");
    HandFingers {
        side,
        layout: HandLayout::of(&bvh.skeleton, map),
        rotations: finger_rotations(&bvh.skeleton, &bvh.motion, map),
    }
}

/// Retargets `source`'s both hands onto `target_skeleton` (the same body motion) and
/// returns, per hand, the worst distance between `expect(source point)` and the target
/// point, in hand lengths.
fn worst_error(
    source: &Bvh,
    target_skeleton: fmgpu::mocap::Skeleton,
    expect: impl Fn(HandSide, Vec3) -> Vec3,
) -> f32 {
    let target = Bvh {
        skeleton: target_skeleton,
        motion: source.motion.clone(),
    };
    let target_hands = detect_hands(&target.skeleton).expect("target hands");
    let fingers: Vec<HandFingers> = HandSide::ALL
        .iter()
        .map(|&s| source_fingers(source, s))
        .collect();
    let out = write_fingers(&target, &target_hands, &fingers).expect("retarget");
    let source_hands = detect_hands(&source.skeleton).expect("hands");
    let mut worst = 0.0f32;
    for side in HandSide::ALL {
        let length = fingers[side as usize].layout.hand_length();
        let a = hand_points(source, source_hands.get(side).expect("hand"));
        let b = hand_points(&out.bvh, out.hands.get(side).expect("hand"));
        for (pa, pb) in a.iter().zip(&b) {
            assert_eq!(pa.len(), pb.len());
            for (p, q) in pa.iter().zip(pb) {
                worst = worst.max((expect(side, *p) - *q).length() / length);
            }
        }
    }
    worst
}

#[test]
fn a_rig_with_differently_curled_rest_bones_gets_the_same_hand_shape() {
    for seed in [1u64, 2, 3] {
        let source = moving_take(seed, 90);
        let hands = detect_hands(&source.skeleton).expect("hands");
        let mut target = source.skeleton.clone();
        for side in HandSide::ALL {
            target = curled_rest(
                &target,
                hands.get(side).expect("hand"),
                seed * 10 + side as u64,
            );
        }
        // The rest poses really differ: the rest tip directions move by tens of degrees.
        let layout_a = HandLayout::of(&source.skeleton, hands.get(HandSide::Right).unwrap());
        let layout_b = HandLayout::of(&target, hands.get(HandSide::Right).unwrap());
        let turned = layout_a
            .bones()
            .iter()
            .zip(layout_b.bones())
            .map(|(a, b)| a.angle_between(b).to_degrees())
            .fold(0.0f32, f32::max);
        assert!(
            turned > 20.0,
            "seed {seed}: rest bones differ by at most {turned}°"
        );
        let err = worst_error(&source, target, |_, p| p);
        eprintln!("seed {seed}: worst point {err:.2e} hand lengths away");
        assert!(
            err <= TOLERANCE_HAND_LENGTHS,
            "seed {seed}: a point lands {err} hand lengths away"
        );
    }
}

#[test]
fn a_turned_and_scaled_hand_gets_the_same_shape_relative_to_the_hand() {
    // Palm-down (the generator's T-pose) to a hand turned 70° about the forearm and 40°
    // about another axis (a palm-forward, A-pose-like rest), 1.25 times larger.
    let source = moving_take(7, 90);
    let hands = detect_hands(&source.skeleton).expect("hands");
    let turn = Quat::from_rotation_x(70f32.to_radians()) * Quat::from_rotation_z(0.7);
    let scale = 1.25;
    let mut target = source.skeleton.clone();
    for side in HandSide::ALL {
        target = turned_hand(&target, hands.get(side).expect("hand"), turn, scale);
    }
    let err = worst_error(&source, target, |_, p| turn * p * scale);
    eprintln!("turned and scaled: worst point {err:.2e} hand lengths away");
    // Distances here are in the source's hand lengths; the target's are 1.25 times longer.
    assert!(
        err <= TOLERANCE_HAND_LENGTHS * scale,
        "off by {err} hand lengths"
    );
}

#[test]
fn without_retargeting_the_curled_rig_would_be_far_off() {
    // The check above can fail: copying the local rotations onto the curled rig (what
    // retrieval alone does) puts the tips centimetres away.
    let source = moving_take(1, 30);
    let hands = detect_hands(&source.skeleton).expect("hands");
    let mut target = source.skeleton.clone();
    for side in HandSide::ALL {
        target = curled_rest(&target, hands.get(side).expect("hand"), 10 + side as u64);
    }
    let copied = Bvh {
        skeleton: target,
        motion: source.motion.clone(),
    };
    let side = HandSide::Right;
    let length = source_fingers(&source, side).layout.hand_length();
    let a = hand_points(&source, hands.get(side).unwrap());
    let b = hand_points(&copied, hands.get(side).unwrap());
    let worst = a
        .iter()
        .zip(&b)
        .flat_map(|(pa, pb)| pa.iter().zip(pb).map(|(p, q)| (*p - *q).length()))
        .fold(0.0f32, f32::max);
    assert!(
        worst / length > 0.05,
        "copying is off by only {}",
        worst / length
    );
}

#[test]
fn a_rig_onto_itself_gives_back_its_rotations() {
    let source = moving_take(5, 120);
    for side in HandSide::ALL {
        let f = source_fingers(&source, side);
        let back = Retarget::new(&f.layout, &f.layout).apply_frames(&f.rotations);
        let worst = f
            .rotations
            .iter()
            .zip(&back)
            .map(|(a, b)| angle_between(*a, *b))
            .fold(0.0f32, f32::max);
        // Composing and undoing up to three rotations per joint in f32.
        assert!(worst < 1e-5, "{side}: off by {worst} rad");
    }
}

#[test]
fn extra_tip_joints_of_a_four_joint_rig_leave_the_tips_in_place() {
    // A ZEGGS/Mixamo-style rig: a fourth, rotating joint at each fingertip with a zero
    // End Site. It has no counterpart in the three-joint source; its bone has no length,
    // so the joints that matter land where the source's do.
    use fmgpu::mocap::{insert_subtree, Channel, NewJoint};
    let source = moving_take(3, 40);
    let hands = detect_hands(&source.skeleton).expect("hands");
    let mut target = source.clone();
    for side in HandSide::ALL {
        for part in fmgpu::mocap::HandPart::FINGERS {
            // Detected afresh: each insertion renumbers the joints after it.
            let hands = detect_hands(&target.skeleton).expect("hands");
            let last = *hands
                .get(side)
                .expect("hand")
                .part(part)
                .last()
                .expect("joints");
            let joint = target.skeleton.joints[last].clone();
            let nub = NewJoint {
                name: format!("{}4", joint.name.trim_end_matches('3')),
                parent: None,
                offset: joint.end_site.expect("tip"),
                channels: vec![Channel::Zrotation, Channel::Xrotation, Channel::Yrotation],
                end_site: Some(Vec3::ZERO),
            };
            target = insert_subtree(&target, last, &[nub]).expect("insert").0;
        }
    }
    let target_hands = detect_hands(&target.skeleton).expect("target hands");
    let right = target_hands.get(HandSide::Right).expect("right");
    assert_eq!(right.part(fmgpu::mocap::HandPart::Index).len(), 4);
    let fingers = [source_fingers(&source, HandSide::Right)];
    let out = write_fingers(&target, &target_hands, &fingers).expect("retarget");
    let length = fingers[0].layout.hand_length();
    // The source's tips against the target's fourth joints.
    let src_map = hands.get(HandSide::Right).unwrap();
    let tips = |bvh: &Bvh, joints: Vec<usize>, end: bool| -> Vec<Vec<Vec3>> {
        let poses = fmgpu::mocap::global_poses(&bvh.skeleton, &bvh.motion);
        let n = bvh.skeleton.joints.len();
        let w = if end { src_map.wrist() } else { right.wrist() };
        (0..bvh.motion.num_frames)
            .map(|f| {
                let pose = &poses[f * n..(f + 1) * n];
                joints
                    .iter()
                    .map(|&j| {
                        let p = if end {
                            pose[j].transform_point(bvh.skeleton.joints[j].end_site.unwrap())
                        } else {
                            pose[j].translation
                        };
                        pose[w].rotation.inverse() * (p - pose[w].translation)
                    })
                    .collect()
            })
            .collect()
    };
    let src_last: Vec<usize> = src_map
        .parts()
        .iter()
        .filter_map(|p| p.last().copied())
        .collect();
    let dst_last: Vec<usize> = right
        .parts()
        .iter()
        .filter_map(|p| p.last().copied())
        .collect();
    let a = tips(&source, src_last, true);
    let b = tips(&out.bvh, dst_last, false);
    for (pa, pb) in a.iter().zip(&b) {
        for (p, q) in pa.iter().zip(pb) {
            assert!(
                (*p - *q).length() / length <= TOLERANCE_HAND_LENGTHS,
                "{p} vs {q}"
            );
        }
    }
}
