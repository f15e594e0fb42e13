//! The one estimation path. A [`HandIndex`] holds one hand of a library resident on the
//! backend; an [`Estimator`] is the method fitted on the segments of that hand it may use —
//! all of them for a user, the library minus the held-out items in cross-validation — and
//! [`estimate_folds`] estimates input takes under one or many such fits at once: phase and
//! type decisions, retrieval, and the input-aligned finger motion of every segment.
//! `estimate`, `synth`, `eval` and `bench` all call it.
//!
//! ```no_run
//! use fmgpu::backend::{AnyBackend, BackendChoice};
//! use fmgpu::estimate::pipeline::{EstimateOptions, Estimator, Method};
//! use fmgpu::gpu::GpuOptions;
//! use fmgpu::library::Library;
//! use fmgpu::mocap::{find_hands, read_bvh, HandSide};
//! use fmgpu::motion::analysis::{analyze_hand, take_features};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let library = Library::load("gestures.fmlib".as_ref())?;
//! let (backend, _warning) = AnyBackend::open(BackendChoice::Auto, &GpuOptions::from_env()?)?;
//! // Fit once per hand, then estimate as many takes as you like, several per call.
//! // The paper's segment retrieval (the default, `Method::Frames`, gives `fingers` per frame).
//! let options = EstimateOptions { method: Method::Mousas, ..EstimateOptions::default() };
//! let estimator = Estimator::new(&backend, &library, HandSide::Right, options)?;
//! let mut takes = Vec::new();
//! for path in ["take_01.bvh", "take_02.bvh"] {
//!     let bvh = read_bvh(path.as_ref())?;
//!     let hands = find_hands(&bvh.skeleton, None)?;
//!     if let Some(map) = hands.get(HandSide::Right) {
//!         // Inputs are analysed with the settings the library was built with.
//!         takes.push(analyze_hand(&bvh, map, &library.build.analysis)?);
//!     }
//! }
//! let refs: Vec<_> = takes.iter().collect();
//! let features = take_features(&backend, &refs)?;
//! let batch: Vec<_> = takes.iter().zip(&features).map(|(t, f)| (t, &f[..])).collect();
//! for estimates in estimator.estimate_takes(&batch)? {
//!     for e in &estimates.segments {
//!         let best = &e.retrieved[0];
//!         println!(
//!             "frames {}..={}: {} {:?}, library segment {}, DTW {:.3}",
//!             e.start, e.end, e.phase.name(), e.gesture.map(|g| &library.labels[g as usize]),
//!             best.segment, best.distance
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
use super::candidates::{adjacent_passives, contexts as contexts_of, Context, Group};
use super::frames::{
    FrameEstimate, FrameFit, FrameOptions, FrameRestrict, FrameSet, LibraryFrames,
};
use super::joerg::{self, JoergWeights};
use super::model::{spread_sample, Decision, Model, ModelOptions};
use super::retrieve::{
    align, blended_fingers, pairwise_matrix, AlignedRetrieval, ResidentSet, RetrievalSpace,
};
use super::tune::{tune_frames, FrameTuning, TuneOptions};
use crate::engine::{select_top_k, Backend, EngineError, Neighbor, SegmentFeatures, Trajectories};
use crate::library::{Library, LibraryError};
use crate::mocap::hand::HandSide;
use crate::motion::analysis::HandTake;
use crate::motion::fingers::HandLayout;
use crate::motion::Phase;
use glam::Quat;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::{Arc, Mutex, OnceLock};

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
    /// Per frame: the nearest library frames over a wrist-motion window, their finger
    /// poses averaged (see [`super::frames`]).
    Frames,
}

impl Method {
    pub const ALL: [Method; 4] = [
        Method::Mousas,
        Method::Flat,
        Method::Joerg2012,
        Method::Frames,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Method::Mousas => "mousas",
            Method::Flat => "flat",
            Method::Joerg2012 => "joerg2012",
            Method::Frames => "frames",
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
    /// The per-frame method's settings (what tuning does not choose, when it tunes).
    pub frames: FrameOptions,
    /// Where the per-frame method's window, weights, k and smoothing come from.
    pub frames_tune: FrameTune,
}

/// Where the per-frame method's tunable settings come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameTune {
    /// As given in [`EstimateOptions::frames`].
    Off,
    /// The library's stored choice for the hand ([`crate::library::BuildInfo::frame_tuning`],
    /// chosen by `fmgpu index`); tuned now when it has none.
    Stored,
    /// Tuned now on the segments the fit may use (what cross-validation does per fold).
    Now,
}

