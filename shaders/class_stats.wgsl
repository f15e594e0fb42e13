// Class statistics: one workgroup per (class, feature) reduces that class's rows (listed
// class by class in `order`) in two passes: the mean, then Σ(f − μ)², each as lane-strided
// partial sums folded by a barrier tree. Two passes keep the deviation exact where
// Σf² − Nμ² would cancel.
// CPU mirror: src/cpu/class_stats.rs. Host side: src/gpu/class_stats.rs.

override STATS_WG: u32 = 64u;        // a power of two

// twin: gpu::class_stats::StatsParams
struct StatsParams {
    n_classes: u32,
    n_features: u32,
    cell_offset: u32,    // first (class, feature) cell of this dispatch
    n_cells: u32,        // cells in this dispatch
}

// twin: gpu::class_stats::StatsOut
struct StatsOut {
    count: u32,
    mean: f32,
    stdev: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: StatsParams;
@group(0) @binding(1) var<storage, read> values: array<f32>;
@group(0) @binding(2) var<storage, read> order: array<u32>;
@group(0) @binding(3) var<storage, read> ranges: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read_write> out: array<StatsOut>;

var<workgroup> partial: array<f32, STATS_WG>;

fn reduce(lane: u32) -> f32 {
    for (var width = STATS_WG / 2u; width > 0u; width /= 2u) {
        workgroupBarrier();
        if lane < width {
            partial[lane] += partial[lane + width];
        }
    }
    workgroupBarrier();
    let total = partial[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(STATS_WG)
fn class_stats(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    let local = wid.y * nwg.x + wid.x;
    // Uniform per workgroup, so every lane reaches the same barriers.
    if local >= params.n_cells {
        return;
    }
    let cell = params.cell_offset + local;
    let cls = cell / params.n_features;
    let feature = cell % params.n_features;
    let range = ranges[cls];
    let start = range.x;
    let count = range.y;
    let nf = params.n_features;

    var s = 0.0;
    for (var t = lane; t < count; t += STATS_WG) {
        s += values[order[start + t] * nf + feature];
    }
    partial[lane] = s;
    let total = reduce(lane);
    var mean = 0.0;
    if count > 0u {
        mean = total / f32(count);
    }

    var s2 = 0.0;
    for (var t = lane; t < count; t += STATS_WG) {
        let d = values[order[start + t] * nf + feature] - mean;
        s2 += d * d;
    }
    partial[lane] = s2;
    let total2 = reduce(lane);
    if lane == 0u {
        var sd = 0.0;
        if count > 0u {
            sd = sqrt(total2 / f32(count));
        }
        out[local] = StatsOut(count, mean, sd, 0u);
    }
}
