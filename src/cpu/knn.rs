//! CPU mirror of `shaders/knn.wgsl`: every pair's distance is summed as the shader sums
//! it (four running lane sums over the padded vec4 chunks, then (x + y) + (z + w)), the
//! kept candidates go through the shader's max-heap (same (distance, index) order, same
//! sift), and [`merge_best`] turns a heap into the sorted answer. The k smallest under that
//! total order are one set whatever the visiting order, so the CPU is free to visit the
//! references its own way: transposed in blocks of 16 (one reference per vector
//! lane), several queries against a block at a time, nearest blocks first and blocks
//! that no heap can gain from skipped (by the box each block spans), compiled for
//! AVX-512, AVX2 or baseline x86-64 (SSE2; the plain build elsewhere) and chosen at run
//! time.
use rayon::prelude::*;

use crate::engine::{
    merge_best, padded_rows, Neighbor, PointSet, Points, KNN_NONE as NONE, MAX_KNN_K,
};

/// References per block: one per lane of a 512-bit register (two AVX2 registers, four SSE
/// ones), each lane summing its own reference's distance.
const LANES: usize = 16;
/// Queries per parallel work item: they share one nearest-first order of the blocks.
const TILE_QUERIES: usize = 32;

/// A point set as the CPU backend keeps it: transposed blocks and a group per point.
#[derive(Debug)]
pub struct CpuPointRefs {
    dim: usize,
    d4: usize,
    len: usize,
    /// `[block][chunk * 4 + x][lane]`: value x of chunk `chunk` of reference
    /// `block * LANES + lane`; zeros past the last reference.
    blocks: Vec<[f32; LANES]>,
    /// Per reference, padded to whole blocks (the padding is masked out by index).
    groups: Vec<u32>,
    /// Per block, the box its references span, transposed like the references: `[box
    /// block][chunk * 4 + x][lane]` holds value x of chunk `chunk` of block
    /// `box_block * LANES + lane`'s lowest (`low`) and highest (`high`) reference; empty
    /// boxes (+∞, −∞) past the last block, so no query ever needs them.
    low: Vec<[f32; LANES]>,
    high: Vec<[f32; LANES]>,
}

impl CpuPointRefs {
    pub(crate) fn new(points: &Points, groups: &[u32]) -> Self {
        let d4 = points.dim().div_ceil(4);
        let rows_per_block = d4 * 4;
        let len = points.len();
        let nb = len.div_ceil(LANES);
        // Zeros pad each reference to whole vec4s (they add nothing to a squared
        // difference) and the last block to whole lanes.
        let mut blocks = vec![[0.0f32; LANES]; nb * rows_per_block];
        let boxes = nb.div_ceil(LANES);
        let mut low = vec![[f32::INFINITY; LANES]; boxes * rows_per_block];
        let mut high = vec![[f32::NEG_INFINITY; LANES]; boxes * rows_per_block];
        for (b, block) in blocks.chunks_exact_mut(rows_per_block.max(1)).enumerate() {
            let first = b * LANES;
            let lanes = LANES.min(len - first);
            for (lane, i) in (first..first + lanes).enumerate() {
                for (column, &v) in block.iter_mut().zip(points.row(i)) {
                    column[lane] = v;
                }
            }
            let at = (b / LANES) * rows_per_block;
            for (x, values) in block.iter().enumerate() {
                // Points are finite (checked when they were made), so plain comparisons
                // make the box, and they vectorise where f32::min's NaN rule does not.
                let (mut lo, mut hi) = (values[0], values[0]);
                for &v in &values[1..lanes] {
                    lo = if v < lo { v } else { lo };
                    hi = if v > hi { v } else { hi };
                }
                low[at + x][b % LANES] = lo;
                high[at + x][b % LANES] = hi;
            }
        }
        let mut padded = groups.to_vec();
        padded.resize(nb * LANES, 0);
        CpuPointRefs {
            dim: points.dim(),
            d4,
            len,
            blocks,
            groups: padded,
            low,
            high,
        }
    }

    /// Block `b`'s values, `d4 * 4` rows of [`LANES`].
    fn block(&self, b: usize) -> &[[f32; LANES]] {
        &self.blocks[b * self.d4 * 4..(b + 1) * self.d4 * 4]
    }

