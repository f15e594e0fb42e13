//! The CPU backend: the mirror of every GPU kernel, run across segments and tiles of pairs
//! with rayon. It needs no adapter, so it is both the fallback and the reference the GPU
//! results are checked against. The lower-bound kernel's mirror is `engine::bounds`,
//! because the GPU backend falls back on it too.
pub mod class_stats;
pub mod dtw;
pub mod dtw_path;
pub mod features;
pub mod knn;

use std::borrow::Cow;
use std::sync::OnceLock;

use rayon::prelude::*;

use crate::engine::bounds;
use crate::engine::{
    check_dtw_inputs, check_knn_inputs, check_pairs, check_point_upload, check_thresholds, Backend,
    ClassStats, DtwOptions, FeatureTable, FrameCost, Neighbor, Pairs, Points, ReferenceSet, Result,
    SegmentBatch, SegmentFeatures, Trajectories, WarpPath, STATS_LANES,
};
use dtw::{dtw_tile, pad_frames, storage_width, TileScratch, LANES};
pub use knn::CpuPointRefs;

/// The CPU backend (stateless; rayon's global pool does the threading).
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuBackend;

impl CpuBackend {
    pub fn new() -> Self {
        CpuBackend
    }
}

/// A reference set as the CPU backend keeps it: the values and each trajectory's
/// envelopes for the lower bounds (plain, and with sign-aligned quaternion parts for the
/// quaternion cost).
#[derive(Debug)]
pub struct CpuRefs {
    set: Trajectories,
    /// Original indices in increasing length (then index): the order tiles are packed in.
    sorted: Vec<u32>,
    /// Original index → position in `sorted`.
    rank: Vec<u32>,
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
                .map(|i| bounds::envelopes(self.set.get(i), self.set.dim(), aligned))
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

/// One tile: a query against up to [`LANES`] references, like a workgroup of the shader.
struct Tile {
    query: u32,
    refs: [u32; LANES],
}

const IDLE: u32 = u32::MAX;

/// Packs `refs` (in length order, so a tile's lanes finish together) into tiles.
fn pack(query: u32, refs: &[u32], out: &mut Vec<Tile>) {
    for c in refs.chunks(LANES) {
        let mut t = Tile {
            query,
            refs: [IDLE; LANES],
        };
        t.refs[..c.len()].copy_from_slice(c);
        out.push(t);
    }
}

/// Raw costs of every tile, tiles in parallel.
fn run_tiles(
    q: &Widened<'_>,
    r: &Widened<'_>,
    tiles: &[Tile],
    thresholds: Option<&[f32]>,
    opts: &DtwOptions,
) -> Vec<[f32; LANES]> {
    tiles
        .par_iter()
        .map_init(TileScratch::default, |s, t| {
            let refs: [&[f32]; LANES] = std::array::from_fn(|l| match t.refs[l] {
                IDLE => &[][..],
                i => r.get(i as usize),
            });
            let thr = thresholds.map_or(f32::INFINITY, |th| th[t.query as usize]);
            dtw_tile(q.get(t.query as usize), &refs, q.width, opts, thr, s)
        })
        .collect()
}

/// Raw costs of a pair list: each query's distinct references packed in length order.
fn raw_pairs(
    queries: &Trajectories,
    refs: &CpuRefs,
    pairs: &[(u32, u32)],
    thresholds: Option<&[f32]>,
    opts: &DtwOptions,
) -> Vec<f32> {
    let mut order: Vec<(u32, u32, usize)> = pairs
        .iter()
        .enumerate()
        .map(|(k, &(q, r))| (q, refs.rank[r as usize], k))
        .collect();
    order.sort_unstable();
    let mut tiles = Vec::new();
    let mut slot = vec![0usize; order.len()];
    let mut i = 0;
    while i < order.len() {
        let q = order[i].0;
        let mut uniq: Vec<u32> = Vec::new();
        while i < order.len() && order[i].0 == q {
            let orig = refs.sorted[order[i].1 as usize];
            if uniq.last() != Some(&orig) {
                uniq.push(orig);
            }
            slot[i] = (tiles.len() + (uniq.len() - 1) / LANES) * LANES + (uniq.len() - 1) % LANES;
            i += 1;
        }
        pack(q, &uniq, &mut tiles);
    }
    let (qw, rw) = (Widened::new(queries, opts), Widened::new(&refs.set, opts));
    let vals = run_tiles(&qw, &rw, &tiles, thresholds, opts);
    let mut out = vec![f32::INFINITY; pairs.len()];
    for (it, &at) in order.iter().zip(&slot) {
        out[it.2] = vals[at / LANES][at % LANES];
    }
    out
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
        Ok(class_stats::class_stats(table, STATS_LANES))
    }

