//! CPU mirror of `shaders/dtw.wgsl`: [`dtw_tile`] warps one query against a tile of up to
//! [`LANES`] references at once, lane for lane like one workgroup of the shader (the
//! reference rows in stripes of [`STRIPE`], the query swept as columns, the same cell
//! formula, band mask and abandoning), so the compiler vectorises across the lanes.
//! [`dtw_raw`] is the plain single-pair row sweep. Cell values do not depend on the order
//! cells are visited, so both give the shader's numbers.
use crate::engine::{DtwOptions, FrameCost, QUATERNION_VALUES, STRIPE};

/// The per-frame cost, written as in the shader: Σ (a−b)², or with `QUAT` min(Σ (a−b)²,
/// Σ (a+b)²) over the quaternion's four values plus Σ (a−b)² over the rest.
#[inline(always)]
pub fn frame_cost<const D: usize, const QUAT: bool>(a: &[f32], b: &[f32]) -> f32 {
    let (Some(a), Some(b)) = (a.first_chunk::<D>(), b.first_chunk::<D>()) else {
        return f32::INFINITY;
    };
    if QUAT {
        let mut sm = 0.0f32;
        let mut sp = 0.0f32;
        let mut tail = 0.0f32;
        for d in 0..D {
            let e = a[d] - b[d];
            let f = a[d] + b[d];
            if d < QUATERNION_VALUES {
                sm += e * e;
                sp += f * f;
            } else {
                tail += e * e;
            }
        }
        sm.min(sp) + tail
    } else {
        let mut s = 0.0f32;
        for d in 0..D {
            let e = a[d] - b[d];
            s += e * e;
        }
        s
    }
}

/// Reusable rows, so a thread warping many pairs allocates once.
#[derive(Default)]
pub struct DtwScratch {
    prev: Vec<f32>,
    cur: Vec<f32>,
}

fn dtw_kernel<const D: usize, const QUAT: bool>(
    q: &[f32],
    r: &[f32],
    band: Option<u32>,
    threshold: f32,
    s: &mut DtwScratch,
) -> f32 {
    let n = q.len() / D;
    let m = r.len() / D;
    if n == 0 || m == 0 {
        return f32::INFINITY;
    }
    let w = band.map_or(usize::MAX, |w| (w as usize).max(n.abs_diff(m)));
    let inf = f32::INFINITY;
    s.prev.clear();
    s.prev.resize(m, inf);
    s.cur.clear();
    s.cur.resize(m, inf);
    let abandon = threshold.is_finite();
    for i in 0..n {
        let qi = &q[i * D..i * D + D];
        let jlo = i.saturating_sub(w);
        let jhi = (m - 1).min(i.saturating_add(w));
        // Cells the previous row left outside its band must read as +inf here (row −1,
        // the initial `prev`, is +inf everywhere).
        if jlo > 0 {
            s.cur[jlo - 1] = inf;
        }
        let mut left = inf;
        let mut diag = match (i, jlo) {
            (0, 0) => 0.0,
            (_, 0) => inf,
            _ => s.prev[jlo - 1],
        };
        let mut rowmin = inf;
        let frames = r[jlo * D..(jhi + 1) * D].chunks_exact(D);
        for ((rf, &up), out) in frames.zip(&s.prev[jlo..=jhi]).zip(&mut s.cur[jlo..=jhi]) {
            let c = frame_cost::<D, QUAT>(qi, rf);
            // `left` is the serial dependency along the row: it goes last (min is exact,
            // so the order does not change the value).
            let v = c + up.min(diag).min(left);
            *out = v;
            diag = up;
            left = v;
            rowmin = rowmin.min(v);
        }
        if jhi + 1 < m {
            s.cur[jhi + 1] = inf;
        }
        if abandon && i + 1 < n && rowmin > threshold {
            return inf;
        }
        std::mem::swap(&mut s.prev, &mut s.cur);
    }
    s.prev[m - 1]
}

/// References per tile (a workgroup of the shader on lavapipe).
pub const LANES: usize = 8;

