//! Forward kinematics: local and global joint transforms per frame, with each joint's
//! rotation channels composed in the order its CHANNELS line lists them. [`FkPlan`] does the
//! channel bookkeeping once per skeleton so the per-frame loop is only arithmetic.
use super::skeleton::{Channel, Joint, Motion, Skeleton};
use super::units::LengthUnit;
use glam::{BVec3A, EulerRot, Quat, Vec3, Vec3A, Vec4, Vec4Swizzles};
use std::fmt;

/// A rigid transform: rotate, then translate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    pub rotation: Quat,
    pub translation: Vec3,
}

impl Transform {
    pub const IDENTITY: Transform = Transform {
        rotation: Quat::IDENTITY,
        translation: Vec3::ZERO,
    };

    /// `self ∘ child`: the child's transform expressed in this transform's parent space.
    #[inline]
    pub fn then(&self, child: &Transform) -> Transform {
        Transform {
            rotation: self.rotation * child.rotation,
            translation: self.translation + self.rotation * child.translation,
        }
    }

    #[inline]
    pub fn transform_point(&self, p: Vec3) -> Vec3 {
        self.translation + self.rotation * p
    }
}

/// [`Transform`] with a 16-byte translation, for FK's inner loop (see `push_global`).
#[derive(Clone, Copy, Debug)]
struct TransformA {
    rotation: Quat,
    translation: Vec3A,
}

impl TransformA {
    const IDENTITY: TransformA = TransformA {
        rotation: Quat::IDENTITY,
        translation: Vec3A::ZERO,
    };

    #[inline(always)]
    fn then(&self, child: &TransformA) -> TransformA {
        TransformA {
            rotation: self.rotation * child.rotation,
            translation: self.translation + self.rotation.mul_vec3a(child.translation),
        }
    }
}

impl From<TransformA> for Transform {
    #[inline(always)]
    fn from(t: TransformA) -> Transform {
        Transform {
            rotation: t.rotation,
            translation: t.translation.into(),
        }
    }
}

/// The six orders three rotation channels can be listed in. `Zxy` is `Zrotation Xrotation
/// Yrotation`, meaning R = Rz·Rx·Ry: the rotation listed first is applied last to a point,
/// i.e. the axes are intrinsic (each turns about the axes the previous ones left behind).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum EulerOrder {
    Xyz,
    Xzy,
    Yxz,
    Yzx,
    Zxy,
    Zyx,
}

impl EulerOrder {
    pub const ALL: [EulerOrder; 6] = [
        EulerOrder::Xyz,
        EulerOrder::Xzy,
        EulerOrder::Yxz,
        EulerOrder::Yzx,
        EulerOrder::Zxy,
        EulerOrder::Zyx,
    ];

    /// The axes in listed order (0 = x, 1 = y, 2 = z).
    pub fn axes(self) -> [usize; 3] {
        match self {
            EulerOrder::Xyz => [0, 1, 2],
            EulerOrder::Xzy => [0, 2, 1],
            EulerOrder::Yxz => [1, 0, 2],
            EulerOrder::Yzx => [1, 2, 0],
            EulerOrder::Zxy => [2, 0, 1],
            EulerOrder::Zyx => [2, 1, 0],
        }
    }

    /// The rotation channels in listed order, as a CHANNELS line would name them.
    pub fn channels(self) -> [Channel; 3] {
        self.axes().map(|a| match a {
            0 => Channel::Xrotation,
            1 => Channel::Yrotation,
            _ => Channel::Zrotation,
        })
    }

    /// The order of a channel list's rotation channels (position channels are skipped), when
    /// it has exactly one rotation about each axis.
    pub fn from_channels(channels: &[Channel]) -> Option<EulerOrder> {
        let mut axes = channels
            .iter()
            .filter(|c| c.is_rotation())
            .map(|c| c.axis());
        let found = [axes.next()?, axes.next()?, axes.next()?];
        if axes.next().is_some() {
            return None;
        }
        EulerOrder::ALL.into_iter().find(|o| o.axes() == found)
    }

