//! The estimator for new inputs: one hand of a library fitted once, its candidate sets
//! resident on the backend, and per input take the decisions, the retrieval and the
//! input-aligned finger motion of every segment.
//!
//! ```no_run
//! use fmgpu::backend::{AnyBackend, BackendChoice};
//! use fmgpu::estimate::pipeline::{EstimateOptions, Estimator};
//! use fmgpu::gpu::GpuOptions;
//! use fmgpu::library::Library;
//! use fmgpu::mocap::{find_hands, read_bvh, HandSide};
//! use fmgpu::motion::analysis::{analyze_hand, take_features, AnalysisOptions};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let library = Library::load("gestures.fmlib".as_ref())?;
//! // Inputs are analysed with the settings the library was built with.
//! let analysis: AnalysisOptions = serde_json::from_value(library.build.analysis.clone())?;
//! let (backend, _warning) = AnyBackend::open(BackendChoice::Auto, &GpuOptions::from_env()?)?;
//! // Fit once per hand, then estimate as many takes as you like, several per call.
//! let estimator = Estimator::new(&backend, &library, HandSide::Right, EstimateOptions::default())?;
//! let mut takes = Vec::new();
//! for path in ["take_01.bvh", "take_02.bvh"] {
//!     let bvh = read_bvh(path.as_ref())?;
//!     let hands = find_hands(&bvh.skeleton, None)?;
//!     if let Some(map) = hands.get(HandSide::Right) {
//!         takes.push(analyze_hand(&bvh, map, &analysis)?);
//!     }
//! }
//! let refs: Vec<_> = takes.iter().collect();
//! let features = take_features(&backend, &refs)?;
//! let batch: Vec<_> = takes.iter().zip(&features).map(|(t, f)| (t, &f[..])).collect();
//! for estimates in estimator.estimate_takes(&batch)? {
//!     for e in &estimates {
//!         let best = &e.retrieved[0];
//!         println!(
//!             "frames {}..={}: library segment {} ({:?}), DTW {:.3}",
//!             e.start, e.end, best.segment, library.label_of(best.segment as usize), best.distance
//!         );
//!         // The retrieved finger motion mapped onto the input's frames: frames × joints
//!         // local rotations, in the layout of the retrieved segment's hand.
//!         let layout = &library.layouts[library.segments[best.segment as usize].layout as usize];
//!         let rotations = estimator.fingers(e, layout)?;
//!         assert_eq!(rotations.len(), (e.end - e.start + 1) * layout.joints.len());
//!     }
//! }
//! # Ok(())
//! # }
//! ```
use super::joerg::{self, JoergWeights};
use super::model::{
    adjacent_passives, contexts as contexts_of, Decision, Group, Model, ModelOptions,
    PassiveContext,
};
use super::retrieve::{
    align, blended_fingers, pairwise_matrix, AlignedRetrieval, ResidentSet, RetrievalSpace,
};
use crate::engine::{Backend, EngineError, Neighbor, SegmentFeatures, Trajectories};
use crate::library::{Library, LibraryError};
use crate::mocap::hand::HandSide;
use crate::motion::analysis::HandTake;
use crate::motion::fingers::HandLayout;
use crate::motion::Phase;
use glam::Quat;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};

/// Which estimation method runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The paper: phase, then gesture type, then DTW retrieval within the estimated class.
    Mousas,
    /// The paper's retrieval DTW over the whole library, no phase or type stage.
    Flat,
    /// The Jörg 2012 baseline (weighted multi-trajectory search, smoothed by DP).
    Joerg2012,
}

impl Method {
    pub const ALL: [Method; 3] = [Method::Mousas, Method::Flat, Method::Joerg2012];

    pub fn name(self) -> &'static str {
        match self {
            Method::Mousas => "mousas",
            Method::Flat => "flat",
            Method::Joerg2012 => "joerg2012",
        }
    }

    pub fn parse(name: &str) -> Option<Method> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }
}