impl Default for EstimateOptions {
    fn default() -> Self {
        EstimateOptions {
            method: Method::Frames,
            model: ModelOptions::default(),
            blend: 1,
            joerg_candidates: 10,
            joerg_fit_sample: 400,
            position_weight: 0.0,
            frames: FrameOptions::default(),
            frames_tune: FrameTune::Stored,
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
    #[error("{features} feature rows given for a take of {segments} segments (compute them with motion::analysis::take_features)")]
    FeatureCount { features: usize, segments: usize },
    #[error("estimators estimated together must share one hand index and one set of options")]
    MixedFolds,
    #[error("the estimator's retrieval space (position weight {estimator}) differs from its hand index's ({index})")]
    SpaceMismatch { estimator: f32, index: f32 },
}

/// What was estimated for one segment of the input.
#[derive(Clone, Debug, Serialize)]
pub struct SegmentEstimate {
    /// First and last input frame (inclusive).
    pub start: usize,
    pub end: usize,
    /// The phase reported: the phase decision's (the paper's method), else the retrieved
    /// segment's.
    pub phase: Phase,
    /// The gesture type reported for an active segment (index into the library's labels):
    /// the retrieved segment's when it is an active, labelled one (with a type shortlist the
    /// retrieval settles the type), else the type decision's.
    pub gesture: Option<u32>,
    /// The paper's method only: the phase and type decisions.
    pub decision: Option<Decision>,
    /// The retrieved library segments, best first, with blend weights and frame maps.
    #[serde(skip)]
    pub retrieved: Vec<AlignedRetrieval>,
}

/// What was estimated for one take of one hand.
#[derive(Clone, Debug, Default)]
pub struct TakeEstimate {
    pub segments: Vec<SegmentEstimate>,
    /// The per-frame method: the take's finger motion, `frames × joints` local rotations in
    /// the library's working layout for the hand ([`Library::working_layout`]). The segment
    /// methods leave it to synthesis to assemble their retrievals.
    pub fingers: Option<Vec<Quat>>,
    /// The per-frame method: each frame's confidence in [0, 1] (1: its nearest library
    /// frames are as near as a known gesture's; see [`super::frames::Confidence`]).
    pub confidence: Option<Vec<f32>>,
}

/// One hand of a library resident on the backend: what every fit of that hand shares (its
/// retrieval trajectories, the candidate groups' sets, the Jörg trajectory sets), uploaded
/// once however many folds a cross-validation fits.
pub struct HandIndex<'a, B: Backend> {
    backend: &'a B,
    library: &'a Library,
    side: HandSide,
    /// Every segment of this hand (sorted library indices), resident in the retrieval
    /// space: flat retrieval, take-coherent passives and alignment search it.
    all: ResidentSet<B>,
    /// The candidate groups over every segment of the hand, uploaded when first searched.
    groups: Mutex<BTreeMap<Group, Arc<ResidentSet<B>>>>,
    /// The four Jörg trajectory sets of every segment of the hand, uploaded when first used.
    joerg_sets: OnceLock<[B::Refs; 4]>,
    /// All-pairs distances of the Jörg kinds among the hand's segments, when
    /// [`HandIndex::precompute_pairs`] computed them for many fits.
    joerg_pairs: OnceLock<JoergPairs>,
    /// Every frame of the hand with its window features, per window shape used.
    frames: Mutex<Vec<Arc<LibraryFrames>>>,
}

impl<'a, B: Backend> HandIndex<'a, B> {
    /// Uploads one hand of `library` in the retrieval space of `position_weight`.
    pub fn new(
        backend: &'a B,
        library: &'a Library,
        side: HandSide,
        position_weight: f32,
    ) -> Result<Self, EstimateError> {
        let members: Vec<u32> = (0..library.len() as u32)
            .filter(|&i| library.segments[i as usize].side == side)
            .collect();
        Self::of_segments(backend, library, side, position_weight, members)
    }

    /// As [`HandIndex::new`], over `members` only (sorted library indices of the hand's
    /// segments): a part of the library, with the rest never read.
    pub fn of_segments(
        backend: &'a B,
        library: &'a Library,
        side: HandSide,
        position_weight: f32,
        members: Vec<u32>,
    ) -> Result<Self, EstimateError> {
        if members.is_empty() {
            return Err(super::model::ModelError::NoSegments { side }.into());
        }
        let space = RetrievalSpace::new(position_weight);
        Ok(HandIndex {
            backend,
            library,
            side,
            all: ResidentSet::upload(backend, library, &members, space)?,
            groups: Mutex::new(BTreeMap::new()),
            joerg_sets: OnceLock::new(),
            joerg_pairs: OnceLock::new(),
            frames: Mutex::new(Vec::new()),
        })
    }

    pub fn side(&self) -> HandSide {
        self.side
    }

    pub fn library(&self) -> &'a Library {
        self.library
    }

