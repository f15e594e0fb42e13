//! Host side of `shaders/features.wgsl`: packs segments into chunks whose frames fit one
//! binding, dispatches one invocation per segment (repeated, a bounded number of frames
//! each, while the longest segment needs it) and unpacks the features.
use bytemuck::{Pod, Zeroable};
use glam::Quat;

use crate::engine::{EngineError, FrameRange, SegmentBatch, SegmentFeatures};
use crate::gpu::context::{Dispatch, Gpu, GpuError, ShaderSource};
use crate::gpu::layout::{const_twin, struct_twin, ConstTwin, StructTwin};

/// Values per segment of the kernel's resumable state (`STATE_WORDS` in features.wgsl).
const STATE_WORDS: u64 = 16;

pub(crate) const FEATURES_SHADER: ShaderSource = ShaderSource {
    name: "features.wgsl",
    source: include_str!("../../shaders/features.wgsl"),
};

/// twin: `FeatureParams` in shaders/features.wgsl
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct FeatureParams {
    n_segments: u32,
    fps: f32,
    budget: u32,
    _pad: u32,
}

/// twin: `FeatureOut` in shaders/features.wgsl
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct FeatureOut {
    distance: f32,
    q: [f32; 4],
    mean_speed: f32,
    mean_angular_speed: f32,
    mean_acceleration: f32,
    mean_angular_acceleration: f32,
    /// 1 once the kernel has finished the segment.
    done: f32,
    _pad: [f32; 2],
}

/// The twins of features.wgsl's structs.
pub(crate) fn struct_twins() -> Vec<StructTwin> {
    vec![
        struct_twin!(
            FEATURES_SHADER,
            FeatureParams {
                n_segments,
                fps,
                budget,
                _pad,
            }
        ),
        struct_twin!(
            FEATURES_SHADER,
            FeatureOut {
                distance,
                q => ["qx", "qy", "qz", "qw"],
                mean_speed,
                mean_angular_speed,
                mean_acceleration,
                mean_angular_acceleration,
                done,
                _pad,
            }
        ),
    ]
}

/// The twins of features.wgsl's constants.
pub(crate) fn constant_twins() -> Vec<ConstTwin> {
    vec![const_twin!(FEATURES_SHADER, "STATE_WORDS", STATE_WORDS)]
}

/// Invocations per workgroup: a few subgroups' worth, since segments are independent
/// (also the k-NN kernel's: a workgroup of queries).
pub(crate) fn workgroup_size(gpu: &Gpu) -> u32 {
    let l = gpu.limits();
    (l.lanes() * 4)
        .min(256)
        .min(l.max_compute_invocations_per_workgroup)
        .min(l.max_compute_workgroup_size_x)
        .max(1)
}

pub(crate) fn segment_features(
    gpu: &Gpu,
    batch: &SegmentBatch<'_>,
) -> Result<Vec<SegmentFeatures>, EngineError> {
    let segs = batch.segments;
    let mut out = Vec::with_capacity(segs.len());
    if segs.is_empty() {
        return Ok(out);
    }
    let wg = workgroup_size(gpu);
    let pipeline = gpu.pipeline(FEATURES_SHADER, "segment_features", &[("WG", wg as f64)])?;
    let bind = gpu.limits().max_binding().min(u32::MAX as u64 * 4);
    // The rotation buffer (16 bytes a frame) is the largest per frame.
    let max_frames = bind / 16;
    // The state (64 bytes a segment) is the largest per segment.
    let max_segs = (bind / (STATE_WORDS * 4)).min(gpu.max_groups_per_dispatch() * wg as u64);
    let mut i = 0;
    while i < segs.len() {
        let start = i;
        let mut frames = 0u64;
        while i < segs.len() && ((i - start) as u64) < max_segs {
            if frames + segs[i].len as u64 > max_frames {
                break;
            }
            frames += segs[i].len as u64;
            i += 1;
        }
        if i == start {
            return Err(GpuError::TooLarge {
                what: format!("segment {i} ({} frames)", segs[i].len),
                needed: segs[i].len as u64 * 16,
                limit_name: "max_storage_buffer_binding_size",
                limit: bind,
            }
            .into());
        }
        out.extend(run_chunk(
            gpu,
            &pipeline,
            batch,
            &segs[start..i],
            frames,
            wg,
        )?);
    }
    Ok(out)
}

