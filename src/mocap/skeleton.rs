//! The in-memory form of a BVH capture: a joint hierarchy with per-joint channels, and the
//! frames of channel values. Every reader, writer and FK routine works on these types.
use glam::Vec3;

/// Deepest joint nesting accepted (a root alone is depth 1), by the parser and by
/// [`Bvh::validate`]. Human rigs stay under 20 levels; the limit keeps recursive consumers
/// of a skeleton (the writer among them) off the end of the stack.
pub const MAX_DEPTH: usize = 1024;

/// One animated degree of freedom of a joint, as named on a BVH `CHANNELS` line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    /// The name as written in a BVH file.
    pub fn bvh_name(self) -> &'static str {
        match self {
            Channel::Xposition => "Xposition",
            Channel::Yposition => "Yposition",
            Channel::Zposition => "Zposition",
            Channel::Xrotation => "Xrotation",
            Channel::Yrotation => "Yrotation",
            Channel::Zrotation => "Zrotation",
        }
    }

    /// Parses a channel name; BVH exporters disagree on case, so case is ignored.
    pub fn from_bvh_name(name: &str) -> Option<Channel> {
        const ALL: [Channel; 6] = [
            Channel::Xposition,
            Channel::Yposition,
            Channel::Zposition,
            Channel::Xrotation,
            Channel::Yrotation,
            Channel::Zrotation,
        ];
        ALL.into_iter()
            .find(|c| c.bvh_name().eq_ignore_ascii_case(name))
    }

    pub fn is_rotation(self) -> bool {
        matches!(
            self,
            Channel::Xrotation | Channel::Yrotation | Channel::Zrotation
        )
    }

    /// The axis the channel moves along or turns about: 0 = x, 1 = y, 2 = z.
    pub fn axis(self) -> usize {
        match self {
            Channel::Xposition | Channel::Xrotation => 0,
            Channel::Yposition | Channel::Yrotation => 1,
            Channel::Zposition | Channel::Zrotation => 2,
        }
    }
}

/// A joint of the hierarchy. Joints are stored in file order (depth first), so a parent
/// always comes before its children.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    pub name: String,
    pub parent: Option<usize>,
    /// Translation from the parent joint in the rest pose, in file units.
    pub offset: Vec3,
    /// Channels in the order the `CHANNELS` line lists them (and the frame data stores them).
    pub channels: Vec<Channel>,
    /// Index of this joint's first channel within one frame's values.
    pub first_channel: usize,
    /// The `End Site` offset, when the joint ends a chain.
    pub end_site: Option<Vec3>,
}

/// The joint hierarchy of a capture.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Skeleton {
    pub joints: Vec<Joint>,
}

impl Skeleton {
    /// Index of the joint with exactly this name.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Indices of the direct children of `joint`, in file order.
    pub fn children(&self, joint: usize) -> impl Iterator<Item = usize> + '_ {
        self.joints
            .iter()
            .enumerate()
            .filter(move |(_, j)| j.parent == Some(joint))
            .map(|(i, _)| i)
    }

    /// Number of channel values in one frame.
    pub fn num_channels(&self) -> usize {
        self.joints.iter().map(|j| j.channels.len()).sum()
    }
}

/// The MOTION section: `num_frames` rows of `channels_per_frame` values, row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Motion {
    /// Seconds per frame, as written after `Frame Time:`.
    pub frame_time: f64,
    pub num_frames: usize,
    pub channels_per_frame: usize,
    pub values: Vec<f32>,
}

impl Motion {
    /// The channel values of one frame. Panics if `frame >= num_frames`.
    pub fn frame(&self, frame: usize) -> &[f32] {
        let n = self.channels_per_frame;
        &self.values[frame * n..(frame + 1) * n]
    }

    /// Frames per second (0 when the frame time is not positive).
    pub fn fps(&self) -> f64 {
        if self.frame_time > 0.0 {
            1.0 / self.frame_time
        } else {
            0.0
        }
    }

    /// Length of the take in seconds.
    pub fn duration(&self) -> f64 {
        self.num_frames as f64 * self.frame_time
    }
}

/// A whole BVH capture.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Bvh {
    pub skeleton: Skeleton,
    pub motion: Motion,
}

/// A `Bvh` value that cannot be written as a file that reads back the same.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("invalid BVH data: {0}")]
pub struct InvalidBvh(pub String);

impl Bvh {
    /// Checks what the writer relies on: consistent channel bookkeeping, parents before
    /// children, names that survive a round trip, finite values, and a frame time.
    pub fn validate(&self) -> Result<(), InvalidBvh> {
        let bad = |msg: String| Err(InvalidBvh(msg));
        let mut channel = 0;
        let mut depth = vec![0usize; self.skeleton.joints.len()];
        for (i, j) in self.skeleton.joints.iter().enumerate() {
            let name_ok = !j.name.is_empty()
                && j.name.trim() == j.name
                && !j.name.contains(['{', '}', '\n', '\r']);
            if !name_ok {
                return bad(format!(
                    "joint {i} has the name {:?}, which BVH cannot hold",
                    j.name
                ));
            }
            if j.parent.is_some_and(|p| p >= i) {
                return bad(format!("joint {:?} comes before its parent", j.name));
            }
            depth[i] = j.parent.map_or(1, |p| depth[p] + 1);
            if depth[i] > MAX_DEPTH {
                return bad(format!(
                    "joint {:?} is nested deeper than BVH readers accept",
                    j.name
                ));
            }
            if j.first_channel != channel {
                return bad(format!(
                    "joint {:?} starts at channel {} but the joints before it have {channel}",
                    j.name, j.first_channel
                ));
            }
            channel += j.channels.len();
            let finite = j.offset.is_finite() && j.end_site.is_none_or(|e| e.is_finite());
            if !finite {
                return bad(format!("joint {:?} has a non-finite offset", j.name));
            }
        }
        let m = &self.motion;
        if m.channels_per_frame != channel {
            return bad(format!(
                "the motion has {} channels per frame but the joints have {channel}",
                m.channels_per_frame
            ));
        }
        if Some(m.values.len()) != m.num_frames.checked_mul(m.channels_per_frame) {
            return bad(format!(
                "{} values for {} frames of {} channels",
                m.values.len(),
                m.num_frames,
                m.channels_per_frame
            ));
        }
        if !(m.frame_time.is_finite() && m.frame_time >= 0.0) {
            return bad(format!(
                "frame time {} is not a finite duration",
                m.frame_time
            ));
        }
        if let Some(k) = m.values.iter().position(|v| !v.is_finite()) {
            return bad(format!(
                "frame {} channel {} holds {}",
                k / m.channels_per_frame.max(1),
                k % m.channels_per_frame.max(1),
                m.values[k]
            ));
        }
        Ok(())
    }
}
