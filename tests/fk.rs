//! Forward kinematics against poses worked out by hand and against independent f64
//! references: explicit 3×3 rotation matrices multiplied in the listed channel order, and
//! for every FK entry point 4×4 homogeneous matrices built channel by channel.
use fmgpu::mocap::{
    euler_to_quat, global_pose, global_poses, local_transform, quat_to_euler, scale_lengths, Bvh,
    Channel, EulerOrder, FkError, FkOptions, FkPlan, Joint, LengthUnit, Motion, Skeleton,
    Transform,
};
use fmgpu::rng::Rng;
use glam::{Quat, Vec3};

use Channel::{Xposition, Xrotation, Yposition, Yrotation, Zposition, Zrotation};

// ---------------------------------------------------------------------------------------------
// The independent reference: f64 matrices, written from the textbook definitions.

type M3 = [[f64; 3]; 3];
type V3 = [f64; 3];

const I3: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Right-handed rotation about one axis by `deg` degrees (column vectors, R·p).
fn axis_matrix(axis: usize, deg: f64) -> M3 {
    let (s, c) = deg.to_radians().sin_cos();
    match axis {
        0 => [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]],
        1 => [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
        _ => [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
    }
}

fn mul(a: &M3, b: &M3) -> M3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

fn apply(a: &M3, v: V3) -> V3 {
    [0, 1, 2].map(|i| (0..3).map(|k| a[i][k] * v[k]).sum())
}

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn v3(v: Vec3) -> V3 {
    [v.x as f64, v.y as f64, v.z as f64]
}

/// Reference world (rotation, translation) of every joint for one frame.
fn reference_pose(skeleton: &Skeleton, values: &[f32], scale: f64) -> Vec<(M3, V3)> {
    let mut out: Vec<(M3, V3)> = Vec::new();
    for j in &skeleton.joints {
        let mut t = v3(j.offset).map(|x| x * scale);
        let mut r = I3;
        for (k, c) in j.channels.iter().enumerate() {
            let v = values[j.first_channel + k] as f64;
            if c.is_rotation() {
                r = mul(&r, &axis_matrix(c.axis(), v));
            } else {
                t[c.axis()] = v * scale;
            }
        }
        out.push(match j.parent {
            Some(p) => {
                let (pr, pt) = out[p];
                (mul(&pr, &r), add(pt, apply(&pr, t)))
            }
            None => (r, t),
        });
    }
    out
}

/// The 3×3 matrix of a quaternion, column k = q·e_k (glam's rotation of a vector).
fn matrix_of(q: Quat) -> M3 {
    let cols = [Vec3::X, Vec3::Y, Vec3::Z].map(|e| v3(q * e));
    [0, 1, 2].map(|i| [cols[0][i], cols[1][i], cols[2][i]])
}

fn max_diff_m(a: &M3, b: &M3) -> f64 {
    (0..9)
        .map(|k| (a[k / 3][k % 3] - b[k / 3][k % 3]).abs())
        .fold(0.0, f64::max)
}

fn max_diff_v(a: V3, b: V3) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max)
}

// ---------------------------------------------------------------------------------------------
// Skeleton building.

struct Builder {
    joints: Vec<Joint>,
}

impl Builder {
    fn new() -> Self {
        Builder { joints: Vec::new() }
    }

    fn joint(&mut self, parent: Option<usize>, offset: [f32; 3], channels: &[Channel]) -> usize {
        let first_channel = self.joints.iter().map(|j| j.channels.len()).sum();
        self.joints.push(Joint {
            name: format!("J{}", self.joints.len()),
            parent,
            offset: Vec3::from_array(offset),
            channels: channels.to_vec(),
            first_channel,
            end_site: None,
        });
        self.joints.len() - 1
    }

    fn end_site(&mut self, joint: usize, offset: [f32; 3]) {
        self.joints[joint].end_site = Some(Vec3::from_array(offset));
    }

    fn build(self) -> Skeleton {
        Skeleton {
            joints: self.joints,
        }
    }
}

fn motion(skeleton: &Skeleton, frames: &[Vec<f32>]) -> Motion {
    let n = skeleton.num_channels();
    assert!(frames.iter().all(|f| f.len() == n));
    Motion {
        frame_time: 1.0 / 30.0,
        num_frames: frames.len(),
        channels_per_frame: n,
        values: frames.concat(),
    }
}

