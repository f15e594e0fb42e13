//! Finger rotations from one hand rig onto another whose rest bone directions differ (a
//! T-pose hand with straight fingers vs. an A-pose, a curled rest, a palm-down vs.
//! palm-forward hand), so that the target's fingers take the same shape relative to its hand.
//!
//! In BVH every joint's axes are world-aligned at the zero pose, so two rigs differ only in
//! their rest offsets. Each rig gets a hand frame H (forward along the knuckles, the palm
//! normal across them) and a rest frame F(j) per finger joint (x along its bone, y the palm
//! normal made perpendicular to it). With G the wrist-relative global rotations, the bone of
//! joint j then points, relative to the hand, along H⁻¹ G(j) F(j) x̂; asking it to be the same
//! in both rigs gives
//!
//! G_t(j) = H_t H_s⁻¹ · G_s(j) · F_s(j) F_t(j)⁻¹,   q_t(j) = G_t(parent)⁻¹ G_t(j),
//!
//! so every target bone points, in hand coordinates, where the corresponding source bone
//! points (fingertip positions agree up to bone lengths), and the twist about each bone
//! follows the palm normal. For identical rigs it is the identity.
use crate::mocap::hand::HandPart;
use crate::motion::fingers::HandLayout;
use glam::{Mat3, Quat, Vec3};

/// A precomputed mapping of one frame's finger rotations from layout `from` to layout `to`.
#[derive(Clone, Debug)]
pub struct Retarget {
    from_joints: usize,
    to_joints: usize,
    from_parents: Vec<Option<usize>>,
    from_order: Vec<usize>,
    to_parents: Vec<Option<usize>>,
    to_order: Vec<usize>,
    /// Per target joint, how it is set.
    rule: Vec<Rule>,
    /// H_t H_s⁻¹.
    hand: Quat,
}

#[derive(Clone, Copy, Debug)]
enum Rule {
    /// G_t = hand · G_s(source) · frame, frame = F_s(source) F_t⁻¹.
    Mapped { source: usize, frame: Quat },
    /// The source has no such joint: the local rotation of this target joint copies that
    /// of the nearest mapped joint of the same part nearer the wrist (it curls along), or
    /// stays at rest when the part has none.
    Follow(Option<usize>),
}

impl Retarget {
    /// The mapping from `from` to `to`; joints correspond by [`HandLayout::correspondence`]
    /// (part and rank).
    pub fn new(from: &HandLayout, to: &HandLayout) -> Retarget {
        let (h_s, h_t) = (hand_frame(from), hand_frame(to));
        let (f_s, f_t) = (rest_frames(from, h_s), rest_frames(to, h_t));
        let to_order = to.parent_first_order();
        let source = to.correspondence(from);
        let mut rule = vec![Rule::Follow(None); to.joints.len()];
        for (pos, &j) in to_order.iter().enumerate() {
            rule[j] = match source[j] {
                Some(s) => Rule::Mapped {
                    source: s,
                    frame: f_s[s] * f_t[j].inverse(),
                },
                None => {
                    // Computed earlier in parent-first order, same part, lower rank.
                    let me = &to.joints[j];
                    let follow = to_order[..pos]
                        .iter()
                        .copied()
                        .filter(|&k| {
                            let o = &to.joints[k];
                            o.part == me.part && o.rank < me.rank && source[k].is_some()
                        })
                        .max_by_key(|&k| to.joints[k].rank);
                    Rule::Follow(follow)
                }
            };
        }
        Retarget {
            from_joints: from.joints.len(),
            to_joints: to.joints.len(),
            from_parents: from.parents(),
            from_order: from.parent_first_order(),
            to_parents: to.parents(),
            to_order,
            rule,
            hand: h_t * h_s.inverse(),
        }
    }

    /// Joints per frame in the source and the target layout.
    pub fn joints(&self) -> (usize, usize) {
        (self.from_joints, self.to_joints)
    }

    /// One frame: `source` local rotations (source layout) to `out` (target layout).
    ///
    /// # Panics
    /// If `source` or `out` is shorter than its layout's joints ([`Retarget::joints`]).
    pub fn apply(&self, source: &[Quat], out: &mut [Quat]) {
        let mut scratch = (Vec::new(), Vec::new());
        self.apply_with(source, out, &mut scratch);
    }

