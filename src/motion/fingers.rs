//! Finger motion of one hand: the local rotation of every mapped finger joint per frame,
//! with the layout (joint names, parts, rest offsets, hierarchy) that says which joint is
//! which and where its bone points at rest.
use crate::mocap::fk::local_transform;
use crate::mocap::hand::{HandMap, HandPart, HandSide};
use crate::mocap::{Motion, Skeleton};
use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

/// One finger joint of a hand.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FingerJoint {
    pub name: String,
    pub part: HandPart,
    /// 0 for the joint nearest the wrist, counting outwards within the part.
    pub rank: u8,
    /// Rest offset from the parent joint (see `parent`), in file units.
    pub offset: [f32; 3],
    /// The nearest ancestor that is the wrist or a joint of this layout, by name; the offset
    /// is measured from it (joints without rotation channels in between are folded in).
    /// `None` in layouts stored before this field existed: then the joint one rank lower in
    /// the same part, or the wrist (see [`HandLayout::parents`]).
    #[serde(default)]
    pub parent: Option<String>,
    /// Rest vector from this joint to where its bone ends: its first child's offset (a
    /// joint of this layout or not), else its End Site. `None` where it has neither, and in
    /// layouts stored before this field existed (see [`HandLayout::bones`]).
    #[serde(default)]
    pub bone: Option<[f32; 3]>,
}

