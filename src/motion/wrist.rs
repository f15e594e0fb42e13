//! The wrist trajectory of one hand: per frame, the wrist's position and orientation in the
//! character's root frame with the root's heading (yaw) removed, so that walking or turning
//! does not change the features; optionally divided by the arm's length.
use crate::mocap::fk::{local_transform, Transform};
use crate::mocap::{Motion, Skeleton};
use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

/// Which world axis points up (BVH files are Y-up by convention; some exporters are Z-up).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum UpAxis {
    #[default]
    Y,
    Z,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WristOptions {
    /// Express the wrist in the root's frame with only its heading removed.
    pub remove_heading: bool,
    /// Divide positions by the arm length (upper arm + forearm), so skeletons of different
    /// proportions and length units compare.
    pub normalize_scale: bool,
    pub up: UpAxis,
}

impl Default for WristOptions {
    fn default() -> Self {
        WristOptions {
            remove_heading: true,
            normalize_scale: true,
            up: UpAxis::Y,
        }
    }
}

/// Per-frame wrist positions and unit orientations of one hand.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WristTrajectory {
    pub positions: Vec<Vec3>,
    pub rotations: Vec<Quat>,
    pub fps: f32,
    /// The arm length used for scale normalisation (file units); 1 when not normalised.
    pub scale: f32,
}

/// Upper arm + forearm length in file units: the rest offsets along the chain from the
/// wrist up to (not including) the upper-arm joint, the parent of `forearm`. Without a known
/// forearm, the two bones above the wrist.
pub fn arm_length(skeleton: &Skeleton, wrist: usize, forearm: Option<usize>) -> f32 {
    let joints = &skeleton.joints;
    let stop = forearm.and_then(|f| joints.get(f)).and_then(|f| f.parent);
    let mut length = 0.0;
    let mut bones = 0;
    let mut j = Some(wrist);
    while let Some(i) = j {
        if Some(i) == stop || (stop.is_none() && bones == 2) {
            break;
        }
        let Some(joint) = joints.get(i) else { break };
        if joint.parent.is_none() {
            break;
        }
        length += joint.offset.length();
        bones += 1;
        j = joint.parent;
    }
    length
}

/// The heading (rotation about the up axis) of a root orientation.
pub fn heading(root: Quat, up: UpAxis) -> Quat {
    let (axis, fwd, side) = match up {
        UpAxis::Y => (Vec3::Y, Vec3::Z, Vec3::X),
        UpAxis::Z => (Vec3::Z, Vec3::Y, Vec3::X),
    };
    // The root's forward axis projected on the ground; its side axis if forward is vertical.
    let mut f = root * fwd;
    f -= axis * f.dot(axis);
    if f.length_squared() < 1e-8 {
        f = root * side;
        f -= axis * f.dot(axis);
        f = axis.cross(f);
    }
    let f = f.normalize_or_zero();
    if f == Vec3::ZERO {
        return Quat::IDENTITY;
    }
    Quat::from_rotation_arc(fwd, f)
}

