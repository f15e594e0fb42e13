//! One piece of the input per estimated segment: its retrieved library finger motion put on
//! the input's timeline through the DTW frame map (or uniformly rescaled), blended over the
//! retrievals, and continued past the segment's ends along its library take so that a
//! transition window around a boundary has motion on both sides.
use super::transition::slerp;
use super::SynthError;
use crate::estimate::retrieve::AlignedRetrieval;
use crate::library::Library;
use crate::motion::fingers::HandLayout;
use crate::motion::retarget::Retarget;
use crate::motion::Phase;
use glam::{Quat, Vec4};
use std::collections::HashMap;

/// How a retrieved segment's frames are laid onto the input segment's frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimeMap {
    /// Along the DTW warping path of the retrieval (paper §4.3).
    #[default]
    Dtw,
    /// The retrieved segment uniformly stretched or squeezed onto the input's frames.
    Uniform,
}

/// One estimated input segment: its frames (inclusive; consecutive pieces share or abut
/// their boundary frame), its phase, and what was retrieved for it (best first, blend
/// weights and frame maps as [`crate::estimate::retrieve::align`] gives them).
#[derive(Clone, Copy, Debug)]
pub struct Piece<'a> {
    pub start: usize,
    pub end: usize,
    pub phase: Phase,
    pub retrieved: &'a [AlignedRetrieval],
}

/// A piece's finger motion on input frames `first..first + len` (`len × joints` local
/// rotations); reading outside holds the nearest frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    pub first: usize,
    pub joints: usize,
    pub rotations: Vec<Quat>,
}

impl Track {
    /// Frames held.
    pub fn len(&self) -> usize {
        self.rotations.len() / self.joints.max(1)
    }

    pub fn is_empty(&self) -> bool {
        self.rotations.is_empty()
    }

    /// The pose at input frame `t` (the first or last held frame outside the track).
    pub fn pose(&self, t: usize) -> &[Quat] {
        let f = t
            .saturating_sub(self.first)
            .min(self.len().saturating_sub(1));
        &self.rotations[f * self.joints..(f + 1) * self.joints]
    }
}

/// Finger motion read from the library once per segment, retargeted to the working layout
/// where a segment's rig differs from it.
pub(crate) struct Source<'a> {
    library: &'a Library,
    layout: &'a HandLayout,
    fingers: HashMap<u32, Vec<Quat>>,
    retargets: HashMap<u32, Option<Retarget>>,
}

impl<'a> Source<'a> {
    pub(crate) fn new(library: &'a Library, layout: &'a HandLayout) -> Self {
        Source {
            library,
            layout,
            fingers: HashMap::new(),
            retargets: HashMap::new(),
        }
    }

    /// The library frames (fractional, relative to the retrieved segment's first frame) a
    /// retrieval shows at each frame of its piece: the warping path's map, smoothed over
    /// `smoothing` frames (σ of a Gaussian; 0 keeps the path's whole frames), or the
    /// segment stretched evenly.
    fn frame_map(a: &AlignedRetrieval, frames: usize, map: TimeMap, smoothing: f32) -> Vec<f32> {
        let n = a.frames.len();
        match map {
            TimeMap::Dtw => smoothed(&a.frames, smoothing),
            TimeMap::Uniform if n > 1 => (0..n)
                .map(|i| i as f32 * (frames as f32 - 1.0) / (n as f32 - 1.0))
                .collect(),
            TimeMap::Uniform => vec![0.0],
        }
    }

    /// The library frame shown at input frame `t` of `piece` given its frame map: the map
    /// within the piece, running on 1:1 beyond its ends.
    fn frame_at(map: &[f32], piece: &Piece, t: usize) -> f32 {
        if t < piece.start {
            map[0] - (piece.start - t) as f32
        } else if t > piece.end {
            map[map.len() - 1] + (t - piece.end) as f32
        } else {
            map[t - piece.start]
        }
    }

    /// The pose at a fractional library frame: slerped between the two whole frames
    /// around it (exactly the stored pose at a whole frame).
    fn pose_between(&mut self, segment: u32, frame: f32) -> Result<Vec<Quat>, SynthError> {
        let below = frame.floor();
        let u = frame - below;
        let a = self.pose(segment, below as i64)?;
        if u < 1e-4 {
            return Ok(a);
        }
        let b = self.pose(segment, below as i64 + 1)?;
        Ok(a.iter().zip(&b).map(|(p, q)| slerp(*p, *q, u)).collect())
    }