    /// The order of `joint`'s rotation channels (see [`EulerOrder::from_channels`]).
    pub fn of_joint(joint: &Joint) -> Option<EulerOrder> {
        EulerOrder::from_channels(&joint.channels)
    }

    /// glam's name for the same sequence (glam's intrinsic `XYZ` is Rx·Ry·Rz, as here).
    pub fn to_glam(self) -> EulerRot {
        match self {
            EulerOrder::Xyz => EulerRot::XYZ,
            EulerOrder::Xzy => EulerRot::XZY,
            EulerOrder::Yxz => EulerRot::YXZ,
            EulerOrder::Yzx => EulerRot::YZX,
            EulerOrder::Zxy => EulerRot::ZXY,
            EulerOrder::Zyx => EulerRot::ZYX,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            EulerOrder::Xyz => "XYZ",
            EulerOrder::Xzy => "XZY",
            EulerOrder::Yxz => "YXZ",
            EulerOrder::Yzx => "YZX",
            EulerOrder::Zxy => "ZXY",
            EulerOrder::Zyx => "ZYX",
        }
    }
}

impl fmt::Display for EulerOrder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// `q` times the turns of `degrees[k]` about `axes[k]` (0 = x, 1 = y, 2 = z) for the first
/// `count` lanes, in order. All angles of a joint go through one vector sin/cos, and each
/// turn is applied as q·(c + s·e) = c·q + s·(q·e), where q·e is a signed shuffle of q: a
/// shorter dependency chain than a general quaternion product. FK spends most of its time here.
#[inline(always)]
fn rotate_by(q: Quat, axes: &[u8; 4], degrees: [f32; 4], count: usize) -> Quat {
    let (s, c) = half_angle_sin_cos4(Vec4::from_array(degrees));
    // Lanes are splatted by shuffles, not read back through an array: the round trip through
    // the stack cost more than the arithmetic.
    let mut v = Vec4::from(q);
    if count > 0 {
        v = turn(v, axes[0], s.xxxx(), c.xxxx());
    }
    if count > 1 {
        v = turn(v, axes[1], s.yyyy(), c.yyyy());
    }
    if count > 2 {
        v = turn(v, axes[2], s.zzzz(), c.zzzz());
    }
    if count > 3 {
        v = turn(v, axes[3], s.wwww(), c.wwww());
    }
    Quat::from_vec4(v)
}

/// `q·(c + s·e_axis)` for a quaternion `q` held as (x, y, z, w), with `s` and `c` splatted.
/// q·i = (w, z, -y, -x), q·j = (-z, w, x, -y), q·k = (y, -x, w, -z).
#[inline(always)]
fn turn(q: Vec4, axis: u8, s: Vec4, c: Vec4) -> Vec4 {
    let turned = match axis {
        0 => q.wzyx() * (s * Vec4::new(1.0, 1.0, -1.0, -1.0)),
        1 => q.zwxy() * (s * Vec4::new(-1.0, 1.0, 1.0, -1.0)),
        _ => q.yxwz() * (s * Vec4::new(1.0, -1.0, 1.0, -1.0)),
    };
    q * c + turned
}