/// The wrist trajectory of joint `wrist` over the whole take.
///
/// Only the chain from the root to the wrist is evaluated, so the cost does not grow with
/// the number of finger or leg joints.
pub fn wrist_trajectory(
    skeleton: &Skeleton,
    motion: &Motion,
    wrist: usize,
    forearm: Option<usize>,
    options: &WristOptions,
) -> WristTrajectory {
    let mut chain = Vec::new();
    let mut j = Some(wrist);
    while let Some(i) = j.filter(|&i| i < skeleton.joints.len()) {
        chain.push(i);
        j = skeleton.joints[i].parent;
    }
    chain.reverse();
    let scale = if options.normalize_scale {
        let l = arm_length(skeleton, wrist, forearm);
        if l > 0.0 && l.is_finite() {
            l
        } else {
            1.0
        }
    } else {
        1.0
    };
    let mut positions = Vec::with_capacity(motion.num_frames);
    let mut rotations = Vec::with_capacity(motion.num_frames);
    for f in 0..motion.num_frames {
        let values = motion.frame(f);
        let mut root = Transform::IDENTITY;
        let mut global = Transform::IDENTITY;
        for (k, &i) in chain.iter().enumerate() {
            global = global.then(&local_transform(&skeleton.joints[i], values));
            if k == 0 {
                root = global;
            }
        }
        let (p, q) = if options.remove_heading {
            let inv = heading(root.rotation, options.up).inverse();
            (
                inv * (global.translation - root.translation),
                inv * global.rotation,
            )
        } else {
            (global.translation, global.rotation)
        };
        positions.push(p / scale);
        rotations.push(q.normalize());
    }
    WristTrajectory {
        positions,
        rotations,
        fps: motion.fps() as f32,
        scale,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mocap::{Channel, Joint};

    fn joint(name: &str, parent: Option<usize>, offset: Vec3, channels: Vec<Channel>) -> Joint {
        Joint {
            name: name.into(),
            parent,
            offset,
            channels,
            first_channel: 0,
            end_site: None,
        }
    }

    /// Root (6 channels) → shoulder → elbow (30 long) → wrist (25 long).
    fn arm() -> Skeleton {
        use Channel::*;
        let mut joints = vec![
            joint(
                "Hips",
                None,
                Vec3::ZERO,
                vec![
                    Xposition, Yposition, Zposition, Yrotation, Xrotation, Zrotation,
                ],
            ),
            joint("Arm", Some(0), Vec3::new(10.0, 40.0, 0.0), vec![Zrotation]),
            joint(
                "ForeArm",
                Some(1),
                Vec3::new(30.0, 0.0, 0.0),
                vec![Zrotation],
            ),
            joint("Hand", Some(2), Vec3::new(25.0, 0.0, 0.0), vec![]),
        ];
        let mut c = 0;
        for j in &mut joints {
            j.first_channel = c;
            c += j.channels.len();
        }
        Skeleton { joints }
    }

    fn motion(frames: Vec<[f32; 8]>) -> Motion {
        Motion {
            frame_time: 1.0 / 60.0,
            num_frames: frames.len(),
            channels_per_frame: 8,
            values: frames.concat(),
        }
    }

    #[test]
    fn arm_length_sums_upper_arm_and_forearm() {
        let s = arm();
        assert_eq!(arm_length(&s, 3, Some(2)), 55.0);
        assert_eq!(arm_length(&s, 3, None), 55.0);
    }

    #[test]
    fn walking_and_turning_do_not_move_the_wrist_in_the_root_frame() {
        let s = arm();
        // Same arm pose, root translated and turned 90° about Y in the second frame.
        let m = motion(vec![
            [0.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [50.0, 90.0, -20.0, 90.0, 0.0, 0.0, 0.0, 0.0],
        ]);
        let opts = WristOptions {
            normalize_scale: false,
            ..WristOptions::default()
        };
        let w = wrist_trajectory(&s, &m, 3, Some(2), &opts);
        assert!(w.positions[0].abs_diff_eq(Vec3::new(65.0, 40.0, 0.0), 1e-4));
        assert!(
            w.positions[1].abs_diff_eq(w.positions[0], 1e-4),
            "{:?}",
            w.positions
        );
        assert!(w.rotations[1].abs_diff_eq(w.rotations[0], 1e-5));
        let n = wrist_trajectory(&s, &m, 3, Some(2), &WristOptions::default());
        assert!(n.positions[0].abs_diff_eq(Vec3::new(65.0, 40.0, 0.0) / 55.0, 1e-5));
        assert_eq!(n.scale, 55.0);
    }

    #[test]
    fn elbow_bend_moves_the_wrist_by_hand_computed_amount() {
        let s = arm();
        // Elbow bent 90° about Z: the forearm (25 along x) turns to +y.
        let m = motion(vec![[0.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0, 90.0]]);
        let opts = WristOptions {
            normalize_scale: false,
            ..WristOptions::default()
        };
        let w = wrist_trajectory(&s, &m, 3, Some(2), &opts);
        assert!(
            w.positions[0].abs_diff_eq(Vec3::new(40.0, 65.0, 0.0), 1e-4),
            "{:?}",
            w.positions
        );
        let expect = Quat::from_rotation_z(std::f32::consts::FRAC_PI_2);
        assert!(w.rotations[0].abs_diff_eq(expect, 1e-5));
    }

    #[test]
    fn heading_of_a_pitched_root_is_its_yaw_only() {
        let yaw = Quat::from_rotation_y(0.7);
        let root = yaw * Quat::from_rotation_x(0.4);
        assert!(heading(root, UpAxis::Y).abs_diff_eq(yaw, 1e-5));
    }
}
