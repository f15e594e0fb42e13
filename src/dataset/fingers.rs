//! Hand poses: anatomical joint angles for the five digits, the characteristic shapes of the
//! gesture types, joint limits, a small thumb IK (for the OK ring and the pinch), and the
//! conversion to the BVH channels of either hand.
use super::curves::soft_limit;
use super::ik::{mirror_angles, quat_to_angles};
use super::skeleton::{left_digit_offset, YZX};
use glam::{DQuat, DVec3};

/// A hand pose in anatomical angles (degrees), for either hand.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandPose {
    /// Index, middle, ring, little finger: knuckle flexion, knuckle abduction (positive
    /// towards the thumb), middle-joint flexion, end-joint flexion.
    pub fingers: [[f64; 4]; 4],
    /// Thumb: carpometacarpal flexion (across the palm), palmar abduction (away from the
    /// palm), opposition roll, metacarpophalangeal flexion, interphalangeal flexion.
    pub thumb: [f64; 5],
}

/// Ranges the generator keeps each finger angle in (degrees): knuckle flexion allows a
/// little hyperextension, abduction stays small, the middle joints only flex.
pub const FINGER_LIMITS: [(f64, f64); 4] =
    [(-20.0, 90.0), (-22.0, 20.0), (0.0, 105.0), (-5.0, 80.0)];
/// Ranges for the thumb's five angles (degrees).
pub const THUMB_LIMITS: [(f64, f64); 5] = [
    (-20.0, 55.0),
    (-10.0, 60.0),
    (-10.0, 35.0),
    (-10.0, 60.0),
    (-15.0, 80.0),
];

impl HandPose {
    pub fn lerp(&self, other: &HandPose, s: f64) -> HandPose {
        let mut out = *self;
        for (f, o) in out.fingers.iter_mut().zip(&other.fingers) {
            for (a, b) in f.iter_mut().zip(o) {
                *a += (b - *a) * s;
            }
        }
        for (a, b) in out.thumb.iter_mut().zip(&other.thumb) {
            *a += (b - *a) * s;
        }
        out
    }

    /// Adds `delta` angle by angle.
    pub fn offset(&self, delta: &HandPose) -> HandPose {
        let mut out = *self;
        for (f, d) in out.fingers.iter_mut().zip(&delta.fingers) {
            for (a, b) in f.iter_mut().zip(d) {
                *a += b;
            }
        }
        for (a, b) in out.thumb.iter_mut().zip(&delta.thumb) {
            *a += b;
        }
        out
    }

    /// Every angle pulled into its range ([`FINGER_LIMITS`], [`THUMB_LIMITS`]).
    pub fn clamped(&self) -> HandPose {
        let mut out = *self;
        for f in out.fingers.iter_mut() {
            for (a, (lo, hi)) in f.iter_mut().zip(FINGER_LIMITS) {
                *a = a.clamp(lo, hi);
            }
        }
        for (a, (lo, hi)) in out.thumb.iter_mut().zip(THUMB_LIMITS) {
            *a = a.clamp(lo, hi);
        }
        out
    }

    /// Every angle kept inside its range by a soft limit (smooth near the ends): for
    /// per-frame poses, where a hard clamp would put a kink into the motion.
    pub fn limited(&self) -> HandPose {
        let mut out = *self;
        for f in out.fingers.iter_mut() {
            for (a, (lo, hi)) in f.iter_mut().zip(FINGER_LIMITS) {
                *a = soft_limit(*a, lo, hi);
            }
        }
        for (a, (lo, hi)) in out.thumb.iter_mut().zip(THUMB_LIMITS) {
            *a = soft_limit(*a, lo, hi);
        }
        out
    }

    pub const ZERO: HandPose = HandPose {
        fingers: [[0.0; 4]; 4],
        thumb: [0.0; 5],
    };
}

/// The characteristic hand shapes. Thumb angles of [`Shape::Ok`] and [`Shape::Pinch`] are
/// solved by [`close_thumb_on_index`] so that the tips really meet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shape {
    /// Hanging at rest: a soft curl growing towards the little finger.
    Relaxed,
    /// Index straight, the others folded, the thumb over the middle finger.
    Point,
    /// Flat hand, fingers together.
    Flat,
    /// Flat with the fingers fanned: palm presentation.
    FlatOpen,
    /// Wide open: every finger spread, knuckles slightly hyperextended.
    Spread,
    /// Spread but soft: the shrug's open palms.
    SpreadRelaxed,
    /// Fingers curled as around a knob: turn.
    Curl,
    /// Index and thumb nearly touching, the others tucked: small.
    Pinch,
    /// Thumb–index ring, the other three fingers extended and fanned.
    Ok,
    /// Beckoning: the fingers hooked.
    Hook,
}