    pub fn backend(&self) -> &'a B {
        self.backend
    }

    /// Every segment of this hand (sorted library indices).
    pub fn members(&self) -> &[u32] {
        &self.all.members
    }

    pub fn space(&self) -> RetrievalSpace {
        self.all.space
    }

    /// Every segment of the hand, resident in the retrieval space.
    pub fn resident(&self) -> &ResidentSet<B> {
        &self.all
    }

    /// The position of library segment `segment` among [`HandIndex::members`].
    fn position(&self, segment: u32) -> Option<usize> {
        self.all.members.binary_search(&segment).ok()
    }

    /// The resident set of a group (every segment of the hand in it), uploaded on first use.
    fn group_set(&self, group: Group) -> Result<Arc<ResidentSet<B>>, EstimateError> {
        let mut sets = self.groups.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(s) = sets.get(&group) {
            return Ok(Arc::clone(s));
        }
        let members: Vec<u32> = self
            .all
            .members
            .iter()
            .copied()
            .filter(|&i| {
                group.contains(
                    &self.library.segments[i as usize],
                    self.library.role(i as usize),
                )
            })
            .collect();
        let set = Arc::new(ResidentSet::upload(
            self.backend,
            self.library,
            &members,
            self.all.space,
        )?);
        sets.insert(group, Arc::clone(&set));
        Ok(set)
    }

    /// The Jörg trajectory sets of every member, uploaded on first use.
    fn joerg_sets(&self) -> Result<&[B::Refs; 4], EstimateError> {
        if let Some(s) = self.joerg_sets.get() {
            return Ok(s);
        }
        let sets = joerg::library_sets(self.library, &self.all.members)?;
        let [a, b, c, d] = sets;
        let uploaded = [
            self.backend.upload(&a)?,
            self.backend.upload(&b)?,
            self.backend.upload(&c)?,
            self.backend.upload(&d)?,
        ];
        // Another thread may have won the race; either upload is the same data.
        Ok(self.joerg_sets.get_or_init(|| uploaded))
    }

    /// Every frame of the hand's segments with its window features for `window`'s shape,
    /// built on first use (and shared by every fit).
    pub fn library_frames(
        &self,
        window: &super::frames::WindowOptions,
    ) -> Result<Arc<LibraryFrames>, EstimateError> {
        let shape = (window.half_width_s, window.samples_per_side);
        let mut cache = self.frames.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(f) = cache.iter().find(|f| f.shape == shape) {
            return Ok(Arc::clone(f));
        }
        let built = Arc::new(LibraryFrames::build(
            self.library,
            &self.all.members,
            window,
        )?);
        cache.push(Arc::clone(&built));
        Ok(built)
    }

    /// Computes the all-pairs Jörg distances among every member once, so that the many fits
    /// of a cross-validation read their samples' matrices instead of warping them again,
    /// and a query that is a member's own trajectories reads its row.
    pub fn precompute_pairs(&self) -> Result<(), EstimateError> {
        if self.joerg_pairs.get().is_some() {
            return Ok(());
        }
        let sets = joerg::library_sets(self.library, &self.all.members)?;
        let mut matrices: [Vec<f32>; 4] = Default::default();
        for (kind, m) in matrices.iter_mut().enumerate() {
            *m = pairwise_matrix(self.backend, &sets[kind], &joerg::kind_dtw(kind))?;
        }
        let mut by_content: HashMap<u64, Vec<usize>> = HashMap::new();
        for p in 0..self.all.members.len() {
            by_content
                .entry(trajectories_key(&sets, p))
                .or_default()
                .push(p);
        }
        let _ = self.joerg_pairs.set(JoergPairs {
            matrices,
            sets,
            by_content,
        });
        Ok(())
    }

    /// The Jörg distances of every query of `queries` to every member (`nq × n` per kind,
    /// row = query), read from the precomputed pairs when each query's four trajectories
    /// are bit for bit a member's (a cross-validation's held-out segments): the values a
    /// warp would give, since the warp of a pair does not depend on which is the query.
    /// `None` when there are no pairs or some query is not a member.
    fn precomputed_rows(&self, queries: &[Trajectories; 4]) -> Option<[Vec<f32>; 4]> {
        let pairs = self.joerg_pairs.get()?;
        let n = self.all.members.len();
        let rows: Vec<usize> = (0..queries[0].len())
            .map(|q| {
                pairs
                    .by_content
                    .get(&trajectories_key(queries, q))?
                    .iter()
                    .copied()
                    .find(|&p| (0..4).all(|k| pairs.sets[k].get(p) == queries[k].get(q)))
            })
            .collect::<Option<_>>()?;
        Some(std::array::from_fn(|k| {
            let mut m = Vec::with_capacity(rows.len() * n);
            for &p in &rows {
                m.extend_from_slice(&pairs.matrices[k][p * n..(p + 1) * n]);
            }
            m
        }))
    }

    /// The four Jörg distance matrices among `sample` (positions in the members), row =
    /// query: read from the precomputed matrices when there are some, else warped now.
    fn joerg_matrices(&self, sample: &[usize]) -> Result<[Vec<f32>; 4], EstimateError> {
        if let Some(pairs) = self.joerg_pairs.get() {
            let n = self.all.members.len();
            return Ok(std::array::from_fn(|k| {
                let mut m = Vec::with_capacity(sample.len() * sample.len());
                for &a in sample {
                    m.extend(sample.iter().map(|&b| pairs.matrices[k][a * n + b]));
                }
                m
            }));
        }
        let chosen: Vec<u32> = sample.iter().map(|&i| self.all.members[i]).collect();
        let sets = joerg::library_sets(self.library, &chosen)?;
        let mut matrices: [Vec<f32>; 4] = Default::default();
        for (kind, m) in matrices.iter_mut().enumerate() {
            *m = pairwise_matrix(self.backend, &sets[kind], &joerg::kind_dtw(kind))?;
        }
        Ok(matrices)
    }
}

