//! Host side of `shaders/dtw_bounds.wgsl`: the lower-bound pipeline. Dispatch, chunking
//! and the resident layout are shared with the DTW kernel (`gpu::dtw::run_tiles`).
use std::sync::Arc;

use crate::engine::{DtwOptions, FrameCost};
use crate::gpu::context::{Gpu, GpuError, ShaderSource};
use crate::gpu::dtw::GpuRefs;

pub(crate) const BOUNDS_SHADER: ShaderSource = ShaderSource {
    name: "dtw_bounds.wgsl",
    source: include_str!("../../shaders/dtw_bounds.wgsl"),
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