const fn f(mcp: f64, abd: f64, pip: f64, dip: f64) -> [f64; 4] {
    [mcp, abd, pip, dip]
}

impl Shape {
    /// The shape's pose (before any thumb closure).
    pub fn pose(self) -> HandPose {
        match self {
            Shape::Relaxed => HandPose {
                fingers: [
                    f(18.0, 3.0, 28.0, 14.0),
                    f(22.0, 0.0, 33.0, 16.0),
                    f(27.0, -3.0, 38.0, 18.0),
                    f(32.0, -7.0, 40.0, 18.0),
                ],
                thumb: [8.0, 22.0, 5.0, 14.0, 14.0],
            },
            Shape::Point => HandPose {
                fingers: [
                    f(2.0, 2.0, 4.0, 3.0),
                    f(82.0, 0.0, 98.0, 52.0),
                    f(85.0, -2.0, 98.0, 52.0),
                    f(86.0, -5.0, 92.0, 48.0),
                ],
                thumb: [38.0, 14.0, 18.0, 32.0, 22.0],
            },
            Shape::Flat => HandPose {
                fingers: [
                    f(3.0, 1.0, 3.0, 2.0),
                    f(3.0, 0.0, 3.0, 2.0),
                    f(4.0, -1.5, 4.0, 2.0),
                    f(5.0, -3.0, 5.0, 3.0),
                ],
                thumb: [-4.0, 8.0, 0.0, 5.0, 5.0],
            },
            Shape::FlatOpen => HandPose {
                fingers: [
                    f(0.0, 8.0, 4.0, 2.0),
                    f(1.0, 1.0, 4.0, 2.0),
                    f(2.0, -6.0, 5.0, 3.0),
                    f(3.0, -12.0, 6.0, 3.0),
                ],
                thumb: [-8.0, 28.0, 0.0, 4.0, 4.0],
            },
            Shape::Spread => HandPose {
                fingers: [
                    f(-8.0, 16.0, 3.0, 2.0),
                    f(-6.0, 2.0, 3.0, 2.0),
                    f(-6.0, -10.0, 3.0, 2.0),
                    f(-4.0, -19.0, 4.0, 3.0),
                ],
                thumb: [-12.0, 48.0, 0.0, 0.0, 0.0],
            },
            Shape::SpreadRelaxed => HandPose {
                fingers: [
                    f(10.0, 12.0, 16.0, 8.0),
                    f(13.0, 2.0, 20.0, 10.0),
                    f(16.0, -8.0, 24.0, 12.0),
                    f(19.0, -15.0, 27.0, 12.0),
                ],
                thumb: [-6.0, 38.0, 4.0, 8.0, 8.0],
            },
            Shape::Curl => HandPose {
                fingers: [
                    f(48.0, 0.0, 58.0, 30.0),
                    f(54.0, 0.0, 63.0, 34.0),
                    f(58.0, -2.0, 64.0, 34.0),
                    f(60.0, -5.0, 60.0, 32.0),
                ],
                thumb: [24.0, 20.0, 10.0, 24.0, 20.0],
            },
            Shape::Pinch => HandPose {
                fingers: [
                    f(44.0, 0.0, 52.0, 26.0),
                    f(70.0, 0.0, 84.0, 44.0),
                    f(75.0, -2.0, 84.0, 44.0),
                    f(78.0, -5.0, 80.0, 40.0),
                ],
                thumb: [30.0, 30.0, 15.0, 10.0, 10.0],
            },
            Shape::Ok => HandPose {
                fingers: [
                    f(42.0, 0.0, 58.0, 38.0),
                    f(8.0, 2.0, 12.0, 6.0),
                    f(12.0, -6.0, 15.0, 8.0),
                    f(16.0, -14.0, 18.0, 8.0),
                ],
                thumb: [30.0, 30.0, 15.0, 10.0, 10.0],
            },
            Shape::Hook => HandPose {
                fingers: [
                    f(50.0, 0.0, 75.0, 45.0),
                    f(55.0, 0.0, 78.0, 46.0),
                    f(45.0, -3.0, 65.0, 38.0),
                    f(40.0, -6.0, 58.0, 32.0),
                ],
                thumb: [15.0, 25.0, 8.0, 18.0, 15.0],
            },
        }
    }
}