/// `(sin θ/2, cos θ/2)` of each lane's θ in degrees, within 2 ulp of f32 (tested against f64).
///
/// Written out rather than calling libm's `sincosf` three times a joint: the four lanes cost
/// one SSE polynomial, and no call forces the quaternion being composed out to the stack
/// (the bench in benches/fk.rs measures both). Cody–Waite reduction by π/2 in three parts,
/// then Cephes' single-precision minimax polynomials on [-π/4, π/4].
#[inline(always)]
fn half_angle_sin_cos4(degrees: Vec4) -> (Vec4, Vec4) {
    const HALF_RADIANS_PER_DEGREE: f32 = std::f32::consts::PI / 360.0;
    // Beyond this (about 470,000° of joint angle) the three-part reduction loses bits.
    const LIMIT: f32 = 8192.0;
    // Adding 1.5·2²³ rounds to the nearest integer and leaves it in the low mantissa bits.
    const ROUNDER: f32 = 12_582_912.0;
    const PIO2_1: f32 = 1.570_312_5;
    const PIO2_2: f32 = 4.837_513e-4;
    const PIO2_3: f32 = 7.549_79e-8;
    let x = degrees * HALF_RADIANS_PER_DEGREE;
    if !x.abs().cmple(Vec4::splat(LIMIT)).all() {
        // NaN, infinities or absurd angles: libm in f64, lane by lane.
        let (mut s, mut c) = ([0.0f32; 4], [0.0f32; 4]);
        for (k, d) in degrees.to_array().into_iter().enumerate() {
            let (sk, ck) = (d as f64 * (std::f64::consts::PI / 360.0)).sin_cos();
            s[k] = sk as f32;
            c[k] = ck as f32;
        }
        return (Vec4::from_array(s), Vec4::from_array(c));
    }
    let shifted = x * std::f32::consts::FRAC_2_PI + Vec4::splat(ROUNDER);
    let k = shifted - Vec4::splat(ROUNDER);
    let r = ((x - k * PIO2_1) - k * PIO2_2) - k * PIO2_3;
    let z = r * r;
    let sin = r + r
        * z
        * ((z * -1.951_529_6e-4 + Vec4::splat(8.332_161e-3)) * z + Vec4::splat(-1.666_665_5e-1));
    let cos = Vec4::ONE - z * 0.5
        + z * z
            * ((z * 2.443_315_7e-5 + Vec4::splat(-1.388_731_6e-3)) * z
                + Vec4::splat(4.166_664_6e-2));
    if k.cmpeq(Vec4::ZERO).all() {
        // Every half angle within ±45° (joint angles within ±90°), the usual case.
        return (sin, cos);
    }
    let quadrants: [u32; 4] = bytemuck::cast(shifted);
    let (sin, cos) = (sin.to_array(), cos.to_array());
    let (mut s, mut c) = ([0.0f32; 4], [0.0f32; 4]);
    for k in 0..4 {
        (s[k], c[k]) = match quadrants[k] & 3 {
            0 => (sin[k], cos[k]),
            1 => (cos[k], -sin[k]),
            2 => (-sin[k], -cos[k]),
            _ => (-cos[k], sin[k]),
        };
    }
    (Vec4::from_array(s), Vec4::from_array(c))
}

/// Euler angles in degrees, listed in `order`, as a quaternion: for `Zxy` and angles
/// `[z, x, y]`, Rz(z)·Rx(x)·Ry(y). This is exactly what FK does with a joint's channels.
pub fn euler_to_quat(order: EulerOrder, degrees: [f32; 3]) -> Quat {
    let [a, b, c] = order.axes().map(|a| a as u8);
    let lanes = [degrees[0], degrees[1], degrees[2], 0.0];
    rotate_by(Quat::IDENTITY, &[a, b, c, 0], lanes, 3)
}

/// The inverse of [`euler_to_quat`]: angles in degrees, listed in `order`, that give `q`.
/// The middle angle lies in [-90, 90] and the outer ones in [-180, 180]; at gimbal lock
/// (middle angle ±90) the split between the outer two is arbitrary but the rotation is exact.
/// This is what writing a rotation back into a joint's channels needs.
pub fn quat_to_euler(order: EulerOrder, q: Quat) -> [f32; 3] {
    let (a, b, c) = q.normalize().to_euler(order.to_glam());
    [a.to_degrees(), b.to_degrees(), c.to_degrees()]
}

