//! The generator's humanoid: 51 joints with HumanIK/MotionBuilder names, adult proportions in
//! centimetres, a T-pose rest (arms along ±X, palms down, facing +Z, Y up) and the channel
//! order of each joint. Left and right are exact mirror images through the YZ plane.
use crate::mocap::{Channel, Joint, Skeleton};
use glam::Vec3;

/// Which side of the body a limb is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// The prefix of the side's joint names ("Left" / "Right").
    pub fn prefix(self) -> &'static str {
        match self {
            Side::Left => "Left",
            Side::Right => "Right",
        }
    }

    /// +1 for left (the character's left is +X), −1 for right.
    pub fn x_sign(self) -> f32 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }
}

/// The five digits, in the order their chains appear under each hand.
pub const DIGITS: [&str; 5] = ["Thumb", "Index", "Middle", "Ring", "Pinky"];

/// Height of the root (hips) above the floor in the rest pose, in cm.
pub const HIPS_HEIGHT: f32 = 100.0;
/// Shoulder (glenohumeral) joint to elbow, cm.
pub const UPPER_ARM: f32 = 32.0;
/// Elbow to wrist, cm.
pub const FOREARM: f32 = 27.0;

// Channel orders. Spine, head and legs use MotionBuilder's usual ZXY. The arm chain uses
// ZYX: there the forearm's roll (pronation/supination, up to ±90°) sits last, so it never
// meets gimbal lock, and the elbow hinge, wrist flexion and clavicle elevation each live in
// one channel. Fingers use YZX: abduction about the palm normal first, then flexion about the
// abducted finger's own axis, which is the anatomical order at the knuckle.
const ZXY: [Channel; 3] = [Channel::Zrotation, Channel::Xrotation, Channel::Yrotation];
pub(crate) const ZYX: [Channel; 3] = [Channel::Zrotation, Channel::Yrotation, Channel::Xrotation];
pub(crate) const YZX: [Channel; 3] = [Channel::Yrotation, Channel::Zrotation, Channel::Xrotation];

/// Rest geometry of one left-hand digit: knuckle offset from the wrist, then the three bone
/// vectors (to the second joint, the third joint and the tip), all in T-pose axes
/// (+X distal, −Y palmar, +Z towards the thumb).
struct DigitGeometry {
    base: [f32; 3],
    bones: [[f32; 3]; 3],
}

/// A thumb bone along `dir`, `len` long, each component rounded to 0.01 cm: the files
/// print offsets with two decimals, and the skeleton in memory must be exactly what a reader
/// gets back from them.
fn thumb_bone(dir: [f32; 3], len: f32) -> [f32; 3] {
    let d = Vec3::from(dir).normalize() * len;
    d.to_array()
        .map(|x| ((x as f64 * 100.0).round() / 100.0) as f32)
}

