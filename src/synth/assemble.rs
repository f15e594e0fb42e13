//! One piece of the input per estimated segment: its retrieved library finger motion put on
//! the input's timeline through the DTW frame map (or uniformly rescaled), blended over the
//! retrievals, and continued past the segment's ends along its library take so that a
//! transition window around a boundary has motion on both sides.
use super::retarget::Retarget;
use super::SynthError;
use crate::estimate::retrieve::AlignedRetrieval;
use crate::library::Library;
use crate::motion::fingers::HandLayout;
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

    /// The library frame a retrieval shows at input frame `t` of a piece, relative to the
    /// retrieved segment's first frame (negative before it, past its end after it: time
    /// runs 1:1 beyond the mapped ends).
    fn relative_frame(
        a: &AlignedRetrieval,
        frames: usize,
        piece: &Piece,
        map: TimeMap,
        t: usize,
    ) -> i64 {
        let n = piece.end - piece.start + 1;
        let at = |i: usize| -> i64 {
            match map {
                TimeMap::Dtw => a.frames[i] as i64,
                TimeMap::Uniform if n > 1 => {
                    ((i as f64) * (frames as f64 - 1.0) / (n as f64 - 1.0)).round() as i64
                }
                TimeMap::Uniform => 0,
            }
        };
        if t < piece.start {
            at(0) - (piece.start - t) as i64
        } else if t > piece.end {
            at(n - 1) + (t - piece.end) as i64
        } else {
            at(t - piece.start)
        }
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
        if !self.fingers.contains_key(&(seg as u32)) {
            let f = lib.fingers(seg)?.into_owned();
            self.fingers.insert(seg as u32, f);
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
    ) -> Result<Track, SynthError> {
        let joints = self.layout.joints.len();
        if let [a] = piece.retrieved {
            // One retrieval: its poses as they are (normalising would only round them).
            let frames = self.library.segments[a.segment as usize].frames();
            let mut rotations = Vec::with_capacity((last + 1 - first) * joints);
            for t in first..=last {
                let offset = Self::relative_frame(a, frames, piece, map, t);
                rotations.extend(self.pose(a.segment, offset)?);
            }
            return Ok(Track {
                first,
                joints,
                rotations,
            });
        }
        let mut acc = vec![Vec4::ZERO; (last + 1 - first) * joints];
        for a in piece.retrieved {
            let frames = self.library.segments[a.segment as usize].frames();
            for t in first..=last {
                let offset = Self::relative_frame(a, frames, piece, map, t);
                let pose = self.pose(a.segment, offset)?;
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