/// The finger joints of one hand, in the order finger motion stores them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandLayout {
    pub side: HandSide,
    pub wrist: String,
    pub joints: Vec<FingerJoint>,
    /// Rest vector from the forearm joint to the wrist (file units), when the hand map
    /// names a forearm: the size and direction of the arm the hand continues, which
    /// synthesis needs to fit this hand onto a hand-less rig.
    #[serde(default)]
    pub forearm: Option<[f32; 3]>,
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
        let found = animated_finger_joints(skeleton, map);
        let in_layout = |j: usize| found.iter().any(|&(k, _, _)| k == j);
        let joints = found
            .iter()
            .map(|&(j, part, rank)| {
                // Up to the wrist or a layout joint, adding the offsets on the way.
                let mut offset = skeleton.joints[j].offset;
                let mut parent = skeleton.joints[j].parent;
                while let Some(p) = parent.filter(|&p| p != map.wrist() && !in_layout(p)) {
                    offset += skeleton.joints[p].offset;
                    parent = skeleton.joints[p].parent;
                }
                let children: Vec<usize> = skeleton.children(j).collect();
                let same_part = children
                    .iter()
                    .copied()
                    .find(|&c| map.part(part).contains(&c));
                let bone = same_part
                    .or(children.first().copied())
                    .map(|c| skeleton.joints[c].offset)
                    .or(skeleton.joints[j].end_site);
                FingerJoint {
                    name: skeleton.joints[j].name.clone(),
                    part,
                    rank,
                    offset: offset.to_array(),
                    parent: parent.map(|p| skeleton.joints[p].name.clone()),
                    bone: bone.map(|b| b.to_array()),
                }
            })
            .collect();
        HandLayout {
            side: map.side(),
            wrist: skeleton.joints[map.wrist()].name.clone(),
            joints,
            forearm: map
                .forearm()
                .map(|f| rest_vector(skeleton, f, map.wrist()).to_array()),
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

    /// Each joint's parent within the layout (`None`: the wrist). Layouts stored without
    /// `parent` take the joint one rank lower in the same part.
    pub fn parents(&self) -> Vec<Option<usize>> {
        self.joints
            .iter()
            .map(|j| match &j.parent {
                Some(name) => self.joints.iter().position(|o| &o.name == name),
                None => self
                    .joints
                    .iter()
                    .position(|o| o.part == j.part && j.rank > 0 && o.rank == j.rank - 1),
            })
            .collect()
    }

    /// Joint indices with every parent before its children.
    pub fn parent_first_order(&self) -> Vec<usize> {
        let parents = self.parents();
        let depth = |mut j: usize| {
            let mut d = 0;
            while let Some(p) = parents[j] {
                d += 1;
                j = p;
                if d > parents.len() {
                    break; // a cycle (a damaged layout): stop rather than loop
                }
            }
            d
        };
        let mut order: Vec<usize> = (0..self.joints.len()).collect();
        order.sort_by_key(|&j| (depth(j), j));
        order
    }

    /// Rest positions of the joints relative to the wrist, in file units.
    pub fn rest_positions(&self) -> Vec<Vec3> {
        let parents = self.parents();
        let mut pos = vec![Vec3::ZERO; self.joints.len()];
        for j in self.parent_first_order() {
            let base = parents[j].map_or(Vec3::ZERO, |p| pos[p]);
            pos[j] = base + Vec3::from_array(self.joints[j].offset);
        }
        pos
    }

    /// Forward kinematics of one frame of finger rotations (one local rotation per joint, in
    /// layout order), relative to the wrist and in its frame: each joint's position, then
    /// the end of each joint's bone. The identity rotations give [`HandLayout::rest_positions`].
    pub fn posed_positions(&self, rotations: &[Quat]) -> (Vec<Vec3>, Vec<Vec3>) {
        let parents = self.parents();
        let bones = self.bones();
        let n = self.joints.len();
        let mut pos = vec![Vec3::ZERO; n];
        let mut world = vec![Quat::IDENTITY; n];
        for j in self.parent_first_order() {
            let (base, turn) =
                parents[j].map_or((Vec3::ZERO, Quat::IDENTITY), |p| (pos[p], world[p]));
            pos[j] = base + turn * Vec3::from_array(self.joints[j].offset);
            world[j] = turn * rotations.get(j).copied().unwrap_or(Quat::IDENTITY);
        }
        let ends = (0..n).map(|j| pos[j] + world[j] * bones[j]).collect();
        (pos, ends)
    }

    /// Each joint's rest bone vector: the stored `bone`, else the offset of a joint whose
    /// parent it is; a bone of (nearly) zero length, like the zero End Site of a fingertip
    /// nub, continues the direction the joint's own offset comes from.
    pub fn bones(&self) -> Vec<Vec3> {
        let parents = self.parents();
        (0..self.joints.len())
            .map(|j| {
                let stored = self.joints[j].bone.map(Vec3::from).or_else(|| {
                    (0..self.joints.len())
                        .find(|&c| parents[c] == Some(j))
                        .map(|c| Vec3::from_array(self.joints[c].offset))
                });
                match stored {
                    Some(b) if b.length() > 1e-6 => b,
                    _ => Vec3::from_array(self.joints[j].offset),
                }
            })
            .collect()
    }

    /// The distance from the wrist to the farthest bone end at rest: the hand's length.
    pub fn hand_length(&self) -> f32 {
        let pos = self.rest_positions();
        pos.iter()
            .zip(self.bones())
            .map(|(p, b)| (*p + b).length())
            .fold(0.0, f32::max)
    }
}

/// The rest vector from joint `ancestor` to its descendant `joint` (file units; world
/// axes, since BVH joints are world-aligned at rest). Zero if `ancestor` is not above it.
pub fn rest_vector(skeleton: &Skeleton, ancestor: usize, joint: usize) -> Vec3 {
    let mut v = Vec3::ZERO;
    let mut j = Some(joint);
    while let Some(k) = j.filter(|&k| k != ancestor) {
        v += skeleton.joints[k].offset;
        j = skeleton.joints[k].parent;
    }
    if j.is_some() {
        v
    } else {
        Vec3::ZERO
    }
}

/// The skeleton indices of a mapped hand's rotating finger joints, in [`HandLayout::of`]
/// order (what finger motion stores per frame).
pub fn finger_joint_indices(skeleton: &Skeleton, map: &HandMap) -> Vec<usize> {
    animated_finger_joints(skeleton, map)
        .into_iter()
        .map(|(j, _, _)| j)
        .collect()
}