/// The angles of [`quat_to_euler`] closest to `near` (degrees, listed in `order`): of the
/// two solutions of a three-axis order, (a, b, c) and (a + 180, 180 − b, c + 180), each
/// angle unwrapped by whole turns towards `near`, the one nearer `near` in total. Writing a
/// motion frame by frame with the previous frame's angles as `near` keeps every channel
/// continuous (no 360° jumps, no flip of the middle angle past ±90°), which keyframe
/// tools that resample or filter curves need.
pub fn quat_to_euler_near(order: EulerOrder, q: Quat, near: [f32; 3]) -> [f32; 3] {
    let [a, b, c] = quat_to_euler(order, q);
    let unwrap = |x: f32, to: f32| x - 360.0 * ((x - to) / 360.0).round();
    let fit = |s: [f32; 3]| {
        let u = [0, 1, 2].map(|k| unwrap(s[k], near[k]));
        let cost: f32 = (0..3).map(|k| (u[k] - near[k]).abs()).sum();
        (u, cost)
    };
    let (first, c1) = fit([a, b, c]);
    let (second, c2) = fit([a + 180.0, 180.0 - b, c + 180.0]);
    if c2 < c1 {
        second
    } else {
        first
    }
}

/// How FK treats lengths. BVH has no unit field: `file_unit` is what the user says the file is
/// in (centimetres by default), `output_unit` what the transforms' translations come out in
/// (`None`: the file's unit, no conversion). Offsets, End Sites and position channels are
/// scaled; rotations are not.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FkOptions {
    pub file_unit: LengthUnit,
    pub output_unit: Option<LengthUnit>,
}

impl FkOptions {
    /// Positions in the file's own units.
    pub fn file_units() -> FkOptions {
        FkOptions::default()
    }

    /// Positions converted from `file_unit` into `output_unit`.
    pub fn convert(file_unit: LengthUnit, output_unit: LengthUnit) -> FkOptions {
        FkOptions {
            file_unit,
            output_unit: Some(output_unit),
        }
    }

    /// The factor applied to every length.
    pub fn scale(&self) -> f32 {
        match self.output_unit {
            Some(to) => self.file_unit.factor_to(to),
            None => 1.0,
        }
    }

    /// The unit the output translations are in.
    pub fn unit(&self) -> LengthUnit {
        self.output_unit.unwrap_or(self.file_unit)
    }
}

/// Why a skeleton or a motion cannot go through FK.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FkError {
    #[error(
        "joint {joint} ({name:?}) names joint {parent} as its parent, which does not come \
         before it; joints must be stored parents first (BVH file order)"
    )]
    ParentOrder {
        joint: usize,
        name: String,
        parent: usize,
    },
    #[error("joint {joint} ({name:?}) has a channel range that overflows")]
    ChannelRange { joint: usize, name: String },
    #[error("a frame has {got} channel values but the skeleton reads {needed}")]
    FrameTooShort { needed: usize, got: usize },
    #[error("the motion has {got} channels per frame but the skeleton reads {needed}")]
    MotionTooNarrow { needed: usize, got: usize },
    #[error(
        "the motion declares {num_frames} frames of {channels_per_frame} values but holds \
         {values} values"
    )]
    MotionTruncated {
        num_frames: usize,
        channels_per_frame: usize,
        values: usize,
    },
}

/// A channel of one joint that FK reads: which axis, and where it is in a frame.
#[derive(Clone, Copy, Debug)]
struct AxisValue {
    axis: u8,
    column: u32,
}

/// One joint's share of a frame, resolved once: its parent, scaled offset, and the ranges of
/// [`FkPlan::ops`] that hold its position and rotation channels, rotations in listed order.
#[derive(Clone, Debug)]
struct JointPlan {
    parent: Option<usize>,
    offset: Vec3A,
    positions: (u32, u32),
    rotations: (u32, u32),
}

