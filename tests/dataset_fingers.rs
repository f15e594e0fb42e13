//! Finger motion of every committed take: continuous (bounded change per frame, no Euler
//! flips), inside anatomical ranges, and the arm channels free of flips too. The ranges and
//! bounds here are stated from anatomy, not read from the generator.
mod dataset_support;

use dataset_support::*;
use fmgpu::mocap::Channel;

/// Active ranges of motion of the finger joints (degrees; Hume et al. 1990, with a little
/// knuckle hyperextension allowed): knuckle flexion, knuckle abduction, middle joint,
/// end joint.
const KNUCKLE_FLEX: (f64, f64) = (-30.0, 95.0);
const KNUCKLE_ABD: (f64, f64) = (-30.0, 30.0);
const MIDDLE_FLEX: (f64, f64) = (-2.0, 110.0);
const END_FLEX: (f64, f64) = (-10.0, 90.0);
/// No thumb joint turns further than this from its rest (degrees).
const THUMB_MAX: f64 = 80.0;
/// Fastest finger joint motion allowed: 720°/s, 12° a frame at 60 fps. Fast finger flicks
/// reach about that; anything faster in a gesture would be a pop.
const MAX_DEG_PER_S: f64 = 720.0;

#[test]
fn finger_angles_stay_in_anatomical_ranges() {
    for take in &COMMITTED.0 {
        let bvh = &take.bvh;
        for side in ["Left", "Right"] {
            // Flexion is +Z on the right hand and −Z on the left (mirror images), as is
            // abduction towards the thumb about Y.
            let s = if side == "Left" { -1.0 } else { 1.0 };
            for finger in ["Index", "Middle", "Ring", "Pinky"] {
                for (seg, (lo, hi)) in [(1, KNUCKLE_FLEX), (2, MIDDLE_FLEX), (3, END_FLEX)] {
                    let name = format!("{side}Hand{finger}{seg}");
                    let j = bvh.skeleton.find(&name).expect("finger joint");
                    let flex = channel(bvh, j, Channel::Zrotation);
                    let abd = channel(bvh, j, Channel::Yrotation);
                    let twist = channel(bvh, j, Channel::Xrotation);
                    for f in 0..flex.len() {
                        let a = s * flex[f];
                        assert!(
                            a >= lo && a <= hi,
                            "{} {name} frame {f}: flexion {a}",
                            take.file
                        );
                        // Fingers do not twist; only the knuckle abducts.
                        assert_eq!(twist[f], 0.0, "{} {name} twists", take.file);
                        if seg == 1 {
                            let b = s * abd[f];
                            assert!(
                                b >= KNUCKLE_ABD.0 && b <= KNUCKLE_ABD.1,
                                "{} {name} frame {f}: abduction {b}",
                                take.file
                            );
                        } else {
                            assert_eq!(abd[f], 0.0, "{} {name} abducts", take.file);
                        }
                    }
                }
            }
            for seg in 1..=3 {
                let name = format!("{side}HandThumb{seg}");
                let j = bvh.skeleton.find(&name).expect("thumb joint");
                for (f, q) in local_rotations(bvh, j).iter().enumerate() {
                    let a = angle_deg(*q);
                    assert!(
                        a <= THUMB_MAX,
                        "{} {name} frame {f}: {a:.0}° from rest",
                        take.file
                    );
                }
            }
        }
    }
}

#[test]
fn finger_motion_is_continuous() {
    let mut fastest: (f64, String) = (0.0, String::new());
    for take in &COMMITTED.0 {
        let bvh = &take.bvh;
        let fps = take.labels.fps;
        for (j, joint) in bvh.skeleton.joints.iter().enumerate() {
            if !joint.name.contains("Hand") || joint.name.ends_with("Hand") {
                continue;
            }
            // The rotation itself, so that no Euler wrap or flip can hide or fake a jump.
            let q = local_rotations(bvh, j);
            for f in 1..q.len() {
                let step = angle_deg(q[f - 1].inverse() * q[f]) * fps;
                if step > fastest.0 {
                    fastest = (step, format!("{} {} frame {f}", take.file, joint.name));
                }
            }
            // And the channels too: a flip that lands on the same rotation still breaks
            // interpolating readers.
            for c in &joint.channels {
                let v = channel(bvh, j, *c);
                for f in 1..v.len() {
                    assert!(
                        (v[f] - v[f - 1]).abs() * fps <= MAX_DEG_PER_S,
                        "{} {} {c:?} jumps at {f}",
                        take.file,
                        joint.name
                    );
                }
            }
        }
    }
    assert!(
        fastest.0 <= MAX_DEG_PER_S,
        "{:.0}°/s at {}",
        fastest.0,
        fastest.1
    );
    // Not trivially still either: the beckoning, ringing and spreading hands move fast.
    assert!(
        fastest.0 > 100.0,
        "fingers hardly move: {:.0}°/s",
        fastest.0
    );
}

#[test]
fn arm_channels_do_not_flip() {
    for take in &COMMITTED.0 {
        let bvh = &take.bvh;
        let fps = take.labels.fps;
        for side in ["Left", "Right"] {
            for part in ["Shoulder", "Arm", "ForeArm", "Hand"] {
                let j = bvh
                    .skeleton
                    .find(&format!("{side}{part}"))
                    .expect("arm joint");
                for c in bvh.skeleton.joints[j].channels.clone() {
                    let v = channel(bvh, j, c);
                    for f in 1..v.len() {
                        // Arms swing at up to ~600°/s in gesturing; an Euler flip is 180°+.
                        assert!(
                            (v[f] - v[f - 1]).abs() * fps < 900.0,
                            "{} {side}{part} {c:?} jumps at frame {f}: {} -> {}",
                            take.file,
                            v[f - 1],
                            v[f]
                        );
                    }
                }
            }
        }
    }
}
