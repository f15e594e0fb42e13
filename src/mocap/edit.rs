//! Editing a capture's hierarchy: removing joints with everything below them, or adding a
//! subtree under a joint, with the frame data re-laid out to match. Joints stay in file
//! (depth-first) order, so the result writes and reads back as the same capture.
use super::skeleton::{Bvh, Channel, Joint, Motion, Skeleton};
use glam::Vec3;

/// A joint to add with [`insert_subtree`].
#[derive(Clone, Debug, PartialEq)]
pub struct NewJoint {
    pub name: String,
    /// Index of its parent among the joints added (which must come before it), or `None`
    /// for a child of the joint the subtree is added under.
    pub parent: Option<usize>,
    pub offset: Vec3,
    pub channels: Vec<Channel>,
    pub end_site: Option<Vec3>,
}

/// Why an edit cannot be made.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum EditError {
    #[error("joint index {index} is past the last joint ({joints})")]
    NoJoint { index: usize, joints: usize },
    #[error("added joint {name:?} names parent {parent}, which is not an added joint before it")]
    BadParent { name: String, parent: usize },
    #[error("the skeleton already has a joint named {0:?}")]
    DuplicateName(String),
}

/// `bvh` without the joints in `roots` and everything below them. A joint left with no
/// children and no End Site gets an End Site at its first removed child's offset, so that
/// every chain still ends as BVH readers expect.
pub fn remove_subtrees(bvh: &Bvh, roots: &[usize]) -> Result<Bvh, EditError> {
    let joints = &bvh.skeleton.joints;
    if let Some(&index) = roots.iter().find(|&&r| r >= joints.len()) {
        return Err(EditError::NoJoint {
            index,
            joints: joints.len(),
        });
    }
    // Parents come before children, so one pass marks every descendant.
    let mut removed = vec![false; joints.len()];
    for (i, j) in joints.iter().enumerate() {
        removed[i] = roots.contains(&i) || j.parent.is_some_and(|p| removed[p]);
    }
    let keep: Vec<usize> = (0..joints.len()).filter(|&i| !removed[i]).collect();
    let mut out = relaid(bvh, &keep, &[]);
    for (new, &old) in keep.iter().enumerate() {
        let has_children = out.skeleton.joints.iter().any(|j| j.parent == Some(new));
        let first_removed =
            (0..joints.len()).find(|&c| joints[c].parent == Some(old) && removed[c]);
        let j = &mut out.skeleton.joints[new];
        if !has_children && j.end_site.is_none() {
            if let Some(c) = first_removed {
                j.end_site = Some(joints[c].offset);
            }
        }
    }
    Ok(out)
}

/// `bvh` with `added` inserted below joint `parent`, after its existing descendants, their
/// channels zero in every frame. Returns the new capture and, for each added joint, its
/// index in it; the existing joints keep their order (indices after the insertion point
/// shift by `added.len()`). Added joints must name their parents before themselves.
pub fn insert_subtree(
    bvh: &Bvh,
    parent: usize,
    added: &[NewJoint],
) -> Result<(Bvh, Vec<usize>), EditError> {
    let joints = &bvh.skeleton.joints;
    if parent >= joints.len() {
        return Err(EditError::NoJoint {
            index: parent,
            joints: joints.len(),
        });
    }
    for (k, a) in added.iter().enumerate() {
        if let Some(p) = a.parent.filter(|&p| p >= k) {
            return Err(EditError::BadParent {
                name: a.name.clone(),
                parent: p,
            });
        }
        let taken =
            joints.iter().any(|j| j.name == a.name) || added[..k].iter().any(|b| b.name == a.name);
        if taken {
            return Err(EditError::DuplicateName(a.name.clone()));
        }
    }
    // The insertion point: right after the last descendant of `parent`.
    let mut below = vec![false; joints.len()];
    let mut at = parent + 1;
    for (i, j) in joints.iter().enumerate().skip(parent + 1) {
        below[i] = j.parent.is_some_and(|p| p == parent || below[p]);
        if below[i] {
            at = i + 1;
        }
    }
    // The added joints in depth-first order, so the file lists them as the data does.
    let mut order = Vec::with_capacity(added.len());
    fn visit(k: Option<usize>, added: &[NewJoint], order: &mut Vec<usize>) {
        for (c, a) in added.iter().enumerate() {
            if a.parent == k {
                order.push(c);
                visit(Some(c), added, order);
            }
        }
    }
    visit(None, added, &mut order);
    let mut index_of = vec![0usize; added.len()];
    for (pos, &k) in order.iter().enumerate() {
        index_of[k] = at + pos;
    }
    let keep: Vec<usize> = (0..joints.len()).collect();
    let new_joints: Vec<(usize, Joint)> = order
        .iter()
        .enumerate()
        .map(|(pos, &k)| {
            let a = &added[k];
            let joint = Joint {
                name: a.name.clone(),
                parent: Some(a.parent.map_or(parent, |p| index_of[p])),
                offset: a.offset,
                channels: a.channels.clone(),
                first_channel: 0,
                end_site: a.end_site,
            };
            (at + pos, joint)
        })
        .collect();
    let mut out = relaid(bvh, &keep, &new_joints);
    // The parent is no longer a leaf: a chain's End Site belongs on its last joint.
    out.skeleton.joints[parent].end_site = None;
    Ok((out, index_of))
}