/// Settings of an estimation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EstimateOptions {
    pub method: Method,
    pub model: ModelOptions,
    /// How many retrievals to blend (1 = the single best, as in the paper).
    pub blend: usize,
    /// Candidates per segment the Jörg baseline's dynamic programming considers.
    pub joerg_candidates: usize,
    /// Segments sampled to fit the Jörg weights (all pairs among them are warped).
    pub joerg_fit_sample: usize,
    /// Weight of the wrist position in the retrieval DTW (0 = orientation only, Eq. 10).
    pub position_weight: f32,
}

impl Default for EstimateOptions {
    fn default() -> Self {
        EstimateOptions {
            method: Method::Mousas,
            model: ModelOptions::default(),
            blend: 1,
            joerg_candidates: 10,
            joerg_fit_sample: 400,
            position_weight: 0.0,
        }
    }
}

/// Anything an estimation can fail on.
#[derive(Debug, thiserror::Error)]
pub enum EstimateError {
    #[error(transparent)]
    Model(#[from] super::model::ModelError),
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error(transparent)]
    Library(#[from] LibraryError),
    #[error("the input's {0} hand has no wrist trajectory to estimate from")]
    NoInput(HandSide),
    #[error("{features} feature rows given for a take of {segments} segments (compute them with motion::analysis::take_features)")]
    FeatureCount { features: usize, segments: usize },
}

/// What was estimated for one segment of the input.
#[derive(Clone, Debug, Serialize)]
pub struct SegmentEstimate {
    pub start: usize,
    pub end: usize,
    pub decision: Option<Decision>,
    /// The retrieved library segments, best first, with blend weights and frame maps.
    #[serde(skip)]
    pub retrieved: Vec<AlignedRetrieval>,
}

/// Per input segment: the decision (the paper's method only) and the retrieved segments.
type Retrieved = (Vec<Option<Decision>>, Vec<Vec<Neighbor>>);

/// One hand of a library, ready to estimate inputs.
pub struct Estimator<'a, B: Backend> {
    backend: &'a B,
    library: &'a Library,
    pub side: HandSide,
    pub options: EstimateOptions,
    pub model: Option<Model>,
    pub joerg: Option<JoergWeights>,
    /// Every segment of this hand (flat retrieval, alignment).
    all: ResidentSet<B>,
    /// The candidate groups (mousas), uploaded when first searched.
    groups: Mutex<BTreeMap<Group, Arc<ResidentSet<B>>>>,
    /// The four Jörg trajectory sets of every segment of this hand.
    joerg_sets: Option<[B::Refs; 4]>,
}

impl<'a, B: Backend> Estimator<'a, B> {
    pub fn new(
        backend: &'a B,
        library: &'a Library,
        side: HandSide,
        options: EstimateOptions,
    ) -> Result<Self, EstimateError> {
        let members: Vec<u32> = (0..library.len() as u32)
            .filter(|&i| library.segments[i as usize].side == side)
            .collect();
        if members.is_empty() {
            return Err(super::model::ModelError::NoSegments { side }.into());
        }
        let space = RetrievalSpace::for_hand(library, &members, options.position_weight);
        let all = ResidentSet::upload(backend, library, &members, space)?;
        let mut estimator = Estimator {
            backend,
            library,
            side,
            options,
            model: None,
            joerg: None,
            all,
            groups: Mutex::new(BTreeMap::new()),
            joerg_sets: None,
        };
        match options.method {
            Method::Mousas => {
                estimator.model = Some(Model::fit(library, side, |_| true, &options.model)?);
            }
            Method::Flat => {}
            Method::Joerg2012 => {
                let sets = joerg::library_sets(library, &members)?;
                estimator.joerg = Some(fit_joerg(backend, library, &members, &sets, &options)?);
                let [a, b, c, d] = sets;
                estimator.joerg_sets = Some([
                    backend.upload(&a)?,
                    backend.upload(&b)?,
                    backend.upload(&c)?,
                    backend.upload(&d)?,
                ]);
            }
        }
        Ok(estimator)
    }

    /// Every segment of this hand in the library.
    pub fn members(&self) -> &[u32] {
        &self.all.members
    }

