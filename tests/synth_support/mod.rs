//! Fixtures the synth tests share: a take on the generator's skeleton with seeded, smooth
//! finger and wrist motion, rigs derived from it, and wrist-relative joint positions by
//! forward kinematics.
#![allow(dead_code)]

use fmgpu::dataset::humanoid_skeleton;
use fmgpu::mocap::{global_poses, Bvh, HandMap, Motion, Skeleton};
use fmgpu::rng::Rng;
use glam::{Quat, Vec3};

/// A take of `frames` frames at 60 fps on the generator's skeleton: every rotation channel
/// of the arms, wrists and fingers follows a few seeded sinusoids (fingers within ±50°,
/// arms within ±30°), the root drifts; legs, spine and head stay at zero.
pub fn moving_take(seed: u64, frames: usize) -> Bvh {
    let skeleton = humanoid_skeleton();
    let mut rng = Rng::new(seed);
    let width = skeleton.num_channels();
    let mut values = vec![0.0f32; frames * width];
    for joint in &skeleton.joints {
        let n = &joint.name;
        let finger = ["Thumb", "Index", "Middle", "Ring", "Pinky"]
            .iter()
            .any(|f| n.contains(f));
        let arm = n.contains("Arm") || n.ends_with("Hand") || n.contains("Shoulder");
        let root = joint.parent.is_none();
        if !(finger || arm || root) {
            continue;
        }
        for (c, ch) in joint.channels.iter().enumerate() {
            let amplitude = match (ch.is_rotation(), finger) {
                (true, true) => 50.0,
                (true, false) => 30.0,
                (false, _) => 5.0,
            };
            let waves: Vec<(f32, f32, f32)> = (0..3)
                .map(|_| {
                    (
                        rng.range_f32(0.2, 1.5),
                        rng.range_f32(0.0, std::f32::consts::TAU),
                        rng.range_f32(0.2, 0.5) * amplitude,
                    )
                })
                .collect();
            let base = if ch.is_rotation() {
                0.0
            } else {
                joint.offset[ch.axis()]
            };
            for f in 0..frames {
                let t = f as f32 / 60.0;
                let v: f32 = waves
                    .iter()
                    .map(|&(hz, ph, a)| a * (std::f32::consts::TAU * hz * t + ph).sin())
                    .sum();
                values[f * width + joint.first_channel + c] = base + v;
            }
        }
    }
    Bvh {
        motion: Motion {
            frame_time: 1.0 / 60.0,
            num_frames: frames,
            channels_per_frame: width,
            values,
        },
        skeleton,
    }
}

/// The finger joints of `map` in `skeleton` below the wrist, with their End Sites.
fn finger_chain(skeleton: &Skeleton, map: &HandMap) -> Vec<usize> {
    map.finger_joints()
        .into_iter()
        .filter(|&j| skeleton.joints[j].parent.is_some())
        .collect()
}

/// `skeleton` with the finger chains of `map` re-posed at rest: each joint below a chain's
/// root has its offset (and the last its End Site) turned by a seeded rotation of 20–60°,
/// compounding along the chain, so that bones point elsewhere while the knuckles stay.
pub fn curled_rest(skeleton: &Skeleton, map: &HandMap, seed: u64) -> Skeleton {
    let mut rng = Rng::new(seed);
    let mut out = skeleton.clone();
    for part in map.parts() {
        let mut turn = Quat::IDENTITY;
        for (k, &j) in part.iter().enumerate() {
            let axis = Vec3::new(
                rng.normal() as f32,
                rng.normal() as f32,
                rng.normal() as f32,
            )
            .normalize();
            let r = Quat::from_axis_angle(axis, rng.range_f32(20.0, 60.0).to_radians());
            if k > 0 {
                out.joints[j].offset = turn * skeleton.joints[j].offset;
            }
            turn *= r;
            if let Some(e) = skeleton.joints[j].end_site {
                out.joints[j].end_site = Some(turn * e);
            }
        }
    }
    out
}

/// `skeleton` with the whole hand of `map` turned by `turn` and scaled by `scale` about the
/// wrist (every finger offset and End Site), as a palm-forward rig relates to a palm-down one.
pub fn turned_hand(skeleton: &Skeleton, map: &HandMap, turn: Quat, scale: f32) -> Skeleton {
    let mut out = skeleton.clone();
    for j in finger_chain(skeleton, map) {
        out.joints[j].offset = turn * skeleton.joints[j].offset * scale;
        out.joints[j].end_site = skeleton.joints[j].end_site.map(|e| turn * e * scale);
    }
    out
}

/// Per frame, the position of every joint below the wrist of `map` and of their End
/// Sites, in the wrist's own frame (so the arm's motion drops out), in a fixed order.
pub fn hand_points(bvh: &Bvh, map: &HandMap) -> Vec<Vec<Vec3>> {
    let s = &bvh.skeleton;
    let n = s.joints.len();
    let poses = global_poses(s, &bvh.motion);
    let below: Vec<usize> = (0..n)
        .filter(|&j| {
            let mut a = s.joints[j].parent;
            while let Some(p) = a {
                if p == map.wrist() {
                    return true;
                }
                a = s.joints[p].parent;
            }
            false
        })
        .collect();
    (0..bvh.motion.num_frames)
        .map(|f| {
            let pose = &poses[f * n..(f + 1) * n];
            let w = pose[map.wrist()];
            let local = |p: Vec3| w.rotation.inverse() * (p - w.translation);
            let mut pts = Vec::new();
            for &j in &below {
                pts.push(local(pose[j].translation));
                if let Some(e) = s.joints[j].end_site {
                    pts.push(local(pose[j].transform_point(e)));
                }
            }
            pts
        })
        .collect()
}
