//! Host side of `shaders/dtw_bounds.wgsl`: the lower-bound pipeline, and the CPU fallback
//! for the bounds it cannot finish under the driver's loop limit. Dispatch, chunking and
//! the resident layout are shared with the DTW kernel (`gpu::dtw::run_tiles`).
use std::collections::HashMap;
use std::sync::Arc;

use rayon::prelude::*;

use crate::engine::bounds::{envelopes, lower_bound, ENVELOPE_BLOCK};
use crate::engine::{DtwOptions, FrameCost, ReferenceSet, Trajectories};
use crate::gpu::context::{Gpu, GpuError, ShaderSource};
use crate::gpu::dtw::{with_dtw_layout, BlockInfo, GpuRefs};

pub(crate) const BOUNDS_SHADER: ShaderSource = ShaderSource {
    name: "dtw_bounds.wgsl",
    source: with_dtw_layout!("dtw_bounds.wgsl"),
};

pub(crate) fn pipeline(
    gpu: &Gpu,
    refs: &GpuRefs,
    opts: &DtwOptions,
    query_in_storage: bool,
) -> Result<Arc<wgpu::ComputePipeline>, GpuError> {
    gpu.pipeline(
        BOUNDS_SHADER,
        "dtw_bounds",
        &[
            ("WG", refs.lanes as f64),
            ("D", refs.dim as f64),
            ("QUAT", (opts.cost == FrameCost::Quaternion) as u32 as f64),
            ("BANDED", opts.band.is_some() as u32 as f64),
            ("QUERY_IN_STORAGE", query_in_storage as u32 as f64),
        ],
    )
}

/// Loop iterations the bounds kernel may run for an `n`-frame query against a block of
/// references of `min_len..=max_len` frames, every loop counted as written (a driver may
/// unroll the ones over frame values). The block's lanes run in lock step, so the widest
/// window counts: per row, the row loop, clearing its box (D), the envelope blocks the
/// window touches (each with D), and the distance to the box (D); LB_Kim and the whole box
/// once (3 D).
fn bound_steps(n: usize, min_len: usize, max_len: usize, dim: usize, opts: &DtwOptions) -> u64 {
    let blocks_per_row = match opts.band {
        // A band at least as wide as both trajectories: one box for every row.
        Some(b) if (b as usize) < n.max(max_len) => {
            let w = (b as usize)
                .max(n.abs_diff(min_len))
                .max(n.abs_diff(max_len));
            (2 * w + 1).min(max_len).div_ceil(ENVELOPE_BLOCK) + 1
        }
        _ => 0,
    };
    let (n, d, b) = (n as u64, dim as u64, blocks_per_row as u64);
    n * (1 + 2 * d + b * (1 + d)) + 3 * d
}

/// Recomputes with the plain-Rust bound of `engine::bounds` (the same boxes) every bound of
/// `lbs` (queries × refs, original order) whose tile the kernel could not finish within the
/// loop budget: lavapipe silently ends an invocation's loops after 65,535 iterations, and a
/// long banded pair's window boxes are unions of many envelope blocks. Rare, and cheap next
/// to the DTW the bounds decide about.
pub(crate) fn patch_long_bounds(
    gpu: &Gpu,
    lbs: &mut [f32],
    queries: &Trajectories,
    refs: &GpuRefs,
    opts: &DtwOptions,
) {
    let budget = gpu.loop_budget() as u64;
    let (w, nr, dim) = (refs.lanes as usize, refs.len(), refs.dim);
    let blocks: Vec<&BlockInfo> = refs.parts.iter().flat_map(|p| &p.blocks).collect();
    let mut pairs = Vec::new();
    for q in 0..queries.len() {
        let n = queries.frames_of(q);
        for (g, b) in blocks.iter().enumerate() {
            let (lo, hi) = (b.min_len as usize, b.max_len as usize);
            if bound_steps(n, lo, hi, dim, opts) > budget {
                let lanes = (g * w..((g + 1) * w).min(nr)).map(|s| refs.perm[s] as usize);
                pairs.extend(lanes.map(|r| (q, r)));
            }
        }
    }
    if pairs.is_empty() {
        return;
    }
    let sign_aligned = opts.cost == FrameCost::Quaternion;
    let mut wanted: Vec<usize> = pairs.iter().map(|&(_, r)| r).collect();
    wanted.sort_unstable();
    wanted.dedup();
    let envs: HashMap<usize, Vec<f32>> = wanted
        .into_par_iter()
        .map(|r| (r, envelopes(refs.host.get(r), dim, sign_aligned)))
        .collect();
    let values: Vec<f32> = pairs
        .par_iter()
        .map(|&(q, r)| lower_bound(queries.get(q), refs.host.get(r), &envs[&r], dim, opts))
        .collect();
    for (&(q, r), v) in pairs.iter().zip(values) {
        lbs[q * nr + r] = v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The kernel's loops for one lane (`m` frames), counted as written in dtw_bounds.wgsl.
    fn lane_steps(n: usize, m: usize, dim: usize, band: Option<u32>) -> u64 {
        let d = dim as u64;
        let mut steps = 2 * d; // LB_Kim: two frame costs
        let w = band.map(|b| (b as i64).max((n as i64 - m as i64).abs()));
        let whole = w.is_none_or(|w| w >= n.max(m) as i64);
        if whole {
            steps += d;
        }
        for i in 0..n as i64 {
            steps += 1;
            if !whole {
                let w = w.unwrap_or(0);
                let (jlo, jhi) = ((i - w).max(0), (m as i64 - 1).min(i + w));
                steps += d;
                let blocks = jhi / ENVELOPE_BLOCK as i64 - jlo / ENVELOPE_BLOCK as i64 + 1;
                steps += blocks as u64 * (1 + d);
            }
            steps += d;
        }
        steps
    }

    #[test]
    fn bound_steps_cover_every_lane_of_a_block() {
        let seed = 31;
        let mut rng = Rng::new(seed);
        for case in 0..400 {
            let n = 1 + rng.below(300);
            let max_len = 1 + rng.below(300);
            let min_len = 1 + rng.below(max_len);
            let dim = 1 + rng.below(16);
            let band = (case % 4 != 0).then(|| rng.below(120) as u32);
            let opts = DtwOptions {
                band,
                ..DtwOptions::new()
            };
            let want = (min_len..=max_len)
                .map(|m| lane_steps(n, m, dim, band))
                .max()
                .unwrap_or(0);
            let got = bound_steps(n, min_len, max_len, dim, &opts);
            assert!(
                got >= want,
                "seed {seed} case {case}: n {n}, lengths {min_len}..={max_len}, dim {dim}, \
                 band {band:?}: {got} < {want}"
            );
            // ... and not wildly more (the widest window is taken over the longest lane).
            assert!(got <= 3 * want, "seed {seed} case {case}: {got} vs {want}");
        }
    }
}