    /// The boxes of blocks `bb * LANES ..` (one per lane), lowest and highest corners.
    fn boxes(&self, bb: usize) -> (&[[f32; LANES]], &[[f32; LANES]]) {
        let rows = self.d4 * 4;
        (
            &self.low[bb * rows..(bb + 1) * rows],
            &self.high[bb * rows..(bb + 1) * rows],
        )
    }
}

impl PointSet for CpuPointRefs {
    fn len(&self) -> usize {
        self.len
    }

    fn dim(&self) -> usize {
        self.dim
    }
}

/// Σ (q − r)² as the shader sums it: four running sums, one per vec4 lane, then
/// (x + y) + (z + w).
#[inline(always)]
pub fn distance(q: &[[f32; 4]], r: &[[f32; 4]]) -> f32 {
    let mut acc = [0.0f32; 4];
    for (a, b) in q.iter().zip(r) {
        for x in 0..4 {
            let e = a[x] - b[x];
            acc[x] += e * e;
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// [`distance`] of `Q` queries to the [`LANES`] references of one block (from
/// [`CpuPointRefs::block`]), each pair with the same arithmetic in the same order: the
/// lane sums of a pair sit in lane `l` of four accumulators, so plain array code becomes
/// vector code (no FMA: a fused multiply-add would round differently from the shader).
/// The lanes go `W` at a time, `W` being the register width, so that the `4 × Q`
/// accumulators fit the registers (and LLVM vectorises the lane loop, not another).
#[inline(always)]
fn block_distances<const Q: usize, const W: usize>(
    q: [&[[f32; 4]]; Q],
    block: &[[f32; LANES]],
) -> [[f32; LANES]; Q] {
    let mut out = [[0.0f32; LANES]; Q];
    for h in (0..LANES).step_by(W) {
        let mut acc = [[[0.0f32; W]; 4]; Q];
        for (c, rows) in block.chunks_exact(4).enumerate() {
            for x in 0..4 {
                let r = &rows[x][h..h + W];
                for j in 0..Q {
                    let v = q[j][c][x];
                    for l in 0..W {
                        let e = v - r[l];
                        acc[j][x][l] += e * e;
                    }
                }
            }
        }
        // Plain loops, not `map`/`from_fn`: their closures are not inlined into the
        // target-feature callers, and would leave the registers for the stack.
        for j in 0..Q {
            for l in 0..W {
                out[j][h + l] = (acc[j][0][l] + acc[j][1][l]) + (acc[j][2][l] + acc[j][3][l]);
            }
        }
    }
    out
}

/// (d, i) comes before (e, j): nearer, or as near with a smaller index (`before` in
/// knn.wgsl). Indices are distinct, so the k smallest are one set in any visiting order.
#[inline(always)]
pub fn before(d: f32, i: u32, e: f32, j: u32) -> bool {
    d < e || (d == e && i < j)
}

/// The shader's bounded max-heap of a query's k best (distance, index) so far; empty
/// slots are (+∞, [`NONE`]).
#[derive(Clone, Debug)]
pub struct Heap {
    k: usize,
    d: [f32; MAX_KNN_K],
    i: [u32; MAX_KNN_K],
}

impl Heap {
    /// An empty heap of `k` slots (1 ≤ k ≤ [`MAX_KNN_K`], checked by the caller).
    pub fn new(k: usize) -> Self {
        Heap {
            k: k.clamp(1, MAX_KNN_K),
            d: [f32::INFINITY; MAX_KNN_K],
            i: [NONE; MAX_KNN_K],
        }
    }

    /// The largest entry (distance, index), which a candidate must come before.
    pub fn root(&self) -> (f32, u32) {
        (self.d[0], self.i[0])
    }

    /// Keeps (d, i) if it comes before the heap's largest entry.
    #[inline(always)]
    pub fn offer(&mut self, d: f32, i: u32) {
        if before(d, i, self.d[0], self.i[0]) {
            self.sift_down(d, i);
        }
    }

    /// `sift_down` in knn.wgsl: the root replaced by (d, i), moved down past every
    /// larger child.
    fn sift_down(&mut self, d: f32, i: u32) {
        let k = self.k;
        let mut j = 0;
        loop {
            let a = 2 * j + 1;
            if a >= k {
                break;
            }
            let mut c = a;
            if a + 1 < k && before(self.d[a], self.i[a], self.d[a + 1], self.i[a + 1]) {
                c = a + 1;
            }
            if !before(d, i, self.d[c], self.i[c]) {
                break;
            }
            self.d[j] = self.d[c];
            self.i[j] = self.i[c];
            j = c;
        }
        self.d[j] = d;
        self.i[j] = i;
    }

    /// The slots as (distance, index), empty ones included, in heap order.
    pub fn entries(&self) -> impl Iterator<Item = (f32, u32)> + '_ {
        self.d[..self.k]
            .iter()
            .copied()
            .zip(self.i[..self.k].iter().copied())
    }
}

/// The k nearest references of every query (inputs checked by the caller).
pub fn knn(
    queries: &Points,
    refs: &CpuPointRefs,
    k: usize,
    exclude: Option<&[u32]>,
) -> Vec<Vec<Neighbor>> {
    let (_, walk) = tile_walkers()[0];
    knn_with(walk, queries, refs, k, exclude)
}

/// [`knn`] with a given [`TileWalker`].
fn knn_with(
    walk: TileWalker,
    queries: &Points,
    refs: &CpuPointRefs,
    k: usize,
    exclude: Option<&[u32]>,
) -> Vec<Vec<Neighbor>> {
    let nq = queries.len();
    if nq == 0 || refs.len == 0 {
        return vec![Vec::new(); nq];
    }
    let (d4, qrows) = padded_rows(queries);
    (0..nq.div_ceil(TILE_QUERIES))
        .into_par_iter()
        .flat_map_iter(|t| {
            let lanes = t * TILE_QUERIES..((t + 1) * TILE_QUERIES).min(nq);
            let mut heaps = vec![Heap::new(k); lanes.len()];
            let _computed = walk(
                &mut heaps,
                &qrows[lanes.start * d4..lanes.end * d4],
                exclude.map(|e| &e[lanes]),
                refs,
            );
            heaps.into_iter().map(move |h| merge_best(h.entries(), k))
        })
        .collect()
}

/// Walks one tile of queries (`heaps.len()` rows of `qrows`) over every reference.
/// Returns the blocks it computed (the tests check that the pruning prunes).
type TileWalker = fn(&mut [Heap], &[[f32; 4]], Option<&[u32]>, &CpuPointRefs) -> usize;

/// The [`walk_tile`]s this CPU runs, widest first (the features are detected once and
/// cached by std).
fn tile_walkers() -> Vec<(&'static str, TileWalker)> {
    let mut all: Vec<(&'static str, TileWalker)> = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            all.push(("avx512f", |h, q, e, r| {
                // SAFETY: listed only when the CPU has AVX-512F, all this code needs.
                unsafe { walk_tile_avx512(h, q, e, r) }
            }));
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            all.push(("avx2", |h, q, e, r| {
                // SAFETY: listed only when the CPU has AVX2, all this code needs.
                unsafe { walk_tile_avx2(h, q, e, r) }
            }));
        }
    }
    // 2 queries × 4 sums × 16 lanes are 32 four-lane vectors: 8 of SSE2's 16 registers
    // at a time, as for AVX2's 8 lanes.
    all.push(("baseline", walk_tile::<2, 4>));
    all
}

