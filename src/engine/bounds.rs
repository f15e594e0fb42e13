//! Lower bounds of the DTW cost, max(LB_Kim, LB_Keogh), and the per-reference envelopes
//! they use, in plain Rust: the CPU backend's bound kernel (the mirror of
//! `shaders/dtw_bounds.wgsl`), and the GPU backend's fallback for the pairs its kernel
//! cannot finish under the driver's loop limit. Both backends build the envelopes with
//! [`envelopes`] at upload, so both bound with the same boxes.
use crate::engine::{DtwOptions, FrameCost, MAX_DIM, QUATERNION_VALUES};

/// Frames per envelope block: LB_Keogh's window box for a row is the union of the blocks
/// the window touches, a slightly looser box than the exact window (still a valid bound)
/// that costs a few block unions per row instead of a scan of the window.
pub const ENVELOPE_BLOCK: usize = 4;

/// Min/max boxes of one trajectory: per block of [`ENVELOPE_BLOCK`] frames, then one box
/// over all frames. Layout: `[(block * dim + d) * 2] = min`, `[.. + 1] = max`; the whole-
/// trajectory box follows the last block.
///
/// With `sign_continuous`, each frame's quaternion part (its first [`QUATERNION_VALUES`]
/// values) is first negated where that makes it closer to the previous (already aligned)
/// frame's. The quaternion cost is blind to that sign, so bounds from these tighter boxes
/// stay valid for it (and only for it); the tail is boxed as it is.
pub fn envelopes(frames: &[f32], dim: usize, sign_continuous: bool) -> Vec<f32> {
    let aligned;
    let frames = if sign_continuous {
        aligned = align_signs(frames, dim);
        &aligned[..]
    } else {
        frames
    };
    let m = frames.len() / dim;
    let blocks = m.div_ceil(ENVELOPE_BLOCK);
    let mut out = vec![0.0f32; (blocks + 1) * dim * 2];
    for d in 0..dim {
        let (mut gmin, mut gmax) = (f32::INFINITY, f32::NEG_INFINITY);
        for b in 0..blocks {
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for f in b * ENVELOPE_BLOCK..((b + 1) * ENVELOPE_BLOCK).min(m) {
                let v = frames[f * dim + d];
                lo = lo.min(v);
                hi = hi.max(v);
            }
            out[(b * dim + d) * 2] = lo;
            out[(b * dim + d) * 2 + 1] = hi;
            gmin = gmin.min(lo);
            gmax = gmax.max(hi);
        }
        out[(blocks * dim + d) * 2] = gmin;
        out[(blocks * dim + d) * 2 + 1] = gmax;
    }
    out
}

/// Frames whose quaternion parts are negated where needed so that consecutive ones have
/// a non-negative dot product (the tails are left alone).
pub fn align_signs(frames: &[f32], dim: usize) -> Vec<f32> {
    let mut out = frames.to_vec();
    let q = dim.min(QUATERNION_VALUES);
    for f in 1..frames.len() / dim {
        let (prev, cur) = out.split_at_mut(f * dim);
        let prev = &prev[(f - 1) * dim..(f - 1) * dim + q];
        let cur = &mut cur[..q];
        let dot: f32 = prev.iter().zip(cur.iter()).map(|(a, b)| a * b).sum();
        if dot < 0.0 {
            cur.iter_mut().for_each(|v| *v = -*v);
        }
    }
    out
}

/// A lower bound of one frame's cost against any frame inside the box: the squared
/// distance from `a` to the box (0 inside it); for the quaternion cost, over the
/// quaternion part, the smaller of that and the distance from −a (since |a − b|² ≥
/// dist²(a, box) and |a + b|² ≥ dist²(−a, box)), plus the tail's plain distance.
fn row_bound(a: &[f32], lo: &[f32], hi: &[f32], cost: FrameCost) -> f32 {
    let quat = cost == FrameCost::Quaternion;
    let (mut plus, mut minus, mut tail) = (0.0f32, 0.0f32, 0.0f32);
    for (d, ((&x, &l), &h)) in a.iter().zip(lo).zip(hi).enumerate() {
        let e = (l - x).max(x - h).max(0.0);
        if quat && d >= QUATERNION_VALUES {
            tail += e * e;
            continue;
        }
        plus += e * e;
        if quat {
            let f = (l + x).max(-x - h).max(0.0);
            minus += f * f;
        }
    }
    if quat {
        plus.min(minus) + tail
    } else {
        plus
    }
}

/// max(LB_Kim, LB_Keogh) for query `q` and reference `r` (frames of `dim` values) whose
/// [`envelopes`] are `env`: no warping path of the band costs less.
pub fn lower_bound(q: &[f32], r: &[f32], env: &[f32], dim: usize, opts: &DtwOptions) -> f32 {
    let n = q.len() / dim;
    let m = r.len() / dim;
    if n == 0 || m == 0 {
        return 0.0;
    }
    fn frame(x: &[f32], i: usize, dim: usize) -> &[f32] {
        &x[i * dim..(i + 1) * dim]
    }
    let cost = |a: &[f32], b: &[f32]| opts.cost.between(a, b);
    // LB_Kim: the first and the last cell lie on every path (one cell if both are 1 frame).
    let mut kim = cost(frame(q, 0, dim), frame(r, 0, dim));
    if n > 1 || m > 1 {
        kim += cost(frame(q, n - 1, dim), frame(r, m - 1, dim));
    }
    // LB_Keogh: every query row is matched to at least one reference frame in its window.
    let blocks = m.div_ceil(ENVELOPE_BLOCK);
    let mut lo = [0.0f32; MAX_DIM];
    let mut hi = [0.0f32; MAX_DIM];
    let (lo, hi) = (&mut lo[..dim], &mut hi[..dim]);
    let mut keogh = 0.0f32;
    let w = opts.effective_band(n, m);
    if w.is_none_or(|w| w >= n.max(m)) {
        // Every row's window is the whole reference: one box for all rows.
        for d in 0..dim {
            lo[d] = env[(blocks * dim + d) * 2];
            hi[d] = env[(blocks * dim + d) * 2 + 1];
        }
        for i in 0..n {
            keogh += row_bound(frame(q, i, dim), lo, hi, opts.cost);
        }
        return kim.max(keogh);
    }
    let w = w.unwrap_or(usize::MAX);
    for i in 0..n {
        let jlo = i.saturating_sub(w);
        let jhi = (m - 1).min(i.saturating_add(w));
        lo.fill(f32::INFINITY);
        hi.fill(f32::NEG_INFINITY);
        for b in jlo / ENVELOPE_BLOCK..=jhi / ENVELOPE_BLOCK {
            for d in 0..dim {
                lo[d] = lo[d].min(env[(b * dim + d) * 2]);
                hi[d] = hi[d].max(env[(b * dim + d) * 2 + 1]);
            }
        }
        keogh += row_bound(frame(q, i, dim), lo, hi, opts.cost);
    }
    kim.max(keogh)
}
