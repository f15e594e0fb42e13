//! CPU mirror of `shaders/knn.wgsl`: a work item takes a tile of queries (a workgroup)
//! and walks the references in masks of [`SUB`], four distances at a time, marking those
//! that come before the heap's root and then offering the marked ones in order to the
//! shader's max-heap (same arithmetic, same (distance, index) order, same sift), so both
//! backends keep the same heaps; [`merge_best`] turns a heap into the sorted answer.
use rayon::prelude::*;

use crate::engine::{
    merge_best, padded_rows, Neighbor, PointSet, Points, KNN_NONE as NONE, KNN_SUB as SUB,
    MAX_KNN_K,
};

/// Queries per work item (a workgroup of the shader).
const TILE_QUERIES: usize = 32;
/// References a work item walks before moving to the next query: 256 of 48 values are
/// 48 KiB, which stay in L2 while the tile's queries sweep them (the shader's window).
const TILE_REFS: usize = 256;
/// References whose distances to one query are computed together (four, as in the
/// shader), so that their sums overlap.
const BLOCK: usize = 4;

/// A point set as the CPU backend keeps it: padded rows and a group per point.
#[derive(Debug)]
pub struct CpuPointRefs {
    dim: usize,
    d4: usize,
    rows: Vec<[f32; 4]>,
    groups: Vec<u32>,
}

impl CpuPointRefs {
    pub(crate) fn new(points: &Points, groups: &[u32]) -> Self {
        let (d4, rows) = padded_rows(points);
        CpuPointRefs {
            dim: points.dim(),
            d4,
            rows,
            groups: groups.to_vec(),
        }
    }

    fn row(&self, i: usize) -> &[[f32; 4]] {
        &self.rows[i * self.d4..(i + 1) * self.d4]
    }
}

impl PointSet for CpuPointRefs {
    fn len(&self) -> usize {
        self.groups.len()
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

/// [`distance`] of one query to `B` references at once, each pair with the same
/// arithmetic in the same order.
#[inline(always)]
fn distances<const B: usize>(q: &[[f32; 4]], r: [&[[f32; 4]]; B]) -> [f32; B] {
    let d4 = q.len();
    let r: [&[[f32; 4]]; B] = r.map(|s| &s[..d4]);
    let mut acc = [[0.0f32; 4]; B];
    for c in 0..d4 {
        for l in 0..B {
            for x in 0..4 {
                let e = q[c][x] - r[l][c][x];
                acc[l][x] += e * e;
            }
        }
    }
    acc.map(|a| (a[0] + a[1]) + (a[2] + a[3]))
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
    let nq = queries.len();
    let nr = refs.len();
    if nq == 0 || nr == 0 {
        return vec![Vec::new(); nq];
    }
    let (d4, qrows) = padded_rows(queries);
    (0..nq.div_ceil(TILE_QUERIES))
        .into_par_iter()
        .flat_map_iter(|t| {
            let lanes = t * TILE_QUERIES..((t + 1) * TILE_QUERIES).min(nq);
            let mut heaps = vec![Heap::new(k); lanes.len()];
            for t0 in (0..nr).step_by(TILE_REFS) {
                let t1 = (t0 + TILE_REFS).min(nr);
                for (heap, qi) in heaps.iter_mut().zip(lanes.clone()) {
                    let q = &qrows[qi * d4..(qi + 1) * d4];
                    walk(heap, q, refs, t0..t1, exclude.map(|e| e[qi]));
                }
            }
            heaps.into_iter().map(move |h| merge_best(h.entries(), k))
        })
        .collect()
}

/// One query's walk over references `range`, as one lane of the shader walks them.
fn walk(
    heap: &mut Heap,
    q: &[[f32; 4]],
    refs: &CpuPointRefs,
    range: std::ops::Range<usize>,
    exclude: Option<u32>,
) {
    for u0 in range.clone().step_by(SUB) {
        let m = SUB.min(range.end - u0);
        let mut dist = [0.0f32; SUB];
        let mut bits = 0u32;
        let (wd, wi) = heap.root();
        for r in (0..m).step_by(BLOCK) {
            // Four references at once, like the shader (the last block may be partial).
            let d: [f32; BLOCK] = if r + BLOCK <= m {
                distances::<BLOCK>(q, std::array::from_fn(|b| refs.row(u0 + r + b)))
            } else {
                std::array::from_fn(|b| match r + b < m {
                    true => distance(q, refs.row(u0 + r + b)),
                    false => f32::INFINITY,
                })
            };
            for (x, &d) in d.iter().enumerate() {
                let rr = r + x;
                dist[rr] = d;
                let kept = rr < m && exclude != Some(refs.groups[(u0 + rr).min(range.end - 1)]);
                if kept && before(d, (u0 + rr) as u32, wd, wi) {
                    bits |= 1 << rr;
                }
            }
        }
        while bits != 0 {
            let r = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            // The root may have moved since the reference was marked.
            heap.offer(dist[r], (u0 + r) as u32);
        }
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

    #[test]
    fn blocked_distances_are_the_single_ones_bit_for_bit() {
        let mut rng = Rng::new(11);
        for d4 in [1usize, 3, 12, 32] {
            let mut v = || -> Vec<[f32; 4]> {
                (0..d4)
                    .map(|_| std::array::from_fn(|_| rng.range_f32(-3.0, 3.0)))
                    .collect()
            };
            let q = v();
            let rs: Vec<Vec<[f32; 4]>> = (0..BLOCK).map(|_| v()).collect();
            let block = distances::<BLOCK>(&q, std::array::from_fn(|b| &rs[b][..]));
            for (b, r) in rs.iter().enumerate() {
                assert_eq!(block[b].to_bits(), distance(&q, r).to_bits(), "d4 {d4}");
            }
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
