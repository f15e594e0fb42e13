//! Seeded workloads for benchmarks and tests: a 51-joint HumanIK-named humanoid and smooth
//! random motion for it. Kept in the library so the criterion benches, `fmgpu bench` and the
//! integration tests measure and check the same data.
pub mod clips;
pub mod timed;

use crate::mocap::{Channel, Joint, Motion, Skeleton};
use crate::rng::Rng;
use glam::Vec3;
use std::f64::consts::TAU;

/// Frame time of [`random_motion`]: 30 frames per second, a common capture export rate.
pub const FRAME_TIME: f64 = 1.0 / 30.0;

const POSITIONS: [Channel; 3] = [Channel::Xposition, Channel::Yposition, Channel::Zposition];

/// Rotation orders, named by how the CHANNELS line lists them (all six appear in the rig).
fn order(name: &str) -> [Channel; 3] {
    let ch = |c: u8| match c {
        b'X' => Channel::Xrotation,
        b'Y' => Channel::Yrotation,
        _ => Channel::Zrotation,
    };
    let b = name.as_bytes();
    [ch(b[0]), ch(b[1]), ch(b[2])]
}

struct Builder {
    joints: Vec<Joint>,
    channels: usize,
}

impl Builder {
    fn add(
        &mut self,
        name: &str,
        parent: Option<usize>,
        offset: [f32; 3],
        ch: &[Channel],
    ) -> usize {
        self.joints.push(Joint {
            name: name.to_string(),
            parent,
            offset: Vec3::from_array(offset),
            channels: ch.to_vec(),
            first_channel: self.channels,
            end_site: None,
        });
        self.channels += ch.len();
        self.joints.len() - 1
    }

    fn end_site(&mut self, joint: usize, offset: [f32; 3]) {
        self.joints[joint].end_site = Some(Vec3::from_array(offset));
    }
}

/// A 51-joint humanoid in centimetres, HumanIK names (`LeftHandIndex1`): Hips (6 channels:
/// position then ZXY rotation), Spine, Spine1, Neck, Head, and per side Shoulder, Arm,
/// ForeArm, Hand, five three-joint fingers, UpLeg, Leg, Foot, ToeBase (3 rotation channels
/// each, in all six rotation orders across the rig). End Sites on the head, finger tips and
/// toes.
pub fn skeleton_51() -> Skeleton {
    let mut b = Builder {
        joints: Vec::new(),
        channels: 0,
    };
    let zxy = order("ZXY");
    let mut hips_channels = POSITIONS.to_vec();
    hips_channels.extend_from_slice(&zxy);
    let hips = b.add("Hips", None, [0.0, 95.0, 0.0], &hips_channels);
    let spine = b.add("Spine", Some(hips), [0.0, 10.0, 0.0], &zxy);
    let spine1 = b.add("Spine1", Some(spine), [0.0, 12.0, 0.0], &zxy);
    let neck = b.add("Neck", Some(spine1), [0.0, 20.0, 0.0], &order("ZYX"));
    let head = b.add("Head", Some(neck), [0.0, 10.0, 2.0], &zxy);
    b.end_site(head, [0.0, 18.0, 0.0]);

    // Finger (name, base offset from the hand, phalanx lengths, tip length).
    let fingers: [(&str, [f32; 3], [f32; 2], f32); 5] = [
        ("Thumb", [3.0, -1.0, 3.0], [3.5, 3.0], 2.5),
        ("Index", [9.0, 0.5, 2.5], [4.0, 2.5], 2.0),
        ("Middle", [9.5, 0.5, 0.8], [4.5, 2.8], 2.2),
        ("Ring", [9.0, 0.3, -1.0], [4.0, 2.6], 2.0),
        ("Pinky", [8.0, 0.0, -2.6], [3.0, 2.0], 1.8),
    ];
    for (side, s) in [("Left", 1.0f32), ("Right", -1.0f32)] {
        let name = |part: &str| format!("{side}{part}");
        let shoulder = b.add(&name("Shoulder"), Some(spine1), [s * 3.0, 17.0, 0.0], &zxy);
        let arm = b.add(
            &name("Arm"),
            Some(shoulder),
            [s * 12.0, 0.0, 0.0],
            &order("XZY"),
        );
        let fore = b.add(
            &name("ForeArm"),
            Some(arm),
            [s * 28.0, 0.0, 0.0],
            &order("YXZ"),
        );
        let hand = b.add(
            &name("Hand"),
            Some(fore),
            [s * 25.0, 0.0, 0.0],
            &order("YZX"),
        );
        for (finger, base, lengths, tip) in fingers {
            let rot = if finger == "Thumb" {
                order("XYZ")
            } else {
                order("ZYX")
            };
            let offset = [s * base[0], base[1], base[2]];
            let mut j = b.add(&name(&format!("Hand{finger}1")), Some(hand), offset, &rot);
            for (k, len) in lengths.into_iter().enumerate() {
                let joint_name = name(&format!("Hand{finger}{}", k + 2));
                j = b.add(&joint_name, Some(j), [s * len, 0.0, 0.0], &rot);
            }
            b.end_site(j, [s * tip, 0.0, 0.0]);
        }
    }
    for (side, s) in [("Left", 1.0f32), ("Right", -1.0f32)] {
        let name = |part: &str| format!("{side}{part}");
        let up = b.add(&name("UpLeg"), Some(hips), [s * 9.0, -5.0, 0.0], &zxy);
        let leg = b.add(&name("Leg"), Some(up), [0.0, -42.0, 0.0], &order("XYZ"));
        let foot = b.add(&name("Foot"), Some(leg), [0.0, -40.0, 0.0], &order("YZX"));
        let toe = b.add(&name("ToeBase"), Some(foot), [0.0, -6.0, 12.0], &zxy);
        b.end_site(toe, [0.0, 0.0, 6.0]);
    }
    Skeleton { joints: b.joints }
}