fn plan(skeleton: &Skeleton, options: FkOptions) -> FkPlan {
    match FkPlan::new(skeleton, &options) {
        Ok(p) => p,
        Err(e) => panic!("plan: {e}"),
    }
}

fn poses(plan: &FkPlan, motion: &Motion) -> Vec<Transform> {
    match plan.global_poses(motion) {
        Ok(p) => p,
        Err(e) => panic!("global_poses: {e}"),
    }
}

fn assert_close(got: Vec3, want: [f64; 3], tol: f64, what: &str) {
    let d = max_diff_v(v3(got), want);
    assert!(
        d <= tol,
        "{what}: got {got:?}, want {want:?} (diff {d:e} > {tol:e})"
    );
}

// ---------------------------------------------------------------------------------------------
// Hand-computed poses.

#[test]
fn zxy_channels_compose_as_listed_not_as_xyz() {
    // Root with `Zrotation Xrotation Yrotation` = (90, 90, 0); child offset (0, 10, 0).
    // R = Rz(90)·Rx(90). By hand: Rx(90) takes y to z, so (0,10,0) → (0,0,10); Rz(90) leaves z
    // alone: the child is at (0, 0, 10). Assuming XYZ (Rx·Rz) would give Rz: (0,10,0) →
    // (-10,0,0), then Rx leaves x alone: (-10, 0, 0). The columns of R are R·x = Rz(x) = y,
    // R·y = Rz(z) = z, R·z = Rz(-y) = x.
    let mut b = Builder::new();
    let root = b.joint(None, [0.0, 0.0, 0.0], &[Zrotation, Xrotation, Yrotation]);
    b.joint(Some(root), [0.0, 10.0, 0.0], &[]);
    let s = b.build();
    let m = motion(&s, &[vec![90.0, 90.0, 0.0]]);
    let p = poses(&plan(&s, FkOptions::default()), &m);
    assert_close(p[1].translation, [0.0, 0.0, 10.0], 1e-5, "child");
    assert_close(p[0].rotation * Vec3::X, [0.0, 1.0, 0.0], 1e-6, "R·x");
    assert_close(p[0].rotation * Vec3::Y, [0.0, 0.0, 1.0], 1e-6, "R·y");
    assert_close(p[0].rotation * Vec3::Z, [1.0, 0.0, 0.0], 1e-6, "R·z");
}

#[test]
fn six_channel_non_root_joint_replaces_its_offset() {
    // Root at (10, 20, 30) turned Zrotation = 90. "Spine" has 6 channels in the order
    // Xposition Yposition Zposition Yrotation Xrotation Zrotation, OFFSET (5, 0, 0) but position
    // channels (1, 2, 3): the channels win. By hand: Rz(90)·(1,2,3) = (-2, 1, 3), so the spine
    // is at (8, 21, 33). Spine turns Xrotation = 90 (Y and Z 0): its child at offset (0,4,0)
    // goes Rx(90) → (0,0,4), Rz(90) → (0,0,4): (8, 21, 37).
    let mut b = Builder::new();
    let root = b.joint(
        None,
        [0.0, 0.0, 0.0],
        &[
            Xposition, Yposition, Zposition, Zrotation, Xrotation, Yrotation,
        ],
    );
    let spine = b.joint(
        Some(root),
        [5.0, 0.0, 0.0],
        &[
            Xposition, Yposition, Zposition, Yrotation, Xrotation, Zrotation,
        ],
    );
    b.joint(Some(spine), [0.0, 4.0, 0.0], &[]);
    let s = b.build();
    let m = motion(
        &s,
        &[vec![
            10.0, 20.0, 30.0, 90.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.0, 90.0, 0.0,
        ]],
    );
    let p = poses(&plan(&s, FkOptions::default()), &m);
    assert_close(p[0].translation, [10.0, 20.0, 30.0], 1e-5, "root");
    assert_close(p[1].translation, [8.0, 21.0, 33.0], 1e-5, "spine");
    assert_close(p[2].translation, [8.0, 21.0, 37.0], 1e-5, "child");
}

