//! Analytic two-bone arm IK with a swivel angle, and the conversion of joint rotations to
//! BVH channel angles. Everything is solved for the right arm in the chest (Spine1) frame;
//! the left arm is its mirror image (see [`mirror_angles`]).
use crate::mocap::{Channel, Skeleton};
use glam::{DMat3, DQuat, DVec3, EulerRot};

/// The right arm's rest geometry in the chest frame, read from the skeleton.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmGeometry {
    /// Spine1 → RightShoulder (the clavicle's base).
    pub clavicle: DVec3,
    /// RightShoulder → RightArm (the clavicle bone).
    pub shoulder: DVec3,
    /// RightArm → RightForeArm length.
    pub upper: f64,
    /// RightForeArm → RightHand length.
    pub fore: f64,
}

impl ArmGeometry {
    /// Reads the right arm of `skeleton`; `None` when a joint is missing or the arm is not
    /// laid along −X in the rest pose (the solver's assumption).
    pub fn from_skeleton(skeleton: &Skeleton) -> Option<ArmGeometry> {
        let offset = |name: &str| {
            skeleton
                .find(name)
                .map(|i| skeleton.joints[i].offset.as_dvec3())
        };
        let fore = offset("RightForeArm")?;
        let hand = offset("RightHand")?;
        let along_minus_x = |v: DVec3| v.x < 0.0 && v.y.abs() + v.z.abs() < 1e-6 * v.x.abs();
        if !along_minus_x(fore) || !along_minus_x(hand) {
            return None;
        }
        Some(ArmGeometry {
            clavicle: offset("RightShoulder")?,
            shoulder: offset("RightArm")?,
            upper: fore.length(),
            fore: hand.length(),
        })
    }

    /// The shortest shoulder–wrist distance the solver allows: the elbow flexed to 145°.
    pub fn min_reach(&self) -> f64 {
        let flex = 145f64.to_radians();
        (self.upper * self.upper
            + self.fore * self.fore
            + 2.0 * self.upper * self.fore * flex.cos())
        .sqrt()
    }

    /// The longest: the elbow 8° short of straight, so the hinge plane stays defined.
    pub fn max_reach(&self) -> f64 {
        let flex = 8f64.to_radians();
        (self.upper * self.upper
            + self.fore * self.fore
            + 2.0 * self.upper * self.fore * flex.cos())
        .sqrt()
    }
}

/// What the arm should do, for the right arm in the chest frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmTarget {
    /// Wrist (RightHand joint) position, cm.
    pub wrist: DVec3,
    /// Swivel of the elbow about the shoulder–wrist axis, degrees; 0 lets the elbow hang
    /// back and down, positive lifts it outwards.
    pub swivel: f64,
    /// Clavicle elevation (shrug), degrees.
    pub clavicle_elevation: f64,
    /// Clavicle protraction (shoulder forward), degrees.
    pub clavicle_protraction: f64,
}

/// The solved arm: local rotations of RightShoulder and RightArm, the elbow flexion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmSolution {
    pub clavicle: DQuat,
    pub arm: DQuat,
    /// Elbow flexion, degrees (rotation of RightForeArm about its rest Y axis).
    pub elbow: f64,
    /// True when the target lay outside the reachable shell and was pulled onto it.
    pub clamped: bool,
}

/// The right elbow's rest hinge axis: flexing about +Y swings the forearm forward (+Z).
const HINGE_REST: DVec3 = DVec3::Y;
/// The right arm's rest bone direction.
const BONE_REST: DVec3 = DVec3::NEG_X;

/// Rotation taking the orthonormal frame (a0, b0, a0×b0) to (a, b, a×b).
fn frame_rotation(a0: DVec3, b0: DVec3, a: DVec3, b: DVec3) -> DQuat {
    let from = DMat3::from_cols(a0, b0, a0.cross(b0));
    let to = DMat3::from_cols(a, b, a.cross(b));
    DQuat::from_mat3(&(to * from.transpose())).normalize()
}