/// The Jörg kinds' all-pairs distances among a hand's members (`n × n` each, row = query),
/// with the members' trajectories and an index of them by content.
struct JoergPairs {
    matrices: [Vec<f32>; 4],
    sets: [Trajectories; 4],
    by_content: HashMap<u64, Vec<usize>>,
}

/// A hash of trajectory `i`'s values in all four kinds (bit patterns).
fn trajectories_key(sets: &[Trajectories; 4], i: usize) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for set in sets {
        let values = set.get(i);
        values.len().hash(&mut h);
        for v in values {
            v.to_bits().hash(&mut h);
        }
    }
    h.finish()
}

/// The method fitted on the segments of one hand it may use.
pub struct Estimator<'a, B: Backend> {
    index: Arc<HandIndex<'a, B>>,
    pub options: EstimateOptions,
    /// Library segments of the hand this fit may not use (sorted): the held-out items of a
    /// cross-validation fold; empty for a user's estimator.
    excluded: Vec<u32>,
    pub model: Option<Model>,
    pub joerg: Option<JoergWeights>,
    /// The per-frame method's scaling and reference sets.
    pub frames: Option<FrameFit<B>>,
    /// The per-frame method's tuning, when this fit tuned (or read the library's).
    pub tuning: Option<FrameTuning>,
}

impl<'a, B: Backend> Estimator<'a, B> {
    /// Uploads one hand of `library` and fits the method on all of it.
    pub fn new(
        backend: &'a B,
        library: &'a Library,
        side: HandSide,
        options: EstimateOptions,
    ) -> Result<Self, EstimateError> {
        let index = HandIndex::new(backend, library, side, options.position_weight)?;
        Self::with_index(Arc::new(index), options, |_| true)
    }

    /// Fits the method on the segments of `index` that `keep` (on library indices) keeps:
    /// cross-validation fits each fold this way, with its held-out items left out.
    pub fn with_index(
        index: Arc<HandIndex<'a, B>>,
        options: EstimateOptions,
        keep: impl Fn(u32) -> bool,
    ) -> Result<Self, EstimateError> {
        let index_weight = index.space().position_weight;
        if index_weight != options.position_weight.max(0.0) {
            return Err(EstimateError::SpaceMismatch {
                estimator: options.position_weight,
                index: index_weight,
            });
        }
        let excluded: Vec<u32> = index
            .members()
            .iter()
            .copied()
            .filter(|&g| !keep(g))
            .collect();
        let mut estimator = Estimator {
            index,
            options,
            excluded,
            model: None,
            joerg: None,
            frames: None,
            tuning: None,
        };
        let (library, side) = (estimator.index.library, estimator.index.side);
        match options.method {
            Method::Mousas => {
                let allowed = |i: usize| estimator.keeps(i as u32);
                estimator.model = Some(Model::fit(library, side, allowed, &options.model)?);
            }
            Method::Flat => {}
            Method::Joerg2012 => estimator.joerg = Some(estimator.fit_joerg()?),
            Method::Frames => {
                if options.frames.restrict == FrameRestrict::Type {
                    let allowed = |i: usize| estimator.keeps(i as u32);
                    estimator.model = Some(Model::fit(library, side, allowed, &options.model)?);
                }
                let tuning = estimator.frame_tuning()?;
                let frame_options = tuning.as_ref().map_or(options.frames, |t| t.chosen);
                estimator.tuning = tuning;
                let frames = estimator.index.library_frames(&frame_options.window)?;
                let rows = Arc::clone(&frames);
                let backend = estimator.index.backend;
                estimator.frames = Some(FrameFit::new(
                    backend,
                    library,
                    frames,
                    frame_options,
                    |g| estimator.keeps(g),
                    |r| rows.source[r],
                )?);
            }
        }
        Ok(estimator)
    }