    /// The pose of library segment `segment` at `offset` frames from its first frame,
    /// walking the adjacent segments of its take beyond its ends and holding the take's
    /// first or last pose past those; in the working layout.
    fn pose(&mut self, segment: u32, offset: i64) -> Result<Vec<Quat>, SynthError> {
        let lib = self.library;
        let mut seg = segment as usize;
        let mut frame = lib.segments[seg].start as i64 + offset;
        loop {
            let s = &lib.segments[seg];
            if frame > s.end as i64 {
                match lib.adjacent(seg, true) {
                    Some(n) => seg = n,
                    None => frame = s.end as i64,
                }
            } else if frame < s.start as i64 {
                match lib.adjacent(seg, false) {
                    Some(p) => seg = p,
                    None => frame = s.start as i64,
                }
            } else {
                break;
            }
        }
        let s = lib.segments[seg];
        let joints = lib.layouts[s.layout as usize].joints.len();
        if let std::collections::hash_map::Entry::Vacant(e) = self.fingers.entry(seg as u32) {
            e.insert(lib.fingers(seg)?.into_owned());
        }
        let f = (frame - s.start as i64) as usize;
        let src = &self.fingers[&(seg as u32)][f * joints..(f + 1) * joints];
        let working = self.layout;
        let retarget = self.retargets.entry(s.layout).or_insert_with(|| {
            let from = &lib.layouts[s.layout as usize];
            (from != working).then(|| Retarget::new(from, working))
        });
        Ok(match retarget {
            None => src.to_vec(),
            Some(r) => {
                let mut out = vec![Quat::IDENTITY; working.joints.len()];
                r.apply(src, &mut out);
                out
            }
        })
    }

    /// The blended motion of `piece` on input frames `first..=last`.
    pub(crate) fn track(
        &mut self,
        piece: &Piece,
        first: usize,
        last: usize,
        map: TimeMap,
        smoothing: f32,
    ) -> Result<Track, SynthError> {
        let joints = self.layout.joints.len();
        let maps: Vec<Vec<f32>> = piece
            .retrieved
            .iter()
            .map(|a| {
                let frames = self.library.segments[a.segment as usize].frames();
                Self::frame_map(a, frames, map, smoothing)
            })
            .collect();
        if let ([a], [m]) = (piece.retrieved, maps.as_slice()) {
            // One retrieval: its poses as they are (normalising would only round them).
            let mut rotations = Vec::with_capacity((last + 1 - first) * joints);
            for t in first..=last {
                rotations.extend(self.pose_between(a.segment, Self::frame_at(m, piece, t))?);
            }
            return Ok(Track {
                first,
                joints,
                rotations,
            });
        }
        let mut acc = vec![Vec4::ZERO; (last + 1 - first) * joints];
        for (a, m) in piece.retrieved.iter().zip(&maps) {
            for t in first..=last {
                let pose = self.pose_between(a.segment, Self::frame_at(m, piece, t))?;
                for (slot, q) in acc[(t - first) * joints..].iter_mut().zip(pose) {
                    // Align signs with what is accumulated so far: q and −q are one rotation.
                    let q = Vec4::from(q);
                    *slot += if slot.dot(q) < 0.0 { -q } else { q } * a.weight;
                }
            }
        }
        let rotations = acc
            .into_iter()
            .map(|v| match v.try_normalize() {
                Some(v) => Quat::from_vec4(v),
                None => Quat::IDENTITY,
            })
            .collect();
        Ok(Track {
            first,
            joints,
            rotations,
        })
    }
}

/// `frames` smoothed by a Gaussian of σ = `sigma` samples, the ends extended by point
/// reflection (x(−k) = 2x(0) − x(k)) so that a steady rate passes unchanged and the first
/// and last values stay where they were; σ ≤ 0 gives the values as they are.
fn smoothed(frames: &[usize], sigma: f32) -> Vec<f32> {
    let x: Vec<f32> = frames.iter().map(|&f| f as f32).collect();
    let n = x.len() as isize;
    if sigma <= 0.0 || n < 3 {
        return x;
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let weight = |k: isize| (-0.5 * (k as f32 / sigma).powi(2)).exp();
    let total: f32 = (-radius..=radius).map(weight).sum();
    let at = |i: isize| -> f32 {
        // Point reflection about the ends, clamped for kernels longer than the map.
        if i < 0 {
            2.0 * x[0] - x[(-i).min(n - 1) as usize]
        } else if i >= n {
            2.0 * x[n as usize - 1] - x[(2 * (n - 1) - i).max(0) as usize]
        } else {
            x[i as usize]
        }
    };
    (0..n)
        .map(|t| {
            (-radius..=radius)
                .map(|k| weight(k) * at(t + k))
                .sum::<f32>()
                / total
        })
        .collect()
}