/// Solves the right arm for `target` (see [`ArmTarget`]).
pub fn solve_arm(g: &ArmGeometry, target: &ArmTarget) -> ArmSolution {
    let clavicle = DQuat::from_euler(
        EulerRot::ZYX,
        (-target.clavicle_elevation).to_radians(),
        target.clavicle_protraction.to_radians(),
        0.0,
    );
    let shoulder = g.clavicle + clavicle * g.shoulder;
    let to_wrist = target.wrist - shoulder;
    let raw = to_wrist.length();
    let dist = raw.clamp(g.min_reach(), g.max_reach());
    let clamped = dist != raw;
    let axis = if raw > 1e-9 {
        to_wrist / raw
    } else {
        DVec3::NEG_Y
    };

    // The elbow's natural direction at zero swivel: down and a little outwards, turning to
    // point back as the arm comes to hang (where "down" would lie along the arm). The blend
    // is continuous in the axis, so the elbow never flips between frames.
    let hanging = (-axis.y).clamp(0.0, 1.0).powi(2);
    let reference = DVec3::new(-0.25, -1.0, -0.6 * hanging).normalize();
    let mut perp = reference - axis * reference.dot(axis);
    if perp.length() < 1e-6 {
        // Only an arm pointing down, back and out at once gets here; no pose does.
        perp = DVec3::NEG_Z - axis * DVec3::NEG_Z.dot(axis);
    }
    let perp = perp.normalize();
    // Positive swivel turns the elbow outwards: for the right arm, away from +X.
    let phi = target.swivel.to_radians();
    let elbow_dir = perp * phi.cos() - axis.cross(perp) * phi.sin();

    let (l1, l2) = (g.upper, g.fore);
    let cos_a = ((l1 * l1 + dist * dist - l2 * l2) / (2.0 * l1 * dist)).clamp(-1.0, 1.0);
    let sin_a = (1.0 - cos_a * cos_a).sqrt();
    let upper_dir = axis * cos_a + elbow_dir * sin_a;
    let elbow_pos = shoulder + upper_dir * l1;
    let fore_dir = (shoulder + axis * dist - elbow_pos).normalize();
    // u × f = (e × a)·sin(α+β): the hinge normal, defined even for a straight arm.
    let hinge = elbow_dir.cross(axis).normalize();

    let arm_chest = frame_rotation(BONE_REST, HINGE_REST, upper_dir, hinge);
    let elbow = upper_dir
        .cross(fore_dir)
        .dot(hinge)
        .atan2(upper_dir.dot(fore_dir))
        .to_degrees();
    ArmSolution {
        clavicle,
        arm: clavicle.inverse() * arm_chest,
        elbow,
        clamped,
    }
}

/// The wrist position in the chest frame that a solution puts the right hand at (forward
/// kinematics of the chain; the forearm's roll does not move the wrist).
pub fn wrist_position(g: &ArmGeometry, s: &ArmSolution) -> DVec3 {
    let shoulder = g.clavicle + s.clavicle * g.shoulder;
    let arm_chest = s.clavicle * s.arm;
    let elbow = shoulder + arm_chest * (BONE_REST * g.upper);
    let fore = arm_chest * DQuat::from_rotation_y(s.elbow.to_radians());
    elbow + fore * (BONE_REST * g.fore)
}

fn euler_rot(order: &[Channel; 3]) -> Option<EulerRot> {
    use Channel::{Xrotation as X, Yrotation as Y, Zrotation as Z};
    Some(match order {
        [Z, Y, X] => EulerRot::ZYX,
        [Z, X, Y] => EulerRot::ZXY,
        [Y, X, Z] => EulerRot::YXZ,
        [Y, Z, X] => EulerRot::YZX,
        [X, Y, Z] => EulerRot::XYZ,
        [X, Z, Y] => EulerRot::XZY,
        _ => return None,
    })
}

/// Channel angles in degrees, in `order`, whose composition R1·R2·R3 is `q`. Of the two
/// Euler solutions and their 360° shifts, the one nearest `previous` is taken, so a
/// sequence of frames stays continuous. `None` if `order` is not three distinct rotations.
pub fn quat_to_angles(
    q: DQuat,
    order: &[Channel; 3],
    previous: Option<[f64; 3]>,
) -> Option<[f64; 3]> {
    let (a, b, c) = q.to_euler(euler_rot(order)?);
    let base = [a.to_degrees(), b.to_degrees(), c.to_degrees()];
    let Some(prev) = previous else {
        return Some(base);
    };
    let alt = [base[0] + 180.0, 180.0 - base[1], base[2] + 180.0];
    let near = |x: f64, p: f64| x + 360.0 * ((p - x) / 360.0).round();
    let mut best = base;
    let mut best_cost = f64::INFINITY;
    for cand in [base, alt] {
        let shifted = [
            near(cand[0], prev[0]),
            near(cand[1], prev[1]),
            near(cand[2], prev[2]),
        ];
        let cost: f64 = (0..3).map(|i| (shifted[i] - prev[i]).powi(2)).sum();
        if cost < best_cost {
            best_cost = cost;
            best = shifted;
        }
    }
    Some(best)
}

/// The rotation that channel angles (degrees, in `order`) compose to.
pub fn angles_to_quat(angles: [f64; 3], order: &[Channel; 3]) -> DQuat {
    order
        .iter()
        .zip(angles)
        .fold(DQuat::IDENTITY, |q, (c, deg)| {
            let r = deg.to_radians();
            q * match c {
                Channel::Xrotation => DQuat::from_rotation_x(r),
                Channel::Yrotation => DQuat::from_rotation_y(r),
                _ => DQuat::from_rotation_z(r),
            }
        })
}