    /// The per-frame tuning this fit runs with, as [`EstimateOptions::frames_tune`] asks: the
    /// library's stored one only when the fit may use every segment (a fold's must not
    /// have seen its held-out items).
    fn frame_tuning(&self) -> Result<Option<FrameTuning>, EstimateError> {
        let library = self.index.library;
        let stored = library
            .build
            .frame_tuning
            .iter()
            .find(|t| t.side == self.index.side);
        let tune_now = || -> Result<Option<FrameTuning>, EstimateError> {
            let base = self.options.frames;
            let tuned = tune_frames(
                &self.index,
                base,
                |g| self.keeps(g),
                &TuneOptions::default(),
            )?;
            Ok(Some(tuned))
        };
        match self.options.frames_tune {
            FrameTune::Off => Ok(None),
            FrameTune::Stored => match stored {
                Some(t) if self.excluded.is_empty() => Ok(Some(FrameTuning {
                    chosen: FrameOptions {
                        restrict: self.options.frames.restrict,
                        stride: self.options.frames.stride,
                        confidence: self.options.frames.confidence,
                        ..t.chosen
                    },
                    ..t.clone()
                })),
                _ => tune_now(),
            },
            FrameTune::Now => tune_now(),
        }
    }

    pub fn index(&self) -> &Arc<HandIndex<'a, B>> {
        &self.index
    }

    pub fn side(&self) -> HandSide {
        self.index.side
    }

    /// Whether this fit may use library segment `segment` (of its hand).
    pub fn keeps(&self, segment: u32) -> bool {
        self.index.position(segment).is_some() && self.excluded.binary_search(&segment).is_err()
    }

    /// The segments this fit uses (sorted library indices).
    pub fn members(&self) -> Vec<u32> {
        self.index
            .members()
            .iter()
            .copied()
            .filter(|&g| self.keeps(g))
            .collect()
    }

    /// The Jörg weights, fitted once per library (METHOD.md) on a spread sample of the
    /// segments this fit uses: all pairs among the sample warped for each kind, the
    /// weights chosen by leave-one-out accuracy.
    fn fit_joerg(&self) -> Result<JoergWeights, EstimateError> {
        let kept = self.members();
        let sample = spread_sample(kept.len(), self.options.joerg_fit_sample);
        let positions: Vec<usize> = sample
            .iter()
            .filter_map(|&i| self.index.position(kept[i]))
            .collect();
        let matrices = self.index.joerg_matrices(&positions)?;
        fit_joerg_on(self.index.library, &kept, &sample, &matrices)
    }

    /// Estimates every segment of one hand of an input take (its features computed by
    /// [`crate::motion::analysis::take_features`]).
    pub fn estimate(
        &self,
        take: &HandTake,
        features: &[SegmentFeatures],
    ) -> Result<TakeEstimate, EstimateError> {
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
        takes: &[TakeInput<'_>],
    ) -> Result<Vec<TakeEstimate>, EstimateError> {
        Ok(estimate_folds(&[(self, takes)])?.pop().unwrap_or_default())
    }

    /// The input-aligned finger motion of one estimated segment, in `layout`.
    pub fn fingers(
        &self,
        estimate: &SegmentEstimate,
        layout: &HandLayout,
    ) -> Result<Vec<Quat>, LibraryError> {
        blended_fingers(self.index.library, &estimate.retrieved, layout)
    }
}

/// An input take of one hand with its segment features.
pub type TakeInput<'t> = (&'t HandTake, &'t [SegmentFeatures]);

/// Where one query segment comes from: its fit.
#[derive(Clone, Copy)]
struct Owner {
    fold: usize,
}