/// The joints `keep` (old indices, ascending) with `insert` (position in the new list,
/// joint whose parent is already a new index) placed in order, parents remapped, channels
/// renumbered and the frames copied column by column (added channels zero).
fn relaid(bvh: &Bvh, keep: &[usize], insert: &[(usize, Joint)]) -> Bvh {
    let old = &bvh.skeleton.joints;
    let total = keep.len() + insert.len();
    let mut new_of_old = vec![usize::MAX; old.len()];
    let mut slots: Vec<Option<usize>> = Vec::with_capacity(total); // old index or added
    let mut ins = insert.iter().peekable();
    let mut kept = keep.iter().peekable();
    while slots.len() < total {
        if ins.peek().is_some_and(|(at, _)| *at == slots.len()) || kept.peek().is_none() {
            ins.next();
            slots.push(None);
        } else if let Some(&o) = kept.next() {
            new_of_old[o] = slots.len();
            slots.push(Some(o));
        }
    }
    let mut added = insert.iter().map(|(_, j)| j);
    let mut joints = Vec::with_capacity(total);
    let mut columns: Vec<Option<usize>> = Vec::new();
    for slot in &slots {
        let mut j = match slot {
            Some(o) => {
                let mut j = old[*o].clone();
                j.parent = j.parent.map(|p| new_of_old[p]);
                columns.extend((0..j.channels.len()).map(|c| Some(old[*o].first_channel + c)));
                j
            }
            None => {
                let j = added.next().cloned().unwrap_or_else(|| old[0].clone());
                columns.extend(std::iter::repeat_n(None, j.channels.len()));
                j
            }
        };
        j.first_channel = columns.len() - j.channels.len();
        joints.push(j);
    }
    let m = &bvh.motion;
    let mut values = Vec::with_capacity(m.num_frames * columns.len());
    for f in 0..m.num_frames {
        let row = m.frame(f);
        values.extend(columns.iter().map(|c| c.map_or(0.0, |c| row[c])));
    }
    Bvh {
        skeleton: Skeleton { joints },
        motion: Motion {
            frame_time: m.frame_time,
            num_frames: m.num_frames,
            channels_per_frame: columns.len(),
            values,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::humanoid_skeleton;

    /// The generator's skeleton with every channel of frame f set to f·1000 + channel.
    fn numbered(frames: usize) -> Bvh {
        let skeleton = humanoid_skeleton();
        let width = skeleton.num_channels();
        let values = (0..frames * width)
            .map(|k| ((k / width) * 1000 + k % width) as f32)
            .collect();
        Bvh {
            skeleton,
            motion: Motion {
                frame_time: 1.0 / 30.0,
                num_frames: frames,
                channels_per_frame: width,
                values,
            },
        }
    }

    #[test]
    fn removing_and_adding_back_a_finger_restores_the_hierarchy() {
        let bvh = numbered(3);
        let s = &bvh.skeleton;
        let index1 = s.find("RightHandIndex1").unwrap();
        let chain = [index1, index1 + 1, index1 + 2];
        let cut = remove_subtrees(&bvh, &[index1]).unwrap();
        assert_eq!(cut.skeleton.joints.len(), s.joints.len() - 3);
        assert!(cut.skeleton.find("RightHandIndex2").is_none());
        cut.validate().unwrap();
        // Every kept channel keeps its values, found by joint name.
        for j in &cut.skeleton.joints {
            let o = &s.joints[s.find(&j.name).unwrap()];
            for f in 0..3 {
                let got = &cut.motion.frame(f)[j.first_channel..j.first_channel + j.channels.len()];
                let want =
                    &bvh.motion.frame(f)[o.first_channel..o.first_channel + o.channels.len()];
                assert_eq!(got, want, "{}", j.name);
            }
        }
        let added: Vec<NewJoint> = chain
            .iter()
            .enumerate()
            .map(|(k, &j)| NewJoint {
                name: s.joints[j].name.clone(),
                parent: k.checked_sub(1),
                offset: s.joints[j].offset,
                channels: s.joints[j].channels.clone(),
                end_site: s.joints[j].end_site,
            })
            .collect();
        let hand = cut.skeleton.find("RightHand").unwrap();
        let (back, at) = insert_subtree(&cut, hand, &added).unwrap();
        back.validate().unwrap();
        // After the hand's last descendant (the little finger), so not where it was; the
        // written file lists joints in this order and reads back the same.
        assert_eq!(at.len(), 3);
        assert_eq!(back.skeleton.joints[at[0]].parent, Some(hand));
        assert_eq!(back.skeleton.joints[at[2]].parent, Some(at[1]));
        assert_eq!(
            back.skeleton.joints[at[2]].end_site,
            s.joints[chain[2]].end_site
        );
        assert!(back.skeleton.joints[at[0] - 1]
            .name
            .starts_with("RightHandPinky"));
        for f in 0..3 {
            for k in at.iter().flat_map(|&j| {
                let j = &back.skeleton.joints[j];
                j.first_channel..j.first_channel + j.channels.len()
            }) {
                assert_eq!(back.motion.frame(f)[k], 0.0);
            }
        }
        let text = crate::mocap::bvh_to_string(&back, &Default::default()).unwrap();
        let reread = crate::mocap::parse_bvh(text.as_bytes()).unwrap();
        assert_eq!(reread, back);
    }

    #[test]
    fn bad_edits_are_refused() {
        let bvh = numbered(1);
        assert!(matches!(
            remove_subtrees(&bvh, &[999]),
            Err(EditError::NoJoint { index: 999, .. })
        ));
        let joint = |name: &str, parent| NewJoint {
            name: name.into(),
            parent,
            offset: Vec3::X,
            channels: vec![Channel::Zrotation],
            end_site: None,
        };
        let err = insert_subtree(&bvh, 0, &[joint("Spine", None)]).unwrap_err();
        assert_eq!(err, EditError::DuplicateName("Spine".into()));
        let err = insert_subtree(&bvh, 0, &[joint("A", Some(0))]).unwrap_err();
        assert!(matches!(err, EditError::BadParent { .. }));
    }
}