    fn upload(&self, refs: &Trajectories) -> Result<CpuRefs> {
        refs.check_nonempty("reference")?;
        let lengths = refs.lengths();
        let mut sorted: Vec<u32> = (0..refs.len() as u32).collect();
        sorted.sort_by_key(|&i| (lengths[i as usize], i));
        let mut rank = vec![0u32; sorted.len()];
        for (s, &o) in sorted.iter().enumerate() {
            rank[o as usize] = s as u32;
        }
        Ok(CpuRefs {
            set: refs.clone(),
            sorted,
            rank,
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
        let raw = match pairs {
            Pairs::Matrix => {
                let mut tiles = Vec::new();
                for q in 0..nq as u32 {
                    pack(q, &refs.sorted, &mut tiles);
                }
                let (qw, rw) = (Widened::new(queries, opts), Widened::new(&refs.set, opts));
                let vals = run_tiles(&qw, &rw, &tiles, None, opts);
                let mut out = vec![0.0f32; nq * nr];
                for (t, v) in tiles.iter().zip(&vals) {
                    for (l, &r) in t.refs.iter().enumerate().filter(|(_, &r)| r != IDLE) {
                        out[t.query as usize * nr + r as usize] = v[l];
                    }
                }
                out
            }
            Pairs::List(p) => {
                check_pairs(p, nq, nr)?;
                raw_pairs(queries, refs, p, None, opts)
            }
        };
        let per_query = |k: usize| match pairs {
            Pairs::Matrix => k / nr.max(1),
            Pairs::List(p) => p[k].0 as usize,
        };
        Ok(raw
            .into_iter()
            .enumerate()
            .map(|(k, c)| opts.finish(c, queries.frames_of(per_query(k))))
            .collect())
    }

    fn dtw_all_pairs(&self, set: &CpuRefs, opts: &DtwOptions) -> Result<Vec<f32>> {
        let n = set.len();
        let mut out = vec![0.0f32; n * n.saturating_sub(1) / 2];
        // Query at sorted position s against the sorted positions after it: each
        // unordered pair once (DTW is symmetric).
        let mut tiles = Vec::new();
        for (s, &q) in set.sorted.iter().enumerate() {
            pack(q, &set.sorted[s + 1..], &mut tiles);
        }
        let w = Widened::new(&set.set, opts);
        let vals = run_tiles(&w, &w, &tiles, None, opts);
        let condensed = |i: usize, j: usize| i * (2 * n - i - 1) / 2 + (j - i - 1);
        for (t, v) in tiles.iter().zip(&vals) {
            for (l, &b) in t.refs.iter().enumerate().filter(|(_, &r)| r != IDLE) {
                let (a, b) = (t.query as usize, b as usize);
                let (i, j) = if a < b { (a, b) } else { (b, a) };
                out[condensed(i, j)] = opts.finish(v[l], set.frames_of(i));
            }
        }
        Ok(out)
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
                bounds::lower_bound(queries.get(q), refs.set.get(r), &envs[r], dim, opts)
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
        Ok(raw_pairs(queries, refs, pairs, Some(thresholds), opts))
    }

    type PointRefs = CpuPointRefs;

    fn upload_points(&self, points: &Points, groups: &[u32]) -> Result<CpuPointRefs> {
        check_point_upload(points, groups)?;
        Ok(CpuPointRefs::new(points, groups))
    }

    fn knn(
        &self,
        queries: &Points,
        refs: &CpuPointRefs,
        k: usize,
        exclude: Option<&[u32]>,
    ) -> Result<Vec<Vec<Neighbor>>> {
        check_knn_inputs(queries, refs, k, exclude)?;
        Ok(knn::knn(queries, refs, k, exclude))
    }
}
