//! CPU mirror of `shaders/dtw.wgsl`: the DTW recurrence of one (query, reference) pair,
//! with the shader's cell formula, band mask and early abandoning. Cell values do not
//! depend on the order cells are visited, so this row-by-row sweep gives the same numbers
//! as the shader's 16-row stripes.
use crate::engine::{DtwOptions, FrameCost};

/// The per-frame cost, written as in the shader: Σ (a−b)², or min(Σ (a−b)², Σ (a+b)²).
#[inline(always)]
pub fn frame_cost<const D: usize, const QUAT: bool>(a: &[f32], b: &[f32]) -> f32 {
    let (a, b) = (&a[..D], &b[..D]);
    if QUAT {
        let mut sm = 0.0f32;
        let mut sp = 0.0f32;
        for d in 0..D {
            let e = a[d] - b[d];
            let f = a[d] + b[d];
            sm += e * e;
            sp += f * f;
        }
        sm.min(sp)
    } else {
        let mut s = 0.0f32;
        for d in 0..D {
            let e = a[d] - b[d];
            s += e * e;
        }
        s
    }
}

/// Runtime-dimension form of [`frame_cost`] for callers that are not hot loops.
pub fn frame_cost_dyn(a: &[f32], b: &[f32], cost: FrameCost) -> f32 {
    match cost {
        FrameCost::SquaredEuclidean => a.iter().zip(b).fold(0.0f32, |s, (x, y)| {
            let e = x - y;
            s + e * e
        }),
        FrameCost::Quaternion => {
            let (mut sm, mut sp) = (0.0f32, 0.0f32);
            for (x, y) in a.iter().zip(b) {
                let e = x - y;
                let f = x + y;
                sm += e * e;
                sp += f * f;
            }
            sm.min(sp)
        }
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
        // Cells the previous row left outside its band must read as +inf here.
        if jlo > 0 {
            s.cur[jlo - 1] = inf;
        }
        let mut left = inf;
        let mut diag = if i == 0 {
            if jlo == 0 {
                0.0
            } else {
                inf
            }
        } else if jlo > 0 {
            s.prev[jlo - 1]
        } else {
            inf
        };
        let mut rowmin = inf;
        for j in jlo..=jhi {
            let c = frame_cost::<D, QUAT>(qi, &r[j * D..j * D + D]);
            let up = if i > 0 { s.prev[j] } else { inf };
            // `left` is the serial dependency along the row: it goes last (min is exact,
            // so the order does not change the value).
            let v = c + up.min(diag).min(left);
            s.cur[j] = v;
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
/// since 0 − 0 = 0 + 0 = 0), so odd dimensions reuse a compiled width.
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

/// The frame width a set should be stored at for [`dtw_raw_padded`].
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

/// [`dtw_raw`] on frames already padded to [`storage_width`] values.
pub fn dtw_raw_padded(
    q: &[f32],
    r: &[f32],
    width: usize,
    opts: &DtwOptions,
    threshold: f32,
    scratch: &mut DtwScratch,
) -> f32 {
    let quat = opts.cost == FrameCost::Quaternion;
    by_dim!(width, quat, dtw_kernel, q, r, opts.band, threshold, scratch)
}
