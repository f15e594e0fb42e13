//! Hands for a rig that has none: the finger joints of a library hand layout added under the
//! input's wrist, sized to its forearm, turned to continue it, named in the input's naming
//! convention, with rotation channels in the order its wrist uses and End Sites at the tips.
use super::SynthError;
use crate::mocap::fk::EulerOrder;
use crate::mocap::hand::{Convention, HandMap, HandPart, HandSide, Hands};
use crate::mocap::{insert_subtree, Bvh, NewJoint, Skeleton};
use crate::motion::fingers::{rest_vector, HandLayout};
use glam::{Quat, Vec3};

/// A typical hand is 0.72 of its forearm (wrist to elbow) long; used only for library
/// layouts stored before they recorded their forearm.
const HAND_PER_FOREARM: f32 = 0.72;

/// Finger words as most conventions spell them, in [`HandPart::FINGERS`] order.
const WORDS: [&str; 5] = ["Thumb", "Index", "Middle", "Ring", "Pinky"];

/// The name a finger joint gets in `convention`, for a hand whose wrist is `wrist`:
/// `rank` counts from 0 at the hand (names count from 1), e.g. Mixamo's
/// `mixamorig:LeftHandIndex1`, HumanIK's `LeftHandIndex1`, Unreal's `index_01_l`.
pub fn finger_joint_name(
    convention: Convention,
    wrist: &str,
    side: HandSide,
    part: HandPart,
    rank: u8,
) -> String {
    let n = rank as usize + 1;
    let finger = |lower: bool, mid: &str| {
        let w = match part {
            HandPart::Palm => "Palm",
            HandPart::Middle => mid,
            p => WORDS[p.index()],
        };
        if lower {
            w.to_lowercase()
        } else {
            w.to_string()
        }
    };
    let strip = |suffix: &str| wrist.strip_suffix(suffix).unwrap_or(wrist).to_string();
    // `_l`, `.L`: the side marker at the end of the wrist's name.
    let last_chars = |n: usize| -> String {
        let chars: Vec<char> = wrist.chars().collect();
        chars[chars.len().saturating_sub(n)..].iter().collect()
    };
    match convention {
        Convention::HumanIk | Convention::Mixamo | Convention::PerceptionNeuron => {
            format!("{wrist}{}{n}", finger(false, "Middle"))
        }
        // `RightWrist` → `RightHandThumb1`.
        Convention::Vicon => format!("{}Hand{}{n}", strip("Wrist"), finger(false, "Middle")),
        // `Bip01 L Hand` → `Bip01 L Finger0` (thumb), `Bip01 L Finger01`, `Bip01 L Finger02`.
        Convention::Biped | Convention::Motive => {
            let base = strip("Hand");
            let base = base.strip_suffix("Wrist").unwrap_or(&base).to_string();
            match part {
                HandPart::Palm => format!("{base}Palm{n}"),
                p if rank == 0 => format!("{base}Finger{}", p.index()),
                p => format!("{base}Finger{}{rank}", p.index()),
            }
        }
        // `left_wrist` → `left_index1`.
        Convention::SmplX => format!("{}_{}{n}", side.name(), finger(true, "Middle")),
        // `hand_l` → `index_01_l`.
        Convention::Unreal => {
            format!("{}_{n:02}{}", finger(true, "Middle"), last_chars(2))
        }
        // `DEF-hand.L` → `DEF-thumb.01.L`, `DEF-f_index.01.L`, `DEF-palm.01.L`.
        Convention::Rigify => {
            let suffix = last_chars(2);
            let prefix = if wrist.starts_with("DEF-") {
                "DEF-"
            } else {
                ""
            };
            match part {
                HandPart::Thumb | HandPart::Palm => {
                    format!("{prefix}{}.{n:02}{suffix}", finger(true, "Middle"))
                }
                _ => format!("{prefix}f_{}.{n:02}{suffix}", finger(true, "Middle")),
            }
        }
        // `lHand` → `lIndex1`, `lMid1`, `lCarpal1`.
        Convention::Daz => {
            let l: String = wrist.chars().take(1).collect();
            match part {
                HandPart::Palm => format!("{l}Carpal{n}"),
                _ => format!("{l}{}{n}", finger(false, "Mid")),
            }
        }
        Convention::Generic | Convention::Geometry | Convention::File => {
            format!("{wrist}_{}{n}", finger(false, "Middle"))
        }
    }
}