/// FK for one skeleton, prepared once: which channels are positions and which rotations, in
/// what order, and the unit scale. Then every frame is a straight pass over the joints.
///
/// ```
/// use fmgpu::mocap::{Channel, FkOptions, FkPlan, Joint, LengthUnit, Motion, Skeleton};
/// use glam::Vec3;
/// let skeleton = Skeleton { joints: vec![
///     Joint { name: "Hips".into(), parent: None, offset: Vec3::ZERO,
///             channels: vec![Channel::Zrotation], first_channel: 0, end_site: None },
///     Joint { name: "Knee".into(), parent: Some(0), offset: Vec3::new(100.0, 0.0, 0.0),
///             channels: vec![], first_channel: 1, end_site: None },
/// ]};
/// let motion = Motion { frame_time: 1.0 / 30.0, num_frames: 1, channels_per_frame: 1,
///                       values: vec![90.0] };
/// let plan = FkPlan::new(&skeleton, &FkOptions::convert(LengthUnit::Centimetre, LengthUnit::Metre))?;
/// let poses = plan.global_poses(&motion)?;
/// // Turning 90° about z takes the knee from +x to +y; 100 cm is 1 m.
/// assert!((poses[1].translation - Vec3::new(0.0, 1.0, 0.0)).length() < 1e-6);
/// # Ok::<(), fmgpu::mocap::FkError>(())
/// ```
#[derive(Clone, Debug)]
pub struct FkPlan {
    joints: Vec<JointPlan>,
    ops: Vec<AxisValue>,
    end_sites: Vec<Option<Vec3>>,
    needed: usize,
    scale: f32,
}

impl FkPlan {
    /// Checks the skeleton (parents before children, channel ranges) and resolves its channels.
    pub fn new(skeleton: &Skeleton, options: &FkOptions) -> Result<FkPlan, FkError> {
        let scale = options.scale();
        let mut joints = Vec::with_capacity(skeleton.joints.len());
        let mut ops = Vec::with_capacity(skeleton.num_channels());
        let mut needed = 0usize;
        for (i, j) in skeleton.joints.iter().enumerate() {
            if let Some(p) = j.parent.filter(|&p| p >= i) {
                return Err(FkError::ParentOrder {
                    joint: i,
                    name: j.name.clone(),
                    parent: p,
                });
            }
            let range_err = || FkError::ChannelRange {
                joint: i,
                name: j.name.clone(),
            };
            let end = j
                .first_channel
                .checked_add(j.channels.len())
                .filter(|&e| u32::try_from(e).is_ok())
                .ok_or_else(range_err)?;
            needed = needed.max(end);
            let column = |k: usize| (j.first_channel + k) as u32;
            let start = ops.len() as u32;
            for (k, c) in j.channels.iter().enumerate() {
                if !c.is_rotation() {
                    ops.push(AxisValue {
                        axis: c.axis() as u8,
                        column: column(k),
                    });
                }
            }
            let positions = (start, ops.len() as u32);
            for (k, c) in j.channels.iter().enumerate() {
                if c.is_rotation() {
                    ops.push(AxisValue {
                        axis: c.axis() as u8,
                        column: column(k),
                    });
                }
            }
            let rotations = (positions.1, ops.len() as u32);
            joints.push(JointPlan {
                parent: j.parent,
                offset: Vec3A::from(j.offset * scale),
                positions,
                rotations,
            });
        }
        Ok(FkPlan {
            joints,
            ops,
            end_sites: skeleton
                .joints
                .iter()
                .map(|j| j.end_site.map(|e| e * scale))
                .collect(),
            needed,
            scale,
        })
    }

    pub fn num_joints(&self) -> usize {
        self.joints.len()
    }

    /// How many values a frame must hold at least.
    pub fn channels_needed(&self) -> usize {
        self.needed
    }