    /// Estimates every segment of one hand of an input take (its features computed by
    /// [`crate::motion::analysis::take_features`]).
    pub fn estimate(
        &self,
        take: &HandTake,
        features: &[SegmentFeatures],
    ) -> Result<Vec<SegmentEstimate>, EstimateError> {
        Ok(self
            .estimate_takes(&[(take, features)])?
            .pop()
            .unwrap_or_default())
    }

    /// Estimates several takes of this hand at once: the same result as [`Self::estimate`]
    /// on each, with one backend search per candidate group and one alignment for all of
    /// them, so the per-call costs of the backend are paid once per batch (what an archive
    /// job wants).
    pub fn estimate_takes(
        &self,
        takes: &[(&HandTake, &[SegmentFeatures])],
    ) -> Result<Vec<Vec<SegmentEstimate>>, EstimateError> {
        if let Some((take, features)) = takes
            .iter()
            .find(|(take, features)| features.len() != take.segments.len())
        {
            return Err(EstimateError::FeatureCount {
                features: features.len(),
                segments: take.segments.len(),
            });
        }
        let space = self.all.space;
        let mut queries = Trajectories::new(space.dim()).map_err(EstimateError::Engine)?;
        let mut starts = Vec::with_capacity(takes.len());
        for (take, _) in takes {
            starts.push(queries.len());
            for s in &take.segments {
                space.push(&mut queries, take.orientations(s), take.positions(s))?;
            }
        }
        let k = self.options.blend.max(1);
        let (decisions, retrieved): Retrieved = match self.options.method {
            Method::Mousas => self.retrieve_mousas(&queries, takes, &starts, k)?,
            Method::Flat => (
                vec![None; queries.len()],
                self.all.nearest(self.backend, &queries, k)?,
            ),
            Method::Joerg2012 => {
                let mut found = Vec::with_capacity(queries.len());
                for (take, _) in takes {
                    found.extend(self.retrieve_joerg(take, k)?);
                }
                (vec![None; queries.len()], found)
            }
        };
        let aligned = align(self.backend, &self.all, &queries, &retrieved)?;
        let mut estimates = decisions.into_iter().zip(aligned);
        Ok(takes
            .iter()
            .map(|(take, _)| {
                take.segments
                    .iter()
                    .zip(estimates.by_ref())
                    .map(|(s, (decision, retrieved))| SegmentEstimate {
                        start: s.start,
                        end: s.end,
                        decision,
                        retrieved,
                    })
                    .collect()
            })
            .collect())
    }

    /// `queries` holds the segments of every take, take `t`'s from `starts[t]` on.
    fn retrieve_mousas(
        &self,
        queries: &Trajectories,
        takes: &[(&HandTake, &[SegmentFeatures])],
        starts: &[usize],
        k: usize,
    ) -> Result<Retrieved, EstimateError> {
        let model = self
            .model
            .as_ref()
            .ok_or(EstimateError::NoInput(self.side))?;
        let decisions: Vec<Decision> = takes
            .iter()
            .flat_map(|(_, features)| features.iter().map(|f| model.decide(f)))
            .collect();
        // Contexts are per take; their neighbour indices become indices into `queries`.
        let mut contexts = Vec::with_capacity(decisions.len());
        for (t, &start) in starts.iter().enumerate() {
            let end = starts.get(t + 1).copied().unwrap_or(decisions.len());
            contexts.extend(
                contexts_of(&decisions[start..end])
                    .into_iter()
                    .map(|mut c| {
                        c.neighbour = c.neighbour.map(|j| j + start);
                        c
                    }),
            );
        }
        let searched: Vec<Vec<Group>> = decisions
            .iter()
            .zip(&contexts)
            .map(|(d, c)| model.groups_for(d, Some(c)))
            .collect();
        // One batched search per group; a segment's k nearest over several groups are the
        // k nearest of their merged lists.
        let mut found: Vec<Vec<Neighbor>> = vec![Vec::new(); decisions.len()];
        let all_groups: BTreeSet<Group> = searched.iter().flatten().copied().collect();
        for group in all_groups {
            let wanted: Vec<usize> = (0..decisions.len())
                .filter(|&q| searched[q].contains(&group))
                .collect();
            let set = self.group_set(model, group)?;
            let sub = subset(queries, &wanted)?;
            for (q, row) in wanted.iter().zip(set.nearest(self.backend, &sub, k)?) {
                found[*q].extend(row);
            }
        }
        for row in &mut found {
            row.sort_by(|a, b| {
                a.distance
                    .total_cmp(&b.distance)
                    .then(a.index.cmp(&b.index))
            });
            row.dedup_by_key(|n| n.index);
            row.truncate(k);
        }
        if model.passive_context == PassiveContext::Take {
            self.take_coherent_passives(queries, &decisions, &contexts, &mut found, k)?;
        }
        Ok((decisions.into_iter().map(Some).collect(), found))
    }