/// Right-hand rest bone of a digit segment (see [`left_digit_offset`]).
fn right_offset(digit: usize, segment: usize) -> DVec3 {
    let v = left_digit_offset(digit, segment).as_dvec3();
    DVec3::new(-v.x, v.y, v.z)
}

/// Local rotations of the three thumb joints of the right hand, in rest axes (+Y the back
/// of the hand, −X distal, +Z the thumb side).
fn thumb_rotations(t: &[f64; 5]) -> [DQuat; 3] {
    let bone = [right_offset(0, 1), right_offset(0, 2), right_offset(0, 3)].map(|b| b.normalize());
    // Carpometacarpal: flexion turns the thumb about the palm normal towards the little
    // finger; palmar abduction lifts it off the palm plane; the roll turns its pad to face
    // the fingers (opposition).
    let flex = DQuat::from_rotation_y(-t[0].to_radians());
    let abd_axis = bone[0].cross(DVec3::NEG_Y).normalize();
    let abd = DQuat::from_axis_angle(abd_axis, t[1].to_radians());
    let roll = DQuat::from_axis_angle(bone[0], -t[2].to_radians());
    // The phalanges curl the tip towards the palm and the little finger.
    let curl = |b: DVec3| {
        let c = DVec3::new(0.0, -0.6, -0.8);
        let c = (c - b * c.dot(b)).normalize();
        b.cross(c).normalize()
    };
    [
        flex * abd * roll,
        DQuat::from_axis_angle(curl(bone[1]), t[3].to_radians()),
        DQuat::from_axis_angle(curl(bone[2]), t[4].to_radians()),
    ]
}

/// Positions of a chain's joints and tip in the right hand's rest frame (wrist at origin).
fn chain_tip(digit: usize, rotations: &[DQuat; 3]) -> DVec3 {
    let mut pos = right_offset(digit, 0);
    let mut rot = DQuat::IDENTITY;
    for (seg, r) in rotations.iter().enumerate() {
        rot *= *r;
        pos += rot * right_offset(digit, seg + 1);
    }
    pos
}

fn finger_rotations(a: &[f64; 4]) -> [DQuat; 3] {
    [
        DQuat::from_rotation_y(a[1].to_radians()) * DQuat::from_rotation_z(a[0].to_radians()),
        DQuat::from_rotation_z(a[2].to_radians()),
        DQuat::from_rotation_z(a[3].to_radians()),
    ]
}

/// Tip of the thumb in the hand's rest frame (right hand; mirror x for the left).
pub fn thumb_tip(pose: &HandPose) -> DVec3 {
    chain_tip(0, &thumb_rotations(&pose.thumb))
}

/// Tip of finger `finger` (0 index … 3 little) in the hand's rest frame (right hand).
pub fn finger_tip(pose: &HandPose, finger: usize) -> DVec3 {
    chain_tip(finger + 1, &finger_rotations(&pose.fingers[finger.min(3)]))
}

