//! CPU mirror of `shaders/class_stats.wgsl`: per (class, feature) count, mean and
//! population standard deviation, in two passes with the shader's lane-strided sums and
//! tree reduction, so both add the same numbers in the same order.
use rayon::prelude::*;

use crate::engine::{ClassStats, FeatureTable};

/// Σ over the lanes' strided partial sums, reduced pairwise like the shader's barrier tree.
fn lane_sum(count: usize, lanes: usize, term: impl Fn(usize) -> f32) -> f32 {
    let mut partial = vec![0.0f32; lanes];
    for (l, slot) in partial.iter_mut().enumerate() {
        let mut s = 0.0f32;
        let mut t = l;
        while t < count {
            s += term(t);
            t += lanes;
        }
        *slot = s;
    }
    let mut width = lanes / 2;
    while width > 0 {
        for l in 0..width {
            partial[l] += partial[l + width];
        }
        width /= 2;
    }
    partial.first().copied().unwrap_or(0.0)
}

/// One (class, feature) cell: `(mean, std)` over the rows `order[start .. start + count]`.
pub fn class_feature_stats(
    table: &FeatureTable<'_>,
    order: &[u32],
    start: usize,
    count: usize,
    feature: usize,
    lanes: usize,
) -> (f32, f32) {
    if count == 0 {
        return (0.0, 0.0);
    }
    let f = table.n_features;
    let value = |t: usize| table.values[order[start + t] as usize * f + feature];
    let mean = lane_sum(count, lanes, value) / count as f32;
    let var = lane_sum(count, lanes, |t| {
        let d = value(t) - mean;
        d * d
    }) / count as f32;
    (mean, var.sqrt())
}

/// Statistics of a validated table, (class, feature) cells in parallel.
pub fn class_stats(table: &FeatureTable<'_>, lanes: usize) -> ClassStats {
    let (order, ranges) = table.class_order();
    let nf = table.n_features;
    let cells: Vec<(f32, f32)> = (0..table.n_classes * nf)
        .into_par_iter()
        .map(|cell| {
            let (c, feat) = (cell / nf, cell % nf);
            let (start, count) = ranges[c];
            class_feature_stats(table, &order, start as usize, count as usize, feat, lanes)
        })
        .collect();
    ClassStats {
        n_classes: table.n_classes,
        n_features: nf,
        count: ranges.iter().map(|r| r.1).collect(),
        mean: cells.iter().map(|c| c.0).collect(),
        std: cells.iter().map(|c| c.1).collect(),
    }
}