    /// Re-retrieves each passive segment next to a stroke from the library preparations or
    /// retractions of the strokes retrieved for it (see [`PassiveContext::Take`]).
    fn take_coherent_passives(
        &self,
        queries: &Trajectories,
        decisions: &[Decision],
        contexts: &[super::model::Context],
        found: &mut [Vec<Neighbor>],
        k: usize,
    ) -> Result<(), EstimateError> {
        let mut pairs = Vec::new();
        let mut owners = Vec::new();
        for (q, (d, c)) in decisions.iter().zip(contexts).enumerate() {
            if d.phase.phase != Phase::Passive {
                continue;
            }
            let strokes: Vec<u32> = c
                .neighbour
                .map(|j| found[j].iter().map(|n| n.index).collect())
                .unwrap_or_default();
            for p in adjacent_passives(self.library, &strokes, c, |g| {
                self.all.members.binary_search(&g).is_ok()
            }) {
                let r = self.all.members.binary_search(&p).unwrap_or(0);
                pairs.push((q as u32, r as u32));
                owners.push((q, p));
            }
        }
        if pairs.is_empty() {
            return Ok(());
        }
        let d = self.backend.dtw(
            queries,
            &self.all.refs,
            crate::engine::Pairs::List(&pairs),
            &self.all.space.dtw(),
        )?;
        let mut replaced: BTreeMap<usize, Vec<Neighbor>> = BTreeMap::new();
        for ((q, p), distance) in owners.into_iter().zip(d) {
            replaced
                .entry(q)
                .or_default()
                .push(Neighbor { index: p, distance });
        }
        for (q, mut row) in replaced {
            row.sort_by(|a, b| {
                a.distance
                    .total_cmp(&b.distance)
                    .then(a.index.cmp(&b.index))
            });
            row.truncate(k);
            found[q] = row;
        }
        Ok(())
    }

    /// The resident set of a group, uploaded on first use.
    fn group_set(&self, model: &Model, group: Group) -> Result<Arc<ResidentSet<B>>, EstimateError> {
        let mut sets = self.groups.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(s) = sets.get(&group) {
            return Ok(Arc::clone(s));
        }
        let members = if group == Group::All {
            &model.all[..]
        } else {
            model.members(group)
        };
        let set = Arc::new(ResidentSet::upload(
            self.backend,
            self.library,
            members,
            self.all.space,
        )?);
        sets.insert(group, Arc::clone(&set));
        Ok(set)
    }

