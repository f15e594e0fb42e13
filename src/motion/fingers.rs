//! Finger motion of one hand: the local rotation of every mapped finger joint per frame,
//! with the layout (joint names, parts, rest offsets) that says which joint is which.
use crate::mocap::fk::local_transform;
use crate::mocap::hand::{HandMap, HandPart, HandSide};
use crate::mocap::{Motion, Skeleton};
use glam::Quat;
use serde::{Deserialize, Serialize};

/// One finger joint of a hand.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FingerJoint {
    pub name: String,
    pub part: HandPart,
    /// 0 for the joint nearest the wrist, counting outwards within the part.
    pub rank: u8,
    /// Rest offset from the parent joint, in file units.
    pub offset: [f32; 3],
}

/// The finger joints of one hand, in the order finger motion stores them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandLayout {
    pub side: HandSide,
    pub wrist: String,
    pub joints: Vec<FingerJoint>,
}

/// The finger joints that rotate (tips and nubs without rotation channels carry no
/// motion), with their part and rank, in [`HandPart::ALL`] order, each part from the hand
/// outwards.
fn animated_finger_joints(skeleton: &Skeleton, map: &HandMap) -> Vec<(usize, HandPart, u8)> {
    let mut out = Vec::new();
    for part in HandPart::ALL {
        let rotating = map
            .part(part)
            .iter()
            .filter(|&&j| skeleton.joints[j].channels.iter().any(|c| c.is_rotation()));
        for (rank, &j) in rotating.enumerate() {
            out.push((j, part, rank.min(u8::MAX as usize) as u8));
        }
    }
    out
}

impl HandLayout {
    /// The layout of a mapped hand's rotating finger joints.
    pub fn of(skeleton: &Skeleton, map: &HandMap) -> HandLayout {
        let joints = animated_finger_joints(skeleton, map)
            .into_iter()
            .map(|(j, part, rank)| FingerJoint {
                name: skeleton.joints[j].name.clone(),
                part,
                rank,
                offset: skeleton.joints[j].offset.to_array(),
            })
            .collect();
        HandLayout {
            side: map.side(),
            wrist: skeleton.joints[map.wrist()].name.clone(),
            joints,
        }
    }

    /// For each joint of `self`, the joint of `other` in the same part at the same rank.
    pub fn correspondence(&self, other: &HandLayout) -> Vec<Option<usize>> {
        self.joints
            .iter()
            .map(|j| {
                other
                    .joints
                    .iter()
                    .position(|o| o.part == j.part && o.rank == j.rank)
            })
            .collect()
    }
}

/// `frames × joints` local rotations of a hand's finger joints, in [`HandLayout::of`] order.
pub fn finger_rotations(skeleton: &Skeleton, motion: &Motion, map: &HandMap) -> Vec<Quat> {
    let joints: Vec<usize> = animated_finger_joints(skeleton, map)
        .into_iter()
        .map(|(j, _, _)| j)
        .collect();
    let mut out = Vec::with_capacity(motion.num_frames * joints.len());
    for f in 0..motion.num_frames {
        let values = motion.frame(f);
        out.extend(joints.iter().map(|&j| {
            local_transform(&skeleton.joints[j], values)
                .rotation
                .normalize()
        }));
    }
    out
}
