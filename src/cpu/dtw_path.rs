//! CPU versions of `shaders/dtw_path.wgsl`: the full accumulated-cost matrix of one pair
//! and its backtracked warping path (the reference), and [`directions_path`], the shader's
//! own scheme of two rolling cost rows and a 2-bit direction per cell. Both share the
//! tie-break: diagonal, then (i−1, j), then (i, j−1).
use super::dtw::frame_cost;
use crate::engine::{DtwOptions, FrameCost};

/// Accumulated costs, row-major `n × m`; cells outside the band are +∞.
pub fn cost_matrix(q: &[f32], r: &[f32], dim: usize, opts: &DtwOptions) -> Vec<f32> {
    // The retrieval spaces' widths get the tile kernels' fixed-width cost (the same sums in
    // the same order as `FrameCost::between`, so the same values), which the compiler
    // unrolls; anything else the general one.
    match (dim, opts.cost) {
        (4, FrameCost::Quaternion) => accumulate(q, r, dim, opts, frame_cost::<4, true>),
        (7, FrameCost::Quaternion) => accumulate(q, r, dim, opts, frame_cost::<7, true>),
        (3, FrameCost::SquaredEuclidean) => accumulate(q, r, dim, opts, frame_cost::<3, false>),
        _ => accumulate(q, r, dim, opts, |a, b| opts.cost.between(a, b)),
    }
}

#[inline(always)]
fn accumulate(
    q: &[f32],
    r: &[f32],
    dim: usize,
    opts: &DtwOptions,
    cost: impl Fn(&[f32], &[f32]) -> f32,
) -> Vec<f32> {
    let n = q.len() / dim;
    let m = r.len() / dim;
    let inf = f32::INFINITY;
    let mut acc = vec![inf; n * m];
    let w = opts.effective_band(n, m).unwrap_or(usize::MAX);
    for i in 0..n {
        let qi = &q[i * dim..(i + 1) * dim];
        let (done, row) = acc.split_at_mut(i * m);
        let prev = i.checked_sub(1).map(|p| &done[p * m..]);
        // The band's cells of row i; the cell left of the first is outside it (+∞).
        let mut left = inf;
        for (j, out) in row
            .iter_mut()
            .enumerate()
            .take(i.saturating_add(w).saturating_add(1).min(m))
            .skip(i.saturating_sub(w))
        {
            let c = cost(qi, &r[j * dim..(j + 1) * dim]);
            let (up, diag) = match prev {
                Some(p) => (p[j], if j > 0 { p[j - 1] } else { inf }),
                None => (inf, if j == 0 { 0.0 } else { inf }),
            };
            left = c + left.min(up.min(diag));
            *out = left;
        }
    }
    acc
}

/// The warping path through an accumulated `n × m` matrix, from (0, 0) to (n−1, m−1).
pub fn backtrack(acc: &[f32], n: usize, m: usize) -> Vec<(u32, u32)> {
    if n == 0 || m == 0 {
        return Vec::new();
    }
    let mut path = Vec::with_capacity(n + m - 1);
    let (mut i, mut j) = (n - 1, m - 1);
    path.push((i as u32, j as u32));
    while i > 0 || j > 0 {
        if i == 0 {
            j -= 1;
        } else if j == 0 {
            i -= 1;
        } else {
            let diag = acc[(i - 1) * m + j - 1];
            let up = acc[(i - 1) * m + j];
            let left = acc[i * m + j - 1];
            if diag <= up && diag <= left {
                i -= 1;
                j -= 1;
            } else if up <= left {
                i -= 1;
            } else {
                j -= 1;
            }
        }
        path.push((i as u32, j as u32));
    }
    path.reverse();
    path
}

/// Directions as the shader stores them, 2 bits per cell and 16 cells per word.
const DIAG: u32 = 0;
const UP: u32 = 1;
const LEFT: u32 = 2;

/// The warping path (from (0, 0)) and raw accumulated cost of one pair, computed as the
/// shader does: two rolling rows of costs, and per cell the direction the backtrack will
/// leave it by, decided while filling from the same three costs [`backtrack`] compares.
/// It needs n·m/4 bytes instead of the 4·n·m of [`cost_matrix`].
pub fn directions_path(
    q: &[f32],
    r: &[f32],
    dim: usize,
    opts: &DtwOptions,
) -> (Vec<(u32, u32)>, f32) {
    let n = q.len() / dim;
    let m = r.len() / dim;
    if n == 0 || m == 0 {
        return (Vec::new(), f32::INFINITY);
    }
    let inf = f32::INFINITY;
    let w = opts.effective_band(n, m).unwrap_or(usize::MAX);
    let mut rows = vec![inf; 2 * m];
    let mut dirs = vec![0u32; (n * m).div_ceil(16)];
    for i in 0..n {
        let (cur, prev) = (i % 2 * m, (i + 1) % 2 * m);
        let mut left = inf;
        let mut diag = if i == 0 { 0.0 } else { inf };
        for j in 0..m {
            let up = if i > 0 { rows[prev + j] } else { inf };
            let v = if i.abs_diff(j) <= w {
                let c = opts
                    .cost
                    .between(&q[i * dim..(i + 1) * dim], &r[j * dim..(j + 1) * dim]);
                c + left.min(up).min(diag)
            } else {
                inf
            };
            let dir = if i == 0 {
                LEFT
            } else if j == 0 {
                UP
            } else if diag <= up && diag <= left {
                DIAG
            } else if up <= left {
                UP
            } else {
                LEFT
            };
            rows[cur + j] = v;
            let t = i * m + j;
            dirs[t / 16] |= dir << (t % 16 * 2);
            left = v;
            diag = up;
        }
    }
    let cost = rows[(n - 1) % 2 * m + m - 1];
    let (mut i, mut j) = (n - 1, m - 1);
    let mut path = Vec::with_capacity(n + m - 1);
    path.push((i as u32, j as u32));
    while i > 0 || j > 0 {
        let t = i * m + j;
        match dirs[t / 16] >> (t % 16 * 2) & 3 {
            DIAG => {
                i -= 1;
                j -= 1;
            }
            UP => i -= 1,
            _ => j -= 1,
        }
        path.push((i as u32, j as u32));
    }
    path.reverse();
    (path, cost)
}