    /// The factor applied to offsets, End Sites and position channels.
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// The local transform of joint `j`; `values` already checked to be long enough.
    #[inline(always)]
    fn local(&self, j: &JointPlan, values: &[f32]) -> TransformA {
        let mut translation = j.offset;
        for p in &self.ops[j.positions.0 as usize..j.positions.1 as usize] {
            // A lane select, not `translation[axis] = v`: indexing would send the vector
            // through memory and stall the next vector load of it.
            let lane = BVec3A::new(p.axis == 0, p.axis == 1, p.axis == 2);
            let v = Vec3A::splat(values[p.column as usize] * self.scale);
            translation = Vec3A::select(lane, v, translation);
        }
        let mut rotation = Quat::IDENTITY;
        for chunk in self.ops[j.rotations.0 as usize..j.rotations.1 as usize].chunks(4) {
            let (mut axes, mut degrees) = ([0u8; 4], [0.0f32; 4]);
            for (k, r) in chunk.iter().enumerate() {
                axes[k] = r.axis;
                degrees[k] = values[r.column as usize];
            }
            rotation = rotate_by(rotation, &axes, degrees, chunk.len());
        }
        TransformA {
            rotation,
            translation,
        }
    }

    fn check_frame(&self, frame_values: &[f32]) -> Result<(), FkError> {
        if frame_values.len() < self.needed {
            return Err(FkError::FrameTooShort {
                needed: self.needed,
                got: frame_values.len(),
            });
        }
        Ok(())
    }

    fn check_motion(&self, motion: &Motion) -> Result<(), FkError> {
        if motion.channels_per_frame < self.needed {
            return Err(FkError::MotionTooNarrow {
                needed: self.needed,
                got: motion.channels_per_frame,
            });
        }
        let holds = motion
            .num_frames
            .checked_mul(motion.channels_per_frame)
            .is_some_and(|n| n <= motion.values.len());
        if !holds {
            return Err(FkError::MotionTruncated {
                num_frames: motion.num_frames,
                channels_per_frame: motion.channels_per_frame,
                values: motion.values.len(),
            });
        }
        Ok(())
    }

    /// Each joint's transform relative to its parent for one frame, into `out`.
    pub fn local_pose(
        &self,
        frame_values: &[f32],
        out: &mut Vec<Transform>,
    ) -> Result<(), FkError> {
        self.check_frame(frame_values)?;
        out.clear();
        out.extend(
            self.joints
                .iter()
                .map(|j| Transform::from(self.local(j, frame_values))),
        );
        Ok(())
    }

    /// Each joint's world transform for one frame, into `out` (one entry per joint).
    pub fn global_pose(
        &self,
        frame_values: &[f32],
        out: &mut Vec<Transform>,
    ) -> Result<(), FkError> {
        self.check_frame(frame_values)?;
        out.clear();
        self.push_global(frame_values, &mut self.scratch(), out);
        Ok(())
    }

    /// Appends one frame's world transforms to `out`; `values` checked, `scratch` one entry
    /// per joint. Parents precede children (checked in `new`), so a parent's transform is
    /// final when a child reads it. Children read their parent from `scratch`, whose 16-byte
    /// translations load straight from the store that wrote them; reading back `out`'s
    /// 12-byte `Vec3`s stalled store-to-load forwarding and halved the speed.
    #[inline]
    fn push_global(&self, values: &[f32], scratch: &mut [TransformA], out: &mut Vec<Transform>) {
        for (i, j) in self.joints.iter().enumerate() {
            let local = self.local(j, values);
            let global = match j.parent.and_then(|p| scratch.get(p)) {
                Some(parent) => parent.then(&local),
                None => local,
            };
            if let Some(slot) = scratch.get_mut(i) {
                *slot = global;
            }
            out.push(global.into());
        }
    }

    fn scratch(&self) -> Vec<TransformA> {
        vec![TransformA::IDENTITY; self.joints.len()]
    }

    /// World transforms of every joint for every frame, frame-major (`frames × joints`).
    pub fn global_poses(&self, motion: &Motion) -> Result<Vec<Transform>, FkError> {
        let mut out = Vec::new();
        self.global_poses_into(motion, &mut out)?;
        Ok(out)
    }