#[test]
fn a_single_position_channel_replaces_only_its_axis() {
    // Offset (5, 6, 7) with only `Yposition` = -1: the joint sits at (5, -1, 7).
    let mut b = Builder::new();
    let root = b.joint(None, [0.0, 0.0, 0.0], &[]);
    b.joint(Some(root), [5.0, 6.0, 7.0], &[Yrotation, Yposition]);
    let s = b.build();
    let m = motion(&s, &[vec![0.0, -1.0]]);
    let p = poses(&plan(&s, FkOptions::default()), &m);
    assert_close(p[1].translation, [5.0, -1.0, 7.0], 1e-6, "joint");
}

#[test]
fn every_rotation_order_matches_the_matrix_product_in_listed_order() {
    let angles = [30.0f32, -50.0, 75.0];
    let mut references = Vec::new();
    for order in EulerOrder::ALL {
        let channels = order.channels();
        let mut b = Builder::new();
        let root = b.joint(None, [0.0, 0.0, 0.0], &channels);
        b.joint(Some(root), [3.0, -4.0, 12.0], &[]);
        let s = b.build();
        let m = motion(&s, &[angles.to_vec()]);
        let p = poses(&plan(&s, FkOptions::default()), &m);
        let axes = order.axes();
        let want = mul(
            &mul(
                &axis_matrix(axes[0], angles[0] as f64),
                &axis_matrix(axes[1], angles[1] as f64),
            ),
            &axis_matrix(axes[2], angles[2] as f64),
        );
        let d = max_diff_m(&matrix_of(p[0].rotation), &want);
        assert!(d < 2e-6, "{order}: rotation off by {d:e}");
        assert_close(
            p[1].translation,
            apply(&want, [3.0, -4.0, 12.0]),
            2e-5,
            order.name(),
        );
        let q = euler_to_quat(order, angles);
        assert!(
            max_diff_m(&matrix_of(q), &want) < 2e-6,
            "{order}: euler_to_quat"
        );
        assert_eq!(EulerOrder::from_channels(&channels), Some(order));
        references.push(want);
    }
    // The test can tell the orders apart: the same angles give six different rotations.
    for a in 0..6 {
        for b in a + 1..6 {
            assert!(
                max_diff_m(&references[a], &references[b]) > 0.1,
                "{a} vs {b}"
            );
        }
    }
}

#[test]
fn every_rotation_order_at_right_angles_by_hand() {
    // Angles (90, 90, 0) listed in each order: R = R_a(90)·R_b(90). Expected images of the
    // x axis, worked out by hand (Rx(90): y→z, z→-y; Ry(90): z→x, x→-z; Rz(90): x→y, y→-x):
    //   XYZ: Ry x = -z, Rx(-z) = y          XZY: Rz x = y, Rx y = z
    //   YXZ: Rx x = x, Ry x = -z            YZX: Rz x = y, Ry y = y
    //   ZXY: Rx x = x, Rz x = y             ZYX: Ry x = -z, Rz(-z) = -z
    let expected: [(EulerOrder, [f64; 3]); 6] = [
        (EulerOrder::Xyz, [0.0, 1.0, 0.0]),
        (EulerOrder::Xzy, [0.0, 0.0, 1.0]),
        (EulerOrder::Yxz, [0.0, 0.0, -1.0]),
        (EulerOrder::Yzx, [0.0, 1.0, 0.0]),
        (EulerOrder::Zxy, [0.0, 1.0, 0.0]),
        (EulerOrder::Zyx, [0.0, 0.0, -1.0]),
    ];
    for (order, want) in expected {
        let mut b = Builder::new();
        let root = b.joint(None, [0.0, 0.0, 0.0], &order.channels());
        b.joint(Some(root), [1.0, 0.0, 0.0], &[]);
        let s = b.build();
        let p = poses(
            &plan(&s, FkOptions::default()),
            &motion(&s, &[vec![90.0, 90.0, 0.0]]),
        );
        assert_close(p[1].translation, want, 1e-6, order.name());
    }
}

