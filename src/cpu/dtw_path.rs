//! CPU mirror of `shaders/dtw_path.wgsl`: the full accumulated-cost matrix of one pair and
//! the backtracked warping path, with the shared tie-break (diagonal, then (i−1, j), then
//! (i, j−1)).
use crate::cpu::dtw::frame_cost_dyn;
use crate::engine::DtwOptions;

/// Accumulated costs, row-major `n × m`; cells outside the band are +∞.
pub fn cost_matrix(q: &[f32], r: &[f32], dim: usize, opts: &DtwOptions) -> Vec<f32> {
    let n = q.len() / dim;
    let m = r.len() / dim;
    let inf = f32::INFINITY;
    let mut acc = vec![inf; n * m];
    let w = opts.effective_band(n, m).unwrap_or(usize::MAX);
    for i in 0..n {
        for j in 0..m {
            if i.abs_diff(j) > w {
                continue;
            }
            let c = frame_cost_dyn(
                &q[i * dim..(i + 1) * dim],
                &r[j * dim..(j + 1) * dim],
                opts.cost,
            );
            let left = if j > 0 { acc[i * m + j - 1] } else { inf };
            let up = if i > 0 { acc[(i - 1) * m + j] } else { inf };
            let diag = if i > 0 && j > 0 {
                acc[(i - 1) * m + j - 1]
            } else if i == 0 && j == 0 {
                0.0
            } else {
                inf
            };
            acc[i * m + j] = c + left.min(up).min(diag);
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