/// Solves the thumb angles so that the thumb tip ends `gap` cm from the index tip, staying
/// close to the pose's own thumb angles and inside [`THUMB_LIMITS`]. Pattern search: slow
/// per call, but it runs once per key pose. Returns the pose and the remaining error (cm).
pub fn close_thumb_on_index(pose: &HandPose, gap: f64) -> (HandPose, f64) {
    let target = finger_tip(pose, 0);
    let prior = pose.thumb;
    let cost = |t: &[f64; 5]| {
        let tip = chain_tip(0, &thumb_rotations(t));
        let miss = (tip - target).length() - gap;
        let reg: f64 = t
            .iter()
            .zip(&prior)
            .map(|(a, b)| ((a - b) / 40.0).powi(2))
            .sum();
        miss * miss + 0.05 * reg
    };
    let mut t = prior;
    let mut best = cost(&t);
    let mut step = 8.0;
    while step > 0.02 {
        let mut improved = false;
        for i in 0..5 {
            for dir in [1.0, -1.0] {
                let mut c = t;
                c[i] = (c[i] + dir * step).clamp(THUMB_LIMITS[i].0, THUMB_LIMITS[i].1);
                let v = cost(&c);
                if v < best {
                    best = v;
                    t = c;
                    improved = true;
                }
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    let out = HandPose { thumb: t, ..*pose };
    let miss = ((thumb_tip(&out) - target).length() - gap).abs();
    (out, miss)
}

/// Channel values of one hand's 15 digit joints, in skeleton order (thumb, index, middle,
/// ring, little; three joints each; YZX channels). `previous` carries the thumb's Euler
/// angles between frames so they stay continuous.
pub fn hand_channels(
    pose: &HandPose,
    left: bool,
    previous: &mut Option<[[f64; 3]; 3]>,
) -> [[f64; 3]; 15] {
    let mut out = [[0.0; 3]; 15];
    let rot = thumb_rotations(&pose.thumb);
    let mut thumb = [[0.0; 3]; 3];
    for (j, q) in rot.iter().enumerate() {
        let prev = previous.map(|p| p[j]);
        // YZX is a valid order, so the conversion cannot fail; identity is a safe fallback.
        thumb[j] = quat_to_angles(*q, &YZX, prev).unwrap_or([0.0; 3]);
    }
    *previous = Some(thumb);
    for (j, a) in thumb.iter().enumerate() {
        out[j] = if left { mirror_angles(*a, &YZX) } else { *a };
    }
    for (finger, a) in pose.fingers.iter().enumerate() {
        let s = if left { -1.0 } else { 1.0 };
        // YZX: [abduction about Y, flexion about Z, 0].
        let base = 3 + finger * 3;
        out[base] = [s * a[1], s * a[0], 0.0];
        out[base + 1] = [0.0, s * a[2], 0.0];
        out[base + 2] = [0.0, s * a[3], 0.0];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::ik::angles_to_quat;

    #[test]
    fn shapes_respect_limits() {
        for shape in [
            Shape::Relaxed,
            Shape::Point,
            Shape::Flat,
            Shape::FlatOpen,
            Shape::Spread,
            Shape::SpreadRelaxed,
            Shape::Curl,
            Shape::Pinch,
            Shape::Ok,
            Shape::Hook,
        ] {
            let p = shape.pose();
            assert_eq!(p, p.clamped(), "{shape:?} leaves its limits");
        }
    }

    #[test]
    fn ok_ring_closes() {
        let (p, miss) = close_thumb_on_index(&Shape::Ok.pose(), 1.3);
        assert!(
            miss < 0.3,
            "thumb misses the index by {miss} cm: {:?}",
            p.thumb
        );
        let d = (thumb_tip(&p) - finger_tip(&p, 0)).length();
        assert!((d - 1.3).abs() < 0.3, "{d}");
        assert_eq!(p, p.clamped());
    }

    #[test]
    fn channels_reproduce_the_rotations() {
        let (p, _) = close_thumb_on_index(&Shape::Ok.pose(), 1.3);
        let mut prev = None;
        let ch = hand_channels(&p, false, &mut prev);
        let rot = thumb_rotations(&p.thumb);
        for j in 0..3 {
            assert!(angles_to_quat(ch[j], &YZX).dot(rot[j]).abs() > 1.0 - 1e-12);
        }
        let fr = finger_rotations(&p.fingers[0]);
        assert!(angles_to_quat(ch[3], &YZX).dot(fr[0]).abs() > 1.0 - 1e-12);
        // The left hand is the mirror image.
        let mut prev_l = None;
        let left = hand_channels(&p, true, &mut prev_l);
        for j in 0..15 {
            assert_eq!(left[j], mirror_angles(ch[j], &YZX));
        }
    }

    #[test]
    fn flexion_curls_towards_the_palm() {
        let flat = Shape::Flat.pose();
        let curled = Shape::Curl.pose();
        for finger in 0..4 {
            // Palm is −Y: a curled fingertip sits lower and closer to the wrist.
            let a = finger_tip(&flat, finger);
            let b = finger_tip(&curled, finger);
            assert!(
                b.y < a.y - 3.0 && b.x > a.x + 2.0,
                "finger {finger}: {a} -> {b}"
            );
        }
    }
}
