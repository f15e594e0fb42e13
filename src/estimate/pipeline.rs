//! The estimator for new inputs: one hand of a library fitted once, its candidate sets
//! resident on the backend, and per input take the decisions, the retrieval and the
//! input-aligned finger motion of every segment.
use super::joerg::{self, JoergWeights};
use super::model::{Decision, Model, ModelOptions};
use super::retrieve::{align, blended_fingers, pairwise_matrix, AlignedRetrieval, ResidentSet};
use crate::engine::{Backend, EngineError, Neighbor, SegmentFeatures, Trajectories};
use crate::library::{Library, LibraryError};
use crate::mocap::hand::HandSide;
use crate::motion::analysis::HandTake;
use crate::motion::fingers::HandLayout;
use crate::motion::Phase;
use glam::Quat;
use serde::Serialize;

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
}

impl Default for EstimateOptions {
    fn default() -> Self {
        EstimateOptions {
            method: Method::Mousas,
            model: ModelOptions::default(),
            blend: 1,
            joerg_candidates: 10,
            joerg_fit_sample: 400,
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
    /// The passive set and each type's active set (mousas).
    passive: Option<ResidentSet<B>>,
    by_type: Vec<ResidentSet<B>>,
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
        let all = ResidentSet::upload(backend, library, &members)?;
        let mut estimator = Estimator {
            backend,
            library,
            side,
            options,
            model: None,
            joerg: None,
            all,
            passive: None,
            by_type: Vec::new(),
            joerg_sets: None,
        };
        match options.method {
            Method::Mousas => {
                let model = Model::fit(library, side, |_| true, &options.model)?;
                estimator.passive = Some(ResidentSet::upload(backend, library, &model.passive)?);
                for set in &model.by_type {
                    estimator
                        .by_type
                        .push(ResidentSet::upload(backend, library, set)?);
                }
                estimator.model = Some(model);
            }
            Method::Flat => {}
            Method::Joerg2012 => {
                let mut sets = joerg::empty_sets()?;
                for &i in &members {
                    let s = &library.segments[i as usize];
                    joerg::push_segment(
                        &mut sets,
                        library.positions(i as usize),
                        library.orientations(i as usize),
                        s.fps,
                    )?;
                }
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
        let mut queries = Trajectories::new(4).map_err(EstimateError::Engine)?;
        for s in &take.segments {
            queries.push_quats(take.orientations(s))?;
        }
        let k = self.options.blend.max(1);
        let (decisions, retrieved): Retrieved = match self.options.method {
            Method::Mousas => self.retrieve_mousas(&queries, features, k)?,
            Method::Flat => (
                vec![None; take.segments.len()],
                self.all.nearest(self.backend, &queries, k)?,
            ),
            Method::Joerg2012 => (
                vec![None; take.segments.len()],
                self.retrieve_joerg(take, k)?,
            ),
        };
        let aligned = align(self.backend, &self.all, &queries, &retrieved)?;
        Ok(take
            .segments
            .iter()
            .zip(decisions)
            .zip(aligned)
            .map(|((s, decision), retrieved)| SegmentEstimate {
                start: s.start,
                end: s.end,
                decision,
                retrieved,
            })
            .collect())
    }

    fn retrieve_mousas(
        &self,
        queries: &Trajectories,
        features: &[SegmentFeatures],
        k: usize,
    ) -> Result<Retrieved, EstimateError> {
        let model = self
            .model
            .as_ref()
            .ok_or(EstimateError::NoInput(self.side))?;
        let decisions: Vec<Decision> = features.iter().map(|f| model.decide(f)).collect();
        let mut retrieved = vec![Vec::new(); decisions.len()];
        // One batched search per candidate set.
        let sets = self.passive.iter().chain(&self.by_type).enumerate();
        for (set_id, set) in sets {
            let wanted: Vec<usize> = (0..decisions.len())
                .filter(|&q| self.set_of(model, &decisions[q]) == Some(set_id))
                .collect();
            if wanted.is_empty() {
                continue;
            }
            let sub = subset(queries, &wanted)?;
            for (q, row) in wanted.iter().zip(set.nearest(self.backend, &sub, k)?) {
                retrieved[*q] = row;
            }
        }
        // Decisions whose set is empty fall back to the whole hand.
        let fallback: Vec<usize> = (0..decisions.len())
            .filter(|&q| self.set_of(model, &decisions[q]).is_none())
            .collect();
        if !fallback.is_empty() {
            let sub = subset(queries, &fallback)?;
            for (q, row) in fallback
                .iter()
                .zip(self.all.nearest(self.backend, &sub, k)?)
            {
                retrieved[*q] = row;
            }
        }
        Ok((decisions.into_iter().map(Some).collect(), retrieved))
    }

    /// Index into passive-then-types of the set a decision searches, if it is not empty.
    fn set_of(&self, model: &Model, d: &Decision) -> Option<usize> {
        let id = match (d.phase.phase, d.gesture) {
            (Phase::Passive, _) => 0,
            (Phase::Active, Some(g)) => 1 + g.label as usize,
            (Phase::Active, None) => return None,
        };
        let size = match id {
            0 => model.passive.len(),
            t => model.by_type.get(t - 1).map_or(0, Vec::len),
        };
        (size > 0).then_some(id)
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