/// [`walk_tile`] compiled for AVX-512F (not FMA: see [`block_distances`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn walk_tile_avx512(
    heaps: &mut [Heap],
    qrows: &[[f32; 4]],
    exclude: Option<&[u32]>,
    refs: &CpuPointRefs,
) -> usize {
    // 4 queries × 4 sums: 16 of the 32 registers, each reference value loaded serving
    // 4 queries (6 queries measured 2× slower, 2 far slower: LLVM then mis-vectorises).
    walk_tile::<4, 16>(heaps, qrows, exclude, refs)
}

/// [`walk_tile`] compiled for AVX2 (not FMA: see [`block_distances`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn walk_tile_avx2(
    heaps: &mut [Heap],
    qrows: &[[f32; 4]],
    exclude: Option<&[u32]>,
    refs: &CpuPointRefs,
) -> usize {
    // 2 queries × 4 sums: 8 of the 16 registers at a time (8 lanes of 16).
    walk_tile::<2, 8>(heaps, qrows, exclude, refs)
}

/// A lower bound of [`distance`] from query `q` to every reference of each of [`LANES`]
/// blocks (their boxes from [`CpuPointRefs::boxes`]): the squared gaps between the query
/// and each box, summed in [`distance`]'s order. Each gap is at most the difference to any
/// reference in the box and rounding is monotonic, so the bound never exceeds a computed
/// distance: a block whose bound is beyond a heap's root holds no candidate for it.
#[inline(always)]
fn box_bounds<const Q: usize, const W: usize>(
    q: [&[[f32; 4]]; Q],
    low: &[[f32; LANES]],
    high: &[[f32; LANES]],
) -> [[f32; LANES]; Q] {
    // The loops of [`block_distances`], so that LLVM vectorises them the same way.
    let mut out = [[0.0f32; LANES]; Q];
    for h in (0..LANES).step_by(W) {
        let mut acc = [[[0.0f32; W]; 4]; Q];
        for (c, (lo, hi)) in low.chunks_exact(4).zip(high.chunks_exact(4)).enumerate() {
            for x in 0..4 {
                let (lo, hi) = (&lo[x][h..h + W], &hi[x][h..h + W]);
                for j in 0..Q {
                    let v = q[j][c][x];
                    for l in 0..W {
                        // Comparisons, not `f32::max`: its NaN rule keeps LLVM from
                        // vector max (a NaN query's distances are NaN, never kept anyway).
                        let (below, above) = (lo[l] - v, v - hi[l]);
                        let g = if below > above { below } else { above };
                        let g = if g > 0.0 { g } else { 0.0 };
                        acc[j][x][l] += g * g;
                    }
                }
            }
        }
        for j in 0..Q {
            for l in 0..W {
                out[j][h + l] = (acc[j][0][l] + acc[j][1][l]) + (acc[j][2][l] + acc[j][3][l]);
            }
        }
    }
    out
}

