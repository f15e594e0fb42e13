//! Finger rotations written into a capture's channels: each joint's rotation channels in its
//! own order, kept continuous from frame to frame; every other channel is left as it was.
use super::SynthError;
use crate::mocap::fk::{quat_to_euler_near, EulerOrder};
use crate::mocap::hand::HandMap;
use crate::mocap::{Bvh, Joint};
use crate::motion::fingers::{finger_joint_indices, HandLayout};
use glam::Quat;

/// How a joint's rotation channels take a rotation, worked out once per joint. Three
/// channels about three axes are exact; one channel gets the twist of the rotation about its
/// axis; two get the first two angles of the three-axis order that ends with the missing
/// axis (exact when the rotation has no part about it).
#[derive(Clone, Copy)]
enum Channels {
    None,
    Twist(usize),
    Two(EulerOrder),
    Three(EulerOrder),
}

impl Channels {
    fn of(joint: &Joint) -> Result<Channels, SynthError> {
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
        Ok(match axes.as_slice() {
            [] => Channels::None,
            [a] => Channels::Twist(*a),
            [a, b] if a != b => Channels::Two(
                EulerOrder::ALL
                    .into_iter()
                    .find(|o| o.axes() == [*a, *b, 3 - a - b])
                    .ok_or_else(unsupported)?,
            ),
            _ => {
                Channels::Three(EulerOrder::from_channels(&joint.channels).ok_or_else(unsupported)?)
            }
        })
    }

    /// The angles (degrees) in the order the channels list them, nearest `near`, and how
    /// many there are.
    fn angles(self, q: Quat, near: [f32; 3]) -> ([f32; 3], usize) {
        match self {
            Channels::None => ([0.0; 3], 0),
            Channels::Twist(a) => {
                let twist = 2.0 * q.xyz()[a].atan2(q.w).to_degrees();
                (
                    [
                        twist - 360.0 * ((twist - near[0]) / 360.0).round(),
                        0.0,
                        0.0,
                    ],
                    1,
                )
            }
            Channels::Two(order) => (quat_to_euler_near(order, q, [near[0], near[1], 0.0]), 2),
            Channels::Three(order) => (quat_to_euler_near(order, q, near), 3),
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
        let joint = &bvh.skeleton.joints[j];
        let plan = Channels::of(joint)?;
        let slots: Vec<usize> = (0..joint.channels.len())
            .filter(|&c| joint.channels[c].is_rotation())
            .map(|c| joint.first_channel + c)
            .collect();
        // The first frame is written near the input's own angles (zero for added joints).
        let mut near = [0.0f32; 3];
        for (n, &c) in near.iter_mut().zip(&slots) {
            *n = bvh.motion.values.get(c).copied().unwrap_or(0.0);
        }
        for f in 0..frames {
            let (angles, count) = plan.angles(rotations[f * joints.len() + k], near);
            for (&c, &a) in slots.iter().zip(&angles[..count]) {
                bvh.motion.values[f * width + c] = a;
            }
            near = angles;
        }
    }
    Ok(())
}