/// `frames × joints` local rotations of a hand's finger joints, in [`HandLayout::of`] order.
pub fn finger_rotations(skeleton: &Skeleton, motion: &Motion, map: &HandMap) -> Vec<Quat> {
    let joints = finger_joint_indices(skeleton, map);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::humanoid_skeleton;
    use crate::mocap::detect_hands;

    #[test]
    fn posed_positions_chain_the_rotations_down_each_finger() {
        let s = humanoid_skeleton();
        let hands = detect_hands(&s).unwrap();
        let layout = HandLayout::of(&s, hands.get(HandSide::Right).unwrap());
        let n = layout.joints.len();
        let (rest, ends) = layout.posed_positions(&vec![Quat::IDENTITY; n]);
        assert_eq!(rest, layout.rest_positions());
        let bones = layout.bones();
        for j in 0..n {
            assert!((ends[j] - (rest[j] + bones[j])).length() < 1e-5);
        }
        // A quarter turn about z at the index finger's first joint: that joint stays, its
        // child's offset (4 units along -x) turns to -y, and so does the rest of the finger.
        let i1 = layout
            .joints
            .iter()
            .position(|j| j.name == "RightHandIndex1")
            .unwrap();
        let mut rotations = vec![Quat::IDENTITY; n];
        rotations[i1] = Quat::from_rotation_z(std::f32::consts::FRAC_PI_2);
        let (posed, _) = layout.posed_positions(&rotations);
        assert!((posed[i1] - rest[i1]).length() < 1e-5);
        let i2 = i1 + 1;
        assert_eq!(layout.joints[i2].parent.as_deref(), Some("RightHandIndex1"));
        let expected = rest[i1] + Vec3::new(0.0, -4.0, 0.0);
        assert!((posed[i2] - expected).length() < 1e-4, "{:?}", posed[i2]);
        // Other fingers do not move.
        for j in (0..n).filter(|&j| layout.joints[j].part != HandPart::Index) {
            assert!(
                (posed[j] - rest[j]).length() < 1e-5,
                "{}",
                layout.joints[j].name
            );
        }
    }

    #[test]
    fn layouts_stored_before_the_hierarchy_fields_fall_back_to_part_and_rank() {
        let s = humanoid_skeleton();
        let hands = detect_hands(&s).unwrap();
        let full = HandLayout::of(&s, hands.get(HandSide::Right).unwrap());
        // As a library written before `parent`, `bone` and `forearm` existed stores it.
        let mut json = serde_json::to_value(&full).unwrap();
        json.as_object_mut().unwrap().remove("forearm");
        for j in json["joints"].as_array_mut().unwrap() {
            j.as_object_mut().unwrap().remove("parent");
            j.as_object_mut().unwrap().remove("bone");
        }
        let old: HandLayout = serde_json::from_value(json).unwrap();
        assert_eq!(old.forearm, None);
        assert!(old
            .joints
            .iter()
            .all(|j| j.parent.is_none() && j.bone.is_none()));
        assert_eq!(old.parents(), full.parents());
        assert_eq!(old.rest_positions(), full.rest_positions());
        // Inner joints find their bone in the next joint's offset; tips, having no End Site
        // stored, continue their own offset's direction.
        let parents = full.parents();
        for (j, (a, b)) in old.bones().iter().zip(full.bones()).enumerate() {
            if parents.contains(&Some(j)) {
                assert_eq!(*a, b, "{}", full.joints[j].name);
            } else {
                assert_eq!(*a, Vec3::from(full.joints[j].offset));
            }
        }
        // The new fields as HandLayout::of fills them, for the generator's rig.
        let index1 = full
            .joints
            .iter()
            .position(|j| j.name == "RightHandIndex1")
            .unwrap();
        assert_eq!(full.joints[index1].parent.as_deref(), Some("RightHand"));
        assert_eq!(
            full.joints[index1 + 1].parent.as_deref(),
            Some("RightHandIndex1")
        );
        assert_eq!(full.joints[index1].bone, Some([-4.0, 0.0, 0.0]));
        assert_eq!(full.joints[index1 + 2].bone, Some([-2.2, 0.0, 0.0]));
        assert_eq!(full.forearm, Some([-27.0, 0.0, 0.0]));
        assert!(
            (full.hand_length() - 19.24).abs() < 0.05,
            "{}",
            full.hand_length()
        );
    }
}