/// One tile of queries over the references, `Q` queries per block at a time (the last
/// few one at a time). The blocks go nearest first by the tile's box bounds, each computed
/// only for the queries whose heap it can still enter, and the walk stops at the first
/// block beyond every heap's root: consecutive frames of motion make tight boxes, so most
/// blocks of a large set are never computed. Inlined into each target-feature wrapper, so
/// that each gets its own vector code.
#[inline(always)]
fn walk_tile<const Q: usize, const W: usize>(
    heaps: &mut [Heap],
    qrows: &[[f32; 4]],
    exclude: Option<&[u32]>,
    refs: &CpuPointRefs,
) -> usize {
    let d4 = refs.d4;
    let nb = refs.len.div_ceil(LANES);
    let nq = heaps.len();
    let stride = nb.div_ceil(LANES) * LANES;
    // bounds[j * stride + b]: query j's bound for block b.
    let full = nq / Q * Q;
    let mut bounds = vec![0.0f32; nq * stride];
    for bb in 0..stride / LANES {
        let (low, high) = refs.boxes(bb);
        let mut put = |j: usize, b: &[f32; LANES]| {
            bounds[j * stride + bb * LANES..][..LANES].copy_from_slice(b);
        };
        for j0 in (0..full).step_by(Q) {
            let q: [&[[f32; 4]]; Q] = std::array::from_fn(|j| &qrows[(j0 + j) * d4..][..d4]);
            for (j, b) in box_bounds::<Q, W>(q, low, high).iter().enumerate() {
                put(j0 + j, b);
            }
        }
        for j in full..nq {
            let [b] = box_bounds::<1, W>([&qrows[j * d4..][..d4]], low, high);
            put(j, &b);
        }
    }
    let bound = |j: usize, b: usize| bounds[j * stride + b];
    let mut nearest = vec![f32::INFINITY; stride];
    for row in bounds.chunks_exact(stride) {
        for (m, &d) in nearest.iter_mut().zip(row) {
            *m = if d < *m { d } else { *m };
        }
    }
    let mut order: Vec<(f32, u32)> = (0..nb).map(|b| (nearest[b], b as u32)).collect();
    order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let mut computed = 0;
    for &(nearest, b) in &order {
        let b = b as usize;
        // Every later block is at least this far from every query.
        let worst = heaps
            .iter()
            .fold(f32::NEG_INFINITY, |w, h| w.max(h.root().0));
        if nearest > worst {
            break;
        }
        computed += 1;
        // `<=`: a reference as far as the root may still enter by a smaller index.
        let wanted = |heaps: &[Heap], j: usize| bound(j, b) <= heaps[j].root().0;
        for j0 in (0..full).step_by(Q) {
            if !(j0..j0 + Q).any(|j| wanted(heaps, j)) {
                continue;
            }
            let q: [&[[f32; 4]]; Q] = std::array::from_fn(|j| &qrows[(j0 + j) * d4..][..d4]);
            let d = block_distances::<Q, W>(q, refs.block(b));
            for (j, d) in d.iter().enumerate() {
                offer_block(&mut heaps[j0 + j], d, b, exclude.map(|e| e[j0 + j]), refs);
            }
        }
        for j in full..nq {
            if wanted(heaps, j) {
                let q = &qrows[j * d4..][..d4];
                let [d] = block_distances::<1, W>([q], refs.block(b));
                offer_block(&mut heaps[j], &d, b, exclude.map(|e| e[j]), refs);
            }
        }
    }
    computed
}