fn run_chunk(
    gpu: &Gpu,
    pipeline: &wgpu::ComputePipeline,
    batch: &SegmentBatch<'_>,
    segs: &[FrameRange],
    frames: u64,
    wg: u32,
) -> Result<Vec<SegmentFeatures>, EngineError> {
    // Pack the chunk's segments back to back (overlapping segments are simply copied).
    let mut pos = Vec::with_capacity(frames as usize * 3);
    let mut rot: Vec<[f32; 4]> = Vec::with_capacity(frames as usize);
    let mut local = Vec::with_capacity(segs.len());
    for s in segs {
        let r = s.start as usize..(s.start + s.len) as usize;
        local.push([rot.len() as u32, s.len]);
        for p in &batch.positions[r.clone()] {
            pos.extend_from_slice(&p.to_array());
        }
        rot.extend(batch.rotations[r].iter().map(|q| q.to_array()));
    }
    let count = segs.len() as u32;
    let groups = gpu
        .grid(count.div_ceil(wg))
        .ok_or_else(|| GpuError::TooLarge {
            what: format!("{count} segments"),
            needed: count as u64,
            limit_name: "max_compute_workgroups_per_dimension²",
            limit: gpu.max_groups_per_dispatch(),
        })?;
    // Each dispatch walks up to `budget` frames of every segment (frame 0 needs none).
    let budget = gpu.loop_budget();
    let longest = segs.iter().map(|s| s.len).max().unwrap_or(0);
    let times = longest.saturating_sub(1).div_ceil(budget) as u64;
    let params = FeatureParams {
        n_segments: count,
        fps: batch.fps,
        budget,
        _pad: 0,
    };
    let out_bytes = count as u64 * std::mem::size_of::<FeatureOut>() as u64;
    let context = "computing segment features";
    let (bufs, out_buf, state) = gpu.scoped(context, || -> Result<_, GpuError> {
        let uniform = gpu.uniform_buffer("feature params", &params)?;
        let p = gpu.storage_buffer(
            "positions",
            bytemuck::cast_slice(&pos),
            wgpu::BufferUsages::empty(),
        )?;
        let r = gpu.storage_buffer(
            "rotations",
            bytemuck::cast_slice(&rot),
            wgpu::BufferUsages::empty(),
        )?;
        let s = gpu.storage_buffer(
            "segments",
            bytemuck::cast_slice(&local),
            wgpu::BufferUsages::empty(),
        )?;
        let out_buf = gpu.output_buffer("features", out_bytes)?;
        // wgpu zeroes new buffers: every segment starts not begun.
        let state = gpu.output_buffer("feature state", count as u64 * STATE_WORDS * 4)?;
        Ok(([uniform, p, r, s], out_buf, state))
    })??;
    let [uniform, p, r, s] = &bufs;
    let dispatch = Dispatch {
        pipeline,
        buffers: &[uniform, p, r, s, &out_buf, &state],
        groups,
    };
    let bytes = gpu.run_repeated(context, &dispatch, times, &[(&out_buf, out_bytes)])?;
    let raw: &[FeatureOut] = bytemuck::cast_slice(bytes.first().map_or(&[][..], |b| b.as_slice()));
    // A driver that ended the loop early leaves a segment unfinished: an error, never
    // features of part of it.
    if let Some(k) = raw.iter().position(|o| o.done != 1.0) {
        return Err(GpuError::Internal {
            context: context.into(),
            message: format!(
                "segment {k} of the chunk ({} frames) did not finish in {times} dispatches of \
                 {budget} frames",
                segs[k].len
            ),
        }
        .into());
    }
    Ok(raw
        .iter()
        .map(|o| SegmentFeatures {
            distance: o.distance,
            mean_orientation: Quat::from_array(o.q),
            mean_speed: o.mean_speed,
            mean_angular_speed: o.mean_angular_speed,
            mean_acceleration: o.mean_acceleration,
            mean_angular_acceleration: o.mean_angular_acceleration,
        })
        .collect())
}