    fn retrieve_joerg(
        &self,
        take: &HandTake,
        k: usize,
    ) -> Result<Vec<Vec<Neighbor>>, EstimateError> {
        let (Some(weights), Some(refs)) = (&self.joerg, &self.joerg_sets) else {
            return Err(EstimateError::NoInput(self.side));
        };
        let mut sets = joerg::empty_sets()?;
        for s in &take.segments {
            joerg::push_segment(
                &mut sets,
                take.positions(s),
                take.orientations(s),
                take.wrist.fps,
            )?;
        }
        let nr = self.all.members.len();
        let mut per_kind = Vec::with_capacity(4);
        for kind in 0..4 {
            per_kind.push(self.backend.dtw(
                &sets[kind],
                &refs[kind],
                crate::engine::Pairs::Matrix,
                &joerg::kind_dtw(kind),
            )?);
        }
        let data: Vec<Vec<(u32, f32)>> = (0..take.segments.len())
            .map(|q| {
                let costs: Vec<f32> = (0..nr)
                    .map(|r| weights.cost(std::array::from_fn(|k| per_kind[k][q * nr + r])))
                    .collect();
                crate::engine::select_top_k(&costs, self.options.joerg_candidates)
                    .into_iter()
                    .map(|n| (self.all.members[n.index as usize], n.distance))
                    .collect()
            })
            .collect();
        let choice = joerg::choose_sequence(&data, weights, |a, b| {
            finger_jump(self.library, a, b).unwrap_or(0.0)
        });
        // The DP picks one segment per input segment; blending takes the next best by
        // data cost after it.
        Ok(data
            .iter()
            .zip(choice)
            .map(|(cands, c)| {
                let mut row: Vec<Neighbor> = Vec::with_capacity(k);
                if let Some(c) = c {
                    let d = cands.iter().find(|x| x.0 == c).map_or(0.0, |x| x.1);
                    row.push(Neighbor {
                        index: c,
                        distance: d,
                    });
                }
                for &(i, d) in cands {
                    if row.len() >= k {
                        break;
                    }
                    if Some(i) != c {
                        row.push(Neighbor {
                            index: i,
                            distance: d,
                        });
                    }
                }
                row
            })
            .collect())
    }

    /// The input-aligned finger motion of one estimated segment, in `layout`.
    pub fn fingers(
        &self,
        estimate: &SegmentEstimate,
        layout: &HandLayout,
    ) -> Result<Vec<Quat>, LibraryError> {
        blended_fingers(self.library, &estimate.retrieved, layout)
    }
}

/// The trajectories of `queries` at `which`, in that order.
fn subset(queries: &Trajectories, which: &[usize]) -> crate::engine::Result<Trajectories> {
    let mut t = Trajectories::new(queries.dim())?;
    for &q in which {
        t.push(queries.get(q))?;
    }
    Ok(t)
}

/// Finger-pose jump from the last frame of library segment `a` to the first of `b`.
pub fn finger_jump(library: &Library, a: u32, b: u32) -> Result<f32, LibraryError> {
    let (sa, sb) = (&library.segments[a as usize], &library.segments[b as usize]);
    if sa.layout != sb.layout {
        return Ok(0.0);
    }
    let j = library.layouts[sa.layout as usize].joints.len();
    let fa = library.fingers(a as usize)?;
    let fb = library.fingers(b as usize)?;
    Ok(joerg::pose_jump(&fa[fa.len() - j..], &fb[..j]))
}

/// Fits the Jörg weights on a spread sample of this hand's segments: all pairs among the
/// sample are warped for each kind, and the weights chosen by leave-one-out accuracy.
pub fn fit_joerg<B: Backend>(
    backend: &B,
    library: &Library,
    members: &[u32],
    sets: &[Trajectories; 4],
    options: &EstimateOptions,
) -> Result<JoergWeights, EstimateError> {
    let sample = super::model::spread_sample(members.len(), options.joerg_fit_sample);
    let mut matrices: [Vec<f32>; 4] = Default::default();
    for (kind, m) in matrices.iter_mut().enumerate() {
        *m = pairwise_matrix(
            backend,
            &subset(&sets[kind], &sample)?,
            &joerg::kind_dtw(kind),
        )?;
    }
    fit_joerg_on(library, members, &sample, &matrices)
}

/// Fits the Jörg weights from the four distance matrices among `sample` (positions in
/// `members`).
pub fn fit_joerg_on(
    library: &Library,
    members: &[u32],
    sample: &[usize],
    matrices: &[Vec<f32>; 4],
) -> Result<JoergWeights, EstimateError> {
    let class: Vec<u32> = sample
        .iter()
        .map(|&i| {
            let s = &library.segments[members[i] as usize];
            let phase = u32::from(s.phase == Phase::Active);
            phase + 2 * s.label.map_or(0, |l| l + 1)
        })
        .collect();
    let mut jumps = Vec::new();
    for (x, &i) in sample.iter().enumerate() {
        let j = sample[(x * 7 + 3) % sample.len()];
        if i != j {
            jumps.push(finger_jump(library, members[i], members[j])?);
        }
    }
    Ok(joerg::fit_weights(
        matrices,
        &class,
        joerg::typical_jump(jumps),
    ))
}