/// Offers a query's distances to block `b` to its heap: the references that come before
/// the heap's root (and are not of the excluded group, nor padding) are marked in one
/// branch-free pass, then offered in order (rare once the heap is full).
#[inline(always)]
fn offer_block(
    heap: &mut Heap,
    d: &[f32; LANES],
    b: usize,
    exclude: Option<u32>,
    refs: &CpuPointRefs,
) {
    let base = b * LANES;
    let (wd, wi) = heap.root();
    // Most blocks have no candidate once the heap is full: one vector compare says so
    // (`<=` keeps every distance `before` could keep).
    if !d.iter().fold(false, |any, &dl| any | (dl <= wd)) {
        return;
    }
    let mut bits = 0u32;
    for (l, &dl) in d.iter().enumerate() {
        bits |= (before(dl, (base + l) as u32, wd, wi) as u32) << l;
    }
    // Padding past the last reference.
    bits &= u32::MAX >> (32 - LANES.min(refs.len - base));
    if let Some(e) = exclude {
        for (l, &g) in refs.groups[base..base + LANES].iter().enumerate() {
            bits &= !(((g == e) as u32) << l);
        }
    }
    while bits != 0 {
        let l = bits.trailing_zeros() as usize;
        bits &= bits - 1;
        // The root may have moved since the reference was marked.
        heap.offer(d[l], (base + l) as u32);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn the_heap_keeps_the_k_smallest_in_any_order() {
        let seed = 5;
        let mut rng = Rng::new(seed);
        for case in 0..200 {
            let k = 1 + rng.below(MAX_KNN_K);
            let n = rng.below(150);
            // Few distinct distances, so that ties by index matter.
            let items: Vec<(f32, u32)> = (0..n).map(|i| (rng.below(12) as f32, i as u32)).collect();
            let mut want = items.clone();
            want.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            want.truncate(k);
            let mut order = items.clone();
            for i in (1..order.len()).rev() {
                order.swap(i, rng.below(i + 1));
            }
            let mut heap = Heap::new(k);
            for &(d, i) in &order {
                heap.offer(d, i);
            }
            let got: Vec<(f32, u32)> = merge_best(heap.entries(), k)
                .iter()
                .map(|n| (n.distance, n.index))
                .collect();
            assert_eq!(got, want, "seed {seed} case {case}: k {k}, n {n}");
        }
    }

    #[test]
    fn an_infinite_distance_still_fills_an_empty_slot() {
        let mut heap = Heap::new(2);
        heap.offer(f32::INFINITY, 7);
        heap.offer(3.0, 9);
        let got = merge_best(heap.entries(), 2);
        assert_eq!(
            got,
            vec![
                Neighbor {
                    index: 9,
                    distance: 3.0
                },
                Neighbor {
                    index: 7,
                    distance: f32::INFINITY
                }
            ]
        );
    }

    /// Seeded points of `dim` values, one row in four a copy of an earlier one, so that
    /// exact ties occur.
    fn points(rng: &mut Rng, n: usize, dim: usize) -> Points {
        let mut data: Vec<f32> = Vec::with_capacity(n * dim);
        for i in 0..n {
            if i > 0 && rng.below(4) == 0 {
                let j = rng.below(i);
                data.extend_from_within(j * dim..(j + 1) * dim);
            } else {
                data.extend((0..dim).map(|_| rng.range_f32(-3.0, 3.0)));
            }
        }
        Points::from_vec(dim, data).unwrap()
    }

    /// Seeded points along random walks (a new walk every 300 points, an exact repeat of
    /// an earlier point now and then): like consecutive frames of motion, neighbouring
    /// points lie close, so the blocks' boxes are tight and the walk prunes.
    fn walks(rng: &mut Rng, n: usize, dim: usize) -> Points {
        let mut data: Vec<f32> = Vec::with_capacity(n * dim);
        let mut at: Vec<f32> = vec![0.0; dim];
        for i in 0..n {
            if i % 300 == 0 {
                at = (0..dim).map(|_| rng.range_f32(-3.0, 3.0)).collect();
            }
            if i > 0 && rng.below(16) == 0 {
                let j = rng.below(i);
                data.extend_from_within(j * dim..(j + 1) * dim);
                continue;
            }
            for v in &mut at {
                *v += rng.range_f32(-0.05, 0.05);
            }
            data.extend_from_slice(&at);
        }
        Points::from_vec(dim, data).unwrap()
    }

    /// A block's distances to 4 queries in every shape the walkers use.
    fn block_shapes(q: [&[[f32; 4]]; 4], block: &[[f32; LANES]]) -> Vec<[[f32; LANES]; 4]> {
        type Shape<const Q: usize> = fn([&[[f32; 4]]; Q], &[[f32; LANES]]) -> [[f32; LANES]; Q];
        let [a, b, c, d] = q;
        let twos = |w: Shape<2>| {
            let ([p, q], [r, s]) = (w([a, b], block), w([c, d], block));
            [p, q, r, s]
        };
        let ones = |w: Shape<1>| q.map(|x| w([x], block)[0]);
        vec![
            block_distances::<4, 16>(q, block),
            twos(block_distances::<2, 8>),
            twos(block_distances::<2, 4>),
            ones(block_distances::<1, 16>),
            ones(block_distances::<1, 8>),
            ones(block_distances::<1, 4>),
        ]
    }

    #[test]
    fn blocked_distances_are_the_single_ones_bit_for_bit() {
        let mut rng = Rng::new(11);
        for d4 in [1usize, 3, 13, 32] {
            for n in [1usize, 15, 16, 17, 40] {
                let dim = d4 * 4 - rng.below(4);
                let (q, r) = (points(&mut rng, 4, dim), points(&mut rng, n, dim));
                let (_, qrows) = padded_rows(&q);
                let (_, rrows) = padded_rows(&r);
                let refs = CpuPointRefs::new(&r, &vec![0; n]);
                let qs: [&[[f32; 4]]; 4] = std::array::from_fn(|j| &qrows[j * d4..][..d4]);
                for b in 0..n.div_ceil(LANES) {
                    for (shape, got) in block_shapes(qs, refs.block(b)).iter().enumerate() {
                        for (j, (got, qj)) in got.iter().zip(qs).enumerate() {
                            for (l, got) in got.iter().enumerate().take(n - b * LANES) {
                                let i = b * LANES + l;
                                let want = distance(qj, &rrows[i * d4..][..d4]);
                                assert_eq!(
                                    got.to_bits(),
                                    want.to_bits(),
                                    "d4 {d4} n {n} shape {shape} query {j} ref {i}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn knn_is_the_brute_force_sort_by_distance_then_index() {
        let seed = 23;
        let mut rng = Rng::new(seed);
        let mut ties = 0;
        for case in 0..60 {
            let dim = 1 + rng.below(60);
            let (nq, nr) = (1 + rng.below(80), 1 + rng.below(2500));
            let k = 1 + rng.below(MAX_KNN_K);
            // Scattered points (the pruning rarely prunes) and walks (it mostly does).
            let (q, r) = if case % 4 < 2 {
                (points(&mut rng, nq, dim), points(&mut rng, nr, dim))
            } else {
                let all = walks(&mut rng, nq + nr, dim);
                let (q, r) = all.data().split_at(nq * dim);
                (
                    Points::from_vec(dim, q.to_vec()).unwrap(),
                    Points::from_vec(dim, r.to_vec()).unwrap(),
                )
            };
            let groups: Vec<u32> = (0..nr).map(|_| rng.below(5) as u32).collect();
            let exclude: Vec<u32> = (0..nq).map(|_| rng.below(6) as u32).collect();
            let exclude = (case % 2 == 1).then_some(&exclude[..]);
            let (d4, qrows) = padded_rows(&q);
            let (_, rrows) = padded_rows(&r);
            let want: Vec<Vec<(f32, u32)>> = (0..nq)
                .map(|qi| {
                    let qrow = &qrows[qi * d4..][..d4];
                    let mut all: Vec<(f32, u32)> = (0..nr)
                        .filter(|&i| exclude.is_none_or(|e| e[qi] != groups[i]))
                        .map(|i| (distance(qrow, &rrows[i * d4..][..d4]), i as u32))
                        .collect();
                    all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                    all.truncate(k);
                    ties += all.windows(2).filter(|w| w[0].0 == w[1].0).count();
                    all
                })
                .collect();
            let refs = CpuPointRefs::new(&r, &groups);
            // Every variant this CPU runs, not only the one `knn` picks.
            for (name, walk) in tile_walkers() {
                let got = knn_with(walk, &q, &refs, k, exclude);
                for (qi, (got, want)) in got.iter().zip(&want).enumerate() {
                    let got: Vec<(f32, u32)> = got.iter().map(|n| (n.distance, n.index)).collect();
                    assert_eq!(
                        &got, want,
                        "seed {seed} case {case} {name}: query {qi}, dim {dim}, nr {nr}, k {k}"
                    );
                }
            }
        }
        assert!(
            ties > 100,
            "seed {seed}: only {ties} ties among the answers"
        );
    }

    #[test]
    fn the_walk_skips_most_blocks_of_motion_like_points() {
        let mut rng = Rng::new(31);
        let dim = 48;
        let r = walks(&mut rng, 20_000, dim);
        // Queries: a run of consecutive points of the walks, slightly moved.
        let q: Vec<f32> = r.data()[5_000 * dim..(5_000 + TILE_QUERIES) * dim]
            .iter()
            .map(|v| v + rng.range_f32(-0.01, 0.01))
            .collect();
        let q = Points::from_vec(dim, q).unwrap();
        let refs = CpuPointRefs::new(&r, &vec![0; r.len()]);
        let (d4, qrows) = padded_rows(&q);
        let blocks = r.len().div_ceil(LANES);
        for (name, walk) in tile_walkers() {
            let mut heaps = vec![Heap::new(8); q.len()];
            let computed = walk(&mut heaps, &qrows[..q.len() * d4], None, &refs);
            assert!(
                computed * 10 < blocks,
                "{name}: computed {computed} of {blocks} blocks"
            );
        }
    }

    #[test]
    fn padding_keeps_the_values_and_adds_zeros() {
        let p = Points::from_vec(5, (0..10).map(|v| v as f32).collect()).unwrap();
        let (d4, rows) = padded_rows(&p);
        assert_eq!(d4, 2);
        assert_eq!(
            rows,
            vec![
                [0.0, 1.0, 2.0, 3.0],
                [4.0, 0.0, 0.0, 0.0],
                [5.0, 6.0, 7.0, 8.0],
                [9.0, 0.0, 0.0, 0.0]
            ]
        );
    }
}
