//! Segment retrieval (paper §4.3, Eq. 10): the library segments whose wrist-orientation
//! trajectories are nearest the input's under DTW, and the input-aligned finger motion they
//! give: the warping path maps each input frame to a retrieved frame, and the k best
//! retrievals may be blended, weighted by their distances.
use crate::engine::{
    Backend, DtwOptions, FrameCost, Neighbor, ReferenceSet, Result as EngineResult, Trajectories,
};
use crate::library::{Library, LibraryError};
use crate::motion::retarget::Retarget;
use glam::{Quat, Vec3, Vec4};

/// The trajectories retrieval compares. With `position_weight` 0 they are the wrist
/// orientations alone under the quaternion frame cost (q and −q one rotation), as Eq. 10
/// has it; otherwise each frame also carries the wrist position scaled so that the frame
/// cost is min(|Δq|², |Σq|²) + w·|Δp|² ([`FrameCost::Quaternion`] with a Euclidean tail):
/// the sign of a quaternion never depends on which segments are in the library. Distances
/// are normalised by the query length (Eq. 10's 1/N).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RetrievalSpace {
    pub position_weight: f32,
}

impl RetrievalSpace {
    /// The paper's space: orientation only.
    pub const ORIENTATION: RetrievalSpace = RetrievalSpace {
        position_weight: 0.0,
    };

    /// The space of `position_weight` (negative values count as 0).
    pub fn new(position_weight: f32) -> Self {
        RetrievalSpace {
            position_weight: position_weight.max(0.0),
        }
    }

    pub fn dtw(&self) -> DtwOptions {
        DtwOptions::new()
            .cost(FrameCost::Quaternion)
            .normalize(true)
    }

    pub fn dim(&self) -> usize {
        if self.position_weight > 0.0 {
            7
        } else {
            4
        }
    }

    /// Appends one trajectory in this space to `set`: the quaternions as they are (the
    /// cost ignores their sign), then the positions scaled by √w.
    pub fn push(
        &self,
        set: &mut Trajectories,
        rotations: &[Quat],
        positions: &[Vec3],
    ) -> EngineResult<()> {
        if self.position_weight <= 0.0 {
            return set.push_quats(rotations);
        }
        let w = self.position_weight.sqrt();
        let mut frames = Vec::with_capacity(7 * rotations.len());
        for (q, p) in rotations.iter().zip(positions) {
            frames.extend_from_slice(&q.to_array());
            frames.extend_from_slice(&(*p * w).to_array());
        }
        set.push(&frames)
    }

    /// The trajectories of library segments, in the order given.
    pub fn library_set(&self, library: &Library, segments: &[u32]) -> EngineResult<Trajectories> {
        let mut t = Trajectories::new(self.dim())?;
        for &s in segments {
            self.push(
                &mut t,
                library.orientations(s as usize),
                library.positions(s as usize),
            )?;
        }
        Ok(t)
    }
}

/// The full `n × n` matrix of DTW distances among one set (row = query), from the
/// n(n − 1)/2 warps of `dtw_all_pairs`: the raw DTW cost is symmetric, only the
/// normalisation by the query's length differs between (i, j) and (j, i).
pub fn pairwise_matrix<B: Backend>(
    backend: &B,
    set: &Trajectories,
    opts: &DtwOptions,
) -> EngineResult<Vec<f32>> {
    let n = set.len();
    let refs = backend.upload(set)?;
    let raw = backend.dtw_all_pairs(&refs, &opts.normalize(false))?;
    let mut m = vec![0.0f32; n * n];
    let mut k = 0;
    for i in 0..n {
        for j in i + 1..n {
            m[i * n + j] = opts.finish(raw[k], set.frames_of(i));
            m[j * n + i] = opts.finish(raw[k], set.frames_of(j));
            k += 1;
        }
    }
    Ok(m)
}

/// A candidate set resident on the backend: the library indices and their uploaded
/// trajectories (uploaded once, searched by many queries).
pub struct ResidentSet<B: Backend> {
    pub members: Vec<u32>,
    pub refs: B::Refs,
    pub space: RetrievalSpace,
}

impl<B: Backend> ResidentSet<B> {
    /// Uploads the trajectories of `members` (library indices, any order).
    pub fn upload(
        backend: &B,
        library: &Library,
        members: &[u32],
        space: RetrievalSpace,
    ) -> EngineResult<Self> {
        let mut members = members.to_vec();
        members.sort_unstable();
        members.dedup();
        let refs = backend.upload(&space.library_set(library, &members)?)?;
        Ok(ResidentSet {
            members,
            refs,
            space,
        })
    }

