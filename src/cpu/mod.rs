//! The CPU backend: the mirror of every GPU kernel, run across segments and pairs with
//! rayon. It needs no adapter, so it is both the fallback and the reference the GPU
//! results are checked against.
pub mod class_stats;
pub mod dtw;
pub mod dtw_bounds;
pub mod dtw_path;
pub mod features;

use std::borrow::Cow;
use std::sync::OnceLock;

use rayon::prelude::*;

use crate::engine::{
    check_dtw_inputs, check_pairs, Backend, ClassStats, DtwOptions, FeatureTable, FrameCost, Pairs,
    ReferenceSet, Result, SegmentBatch, SegmentFeatures, Trajectories, WarpPath,
};
use dtw::{dtw_raw_padded, pad_frames, storage_width, DtwScratch};

/// The CPU backend (stateless; rayon's global pool does the threading).
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuBackend;

impl CpuBackend {
    pub fn new() -> Self {
        CpuBackend
    }
}

/// A reference set as the CPU backend keeps it: the values and each trajectory's
/// envelopes for the lower bounds (plain, and sign-aligned for the quaternion cost).
#[derive(Debug)]
pub struct CpuRefs {
    set: Trajectories,
    /// Built on the first bound query, as the GPU backend does.
    envelopes: [OnceLock<Vec<Vec<f32>>>; 2],
}

impl CpuRefs {
    pub fn trajectories(&self) -> &Trajectories {
        &self.set
    }

    fn envelopes(&self, cost: FrameCost) -> &[Vec<f32>] {
        let aligned = cost == FrameCost::Quaternion;
        self.envelopes[aligned as usize].get_or_init(|| {
            (0..self.set.len())
                .into_par_iter()
                .map(|i| dtw_bounds::envelopes(self.set.get(i), self.set.dim(), aligned))
                .collect()
        })
    }
}

impl ReferenceSet for CpuRefs {
    fn len(&self) -> usize {
        self.set.len()
    }

    fn dim(&self) -> usize {
        self.set.dim()
    }

    fn frames_of(&self, i: usize) -> usize {
        self.set.frames_of(i)
    }
}

/// A set's values widened to the compiled frame width, with a slice accessor.
struct Widened<'a> {
    data: Cow<'a, [f32]>,
    offsets: &'a [usize],
    width: usize,
}

impl<'a> Widened<'a> {
    fn new(t: &'a Trajectories, opts: &DtwOptions) -> Self {
        let width = storage_width(t.dim(), opts.cost);
        let data = if width == t.dim() {
            Cow::Borrowed(t.data())
        } else {
            Cow::Owned(pad_frames(t.data(), t.dim(), width))
        };
        Widened {
            data,
            offsets: t.offsets(),
            width,
        }
    }

    fn get(&self, i: usize) -> &[f32] {
        &self.data[self.offsets[i] * self.width..self.offsets[i + 1] * self.width]
    }
}

fn raw_pairs(
    q: &Widened<'_>,
    r: &Widened<'_>,
    pairs: &[(u32, u32)],
    thresholds: Option<&[f32]>,
    opts: &DtwOptions,
) -> Vec<f32> {
    pairs
        .par_iter()
        .map_init(DtwScratch::default, |s, &(qi, ri)| {
            let thr = thresholds.map_or(f32::INFINITY, |t| t[qi as usize]);
            dtw_raw_padded(
                q.get(qi as usize),
                r.get(ri as usize),
                q.width,
                opts,
                thr,
                s,
            )
        })
        .collect()
}

impl Backend for CpuBackend {
    type Refs = CpuRefs;