    /// As [`FkPlan::global_poses`], reusing `out`'s allocation.
    pub fn global_poses_into(
        &self,
        motion: &Motion,
        out: &mut Vec<Transform>,
    ) -> Result<(), FkError> {
        self.check_motion(motion)?;
        out.clear();
        out.reserve(self.joints.len() * motion.num_frames);
        let mut scratch = self.scratch();
        for f in 0..motion.num_frames {
            self.push_global(frame_of(motion, f), &mut scratch, out);
        }
        Ok(())
    }

    /// Local transforms of every joint for every frame, frame-major (`frames × joints`).
    pub fn local_poses(&self, motion: &Motion) -> Result<Vec<Transform>, FkError> {
        self.check_motion(motion)?;
        let mut out = Vec::with_capacity(self.joints.len() * motion.num_frames);
        for f in 0..motion.num_frames {
            let values = frame_of(motion, f);
            out.extend(
                self.joints
                    .iter()
                    .map(|j| Transform::from(self.local(j, values))),
            );
        }
        Ok(out)
    }

    /// The world position of `joint`'s End Site in a frame's global pose (`None` when the joint
    /// has none or the indices do not fit).
    pub fn end_site(&self, joint: usize, global_pose: &[Transform]) -> Option<Vec3> {
        let offset = (*self.end_sites.get(joint)?)?;
        Some(global_pose.get(joint)?.transform_point(offset))
    }
}

/// Frame `f`'s values; the caller has run `check_motion`, so the range is in bounds (and a
/// motion of zero-width frames gives empty slices rather than none).
#[inline]
fn frame_of(motion: &Motion, f: usize) -> &[f32] {
    let w = motion.channels_per_frame;
    &motion.values[f * w..(f + 1) * w]
}

/// The joint's transform relative to its parent for one frame's channel values.
///
/// Rotation channels compose left to right as listed (`Zrotation Xrotation Yrotation` gives
/// R = Rz·Rx·Ry), angles in degrees. Position channels, where present, give the translation
/// on their axis in place of the OFFSET (the convention of Blender's and MotionBuilder's
/// importers: exporters that put 6 channels on every joint repeat the offset there).
/// Lengths are in file units; [`FkPlan`] converts units and checks its input.
///
/// # Panics
/// If `frame_values` is shorter than the joint's channel range.
#[inline]
pub fn local_transform(joint: &Joint, frame_values: &[f32]) -> Transform {
    let mut translation = joint.offset;
    let mut rotation = Quat::IDENTITY;
    let values = &frame_values[joint.first_channel..joint.first_channel + joint.channels.len()];
    // Rotations go four at a time through the same arithmetic FkPlan uses, so both agree
    // to the bit.
    let (mut axes, mut degrees, mut count) = ([0u8; 4], [0.0f32; 4], 0);
    for (&c, &v) in joint.channels.iter().zip(values) {
        if c.is_rotation() {
            axes[count] = c.axis() as u8;
            degrees[count] = v;
            count += 1;
            if count == 4 {
                rotation = rotate_by(rotation, &axes, degrees, count);
                count = 0;
            }
        } else {
            translation[c.axis()] = v;
        }
    }
    if count > 0 {
        rotation = rotate_by(rotation, &axes, degrees, count);
    }
    Transform {
        rotation,
        translation,
    }
}

/// Global (world) transforms of every joint for one frame, written into `out`
/// (resized to the joint count), in file units.
///
/// # Panics
/// If a parent does not precede its child or `frame_values` is too short; a skeleton and
/// frame from the BVH reader always fit. Use [`FkPlan::global_pose`] to get an error instead.
pub fn global_pose(skeleton: &Skeleton, frame_values: &[f32], out: &mut Vec<Transform>) {
    out.clear();
    for joint in &skeleton.joints {
        let local = local_transform(joint, frame_values);
        let global = match joint.parent {
            Some(p) => out[p].then(&local),
            None => local,
        };
        out.push(global);
    }
}