    /// [`Retarget::apply`] with the global rotations of both rigs kept in `scratch`.
    fn apply_with(&self, source: &[Quat], out: &mut [Quat], scratch: &mut (Vec<Quat>, Vec<Quat>)) {
        let (g_s, g_t) = scratch;
        g_s.resize(self.from_joints, Quat::IDENTITY);
        g_t.resize(self.to_joints, Quat::IDENTITY);
        for &j in &self.from_order {
            let parent = self.from_parents[j].map_or(Quat::IDENTITY, |p| g_s[p]);
            g_s[j] = parent * source[j];
        }
        for &j in &self.to_order {
            let parent = self.to_parents[j].map_or(Quat::IDENTITY, |p| g_t[p]);
            match self.rule[j] {
                Rule::Mapped { source, frame } => {
                    g_t[j] = (self.hand * g_s[source] * frame).normalize();
                    out[j] = (parent.inverse() * g_t[j]).normalize();
                }
                Rule::Follow(f) => {
                    out[j] = f.map_or(Quat::IDENTITY, |f| out[f]);
                    g_t[j] = parent * out[j];
                }
            }
        }
    }

    /// Every frame of `source` (`frames × source joints`), as `frames × target joints`.
    pub fn apply_frames(&self, source: &[Quat]) -> Vec<Quat> {
        let frames = source.len() / self.from_joints.max(1);
        let mut out = vec![Quat::IDENTITY; frames * self.to_joints];
        if self.from_joints == 0 || self.to_joints == 0 {
            return out;
        }
        let mut scratch = (Vec::new(), Vec::new());
        for (src, dst) in source
            .chunks_exact(self.from_joints)
            .zip(out.chunks_exact_mut(self.to_joints))
        {
            self.apply_with(src, dst, &mut scratch);
        }
        out
    }
}

/// The first joint (lowest rank) of `part`.
fn root_of(layout: &HandLayout, part: HandPart) -> Option<usize> {
    (0..layout.joints.len())
        .filter(|&j| layout.joints[j].part == part)
        .min_by_key(|&j| layout.joints[j].rank)
}

/// The hand's rest frame in wrist coordinates: x forward (the mean of the finger knuckles),
/// z the palm normal (forward × the direction from the little finger's knuckle to the
/// index's, or to the thumb's base where the hand has fewer fingers), y = z × x. Its sign
/// differs between a left and a right hand, which is why hands map only to their own side.
pub fn hand_frame(layout: &HandLayout) -> Quat {
    let pos = layout.rest_positions();
    let knuckles: Vec<Vec3> = [
        HandPart::Index,
        HandPart::Middle,
        HandPart::Ring,
        HandPart::Little,
    ]
    .into_iter()
    .filter_map(|p| root_of(layout, p).map(|j| pos[j]))
    .collect();
    let thumb = root_of(layout, HandPart::Thumb).map(|j| pos[j]);
    let arm = layout.forearm.map(Vec3::from).unwrap_or(Vec3::X);
    let forward = match knuckles.len() {
        0 => thumb.unwrap_or(arm),
        n => knuckles.iter().sum::<Vec3>() / n as f32,
    }
    .try_normalize()
    .unwrap_or(Vec3::X);
    let lateral = match (knuckles.as_slice(), thumb) {
        ([first, .., last], _) => *first - *last,
        (_, Some(t)) => t - forward * forward.dot(t),
        _ => forward.any_orthonormal_vector(),
    };
    let normal = forward
        .cross(lateral)
        .try_normalize()
        .unwrap_or_else(|| forward.any_orthonormal_vector());
    Quat::from_mat3(&Mat3::from_cols(forward, normal.cross(forward), normal))
}

/// Each joint's rest frame: x along its bone, y the palm normal (the hand frame's z)
/// without its component along the bone (the hand's y where bone and normal are parallel).
pub fn rest_frames(layout: &HandLayout, hand: Quat) -> Vec<Quat> {
    let normal = hand * Vec3::Z;
    let side = hand * Vec3::Y;
    layout
        .bones()
        .into_iter()
        .map(|bone| {
            let Some(x) = bone.try_normalize() else {
                return hand;
            };
            let y = (normal - x * normal.dot(x))
                .try_normalize()
                .or_else(|| (side - x * side.dot(x)).try_normalize())
                .unwrap_or_else(|| x.any_orthonormal_vector());
            Quat::from_mat3(&Mat3::from_cols(x, y, x.cross(y)))
        })
        .collect()
}
