//! Host side of `shaders/class_stats.wgsl`: orders rows by class, runs one workgroup per
//! (class, feature) and unpacks count, mean and standard deviation.
use bytemuck::{Pod, Zeroable};

use crate::engine::{ClassStats, EngineError, FeatureTable, STATS_LANES};
use crate::gpu::context::{Dispatch, Gpu, GpuError, ShaderSource};
use crate::gpu::layout::{struct_twin, StructTwin};

pub(crate) const STATS_SHADER: ShaderSource = ShaderSource {
    name: "class_stats.wgsl",
    source: include_str!("../../shaders/class_stats.wgsl"),
};

/// twin: `StatsParams` in shaders/class_stats.wgsl
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct StatsParams {
    n_classes: u32,
    n_features: u32,
    cell_offset: u32,
    n_cells: u32,
}

/// twin: `StatsOut` in shaders/class_stats.wgsl (whose `std` field is `stdev`: `std` is
/// reserved in WGSL)
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct StatsOut {
    count: u32,
    mean: f32,
    std: f32,
    _pad: u32,
}

/// The twins of class_stats.wgsl's structs.
pub(crate) fn struct_twins() -> Vec<StructTwin> {
    vec![
        struct_twin!(
            STATS_SHADER,
            StatsParams {
                n_classes,
                n_features,
                cell_offset,
                n_cells,
            }
        ),
        struct_twin!(
            STATS_SHADER,
            StatsOut {
                count,
                mean,
                std => ["stdev"],
                _pad,
            }
        ),
    ]
}

/// Lanes of one reduction: the CPU mirror's width (so both sum in the same order), cut to
/// a power of two the adapter allows.
fn reduction_width(gpu: &Gpu) -> u32 {
    let l = gpu.limits();
    let cap = l
        .max_compute_invocations_per_workgroup
        .min(l.max_compute_workgroup_size_x)
        .max(1);
    let mut w = STATS_LANES as u32;
    while w > cap {
        w /= 2;
    }
    w
}

pub(crate) fn class_stats(gpu: &Gpu, table: &FeatureTable<'_>) -> Result<ClassStats, EngineError> {
    let nc = table.n_classes;
    let nf = table.n_features;
    let cells = nc * nf;
    let (order, ranges) = table.class_order();
    let mut stats = ClassStats {
        n_classes: nc,
        n_features: nf,
        count: ranges.iter().map(|r| r.1).collect(),
        mean: vec![0.0; cells],
        std: vec![0.0; cells],
    };
    if cells == 0 {
        return Ok(stats);
    }
    let wg = reduction_width(gpu);
    let pipeline = gpu.pipeline(STATS_SHADER, "class_stats", &[("STATS_WG", wg as f64)])?;
    let range_words: Vec<[u32; 2]> = ranges.iter().map(|&(s, c)| [s, c]).collect();
    let context = "computing class statistics";
    let (v, o, r) = gpu.scoped(context, || -> Result<_, GpuError> {
        Ok((
            gpu.storage_buffer(
                "feature values",
                bytemuck::cast_slice(table.values),
                wgpu::BufferUsages::empty(),
            )?,
            gpu.storage_buffer(
                "class order",
                bytemuck::cast_slice(&order),
                wgpu::BufferUsages::empty(),
            )?,
            gpu.storage_buffer(
                "class ranges",
                bytemuck::cast_slice(&range_words),
                wgpu::BufferUsages::empty(),
            )?,
        ))
    })??;
    // One workgroup per cell, as many cells per dispatch as the grid and the output
    // binding allow.
    let per = gpu
        .max_groups_per_dispatch()
        .min(gpu.limits().max_binding() / std::mem::size_of::<StatsOut>() as u64)
        .max(1) as usize;
    let mut done = 0;
    while done < cells {
        let count = per.min(cells - done);
        let groups = gpu.grid(count as u32).ok_or_else(|| GpuError::TooLarge {
            what: format!("{count} (class, feature) cells"),
            needed: count as u64,
            limit_name: "max_compute_workgroups_per_dimension²",
            limit: gpu.max_groups_per_dispatch(),
        })?;
        let params = StatsParams {
            n_classes: nc as u32,
            n_features: nf as u32,
            cell_offset: done as u32,
            n_cells: count as u32,
        };
        let out_bytes = (count * std::mem::size_of::<StatsOut>()) as u64;
        let (encoder, out_buf) = gpu.scoped(context, || -> Result<_, GpuError> {
            let uniform = gpu.uniform_buffer("stats params", &params)?;
            let out_buf = gpu.output_buffer("class stats", out_bytes)?;
            let mut encoder = gpu.encoder(context);
            gpu.record(
                &mut encoder,
                &Dispatch {
                    pipeline: &pipeline,
                    buffers: &[&uniform, &v, &o, &r, &out_buf],
                    groups,
                },
            );
            Ok((encoder, out_buf))
        })??;
        let bytes = gpu.submit_and_read(context, encoder, &[(&out_buf, out_bytes)])?;
        let raw: &[StatsOut] =
            bytemuck::cast_slice(bytes.first().map_or(&[][..], |b| b.as_slice()));
        for (k, o) in raw.iter().enumerate().take(count) {
            stats.mean[done + k] = o.mean;
            stats.std[done + k] = o.std;
        }
        done += count;
    }
    Ok(stats)
}
