//! Forward kinematics: local and global joint transforms per frame, with each joint's
//! rotation channels composed in the order its CHANNELS line lists them.
use super::skeleton::{Channel, Joint, Motion, Skeleton};
use glam::{Quat, Vec3};

/// A rigid transform: rotate, then translate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    pub rotation: Quat,
    pub translation: Vec3,
}

impl Transform {
    pub const IDENTITY: Transform = Transform {
        rotation: Quat::IDENTITY,
        translation: Vec3::ZERO,
    };

    /// `self ∘ child`: the child's transform expressed in this transform's parent space.
    #[inline]
    pub fn then(&self, child: &Transform) -> Transform {
        Transform {
            rotation: self.rotation * child.rotation,
            translation: self.translation + self.rotation * child.translation,
        }
    }

    #[inline]
    pub fn transform_point(&self, p: Vec3) -> Vec3 {
        self.translation + self.rotation * p
    }
}

/// The joint's transform relative to its parent for one frame's channel values.
///
/// Rotation channels compose left to right as listed (`Zrotation Xrotation Yrotation` gives
/// R = Rz·Rx·Ry), angles in degrees. Position channels, where present, give the translation
/// on their axis in place of the OFFSET (the convention of Blender's and MotionBuilder's
/// importers: exporters that put 6 channels on every joint repeat the offset there).
#[inline]
pub fn local_transform(joint: &Joint, frame_values: &[f32]) -> Transform {
    let mut translation = joint.offset;
    let mut rotation = Quat::IDENTITY;
    let values = &frame_values[joint.first_channel..joint.first_channel + joint.channels.len()];
    for (&c, &v) in joint.channels.iter().zip(values) {
        match c {
            Channel::Xposition | Channel::Yposition | Channel::Zposition => {
                translation[c.axis()] = v;
            }
            Channel::Xrotation => rotation *= Quat::from_rotation_x(v.to_radians()),
            Channel::Yrotation => rotation *= Quat::from_rotation_y(v.to_radians()),
            Channel::Zrotation => rotation *= Quat::from_rotation_z(v.to_radians()),
        }
    }
    Transform {
        rotation,
        translation,
    }
}

/// Global (world) transforms of every joint for one frame, written into `out`
/// (resized to the joint count). Relies on parents preceding children, as BVH order does.
pub fn global_pose(skeleton: &Skeleton, frame_values: &[f32], out: &mut Vec<Transform>) {
    out.clear();
    for joint in &skeleton.joints {
        let local = local_transform(joint, frame_values);
        let global = match joint.parent {
            Some(p) => out[p].then(&local),
            None => local,
        };
        out.push(global);
    }
}

/// Global transforms of every joint for every frame, frame-major (`frames × joints`).
pub fn global_poses(skeleton: &Skeleton, motion: &Motion) -> Vec<Transform> {
    let n = skeleton.joints.len();
    let mut all = Vec::with_capacity(n * motion.num_frames);
    let mut pose = Vec::with_capacity(n);
    for f in 0..motion.num_frames {
        global_pose(skeleton, motion.frame(f), &mut pose);
        all.extend_from_slice(&pose);
    }
    all
}