    fn name(&self) -> &'static str {
        "cpu"
    }

    fn segment_features(&self, batch: &SegmentBatch<'_>) -> Result<Vec<SegmentFeatures>> {
        batch.validate()?;
        Ok(features::batch_features(batch))
    }

    fn class_stats(&self, table: &FeatureTable<'_>) -> Result<ClassStats> {
        table.validate()?;
        Ok(class_stats::class_stats(table, class_stats::STATS_LANES))
    }

    fn upload(&self, refs: &Trajectories) -> Result<CpuRefs> {
        refs.check_nonempty("reference")?;
        Ok(CpuRefs {
            set: refs.clone(),
            envelopes: Default::default(),
        })
    }

    fn dtw(
        &self,
        queries: &Trajectories,
        refs: &CpuRefs,
        pairs: Pairs<'_>,
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        check_dtw_inputs(queries, refs)?;
        let (nq, nr) = (queries.len(), refs.len());
        let list: Cow<'_, [(u32, u32)]> = match pairs {
            Pairs::Matrix => Cow::Owned(
                (0..nq as u32)
                    .flat_map(|q| (0..nr as u32).map(move |r| (q, r)))
                    .collect(),
            ),
            Pairs::List(p) => {
                check_pairs(p, nq, nr)?;
                Cow::Borrowed(p)
            }
        };
        let (qw, rw) = (Widened::new(queries, opts), Widened::new(&refs.set, opts));
        let raw = raw_pairs(&qw, &rw, &list, None, opts);
        Ok(list
            .iter()
            .zip(raw)
            .map(|(&(q, _), c)| opts.finish(c, queries.frames_of(q as usize)))
            .collect())
    }

    fn dtw_all_pairs(&self, set: &CpuRefs, opts: &DtwOptions) -> Result<Vec<f32>> {
        let n = set.len() as u32;
        let w = Widened::new(&set.set, opts);
        let rows: Vec<Vec<f32>> = (0..n)
            .into_par_iter()
            .map_init(DtwScratch::default, |s, i| {
                (i + 1..n)
                    .map(|j| {
                        let c = dtw_raw_padded(
                            w.get(i as usize),
                            w.get(j as usize),
                            w.width,
                            opts,
                            f32::INFINITY,
                            s,
                        );
                        opts.finish(c, set.frames_of(i as usize))
                    })
                    .collect()
            })
            .collect();
        Ok(rows.concat())
    }

    fn warping_paths(
        &self,
        queries: &Trajectories,
        refs: &CpuRefs,
        pairs: &[(u32, u32)],
        opts: &DtwOptions,
    ) -> Result<Vec<WarpPath>> {
        check_dtw_inputs(queries, refs)?;
        check_pairs(pairs, queries.len(), refs.len())?;
        let dim = queries.dim();
        Ok(pairs
            .par_iter()
            .map(|&(qi, ri)| {
                let (q, r) = (queries.get(qi as usize), refs.set.get(ri as usize));
                let (n, m) = (q.len() / dim, r.len() / dim);
                let acc = dtw_path::cost_matrix(q, r, dim, opts);
                WarpPath {
                    cells: dtw_path::backtrack(&acc, n, m),
                    distance: opts.finish(acc[n * m - 1], n),
                }
            })
            .collect())
    }

    fn lower_bounds(
        &self,
        queries: &Trajectories,
        refs: &CpuRefs,
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        check_dtw_inputs(queries, refs)?;
        let (nq, nr) = (queries.len(), refs.len());
        let dim = queries.dim();
        let envs = refs.envelopes(opts.cost);
        Ok((0..nq * nr)
            .into_par_iter()
            .map(|k| {
                let (q, r) = (k / nr, k % nr);
                dtw_bounds::lower_bound(queries.get(q), refs.set.get(r), &envs[r], dim, opts)
            })
            .collect())
    }

    fn dtw_bounded(
        &self,
        queries: &Trajectories,
        refs: &CpuRefs,
        pairs: &[(u32, u32)],
        thresholds: &[f32],
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        check_dtw_inputs(queries, refs)?;
        check_pairs(pairs, queries.len(), refs.len())?;
        check_thresholds(thresholds, queries.len())?;
        let (qw, rw) = (Widened::new(queries, opts), Widened::new(&refs.set, opts));
        Ok(raw_pairs(&qw, &rw, pairs, Some(thresholds), opts))
    }
}

/// One threshold per query.
pub(crate) fn check_thresholds(thresholds: &[f32], nq: usize) -> Result<()> {
    if thresholds.len() != nq {
        return Err(crate::engine::InputError::Invalid {
            what: "thresholds",
            detail: format!("{} thresholds for {nq} queries", thresholds.len()),
        }
        .into());
    }
    Ok(())
}
