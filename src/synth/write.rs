//! Finger rotations written into a capture's channels: each joint's rotation channels in its
//! own order, kept continuous from frame to frame; every other channel is left as it was.
use super::SynthError;
use crate::mocap::fk::{quat_to_euler_near, EulerOrder};
use crate::mocap::hand::HandMap;
use crate::mocap::{Bvh, Joint};
use crate::motion::fingers::{finger_joint_indices, HandLayout};
use glam::Quat;

/// The angles (degrees) for `joint`'s rotation channels, in the order listed, nearest
/// `near`. Three channels about three axes are exact; one channel gets the twist of `q`
/// about its axis; two get the first two angles of the three-axis order that ends with the
/// missing axis (exact when the rotation has no part about it).
fn channel_angles(joint: &Joint, q: Quat, near: &[f32]) -> Result<Vec<f32>, SynthError> {
    let axes: Vec<usize> = joint
        .channels
        .iter()
        .filter(|c| c.is_rotation())
        .map(|c| c.axis())
        .collect();
    let unsupported = || SynthError::RotationChannels {
        joint: joint.name.clone(),
        count: axes.len(),
    };
    match axes.as_slice() {
        [] => Ok(Vec::new()),
        [a] => {
            let v = q.xyz();
            let twist = 2.0 * v[*a].atan2(q.w).to_degrees();
            Ok(vec![twist - 360.0 * ((twist - near[0]) / 360.0).round()])
        }
        [a, b] if a != b => {
            let c = 3 - a - b;
            let order = EulerOrder::ALL
                .into_iter()
                .find(|o| o.axes() == [*a, *b, c])
                .ok_or_else(unsupported)?;
            let e = quat_to_euler_near(order, q, [near[0], near[1], 0.0]);
            Ok(vec![e[0], e[1]])
        }
        _ => {
            let order = EulerOrder::from_channels(&joint.channels).ok_or_else(unsupported)?;
            Ok(quat_to_euler_near(order, q, [near[0], near[1], near[2]]).to_vec())
        }
    }
}

/// Writes `rotations` (`frames × joints` local rotations in `layout`, which must be the
/// layout of `map` in `bvh`: [`HandLayout::of`]) into the finger joints' rotation channels.
pub fn write_rotations(
    bvh: &mut Bvh,
    map: &HandMap,
    layout: &HandLayout,
    rotations: &[Quat],
) -> Result<(), SynthError> {
    let joints = finger_joint_indices(&bvh.skeleton, map);
    let frames = bvh.motion.num_frames;
    if joints.len() != layout.joints.len() || rotations.len() != frames * joints.len() {
        return Err(SynthError::RotationCount {
            side: map.side(),
            expected: frames * joints.len(),
            found: rotations.len(),
        });
    }
    let width = bvh.motion.channels_per_frame;
    for (k, &j) in joints.iter().enumerate() {
        let joint = bvh.skeleton.joints[j].clone();
        let slots: Vec<usize> = (0..joint.channels.len())
            .filter(|&c| joint.channels[c].is_rotation())
            .map(|c| joint.first_channel + c)
            .collect();
        // The first frame is written near the input's own angles (zero for added joints).
        let mut near: Vec<f32> = slots
            .iter()
            .map(|&c| bvh.motion.values.get(c).copied().unwrap_or(0.0))
            .collect();
        near.resize(3, 0.0);
        for f in 0..frames {
            let angles = channel_angles(&joint, rotations[f * joints.len() + k], &near)?;
            for (&c, &a) in slots.iter().zip(&angles) {
                bvh.motion.values[f * width + c] = a;
            }
            near[..angles.len()].copy_from_slice(&angles);
        }
    }
    Ok(())
}