/// `frames` frames of smooth motion for `skeleton` at [`FRAME_TIME`]: every channel is a
/// seeded sum of three slow sinusoids (0.1–1.2 Hz), rotations within about ±45°, positions
/// drifting around the joint's offset (±30 units horizontally, ±3 vertically). Equal seeds give
/// bit-identical motion.
pub fn random_motion(skeleton: &Skeleton, frames: usize, seed: u64) -> Motion {
    struct Wave {
        base: f64,
        parts: [(f64, f64, f64); 3],
    }
    let mut rng = Rng::new(seed);
    let mut waves = Vec::new();
    for joint in &skeleton.joints {
        for &c in &joint.channels {
            let (base, amplitude) = match c {
                Channel::Yposition => (f64::from(joint.offset.y), 3.0),
                Channel::Xposition | Channel::Zposition => {
                    (f64::from(joint.offset[c.axis()]), 30.0)
                }
                _ => (rng.range_f64(-10.0, 10.0), rng.range_f64(2.0, 30.0)),
            };
            let mut parts = [(0.0, 0.0, 0.0); 3];
            for (k, p) in parts.iter_mut().enumerate() {
                // Higher harmonics get less amplitude, as in captured motion.
                let weight = amplitude / (k + 1) as f64;
                *p = (weight, rng.range_f64(0.1, 1.2), rng.range_f64(0.0, TAU));
            }
            waves.push(Wave { base, parts });
        }
    }
    let per_frame = waves.len();
    let mut values = Vec::with_capacity(per_frame * frames);
    for f in 0..frames {
        let t = f as f64 * FRAME_TIME;
        for w in &waves {
            let v: f64 = w
                .parts
                .iter()
                .map(|&(a, hz, phase)| a * (TAU * hz * t + phase).sin())
                .sum();
            values.push((w.base + v) as f32);
        }
    }
    Motion {
        frame_time: FRAME_TIME,
        num_frames: frames,
        channels_per_frame: per_frame,
        values,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn skeleton_51_is_a_consistent_humanik_rig() {
        let s = skeleton_51();
        assert_eq!(s.joints.len(), 51);
        // Hips 6 channels + 50 joints × 3.
        assert_eq!(s.num_channels(), 156);
        let names: HashSet<_> = s.joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names.len(), 51, "names are unique");
        let mut first = 0;
        for (i, j) in s.joints.iter().enumerate() {
            assert!(
                j.parent.is_none_or(|p| p < i),
                "{} after its parent",
                j.name
            );
            assert_eq!(j.first_channel, first, "{}", j.name);
            first += j.channels.len();
        }
        for n in [
            "LeftHandIndex1",
            "RightHandPinky3",
            "LeftHandThumb2",
            "RightToeBase",
        ] {
            assert!(s.find(n).is_some(), "{n}");
        }
        let hand = s.find("LeftHand").unwrap();
        assert_eq!(s.children(hand).count(), 5);
        assert_eq!(s.joints.iter().filter(|j| j.end_site.is_some()).count(), 13);
        let orders: HashSet<Vec<Channel>> = s
            .joints
            .iter()
            .map(|j| {
                j.channels
                    .iter()
                    .copied()
                    .filter(|c| c.is_rotation())
                    .collect()
            })
            .collect();
        assert_eq!(orders.len(), 6, "all six rotation orders appear");
    }

    #[test]
    fn random_motion_is_seeded_and_smooth() {
        let s = skeleton_51();
        let a = random_motion(&s, 300, 11);
        assert_eq!(a.num_frames, 300);
        assert_eq!(a.channels_per_frame, 156);
        assert_eq!(a.values.len(), 300 * 156);
        assert_eq!(a, random_motion(&s, 300, 11));
        assert_ne!(a.values, random_motion(&s, 300, 12).values);
        // Smooth, not white noise: frame-to-frame steps are small beside the spread of each
        // channel (white noise gives a mean step of about 1.13 standard deviations; the
        // fastest wave here, 1.2 Hz at 30 fps, about 0.18).
        let n = a.channels_per_frame;
        let mut step_over_sd = 0.0;
        for c in 0..n {
            let xs: Vec<f64> = (0..a.num_frames)
                .map(|f| a.values[f * n + c] as f64)
                .collect();
            let mean = xs.iter().sum::<f64>() / xs.len() as f64;
            let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
            let step =
                xs.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / (xs.len() - 1) as f64;
            step_over_sd += step / sd;
        }
        let mean_ratio = step_over_sd / n as f64;
        assert!(mean_ratio < 0.25, "mean step / sd = {mean_ratio}");
        // Hips height stays near the rest offset (95 ± 3 × (1 + 1/2 + 1/3)).
        for f in 0..a.num_frames {
            let y = a.values[f * n + 1];
            assert!((y - 95.0).abs() <= 5.5 + 1e-3, "frame {f}: {y}");
        }
    }
}