#[test]
fn chain_of_three_joints_with_end_site() {
    // Root (6 channels, ZXY), two more joints with other orders, End Site on the last; every
    // position, and the End Site, against the f64 reference over 50 random frames.
    let seed = 0x5eed_0003;
    let mut rng = Rng::new(seed);
    let mut b = Builder::new();
    let root = b.joint(
        None,
        [0.0, 90.0, 0.0],
        &[
            Xposition, Yposition, Zposition, Zrotation, Xrotation, Yrotation,
        ],
    );
    let j1 = b.joint(
        Some(root),
        [0.0, 20.0, 5.0],
        &[Xrotation, Yrotation, Zrotation],
    );
    let j2 = b.joint(
        Some(j1),
        [15.0, 0.0, -3.0],
        &[Yrotation, Zrotation, Xrotation],
    );
    b.end_site(j2, [0.0, 0.0, 7.5]);
    let s = b.build();
    let frames: Vec<Vec<f32>> = (0..50)
        .map(|_| {
            (0..12)
                .map(|k| {
                    if k < 3 {
                        rng.range_f32(-100.0, 100.0)
                    } else {
                        rng.range_f32(-180.0, 180.0)
                    }
                })
                .collect()
        })
        .collect();
    let m = motion(&s, &frames);
    let fk = plan(&s, FkOptions::default());
    let p = poses(&fk, &m);
    for (f, values) in frames.iter().enumerate() {
        let want = reference_pose(&s, values, 1.0);
        let pose = &p[f * 3..f * 3 + 3];
        for j in 0..3 {
            assert_close(
                pose[j].translation,
                want[j].1,
                2e-4,
                &format!("seed {seed:#x} frame {f} joint {j}"),
            );
            let d = max_diff_m(&matrix_of(pose[j].rotation), &want[j].0);
            assert!(
                d < 5e-6,
                "seed {seed:#x} frame {f} joint {j}: rotation off {d:e}"
            );
        }
        let end_want = add(want[2].1, apply(&want[2].0, [0.0, 0.0, 7.5]));
        let end = fk.end_site(j2, pose);
        assert!(end.is_some(), "end site missing");
        assert_close(end.unwrap_or(Vec3::NAN), end_want, 2e-4, "end site");
    }
    assert_eq!(fk.end_site(j1, &p[..3]), None);
    assert_eq!(fk.end_site(99, &p[..3]), None);
}