/// Global transforms of every joint for every frame, frame-major (`frames × joints`), in file
/// units.
///
/// # Panics
/// If the skeleton and motion do not fit together (see [`FkPlan::new`] and
/// [`FkPlan::global_poses`], which return the same conditions as errors).
pub fn global_poses(skeleton: &Skeleton, motion: &Motion) -> Vec<Transform> {
    match FkPlan::new(skeleton, &FkOptions::file_units()).and_then(|p| p.global_poses(motion)) {
        Ok(poses) => poses,
        Err(e) => panic!("global_poses: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vector sin/cos against f64 libm on a dense sweep of angles and across the hand-over
    /// to the slow path; the inputs are f32, so the f64 reference sees exactly the same angles.
    #[test]
    fn half_angle_sin_cos_is_within_two_ulp() {
        let check = |deg: [f32; 4]| {
            let (s, c) = half_angle_sin_cos4(Vec4::from_array(deg));
            for k in 0..4 {
                let (ws, wc) = (deg[k] as f64 * std::f64::consts::PI / 360.0).sin_cos();
                let (es, ec) = ((s[k] as f64 - ws).abs(), (c[k] as f64 - wc).abs());
                // 2 ulp of f32 at 1, plus the f32 rounding of θ·π/360, which grows with |θ|.
                let tol = 2.4e-7 + deg[k].abs() as f64 * 1e-9;
                assert!(
                    es <= tol && ec <= tol,
                    "{}°: sin off {es:e}, cos off {ec:e}",
                    deg[k]
                );
            }
        };
        let mut d = -1000.0f32;
        while d < 1000.0 {
            check([d, d + 0.003, -d * 0.5, d * 7.0]);
            d += 0.0173;
        }
        check([90.0, -90.0, 180.0, -180.0]);
        check([0.0, -0.0, 360.0, 720.0]);
        check([4.0e5, -4.6e5, 4.7e5, 1.0]);
        check([1.0e6, 5.0e7, -3.0e8, 12.5]);
    }

    #[test]
    fn euler_near_gives_the_same_rotation_nearest_the_hint() {
        let mut rng = crate::rng::Rng::new(17);
        for _ in 0..2000 {
            let order = EulerOrder::ALL[rng.below(6)];
            let q = Quat::from_euler(
                EulerRot::XYZ,
                rng.range_f32(-3.1, 3.1),
                rng.range_f32(-3.1, 3.1),
                rng.range_f32(-3.1, 3.1),
            );
            let near = [0, 1, 2].map(|_| rng.range_f32(-700.0, 700.0));
            let e = quat_to_euler_near(order, q, near);
            let back = euler_to_quat(order, e);
            assert!(back.dot(q).abs() > 1.0 - 1e-5, "{order}: {e:?} is not {q}");
            // Each angle within half a turn of its hint, and the pair no farther from the
            // hint than the principal angles unwrapped the same way.
            for k in 0..3 {
                assert!(
                    (e[k] - near[k]).abs() <= 180.001,
                    "{order}: {e:?} vs {near:?}"
                );
            }
            let p = quat_to_euler(order, q);
            let unwrap = |x: f32, to: f32| x - 360.0 * ((x - to) / 360.0).round();
            let cost = |a: [f32; 3]| {
                (0..3)
                    .map(|k| (unwrap(a[k], near[k]) - near[k]).abs())
                    .sum::<f32>()
            };
            assert!(cost(e) <= cost(p) + 1e-3);
        }
    }

    #[test]
    fn non_finite_angles_give_nan_not_a_panic() {
        let (s, c) = half_angle_sin_cos4(Vec4::new(f32::NAN, f32::INFINITY, 10.0, 0.0));
        assert!(s.x.is_nan() && c.x.is_nan() && s.y.is_nan());
        assert!((s.z - (10.0f32 / 2.0).to_radians().sin()).abs() < 1e-6);
        assert_eq!((s.w, c.w), (0.0, 1.0));
    }
}