/// `a < b ? a : b`: the x86 `minps` rule, vectorisable (unlike `f32::min`'s NaN
/// handling); the inputs here are never NaN.
#[inline(always)]
fn fmin(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

/// Reusable per-thread storage for [`dtw_tile`]: the stripe's bottom row per query frame.
#[derive(Default)]
pub struct TileScratch {
    row: Vec<[f32; LANES]>,
}

/// Raw DTW costs of `q` against each of `refs` (an empty slice is an idle lane, +∞ out).
/// With a finite `threshold`, a lane is abandoned (+∞) once a whole stripe row costs
/// more, and the tile stops when every lane is.
#[allow(clippy::needless_range_loop)] // lane loops over parallel arrays, as in the shader
fn tile_kernel<const D: usize, const QUAT: bool, const BANDED: bool>(
    q: &[f32],
    refs: &[&[f32]; LANES],
    band: u32,
    threshold: f32,
    s: &mut TileScratch,
) -> [f32; LANES] {
    const S: usize = STRIPE;
    let inf = f32::INFINITY;
    let n = q.len() / D;
    let mut result = [inf; LANES];
    let m: [usize; LANES] = std::array::from_fn(|l| refs[l].len() / D);
    let max_len = m.iter().copied().max().unwrap_or(0);
    let min_len = m.iter().copied().filter(|&x| x > 0).min().unwrap_or(0);
    if n == 0 || max_len == 0 {
        return result;
    }
    let ns = max_len.div_ceil(S);
    let ni = n as i32;
    // Each lane's stripes end on its own last row; rows above row 0 are virtual (+inf).
    let top: [i32; LANES] = std::array::from_fn(|l| m[l] as i32 - (ns * S) as i32);
    let top_min = min_len as i32 - (ns * S) as i32;
    let top_max = max_len as i32 - (ns * S) as i32;
    let bw = band.min(i32::MAX as u32 / 4) as i32;
    let w_lane: [i32; LANES] = std::array::from_fn(|l| bw.max((ni - m[l] as i32).abs()));
    let w_blk = bw
        .max((ni - max_len as i32).abs())
        .max((ni - min_len as i32).abs());
    s.row.clear();
    s.row.resize(n, [inf; LANES]);
    let row = &mut s.row;
    let mut dead = [false; LANES];
    for st in 0..ns {
        let mut i0 = [0i32; LANES];
        let mut rs = [[[0.0f32; LANES]; D]; S];
        let mut cur = [[inf; LANES]; S];
        for l in 0..LANES {
            i0[l] = top[l] + (st * S) as i32;
            for k in 0..S {
                let i = i0[l] + k as i32;
                for d in 0..D {
                    rs[k][d][l] = if i >= 0 {
                        refs[l][i as usize * D + d]
                    } else {
                        inf
                    };
                }
                // The origin D(−1, −1) = 0 enters through the virtual row above row 0.
                if i == -1 {
                    cur[k][l] = 0.0;
                }
            }
        }
        let (mut jlo, mut jhi) = (0i32, ni - 1);
        let mut prev_hi = if st > 0 { ni - 1 } else { -1 };
        if BANDED {
            jlo = 0.max(top_min + (st * S) as i32 - w_blk);
            jhi = (ni - 1).min(top_max + (st * S + S) as i32 - 1 + w_blk);
            if st > 0 {
                prev_hi = (ni - 1).min(top_max + (st * S) as i32 - 1 + w_blk);
            }
        }
        let mut diag = if st > 0 && jlo > 0 {
            row[jlo as usize - 1]
        } else {
            [inf; LANES]
        };
        // ... or through the incoming diagonal when row 0 starts the stripe.
        for l in 0..LANES {
            if i0[l] == 0 {
                diag[l] = 0.0;
            }
        }
        let mut rowmin = [inf; LANES];
        for j in jlo..=jhi {
            let up0 = if j <= prev_hi {
                row[j as usize]
            } else {
                [inf; LANES]
            };
            let qf: &[f32; D] = match q[j as usize * D..].first_chunk::<D>() {
                Some(f) => f,
                None => break,
            };
            let mut up = up0;
            let mut dg = diag;
            for k in 0..S {
                let mut c = [0.0f32; LANES];
                if QUAT {
                    let mut sm = [0.0f32; LANES];
                    let mut sp = [0.0f32; LANES];
                    let mut tail = [0.0f32; LANES];
                    for d in 0..D.min(QUATERNION_VALUES) {
                        for l in 0..LANES {
                            let e = qf[d] - rs[k][d][l];
                            let f = qf[d] + rs[k][d][l];
                            sm[l] += e * e;
                            sp[l] += f * f;
                        }
                    }
                    for d in QUATERNION_VALUES.min(D)..D {
                        for l in 0..LANES {
                            let e = qf[d] - rs[k][d][l];
                            tail[l] += e * e;
                        }
                    }
                    for l in 0..LANES {
                        c[l] = fmin(sm[l], sp[l]) + tail[l];
                    }
                } else {
                    for d in 0..D {
                        for l in 0..LANES {
                            let e = qf[d] - rs[k][d][l];
                            c[l] += e * e;
                        }
                    }
                }
                for l in 0..LANES {
                    let left = cur[k][l];
                    let mut v = c[l] + fmin(fmin(left, dg[l]), up[l]);
                    if BANDED && (i0[l] + k as i32 - j).abs() > w_lane[l] {
                        v = inf;
                    }
                    dg[l] = left;
                    up[l] = v;
                    cur[k][l] = v;
                }
            }
            diag = up0;
            row[j as usize] = cur[S - 1];
            for l in 0..LANES {
                rowmin[l] = fmin(rowmin[l], cur[S - 1][l]);
            }
        }
        result = cur[S - 1];
        // Costs only grow along a path, and every path crosses the stripe's last row
        // (if that row is real for the lane).
        if threshold.is_finite() && st + 1 < ns {
            for l in 0..LANES {
                if i0[l] + S as i32 > 0 && rowmin[l] > threshold {
                    dead[l] = true;
                }
            }
            if (0..LANES).all(|l| dead[l] || m[l] == 0) {
                break;
            }
        }
    }
    for l in 0..LANES {
        if dead[l] || m[l] == 0 {
            result[l] = inf;
        }
    }
    result
}

macro_rules! by_dim_tile {
    ($dim:expr, $quat:expr, $banded:expr, $($args:expr),*) => {
        match ($dim, $quat, $banded) {
            (1, false, false) => tile_kernel::<1, false, false>($($args),*),
            (1, false, true) => tile_kernel::<1, false, true>($($args),*),
            (2, false, false) => tile_kernel::<2, false, false>($($args),*),
            (2, false, true) => tile_kernel::<2, false, true>($($args),*),
            (3, false, false) => tile_kernel::<3, false, false>($($args),*),
            (3, false, true) => tile_kernel::<3, false, true>($($args),*),
            (4, false, false) => tile_kernel::<4, false, false>($($args),*),
            (4, false, true) => tile_kernel::<4, false, true>($($args),*),
            (4, true, false) => tile_kernel::<4, true, false>($($args),*),
            (4, true, true) => tile_kernel::<4, true, true>($($args),*),
            (5..=8, false, false) => tile_kernel::<8, false, false>($($args),*),
            (5..=8, false, true) => tile_kernel::<8, false, true>($($args),*),
            (5..=8, true, false) => tile_kernel::<8, true, false>($($args),*),
            (5..=8, true, true) => tile_kernel::<8, true, true>($($args),*),
            (_, false, false) => tile_kernel::<16, false, false>($($args),*),
            (_, false, true) => tile_kernel::<16, false, true>($($args),*),
            (_, true, false) => tile_kernel::<16, true, false>($($args),*),
            (_, true, true) => tile_kernel::<16, true, true>($($args),*),
        }
    };
}

/// The tile kernel on frames already padded to [`storage_width`] values.
pub fn dtw_tile(
    q: &[f32],
    refs: &[&[f32]; LANES],
    width: usize,
    opts: &DtwOptions,
    threshold: f32,
    scratch: &mut TileScratch,
) -> [f32; LANES] {
    let quat = opts.cost == FrameCost::Quaternion;
    let band = opts.band.unwrap_or(0);
    by_dim_tile!(
        width,
        quat,
        opts.band.is_some(),
        q,
        refs,
        band,
        threshold,
        scratch
    )
}

macro_rules! by_dim {
    ($dim:expr, $quat:expr, $f:ident, $($args:expr),*) => {
        match ($dim, $quat) {
            (1, false) => $f::<1, false>($($args),*),
            (2, false) => $f::<2, false>($($args),*),
            (3, false) => $f::<3, false>($($args),*),
            (4, false) => $f::<4, false>($($args),*),
            (4, true) => $f::<4, true>($($args),*),
            (5..=8, false) => $f::<8, false>($($args),*),
            (5..=8, true) => $f::<8, true>($($args),*),
            (_, false) => $f::<16, false>($($args),*),
            (_, true) => $f::<16, true>($($args),*),
        }
    };
}

/// Pads frames of `dim` values to `PAD` values with zeros (adds nothing to either cost,
/// since 0 − 0 = 0 + 0 = 0, in the quaternion part or in the tail), so odd dimensions
/// reuse a compiled width.
fn padded(x: &[f32], dim: usize, pad: usize) -> Vec<f32> {
    let frames = x.len() / dim;
    let mut out = vec![0.0f32; frames * pad];
    for (f, chunk) in x.chunks_exact(dim).enumerate() {
        out[f * pad..f * pad + dim].copy_from_slice(chunk);
    }
    out
}

fn compiled_width(dim: usize, quat: bool) -> usize {
    match (dim, quat) {
        (1..=4, false) => dim,
        (4, true) => 4,
        (1..=8, _) => 8,
        _ => 16,
    }
}

/// Raw DTW cost of `q` against `r` (frames of `dim` values). With a finite `threshold` the
/// sweep stops (returning +∞) once a whole row costs more than it.
pub fn dtw_raw(
    q: &[f32],
    r: &[f32],
    dim: usize,
    opts: &DtwOptions,
    threshold: f32,
    scratch: &mut DtwScratch,
) -> f32 {
    let quat = opts.cost == FrameCost::Quaternion;
    let width = compiled_width(dim, quat);
    if width == dim {
        by_dim!(dim, quat, dtw_kernel, q, r, opts.band, threshold, scratch)
    } else {
        let (qp, rp) = (padded(q, dim, width), padded(r, dim, width));
        by_dim!(width, quat, dtw_kernel, &qp, &rp, opts.band, threshold, scratch)
    }
}

/// The frame width a set is stored at for [`dtw_tile`] (see [`pad_frames`]).
pub fn storage_width(dim: usize, cost: FrameCost) -> usize {
    compiled_width(dim, cost == FrameCost::Quaternion)
}

/// Pads a whole set's values from `dim` to `width` values per frame.
pub fn pad_frames(x: &[f32], dim: usize, width: usize) -> Vec<f32> {
    if width == dim {
        x.to_vec()
    } else {
        padded(x, dim, width)
    }
}