/// Estimates takes under several fits of one hand index at once — each take by its own
/// fit, every backend search batched over all of them — so the folds of a
/// cross-validation cost a few large searches instead of many small ones. Returns, per
/// fold, per take, the segment estimates. All fits must share one index and one set of
/// options.
pub fn estimate_folds<'a, B: Backend>(
    folds: &[(&Estimator<'a, B>, &[TakeInput<'_>])],
) -> Result<Vec<Vec<TakeEstimate>>, EstimateError> {
    let Some((first, _)) = folds.first() else {
        return Ok(Vec::new());
    };
    if folds
        .iter()
        .any(|(e, _)| !Arc::ptr_eq(&e.index, &first.index) || e.options != first.options)
    {
        return Err(EstimateError::MixedFolds);
    }
    let index = &first.index;
    let options = first.options;
    // Every query segment, fold after fold and take after take.
    let mut queries = Trajectories::new(index.space().dim()).map_err(EstimateError::Engine)?;
    let mut owners = Vec::new();
    let mut take_starts = Vec::new();
    let mut takes: Vec<TakeInput<'_>> = Vec::new();
    for (f, (_, fold_takes)) in folds.iter().enumerate() {
        for &(take, features) in fold_takes.iter() {
            if features.len() != take.segments.len() {
                return Err(EstimateError::FeatureCount {
                    features: features.len(),
                    segments: take.segments.len(),
                });
            }
            take_starts.push(queries.len());
            for s in &take.segments {
                index
                    .space()
                    .push(&mut queries, take.orientations(s), take.positions(s))?;
                owners.push(Owner { fold: f });
            }
            takes.push((take, features));
        }
    }
    let search = Search {
        index,
        fits: folds.iter().map(|(e, _)| *e).collect(),
        owners: &owners,
        queries: &queries,
        k: options.blend.max(1),
    };
    let mut per_frame: Vec<Option<FrameEstimate>> = vec![None; takes.len()];
    let (decisions, retrieved) = match options.method {
        Method::Mousas => search.mousas(&takes, &take_starts)?,
        Method::Flat => (vec![None; queries.len()], search.flat()?),
        Method::Joerg2012 => (
            vec![None; queries.len()],
            search.joerg(&takes, &take_starts)?,
        ),
        Method::Frames => {
            let (decisions, found) = search.frames(&takes, &take_starts)?;
            per_frame = found.into_iter().map(Some).collect();
            (decisions, vec![Vec::new(); queries.len()])
        }
    };
    let aligned = align(index.backend, &index.all, &queries, &retrieved)?;
    let library = index.library;
    let mut out: Vec<Vec<TakeEstimate>> = folds
        .iter()
        .map(|(_, t)| Vec::with_capacity(t.len()))
        .collect();
    let mut per_query = decisions.into_iter().zip(aligned);
    for (t, (take, _)) in takes.iter().enumerate() {
        let fold = owners[take_starts[t]].fold;
        let frame = per_frame[t].take();
        let segments = take
            .segments
            .iter()
            .enumerate()
            .zip(per_query.by_ref())
            .map(|((i, s), (decision, retrieved))| {
                let votes = frame.as_ref().and_then(|f| f.votes.get(i));
                let best = retrieved
                    .first()
                    .map(|r| &library.segments[r.segment as usize]);
                let phase = decision
                    .as_ref()
                    .map(|d| d.phase.phase)
                    .or(best.map(|b| b.phase))
                    .or(votes.map(|v| v.phase()))
                    .unwrap_or(Phase::Passive);
                let retrieved_type = best
                    .filter(|b| b.phase == Phase::Active)
                    .and_then(|b| b.label)
                    .or(votes.and_then(|v| v.label()));
                let decided_type = decision
                    .as_ref()
                    .and_then(|d| d.shortlist.first().copied().or(d.gesture.map(|g| g.label)));
                let gesture = match phase {
                    // With a decision the per-frame search stayed within its type.
                    Phase::Active if frame.is_some() => decided_type.or(retrieved_type),
                    Phase::Active => retrieved_type.or(decided_type),
                    Phase::Passive => None,
                };
                SegmentEstimate {
                    start: s.start,
                    end: s.end,
                    phase,
                    gesture,
                    decision,
                    retrieved,
                }
            })
            .collect();
        let (fingers, confidence) = frame.map(|f| (f.rotations, f.confidence)).unzip();
        out[fold].push(TakeEstimate {
            segments,
            fingers,
            confidence,
        });
    }
    Ok(out)
}

/// Per query segment: the decision (the paper's method only) and the retrieved segments.
type Retrieved = (Vec<Option<Decision>>, Vec<Vec<Neighbor>>);

/// One batch of query segments and the fits they are estimated under.
struct Search<'s, 'a, B: Backend> {
    index: &'s HandIndex<'a, B>,
    fits: Vec<&'s Estimator<'a, B>>,
    owners: &'s [Owner],
    queries: &'s Trajectories,
    k: usize,
}