/// The rotation order added joints get: the wrist's, else the most common three-axis order
/// among the skeleton's joints, else ZXY.
fn channel_order(skeleton: &Skeleton, wrist: usize) -> EulerOrder {
    if let Some(o) = EulerOrder::of_joint(&skeleton.joints[wrist]) {
        return o;
    }
    let mut counts = [0usize; 6];
    for j in &skeleton.joints {
        if let Some(o) = EulerOrder::of_joint(j) {
            counts[EulerOrder::ALL.iter().position(|&x| x == o).unwrap_or(0)] += 1;
        }
    }
    match counts.iter().enumerate().max_by_key(|&(_, &c)| c) {
        Some((i, &c)) if c > 0 => EulerOrder::ALL[i],
        _ => EulerOrder::Zxy,
    }
}

/// The forearm → wrist vector of a mapped hand at rest (the wrist's own offset when the map
/// names no forearm).
fn forearm_vector(skeleton: &Skeleton, map: &HandMap) -> Vec3 {
    match map.forearm() {
        Some(f) => rest_vector(skeleton, f, map.wrist()),
        None => skeleton.joints[map.wrist()].offset,
    }
}

/// `bvh` with the joints of `layout` added below the `side` wrist of `hands` (which must
/// have no finger joints), and the hand maps of the new skeleton (the other hand's joints
/// renumbered). The added hand is `layout`'s scaled by forearm length and turned by the
/// shortest rotation from the library's forearm direction to the input's, so that it
/// continues the input's forearm as the library's hand continues its own; its channels are
/// zero (the rest pose) until finger motion is written into them.
pub fn add_hand(
    bvh: &Bvh,
    hands: &Hands,
    side: HandSide,
    layout: &HandLayout,
) -> Result<(Bvh, Hands), SynthError> {
    let map = hands.get(side).ok_or(SynthError::NoHand(side))?;
    let skeleton = &bvh.skeleton;
    let arm = forearm_vector(skeleton, map);
    let library_arm = layout.forearm.map(Vec3::from).unwrap_or_else(|| {
        // Old layouts: forward along the knuckles, a typical forearm's length.
        crate::motion::retarget::hand_frame(layout)
            * Vec3::X
            * (layout.hand_length() / HAND_PER_FOREARM)
    });
    let (scale, turn) = match (arm.try_normalize(), library_arm.try_normalize()) {
        (Some(a), Some(l)) => (
            arm.length() / library_arm.length(),
            Quat::from_rotation_arc(l, a),
        ),
        _ => (1.0, Quat::IDENTITY),
    };
    let wrist_name = &skeleton.joints[map.wrist()].name;
    let order = channel_order(skeleton, map.wrist());
    let parents = layout.parents();
    let bones = layout.bones();
    let place = |v: Vec3| turn * (v * scale);
    // Parent-first, so each added joint names an earlier one as its parent.
    let sequence = layout.parent_first_order();
    let position = |j: usize| sequence.iter().position(|&k| k == j);
    let added: Vec<NewJoint> = sequence
        .iter()
        .map(|&j| {
            let joint = &layout.joints[j];
            let leaf = !parents.contains(&Some(j));
            NewJoint {
                name: finger_joint_name(map.convention(), wrist_name, side, joint.part, joint.rank),
                parent: parents[j].and_then(position),
                offset: place(Vec3::from(joint.offset)),
                channels: order.channels().to_vec(),
                end_site: leaf.then(|| place(bones[j])),
            }
        })
        .collect();
    let (out, index_of) = insert_subtree(bvh, map.wrist(), &added)?;
    let at = index_of
        .iter()
        .copied()
        .min()
        .unwrap_or(out.skeleton.joints.len());
    let shift = |i: usize| if i >= at { i + added.len() } else { i };
    let remap = |m: &HandMap, extra: Option<[Vec<usize>; 6]>| {
        let parts = extra.unwrap_or_else(|| {
            m.parts()
                .clone()
                .map(|p| p.into_iter().map(shift).collect())
        });
        HandMap::new(
            &out.skeleton,
            m.side(),
            shift(m.wrist()),
            m.forearm().map(shift),
            parts,
        )
        .map(|n| n.with_convention(m.convention()))
    };
    let mut ranked: Vec<(u8, usize, HandPart)> = sequence
        .iter()
        .zip(&index_of)
        .map(|(&j, &i)| (layout.joints[j].rank, i, layout.joints[j].part))
        .collect();
    ranked.sort();
    let mut parts: [Vec<usize>; 6] = Default::default();
    for (_, i, part) in ranked {
        parts[part.index()].push(i);
    }
    let mut new_hands = Hands::default();
    for s in HandSide::ALL {
        let Some(m) = hands.get(s) else { continue };
        let remapped = if s == side {
            remap(m, Some(parts.clone()))?
        } else {
            remap(m, None)?
        };
        match s {
            HandSide::Left => new_hands.left = Some(remapped),
            HandSide::Right => new_hands.right = Some(remapped),
        }
    }
    Ok((out, new_hands))
}