/// Mirrors right-side channel angles to the left side (reflection through the YZ plane):
/// rotations about Y and Z change sign, rotations about X do not, in any order.
pub fn mirror_angles(angles: [f64; 3], order: &[Channel; 3]) -> [f64; 3] {
    let mut out = angles;
    for (o, c) in out.iter_mut().zip(order) {
        if *c != Channel::Xrotation {
            *o = -*o;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::skeleton::{humanoid_skeleton, YZX, ZYX};
    use crate::rng::Rng;

    fn geometry() -> ArmGeometry {
        ArmGeometry::from_skeleton(&humanoid_skeleton()).expect("arm")
    }

    #[test]
    fn reaches_targets_inside_the_shell() {
        let g = geometry();
        let mut rng = Rng::new(5);
        for _ in 0..500 {
            let t = ArmTarget {
                wrist: DVec3::new(
                    rng.range_f64(-45.0, 10.0),
                    rng.range_f64(-40.0, 30.0),
                    rng.range_f64(-5.0, 45.0),
                ),
                swivel: rng.range_f64(-20.0, 60.0),
                clavicle_elevation: rng.range_f64(-3.0, 12.0),
                clavicle_protraction: rng.range_f64(-5.0, 10.0),
            };
            let s = solve_arm(&g, &t);
            if s.clamped {
                continue;
            }
            let w = wrist_position(&g, &s);
            assert!((w - t.wrist).length() < 1e-9, "{t:?} -> {w}");
            assert!(s.elbow > 7.9 && s.elbow < 145.1, "elbow {}", s.elbow);
        }
    }

    #[test]
    fn hanging_arm_has_elbow_behind_and_palm_inwards() {
        let g = geometry();
        let t = ArmTarget {
            wrist: DVec3::new(-19.5, -37.0, 4.0),
            swivel: 0.0,
            clavicle_elevation: 0.0,
            clavicle_protraction: 0.0,
        };
        let s = solve_arm(&g, &t);
        let arm_chest = s.clavicle * s.arm;
        let elbow = g.clavicle + s.clavicle * g.shoulder + arm_chest * (BONE_REST * g.upper);
        let shoulder = g.clavicle + s.clavicle * g.shoulder;
        // The elbow sits behind the shoulder–wrist line.
        let mid = (shoulder + t.wrist) * 0.5;
        assert!(elbow.z < mid.z - 1.0, "elbow {elbow} mid {mid}");
        // With no forearm roll the palm (rest −Y) faces the thigh, towards +X.
        let fore = arm_chest * DQuat::from_rotation_y(s.elbow.to_radians());
        let palm = fore * DVec3::NEG_Y;
        assert!(palm.x > 0.8, "palm {palm}");
    }

    #[test]
    fn unreachable_targets_are_clamped() {
        let g = geometry();
        let t = ArmTarget {
            wrist: DVec3::new(-17.0, -80.0, 0.0),
            swivel: 0.0,
            clavicle_elevation: 0.0,
            clavicle_protraction: 0.0,
        };
        let s = solve_arm(&g, &t);
        assert!(s.clamped);
        let shoulder = g.clavicle + g.shoulder;
        let d = (wrist_position(&g, &s) - shoulder).length();
        assert!((d - g.max_reach()).abs() < 1e-9);
    }

    #[test]
    fn euler_round_trip_and_continuity() {
        let mut rng = Rng::new(9);
        for order in [ZYX, YZX] {
            for _ in 0..300 {
                let q = DQuat::from_euler(
                    EulerRot::XYZ,
                    rng.range_f64(-3.0, 3.0),
                    rng.range_f64(-1.5, 1.5),
                    rng.range_f64(-3.0, 3.0),
                )
                .normalize();
                let a = quat_to_angles(q, &order, None).expect("order");
                let back = angles_to_quat(a, &order);
                assert!(back.dot(q).abs() > 1.0 - 1e-12, "{order:?} {a:?}");
            }
        }
        // Sweep a rotation through the ZYX singularity's neighbourhood: consecutive angle
        // sets stay close although the canonical solution jumps.
        let mut prev: Option<[f64; 3]> = None;
        for i in 0..=360 {
            let t = i as f64 / 360.0;
            let q = DQuat::from_rotation_z(2.0 * t)
                * DQuat::from_rotation_y(1.2 + 0.5 * t)
                * DQuat::from_rotation_x(3.0 * t);
            let a = quat_to_angles(q, &ZYX, prev).expect("order");
            assert!(angles_to_quat(a, &ZYX).dot(q).abs() > 1.0 - 1e-12);
            if let Some(p) = prev {
                let step: f64 = (0..3).map(|k| (a[k] - p[k]).abs()).fold(0.0, f64::max);
                assert!(step < 5.0, "jump {step} at {i}: {p:?} -> {a:?}");
            }
            prev = Some(a);
        }
    }

    #[test]
    fn mirroring_reflects_the_rotation() {
        // M·R·M with M = diag(-1, 1, 1) is the mirrored rotation.
        let m = DMat3::from_diagonal(DVec3::new(-1.0, 1.0, 1.0));
        for order in [ZYX, YZX] {
            let a = [31.0, -12.0, 47.0];
            let r = DMat3::from_quat(angles_to_quat(a, &order));
            let mirrored = DMat3::from_quat(angles_to_quat(mirror_angles(a, &order), &order));
            assert!((m * r * m - mirrored).abs_diff_eq(DMat3::ZERO, 1e-12));
        }
    }
}