impl<B: Backend> Search<'_, '_, B> {
    fn fit(&self, q: usize) -> &Estimator<'_, B> {
        self.fits[self.owners[q].fold]
    }

    /// Whether query `q`'s fit may use library segment `segment`.
    fn allowed(&self, q: usize, segment: u32) -> bool {
        self.fit(q).keeps(segment)
    }

    /// The `k` nearest segments of `set` for the queries `wanted`, each within its fit.
    fn nearest_in(
        &self,
        set: &ResidentSet<B>,
        wanted: &[usize],
    ) -> Result<Vec<Vec<Neighbor>>, EstimateError> {
        let sub = subset(self.queries, wanted)?;
        let allowed = |qi: usize, segment: u32| self.allowed(wanted[qi], segment);
        Ok(set.nearest_where(self.index.backend, &sub, self.k, &allowed)?)
    }

    fn flat(&self) -> Result<Vec<Vec<Neighbor>>, EstimateError> {
        let every: Vec<usize> = (0..self.queries.len()).collect();
        self.nearest_in(&self.index.all, &every)
    }

    /// The paper's method: each query decided by its fit's model, then searched within the
    /// groups its decision and context point to, one batched search per group.
    fn mousas(
        &self,
        takes: &[TakeInput<'_>],
        take_starts: &[usize],
    ) -> Result<Retrieved, EstimateError> {
        let mut models = Vec::with_capacity(self.fits.len());
        for fit in &self.fits {
            models.push(
                fit.model
                    .as_ref()
                    .ok_or(super::model::ModelError::NoLabels {
                        side: self.index.side,
                    })?,
            );
        }
        let model_of = |q: usize| models[self.owners[q].fold];
        let features: Vec<&SegmentFeatures> = takes.iter().flat_map(|(_, f)| f.iter()).collect();
        let decisions: Vec<Decision> = (0..self.queries.len())
            .map(|q| model_of(q).decide(features[q]))
            .collect();
        // Contexts are per take; their neighbour indices become query indices.
        let mut contexts: Vec<Context> = Vec::with_capacity(decisions.len());
        for (t, &start) in take_starts.iter().enumerate() {
            let end = take_starts.get(t + 1).copied().unwrap_or(decisions.len());
            contexts.extend(
                contexts_of(&decisions[start..end])
                    .into_iter()
                    .map(|mut c| {
                        c.neighbour = c.neighbour.map(|j| j + start);
                        c
                    }),
            );
        }
        let searched: Vec<Vec<Group>> = (0..decisions.len())
            .map(|q| model_of(q).groups_for(&decisions[q], Some(&contexts[q])))
            .collect();
        // One batched search per group; a segment's k nearest over several groups are the
        // k nearest of their merged lists.
        let mut found: Vec<Vec<Neighbor>> = vec![Vec::new(); decisions.len()];
        let all_groups: BTreeSet<Group> = searched.iter().flatten().copied().collect();
        for group in all_groups {
            let wanted: Vec<usize> = (0..decisions.len())
                .filter(|&q| searched[q].contains(&group))
                .collect();
            let set = self.index.group_set(group)?;
            for (q, row) in wanted.iter().zip(self.nearest_in(&set, &wanted)?) {
                found[*q].extend(row);
            }
        }
        for row in &mut found {
            sort_neighbours(row);
            row.dedup_by_key(|n| n.index);
            row.truncate(self.k);
        }
        if self.fits[0].options.model.passive_context == super::candidates::PassiveContext::Take {
            self.take_coherent_passives(&decisions, &contexts, &mut found)?;
        }
        Ok((decisions.into_iter().map(Some).collect(), found))
    }

    /// The per-frame method: each take by its fit's reference sets; with
    /// [`FrameRestrict::Type`] every segment first decided by its fit's model, and its
    /// frames searched within the class the decision names.
    fn frames(
        &self,
        takes: &[TakeInput<'_>],
        take_starts: &[usize],
    ) -> Result<(Vec<Option<Decision>>, Vec<FrameEstimate>), EstimateError> {
        let mut decisions = Vec::with_capacity(self.queries.len());
        let mut out = Vec::with_capacity(takes.len());
        for (t, (take, features)) in takes.iter().enumerate() {
            let fit = self.fit(take_starts[t]);
            let frames = fit
                .frames
                .as_ref()
                .ok_or(super::model::ModelError::NoSegments {
                    side: self.index.side,
                })?;
            let decided: Option<Vec<Decision>> = fit
                .model
                .as_ref()
                .map(|m| features.iter().map(|f| m.decide(f)).collect());
            let classes: Option<Vec<FrameSet>> = decided.as_ref().map(|ds| {
                ds.iter()
                    .map(|d| match (d.phase.phase, d.shortlist.first()) {
                        (Phase::Active, Some(&t)) => FrameSet::Type(t),
                        (Phase::Active, None) => FrameSet::All,
                        (Phase::Passive, _) => FrameSet::Passive,
                    })
                    .collect()
            });
            out.push(frames.estimate(
                self.index.backend,
                self.index.library,
                take,
                classes.as_deref(),
            )?);
            match decided {
                Some(ds) => decisions.extend(ds.into_iter().map(Some)),
                None => decisions.extend(take.segments.iter().map(|_| None)),
            }
        }
        Ok((decisions, out))
    }

    /// Re-retrieves each passive segment next to a stroke from the library preparations or
    /// retractions of the strokes retrieved for it (see
    /// [`super::candidates::PassiveContext::Take`]); a segment whose strokes have none keeps
    /// its group retrieval.
    fn take_coherent_passives(
        &self,
        decisions: &[Decision],
        contexts: &[Context],
        found: &mut [Vec<Neighbor>],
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
            for p in adjacent_passives(self.index.library, &strokes, c, |g| self.allowed(q, g)) {
                if let Some(r) = self.index.position(p) {
                    pairs.push((q as u32, r as u32));
                    owners.push((q, p));
                }
            }
        }
        if pairs.is_empty() {
            return Ok(());
        }
        let d = self.index.backend.dtw(
            self.queries,
            &self.index.all.refs,
            crate::engine::Pairs::List(&pairs),
            &self.index.space().dtw(),
        )?;
        let mut replaced: BTreeMap<usize, Vec<Neighbor>> = BTreeMap::new();
        for ((q, p), distance) in owners.into_iter().zip(d) {
            replaced
                .entry(q)
                .or_default()
                .push(Neighbor { index: p, distance });
        }
        for (q, mut row) in replaced {
            sort_neighbours(&mut row);
            row.truncate(self.k);
            found[q] = row;
        }
        Ok(())
    }

    /// The Jörg baseline: the four trajectory distances of every query to every segment of
    /// the hand (one matrix per kind for the whole batch), each query's candidates within
    /// its fit by weighted cost, then dynamic programming over each take.
    fn joerg(
        &self,
        takes: &[TakeInput<'_>],
        take_starts: &[usize],
    ) -> Result<Vec<Vec<Neighbor>>, EstimateError> {
        let mut sets = joerg::empty_sets()?;
        for (take, _) in takes {
            for s in &take.segments {
                joerg::push_segment(
                    &mut sets,
                    take.positions(s),
                    take.orientations(s),
                    take.wrist.fps,
                )?;
            }
        }
        let members = self.index.members();
        let nr = members.len();
        let per_kind = match self.index.precomputed_rows(&sets) {
            Some(rows) => rows,
            None => {
                let refs = self.index.joerg_sets()?;
                let mut per_kind: [Vec<f32>; 4] = Default::default();
                for (kind, (set, m)) in sets.iter().zip(&mut per_kind).enumerate() {
                    *m = self.index.backend.dtw(
                        set,
                        &refs[kind],
                        crate::engine::Pairs::Matrix,
                        &joerg::kind_dtw(kind),
                    )?;
                }
                per_kind
            }
        };
        let mut out = Vec::with_capacity(self.queries.len());
        for (t, &start) in take_starts.iter().enumerate() {
            let end = take_starts
                .get(t + 1)
                .copied()
                .unwrap_or(self.queries.len());
            if start == end {
                continue;
            }
            let fit = self.fit(start);
            let weights = fit
                .joerg
                .as_ref()
                .ok_or(super::model::ModelError::NoSegments {
                    side: self.index.side,
                })?;
            let candidates: Vec<usize> = (0..nr).filter(|&r| fit.keeps(members[r])).collect();
            let data: Vec<Vec<(u32, f32)>> = (start..end)
                .map(|q| {
                    let costs: Vec<f32> = candidates
                        .iter()
                        .map(|&r| weights.cost(std::array::from_fn(|k| per_kind[k][q * nr + r])))
                        .collect();
                    select_top_k(&costs, fit.options.joerg_candidates)
                        .into_iter()
                        .map(|n| (members[candidates[n.index as usize]], n.distance))
                        .collect()
                })
                .collect();
            let choice = joerg::choose_sequence(&data, weights, |a, b| {
                finger_jump(self.index.library, a, b).unwrap_or(0.0)
            });
            // The DP picks one segment per input segment; blending takes the next best by
            // data cost after it.
            out.extend(data.iter().zip(choice).map(|(cands, c)| {
                let mut row: Vec<Neighbor> = Vec::with_capacity(self.k);
                if let Some(c) = c {
                    let d = cands.iter().find(|x| x.0 == c).map_or(0.0, |x| x.1);
                    row.push(Neighbor {
                        index: c,
                        distance: d,
                    });
                }
                for &(i, d) in cands {
                    if row.len() >= self.k {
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
            }));
        }
        Ok(out)
    }
}

/// Nearest first, ties by library index.
fn sort_neighbours(row: &mut [Neighbor]) {
    row.sort_by(|a, b| {
        a.distance
            .total_cmp(&b.distance)
            .then(a.index.cmp(&b.index))
    });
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