    /// The `k` nearest members of each query that `allowed(query, library index)` keeps
    /// (library indices, nearest first).
    pub fn nearest_where(
        &self,
        backend: &B,
        queries: &Trajectories,
        k: usize,
        allowed: &(dyn Fn(usize, u32) -> bool + Sync),
    ) -> EngineResult<Vec<Vec<Neighbor>>> {
        if self.refs.is_empty() {
            return Ok(vec![Vec::new(); queries.len()]);
        }
        let members = &self.members;
        let top = backend.top_k_where(queries, &self.refs, k, &self.space.dtw(), &|q, r| {
            allowed(q, members[r])
        })?;
        Ok(self.to_library(top.neighbors))
    }

    fn to_library(&self, rows: Vec<Vec<Neighbor>>) -> Vec<Vec<Neighbor>> {
        rows.into_iter()
            .map(|row| {
                row.into_iter()
                    .map(|n| Neighbor {
                        index: self.members[n.index as usize],
                        distance: n.distance,
                    })
                    .collect()
            })
            .collect()
    }

    /// The `k` nearest members of each query (library indices, nearest first).
    pub fn nearest(
        &self,
        backend: &B,
        queries: &Trajectories,
        k: usize,
    ) -> EngineResult<Vec<Vec<Neighbor>>> {
        if self.refs.is_empty() {
            return Ok(vec![Vec::new(); queries.len()]);
        }
        let top = backend.top_k(queries, &self.refs, k, &self.space.dtw())?;
        Ok(self.to_library(top.neighbors))
    }
}

/// For each query frame, the reference frame the warping path maps it to: the middle of
/// the run of reference frames matched to it (a path may hold several per query frame).
pub fn frame_map(cells: &[(u32, u32)], query_frames: usize) -> Vec<usize> {
    let mut first = vec![usize::MAX; query_frames];
    let mut last = vec![0usize; query_frames];
    for &(q, r) in cells {
        let (q, r) = (q as usize, r as usize);
        if q < query_frames {
            first[q] = first[q].min(r);
            last[q] = last[q].max(r);
        }
    }
    // A valid path covers every query frame; keep a gap-free map even if one did not.
    let mut prev = 0;
    (0..query_frames)
        .map(|q| {
            if first[q] == usize::MAX {
                prev
            } else {
                prev = (first[q] + last[q]) / 2;
                prev
            }
        })
        .collect()
}

/// Blend weights of retrievals from their distances: inverse distance, normalised; an
/// exact match (distance 0) takes all the weight.
pub fn blend_weights(distances: &[f32]) -> Vec<f32> {
    if let Some(i) = distances.iter().position(|&d| d <= 0.0) {
        return (0..distances.len())
            .map(|j| if j == i { 1.0 } else { 0.0 })
            .collect();
    }
    let inv: Vec<f32> = distances.iter().map(|&d| 1.0 / d).collect();
    let total: f32 = inv.iter().sum();
    inv.iter().map(|w| w / total).collect()
}

/// One retrieved segment, mapped onto the query: which library segment, its weight in the
/// blend, and for every query frame the library frame (within the segment) it shows.
#[derive(Clone, Debug, PartialEq)]
pub struct AlignedRetrieval {
    pub segment: u32,
    pub distance: f32,
    pub weight: f32,
    pub frames: Vec<usize>,
}

/// Warping paths of every query against its retrieved segments, turned into frame maps.
/// `set` must hold every retrieved segment (members are sorted library indices).
pub fn align<B: Backend>(
    backend: &B,
    set: &ResidentSet<B>,
    queries: &Trajectories,
    retrieved: &[Vec<Neighbor>],
) -> EngineResult<Vec<Vec<AlignedRetrieval>>> {
    let mut pairs = Vec::new();
    for (q, row) in retrieved.iter().enumerate() {
        for n in row {
            let r = set.members.binary_search(&n.index).map_err(|_| {
                crate::engine::InputError::OutOfRange {
                    what: "retrieved segment (not in the resident set)",
                    index: n.index as usize,
                    len: set.members.len(),
                }
            })?;
            pairs.push((q as u32, r as u32));
        }
    }
    let mut paths = backend
        .warping_paths(queries, &set.refs, &pairs, &set.space.dtw())?
        .into_iter();
    Ok(retrieved
        .iter()
        .enumerate()
        .map(|(q, row)| {
            let weights = blend_weights(&row.iter().map(|n| n.distance).collect::<Vec<_>>());
            row.iter()
                .zip(weights)
                .zip(paths.by_ref())
                .map(|((n, w), p)| AlignedRetrieval {
                    segment: n.index,
                    distance: n.distance,
                    weight: w,
                    frames: frame_map(&p.cells, queries.frames_of(q)),
                })
                .collect()
        })
        .collect())
}