fn digit_geometry(digit: usize) -> DigitGeometry {
    // Phalanx lengths of a medium adult hand (proximal, middle, distal to the pad's tip):
    // index 8.6 cm, middle 9.7, ring 9.2, little 7.4; the thumb from its carpometacarpal
    // joint 9.8 cm. Knuckles sit about 9 cm distal of the wrist joint.
    match digit {
        0 => DigitGeometry {
            base: [2.5, -1.0, 2.6],
            bones: [
                thumb_bone([0.55, -0.35, 0.76], 4.0),
                thumb_bone([0.70, -0.25, 0.67], 3.2),
                thumb_bone([0.80, -0.20, 0.57], 2.6),
            ],
        },
        1 => DigitGeometry {
            base: [9.3, 0.2, 2.3],
            bones: [[4.0, 0.0, 0.0], [2.4, 0.0, 0.0], [2.2, 0.0, 0.0]],
        },
        2 => DigitGeometry {
            base: [9.5, 0.3, 0.4],
            bones: [[4.5, 0.0, 0.0], [2.8, 0.0, 0.0], [2.4, 0.0, 0.0]],
        },
        3 => DigitGeometry {
            base: [9.0, 0.0, -1.4],
            bones: [[4.2, 0.0, 0.0], [2.7, 0.0, 0.0], [2.3, 0.0, 0.0]],
        },
        _ => DigitGeometry {
            base: [8.2, -0.4, -3.1],
            bones: [[3.4, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
        },
    }
}

/// Rest offset of a digit joint on the *left* hand: `segment` 0 is the knuckle (offset from
/// the wrist), 1 and 2 the following joints, 3 the End Site.
pub(crate) fn left_digit_offset(digit: usize, segment: usize) -> Vec3 {
    let g = digit_geometry(digit);
    match segment {
        0 => Vec3::from(g.base),
        s => Vec3::from(g.bones[(s - 1).min(2)]),
    }
}

/// Mirrors a left-side vector to the right side.
fn mirror(v: Vec3, side: Side) -> Vec3 {
    Vec3::new(v.x * side.x_sign(), v.y, v.z)
}

struct Builder {
    joints: Vec<Joint>,
    next_channel: usize,
}

impl Builder {
    fn add(
        &mut self,
        name: String,
        parent: Option<usize>,
        offset: Vec3,
        channels: &[Channel],
    ) -> usize {
        let index = self.joints.len();
        self.joints.push(Joint {
            name,
            parent,
            offset,
            channels: channels.to_vec(),
            first_channel: self.next_channel,
            end_site: None,
        });
        self.next_channel += channels.len();
        index
    }

    fn end(&mut self, joint: usize, offset: Vec3) {
        self.joints[joint].end_site = Some(offset);
    }
}

/// The generator's skeleton: Hips (root, 6 channels), Spine, Spine1, Neck, Head; per side
/// Shoulder, Arm, ForeArm, Hand and three joints for each of the five digits; per side
/// UpLeg, Leg, Foot, ToeBase. 51 joints, names as HumanIK/MotionBuilder writes them.
///
/// Rest pose (all rotations zero): a T-pose facing +Z, Y up, palms down, thumbs forward.
/// Shoulder to wrist is 59 cm, the hips are 100 cm above the floor, the head's top 173 cm.
pub fn humanoid_skeleton() -> Skeleton {
    let mut b = Builder {
        joints: Vec::with_capacity(51),
        next_channel: 0,
    };
    let root_channels = [
        Channel::Xposition,
        Channel::Yposition,
        Channel::Zposition,
        Channel::Zrotation,
        Channel::Xrotation,
        Channel::Yrotation,
    ];
    let hips = b.add(
        "Hips".into(),
        None,
        Vec3::new(0.0, HIPS_HEIGHT, 0.0),
        &root_channels,
    );
    let spine = b.add("Spine".into(), Some(hips), Vec3::new(0.0, 9.0, -0.5), &ZXY);
    let chest = b.add(
        "Spine1".into(),
        Some(spine),
        Vec3::new(0.0, 12.0, 0.5),
        &ZXY,
    );
    let neck = b.add("Neck".into(), Some(chest), Vec3::new(0.0, 25.0, -1.0), &ZXY);
    let head = b.add("Head".into(), Some(neck), Vec3::new(0.0, 10.0, 1.5), &ZXY);
    b.end(head, Vec3::new(0.0, 17.0, 0.5));

    for side in Side::BOTH {
        let p = side.prefix();
        let clav = b.add(
            format!("{p}Shoulder"),
            Some(chest),
            mirror(Vec3::new(3.5, 20.0, -1.0), side),
            &ZYX,
        );
        let arm = b.add(
            format!("{p}Arm"),
            Some(clav),
            mirror(Vec3::new(14.5, 1.0, -1.5), side),
            &ZYX,
        );
        let fore = b.add(
            format!("{p}ForeArm"),
            Some(arm),
            mirror(Vec3::new(UPPER_ARM, 0.0, 0.0), side),
            &ZYX,
        );
        let hand = b.add(
            format!("{p}Hand"),
            Some(fore),
            mirror(Vec3::new(FOREARM, 0.0, 0.0), side),
            &ZYX,
        );
        for (d, digit) in DIGITS.iter().enumerate() {
            let mut parent = hand;
            for seg in 0..3 {
                parent = b.add(
                    format!("{p}Hand{digit}{}", seg + 1),
                    Some(parent),
                    mirror(left_digit_offset(d, seg), side),
                    &YZX,
                );
            }
            b.end(parent, mirror(left_digit_offset(d, 3), side));
        }
    }

    for side in Side::BOTH {
        let p = side.prefix();
        let up = b.add(
            format!("{p}UpLeg"),
            Some(hips),
            mirror(Vec3::new(9.0, -6.0, 0.5), side),
            &ZXY,
        );
        let leg = b.add(
            format!("{p}Leg"),
            Some(up),
            Vec3::new(0.0, -44.0, 0.5),
            &ZXY,
        );
        let foot = b.add(
            format!("{p}Foot"),
            Some(leg),
            Vec3::new(0.0, -43.0, -1.0),
            &ZXY,
        );
        let toe = b.add(
            format!("{p}ToeBase"),
            Some(foot),
            Vec3::new(0.0, -6.5, 12.5),
            &ZXY,
        );
        b.end(toe, Vec3::new(0.0, 0.0, 6.0));
    }
    Skeleton { joints: b.joints }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_survive_two_decimal_text() {
        for j in &humanoid_skeleton().joints {
            for v in std::iter::once(j.offset).chain(j.end_site) {
                for x in v.to_array() {
                    let back: f32 = format!("{x:.2}").parse().expect("number");
                    assert_eq!(back.to_bits(), x.to_bits(), "{} offset {x}", j.name);
                }
            }
        }
    }
}