#[test]
fn angles_in_every_quadrant_and_huge_angles() {
    // Past ±90° the half angle leaves [-45°, 45°]; past ±470,000° the fast path hands over.
    let mut b = Builder::new();
    let root = b.joint(None, [0.0, 0.0, 0.0], &[Yrotation, Xrotation, Zrotation]);
    b.joint(Some(root), [1.0, 2.0, 3.0], &[]);
    let s = b.build();
    let cases: Vec<Vec<f32>> = vec![
        vec![170.0, -135.0, 91.0],
        vec![-350.0, 720.0, -181.0],
        vec![359.9, -359.9, 270.0],
        vec![1.0e6, -2.5e6, 3.0e7],
        vec![-45.0, 45.0, 180.0],
    ];
    let m = motion(&s, &cases);
    let p = poses(&plan(&s, FkOptions::default()), &m);
    for (f, values) in cases.iter().enumerate() {
        let want = reference_pose(&s, values, 1.0);
        // f32 angles near 1e7 degrees carry ~1° of rounding in the *input*; the reference sees
        // the same f32 values, so only the evaluation error remains.
        assert_close(
            p[f * 2 + 1].translation,
            want[1].1,
            2e-5,
            &format!("{values:?}"),
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Random skeletons against the reference, and the plan against the per-joint functions.

fn random_skeleton(rng: &mut Rng) -> Skeleton {
    let all = [
        Xposition, Yposition, Zposition, Xrotation, Yrotation, Zrotation,
    ];
    let n = 1 + rng.below(12);
    let mut b = Builder::new();
    for i in 0..n {
        let parent = if i == 0 { None } else { Some(rng.below(i)) };
        // A random subset of the six channels in a random order (0 to 6 of them).
        let mut chans = all.to_vec();
        for k in (1..chans.len()).rev() {
            chans.swap(k, rng.below(k + 1));
        }
        chans.truncate(rng.below(7));
        let offset = [0, 1, 2].map(|_| rng.range_f32(-20.0, 20.0));
        let j = b.joint(parent, offset, &chans);
        if rng.below(3) == 0 {
            b.end_site(j, [0, 1, 2].map(|_| rng.range_f32(-5.0, 5.0)));
        }
    }
    b.build()
}

#[test]
fn random_skeletons_match_the_reference() {
    for seed in 0..300u64 {
        let mut rng = Rng::new(seed);
        let s = random_skeleton(&mut rng);
        let frames: Vec<Vec<f32>> = (0..4)
            .map(|_| {
                (0..s.num_channels())
                    .map(|_| rng.range_f32(-400.0, 400.0))
                    .collect()
            })
            .collect();
        let m = motion(&s, &frames);
        let (scale, options) = [
            (1.0f64, FkOptions::default()),
            (
                0.01,
                FkOptions::convert(LengthUnit::Centimetre, LengthUnit::Metre),
            ),
            (
                2.54,
                FkOptions::convert(LengthUnit::Inch, LengthUnit::Centimetre),
            ),
        ][rng.below(3)];
        let fk = plan(&s, options);
        let p = poses(&fk, &m);
        let n = s.joints.len();
        for (f, values) in frames.iter().enumerate() {
            let want = reference_pose(&s, values, scale);
            for j in 0..n {
                let got = p[f * n + j];
                // Errors grow with chain depth (≤ 12) and lengths (≤ ~400·2.54 per link).
                let tol = 1e-6 * 400.0 * 2.54 * 12.0;
                let d = max_diff_v(v3(got.translation), want[j].1);
                assert!(
                    d < tol,
                    "seed {seed} frame {f} joint {j}: position off by {d:e}"
                );
                let d = max_diff_m(&matrix_of(got.rotation), &want[j].0);
                assert!(
                    d < 2e-5,
                    "seed {seed} frame {f} joint {j}: rotation off by {d:e}"
                );
                if let Some(e) = s.joints[j].end_site {
                    let e = v3(e).map(|x| x * scale);
                    let want_end = add(want[j].1, apply(&want[j].0, e));
                    let got_end = fk.end_site(j, &p[f * n..(f + 1) * n]);
                    assert!(got_end.is_some(), "seed {seed}: end site of {j} missing");
                    let d = max_diff_v(v3(got_end.unwrap_or(Vec3::NAN)), want_end);
                    assert!(d < tol, "seed {seed} frame {f} end site {j}: off by {d:e}");
                }
            }
        }
    }
}

// A second reference, for every FK entry point: 4×4 homogeneous matrices in f64, one per
// rotation channel in CHANNELS order, after the translation (the OFFSET with the position
// channels' axes replaced by their values), multiplied down the chain.

type M4 = [[f64; 4]; 4];

fn mul4(a: &M4, b: &M4) -> M4 {
    let mut m = [[0.0; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

fn translation4(t: V3) -> M4 {
    [
        [1.0, 0.0, 0.0, t[0]],
        [0.0, 1.0, 0.0, t[1]],
        [0.0, 0.0, 1.0, t[2]],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// Right-handed rotation about `axis` (0 = x) by `deg` degrees, as a 4×4 matrix.
fn rotation4(axis: usize, deg: f64) -> M4 {
    let (s, c) = deg.to_radians().sin_cos();
    let r3 = match axis {
        0 => [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]],
        1 => [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
        _ => [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
    };
    let mut m = translation4([0.0; 3]);
    for i in 0..3 {
        m[i][..3].copy_from_slice(&r3[i]);
    }
    m
}

/// The joint's matrix relative to its parent for one frame.
fn local4(joint: &Joint, values: &[f32]) -> M4 {
    let mut t = v3(joint.offset);
    for (k, c) in joint.channels.iter().enumerate() {
        if !c.is_rotation() {
            t[c.axis()] = values[joint.first_channel + k] as f64;
        }
    }
    let mut m = translation4(t);
    for (k, c) in joint.channels.iter().enumerate() {
        if c.is_rotation() {
            m = mul4(
                &m,
                &rotation4(c.axis(), values[joint.first_channel + k] as f64),
            );
        }
    }
    m
}

/// World matrices of every joint for one frame, and each joint's reach: the summed length
/// of the translations down its chain, which bounds |world position| and sets the scale
/// of its rounding error.
fn world4(skeleton: &Skeleton, values: &[f32]) -> Vec<(M4, f64)> {
    let mut out: Vec<(M4, f64)> = Vec::new();
    for j in &skeleton.joints {
        let local = local4(j, values);
        let len = shift_of(&local);
        out.push(match j.parent {
            Some(p) => (mul4(&out[p].0, &local), out[p].1 + len),
            None => (local, len),
        });
    }
    out
}

/// The length of a matrix's translation.
fn shift_of(m: &M4) -> f64 {
    (0..3).map(|i| m[i][3] * m[i][3]).sum::<f64>().sqrt()
}

/// `got` equals the 4×4 matrix `want` within 1e-4 relative: rotation entries (at most 1 in
/// size) within 1e-4, the translation within 1e-4 × `reach` (at least 1e-4 × 1 unit).
fn check_against4(got: &Transform, want: &M4, reach: f64, what: &str) {
    let r = matrix_of(got.rotation);
    for i in 0..3 {
        for k in 0..3 {
            let d = (r[i][k] - want[i][k]).abs();
            assert!(d <= 1e-4, "{what}: rotation[{i}][{k}] off by {d:e}");
        }
        let d = (got.translation[i] as f64 - want[i][3]).abs();
        let tol = 1e-4 * reach.max(1.0);
        assert!(
            d <= tol,
            "{what}: translation[{i}] off by {d:e} (> {tol:e})"
        );
    }
}

#[test]
fn every_fk_entry_point_matches_4x4_matrices() {
    for seed in 1000..1100u64 {
        let mut rng = Rng::new(seed);
        let s = random_skeleton(&mut rng);
        let frames: Vec<Vec<f32>> = (0..3)
            .map(|_| {
                (0..s.num_channels())
                    .map(|_| rng.range_f32(-200.0, 200.0))
                    .collect()
            })
            .collect();
        let m = motion(&s, &frames);
        let fk = plan(&s, FkOptions::default());
        let n = s.joints.len();
        let all = global_poses(&s, &m);
        let plan_all = poses(&fk, &m);
        let locals = match fk.local_poses(&m) {
            Ok(l) => l,
            Err(e) => panic!("seed {seed}: {e}"),
        };
        let mut pose = Vec::new();
        let mut plan_pose = Vec::new();
        let mut plan_local = Vec::new();
        for (f, values) in frames.iter().enumerate() {
            global_pose(&s, values, &mut pose);
            assert!(fk.global_pose(values, &mut plan_pose).is_ok());
            assert!(fk.local_pose(values, &mut plan_local).is_ok());
            // The per-joint path (local_transform, Transform::then) and the plan's
            // promise the same bits.
            assert_eq!(pose, plan_pose, "seed {seed} frame {f}: global_pose");
            let want = world4(&s, values);
            for (j, joint) in s.joints.iter().enumerate() {
                let at = |name: &str| format!("seed {seed} frame {f} joint {j}: {name}");
                let (w, reach) = (&want[j].0, want[j].1);
                check_against4(&all[f * n + j], w, reach, &at("global_poses"));
                check_against4(&plan_all[f * n + j], w, reach, &at("FkPlan::global_poses"));
                check_against4(&pose[j], w, reach, &at("global_pose"));
                check_against4(&plan_pose[j], w, reach, &at("FkPlan::global_pose"));
                let l = local4(joint, values);
                let len = shift_of(&l);
                check_against4(
                    &local_transform(joint, values),
                    &l,
                    len,
                    &at("local_transform"),
                );
                check_against4(&locals[f * n + j], &l, len, &at("FkPlan::local_poses"));
                check_against4(&plan_local[j], &l, len, &at("FkPlan::local_pose"));
                if let Some(e) = joint.end_site {
                    let end = translation4(v3(e));
                    let p = mul4(w, &end);
                    let got = fk.end_site(j, &plan_pose);
                    let got = got.unwrap_or_else(|| panic!("{}", at("end site missing")));
                    let tol = 1e-4 * (reach + shift_of(&end)).max(1.0);
                    for i in 0..3 {
                        let d = (got[i] as f64 - p[i][3]).abs();
                        assert!(d <= tol, "{}: off by {d:e} (> {tol:e})", at("end site"));
                    }
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Units.

fn two_joint_bvh() -> Bvh {
    let mut b = Builder::new();
    let root = b.joint(
        None,
        [1.0, 2.0, 3.0],
        &[
            Xposition, Yposition, Zposition, Zrotation, Xrotation, Yrotation,
        ],
    );
    let j = b.joint(
        Some(root),
        [0.0, 10.0, 0.0],
        &[Zrotation, Xrotation, Yrotation],
    );
    b.end_site(j, [0.0, 4.0, 0.0]);
    let skeleton = b.build();
    let motion = motion(
        &skeleton,
        &[
            vec![10.0, 20.0, 30.0, 15.0, -25.0, 40.0, 33.0, 12.0, -70.0],
            vec![-5.0, 95.0, 0.5, 0.0, 0.0, 0.0, 90.0, 0.0, 0.0],
        ],
    );
    Bvh { skeleton, motion }
}

#[test]
fn unit_conversion_scales_positions_and_keeps_rotations() {
    let bvh = two_joint_bvh();
    let base = poses(&plan(&bvh.skeleton, FkOptions::default()), &bvh.motion);
    for (from, to, factor) in [
        (LengthUnit::Centimetre, LengthUnit::Metre, 0.01),
        (LengthUnit::Inch, LengthUnit::Centimetre, 2.54),
        (LengthUnit::Millimetre, LengthUnit::Metre, 0.001),
        (LengthUnit::Metre, LengthUnit::Centimetre, 100.0),
    ] {
        let options = FkOptions::convert(from, to);
        assert_eq!(options.unit(), to);
        let fk = plan(&bvh.skeleton, options);
        assert!((fk.scale() as f64 - factor).abs() < 1e-6 * factor);
        let p = poses(&fk, &bvh.motion);
        for (a, b) in base.iter().zip(&p) {
            assert_eq!(
                a.rotation, b.rotation,
                "{from} → {to}: rotations must not change"
            );
            let want = v3(a.translation).map(|x| x * factor);
            assert_close(
                b.translation,
                want,
                1e-5 * factor * 100.0,
                &format!("{from}→{to}"),
            );
        }
        let end_base = plan(&bvh.skeleton, FkOptions::default()).end_site(1, &base[..2]);
        let end = fk.end_site(1, &p[..2]);
        let want = v3(end_base.unwrap_or(Vec3::NAN)).map(|x| x * factor);
        assert_close(
            end.unwrap_or(Vec3::NAN),
            want,
            1e-5 * factor * 100.0,
            "end site",
        );
    }
    // Default: the file's own units, factor exactly 1, so output equals file values.
    assert_eq!(FkOptions::default().scale(), 1.0);
    assert_eq!(
        FkOptions {
            file_unit: LengthUnit::Inch,
            output_unit: None
        }
        .scale(),
        1.0
    );
    // The root has position channels: frame 1's root is at the file's (-5, 95, 0.5) exactly.
    assert_eq!(base[2].translation, Vec3::new(-5.0, 95.0, 0.5));
}

#[test]
fn rescaling_the_file_equals_scaling_in_fk() {
    let bvh = two_joint_bvh();
    let mut metres = bvh.clone();
    scale_lengths(&mut metres, 0.01);
    // Rotation channels untouched, position channels and offsets scaled.
    assert_eq!(metres.motion.values[3..6], bvh.motion.values[3..6]);
    assert!((metres.motion.values[0] - 0.1).abs() < 1e-7);
    assert!((metres.motion.values[9 + 1] - 0.95).abs() < 1e-7);
    assert!((metres.skeleton.joints[1].offset - Vec3::new(0.0, 0.1, 0.0)).length() < 1e-7);
    let end = metres.skeleton.joints[1].end_site.unwrap_or(Vec3::NAN);
    assert!((end - Vec3::new(0.0, 0.04, 0.0)).length() < 1e-7);
    let a = poses(
        &plan(&metres.skeleton, FkOptions::default()),
        &metres.motion,
    );
    let b = poses(
        &plan(
            &bvh.skeleton,
            FkOptions::convert(LengthUnit::Centimetre, LengthUnit::Metre),
        ),
        &bvh.motion,
    );
    for (x, y) in a.iter().zip(&b) {
        assert!((x.translation - y.translation).length() < 1e-6);
        assert_eq!(x.rotation, y.rotation);
    }
}

// ---------------------------------------------------------------------------------------------
// Euler round trips.

#[test]
fn quat_to_euler_inverts_euler_to_quat() {
    let seed = 0xe1e1;
    let mut rng = Rng::new(seed);
    for order in EulerOrder::ALL {
        for _ in 0..500 {
            let angles = [
                rng.range_f32(-179.0, 179.0),
                rng.range_f32(-89.0, 89.0),
                rng.range_f32(-179.0, 179.0),
            ];
            let q = euler_to_quat(order, angles);
            let back = quat_to_euler(order, q);
            for k in 0..3 {
                assert!(
                    (back[k] - angles[k]).abs() < 0.02,
                    "seed {seed:#x} {order}: {angles:?} came back as {back:?}"
                );
            }
        }
        // Gimbal lock: the middle angle at ±90°; the angles may differ, the rotation may not.
        for middle in [90.0f32, -90.0] {
            let angles = [35.0, middle, -20.0];
            let q = euler_to_quat(order, angles);
            let again = euler_to_quat(order, quat_to_euler(order, q));
            let d = max_diff_m(&matrix_of(q), &matrix_of(again));
            assert!(
                d < 1e-3,
                "{order} at gimbal lock: rotation changed by {d:e}"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Errors.

#[test]
fn inconsistent_inputs_are_errors_not_panics() {
    let bvh = two_joint_bvh();
    let fk = plan(&bvh.skeleton, FkOptions::default());
    assert_eq!(fk.channels_needed(), 9);
    let mut out = Vec::new();
    assert_eq!(
        fk.global_pose(&[0.0; 8], &mut out),
        Err(FkError::FrameTooShort { needed: 9, got: 8 })
    );
    let mut narrow = bvh.motion.clone();
    narrow.channels_per_frame = 6;
    assert_eq!(
        fk.global_poses(&narrow),
        Err(FkError::MotionTooNarrow { needed: 9, got: 6 })
    );
    let mut short = bvh.motion.clone();
    short.values.pop();
    assert_eq!(
        fk.global_poses(&short),
        Err(FkError::MotionTruncated {
            num_frames: 2,
            channels_per_frame: 9,
            values: 17
        })
    );
    let mut huge = bvh.motion.clone();
    huge.num_frames = usize::MAX;
    assert!(matches!(
        fk.local_poses(&huge),
        Err(FkError::MotionTruncated { .. })
    ));
    let mut cyclic = bvh.skeleton.clone();
    cyclic.joints[0].parent = Some(1);
    let err = FkPlan::new(&cyclic, &FkOptions::default()).unwrap_err();
    assert_eq!(
        err,
        FkError::ParentOrder {
            joint: 0,
            name: "J0".into(),
            parent: 1
        }
    );
    assert!(err.to_string().contains("J0"), "{err}");
    let mut overflow = bvh.skeleton.clone();
    overflow.joints[1].first_channel = usize::MAX;
    assert!(matches!(
        FkPlan::new(&overflow, &FkOptions::default()),
        Err(FkError::ChannelRange { joint: 1, .. })
    ));
}

#[test]
fn zero_channel_skeletons_and_empty_motions() {
    // No channels at all: every frame is the rest pose (offsets only), frames still counted.
    let mut b = Builder::new();
    let root = b.joint(None, [1.0, 0.0, 0.0], &[]);
    b.joint(Some(root), [0.0, 2.0, 0.0], &[]);
    let s = b.build();
    let m = Motion {
        frame_time: 0.1,
        num_frames: 3,
        channels_per_frame: 0,
        values: vec![],
    };
    let p = poses(&plan(&s, FkOptions::default()), &m);
    assert_eq!(p.len(), 6);
    assert_eq!(p[5].translation, Vec3::new(1.0, 2.0, 0.0));
    let empty = Motion { num_frames: 0, ..m };
    assert!(poses(&plan(&s, FkOptions::default()), &empty).is_empty());
}