/// The finger motion the aligned retrievals give the query, `frames × joints` local
/// rotations in `target_layout` (a retrieval from another rig is retargeted to it). Each
/// joint is the weighted, sign-aligned mean of the retrievals' rotations at the mapped
/// frames.
pub fn blended_fingers(
    library: &Library,
    aligned: &[AlignedRetrieval],
    target_layout: &crate::motion::fingers::HandLayout,
) -> Result<Vec<Quat>, LibraryError> {
    let frames = aligned.first().map_or(0, |a| a.frames.len());
    let joints = target_layout.joints.len();
    let mut acc = vec![Vec4::ZERO; frames * joints];
    for a in aligned {
        let seg = &library.segments[a.segment as usize];
        let layout = &library.layouts[seg.layout as usize];
        let src = library.fingers(a.segment as usize)?;
        let src_joints = layout.joints.len();
        let retarget = (layout != target_layout).then(|| Retarget::new(layout, target_layout));
        let mut pose = vec![Quat::IDENTITY; joints];
        for (t, &f) in a.frames.iter().enumerate() {
            let frame = &src[f * src_joints..(f + 1) * src_joints];
            match &retarget {
                Some(r) => r.apply(frame, &mut pose),
                None => pose.copy_from_slice(frame),
            }
            for (j, &q) in pose.iter().enumerate() {
                let q = Vec4::from(q);
                let slot = &mut acc[t * joints + j];
                // Align signs with what is accumulated so far: q and −q are one rotation.
                let q = if slot.dot(q) < 0.0 { -q } else { q };
                *slot += q * a.weight;
            }
        }
    }
    Ok(acc
        .into_iter()
        .map(|v| super::stats::normalized_or(v, Quat::IDENTITY))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn position_frames_keep_their_quaternion_sign_and_cost_it_as_one_rotation() {
        use crate::cpu::CpuBackend;
        use crate::engine::Pairs;
        // One frame each: q against −q (the same rotation, 90° from the identity, where a
        // sign reference would be ambiguous), positions 0.5 apart in x, weight 4: the cost
        // is 0 + 4 · 0.25 = 1.
        let space = RetrievalSpace::new(4.0);
        let q = Quat::from_rotation_y(std::f32::consts::PI);
        let mut a = Trajectories::new(space.dim()).unwrap();
        let mut b = Trajectories::new(space.dim()).unwrap();
        space.push(&mut a, &[q], &[Vec3::ZERO]).unwrap();
        space
            .push(&mut b, &[-q], &[Vec3::new(0.5, 0.0, 0.0)])
            .unwrap();
        assert_eq!(&a.get(0)[..4], &q.to_array()[..], "pushed as given");
        assert_eq!(&b.get(0)[..4], &(-q).to_array()[..], "pushed as given");
        let cpu = CpuBackend::new();
        let refs = cpu.upload(&b).unwrap();
        let d = cpu.dtw(&a, &refs, Pairs::Matrix, &space.dtw()).unwrap();
        assert!((d[0] - 1.0).abs() < 1e-6, "{d:?}");
        assert_eq!(RetrievalSpace::new(-1.0), RetrievalSpace::ORIENTATION);
    }

    #[test]
    fn frame_map_takes_the_middle_of_each_run() {
        // Query frame 0 ↔ ref 0..=2, 1 ↔ 3, 2 ↔ 3, 3 ↔ 4..=5.
        let cells = [(0, 0), (0, 1), (0, 2), (1, 3), (2, 3), (3, 4), (3, 5)];
        assert_eq!(frame_map(&cells, 4), vec![1, 3, 3, 4]);
    }

    #[test]
    fn weights_are_inverse_distance_and_exact_matches_win() {
        let w = blend_weights(&[1.0, 2.0, 4.0]);
        let expect = [4.0 / 7.0, 2.0 / 7.0, 1.0 / 7.0];
        for (a, b) in w.iter().zip(expect) {
            assert!((a - b).abs() < 1e-6, "{w:?}");
        }
        assert_eq!(blend_weights(&[0.5, 0.0, 1.0]), vec![0.0, 1.0, 0.0]);
    }
}
