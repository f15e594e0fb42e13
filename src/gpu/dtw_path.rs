//! Host side of `shaders/dtw_path.wgsl`: warping paths of chosen pairs, chunked so each
//! dispatch's cost matrices and paths fit one binding.
use bytemuck::{Pod, Zeroable};

use crate::engine::{DtwOptions, EngineError, FrameCost, Trajectories, WarpPath};
use crate::gpu::context::{Dispatch, Gpu, GpuError, ShaderSource};
use crate::gpu::dtw::{upload_queries, GpuRefs};

pub(crate) const PATH_SHADER: ShaderSource = ShaderSource {
    name: "dtw_path.wgsl",
    source: include_str!("../../shaders/dtw_path.wgsl"),
};

/// twin: `PathParams` in shaders/dtw_path.wgsl
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct PathParams {
    n_pairs: u32,
    band: i32,
    inf: f32,
    _pad: u32,
}

/// twin: `PathPair` in shaders/dtw_path.wgsl
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct PathPair {
    q_base: u32,
    q_len: u32,
    q_stride: u32,
    r_base: u32,
    r_len: u32,
    r_stride: u32,
    acc_base: u32,
    path_base: u32,
}

/// twin: `PathResult` in shaders/dtw_path.wgsl
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct PathResult {
    len: u32,
    cost: f32,
}

pub(crate) fn warping_paths(
    gpu: &Gpu,
    queries: &Trajectories,
    refs: &GpuRefs,
    pairs: &[(u32, u32)],
    opts: &DtwOptions,
) -> Result<Vec<WarpPath>, EngineError> {
    let mut out: Vec<Option<WarpPath>> = vec![None; pairs.len()];
    if pairs.is_empty() {
        return Ok(Vec::new());
    }
    let w = refs.lanes;
    let pipeline = gpu.pipeline(
        PATH_SHADER,
        "dtw_path",
        &[
            ("WG", w as f64),
            ("D", refs.dim as f64),
            ("QUAT", (opts.cost == FrameCost::Quaternion) as u32 as f64),
        ],
    )?;
    let bind = gpu.limits().max_binding().min(u32::MAX as u64 * 4);
    let max_pairs = (gpu.max_groups_per_dispatch() * w as u64)
        .min(bind / std::mem::size_of::<PathPair>() as u64)
        .max(1);
    let mut used = vec![false; queries.len()];
    for &(q, _) in pairs {
        used[q as usize] = true;
    }
    let ids: Vec<u32> = (0..queries.len() as u32)
        .filter(|&q| used[q as usize])
        .collect();
    for qc in upload_queries(gpu, queries, &ids, None)? {
        let local: std::collections::HashMap<u32, usize> =
            qc.ids.iter().enumerate().map(|(i, &q)| (q, i)).collect();
        for (p, part) in refs.parts.iter().enumerate() {
            // This chunk's pairs whose reference lives in part p.
            let mine: Vec<(usize, PathPair)> = pairs
                .iter()
                .enumerate()
                .filter_map(|(k, &(q, r))| {
                    let lq = *local.get(&q)?;
                    let (rp, b, lane) = refs.locate(refs.rank[r as usize]);
                    if rp != p {
                        return None;
                    }
                    let qi = qc.infos[lq];
                    Some((
                        k,
                        PathPair {
                            q_base: qi.base,
                            q_len: qi.len,
                            q_stride: 1,
                            r_base: part.blocks[b as usize].base + lane,
                            r_len: refs.lengths[r as usize],
                            r_stride: w,
                            ..Default::default()
                        },
                    ))
                })
                .collect();
            let mut i = 0;
            while i < mine.len() {
                // Fill a chunk while its matrices and paths fit one binding each.
                let start = i;
                let (mut cells, mut steps) = (0u64, 0u64);
                let mut chunk = Vec::new();
                while i < mine.len() && (chunk.len() as u64) < max_pairs {
                    let mut pp = mine[i].1;
                    let nm = pp.q_len as u64 * pp.r_len as u64;
                    let st = (pp.q_len + pp.r_len - 1) as u64;
                    if (cells + nm) * 4 > bind || (steps + st) * 8 > bind {
                        break;
                    }
                    pp.acc_base = cells as u32;
                    pp.path_base = steps as u32;
                    cells += nm;
                    steps += st;
                    chunk.push(pp);
                    i += 1;
                }
                if chunk.is_empty() {
                    let pp = mine[i].1;
                    return Err(GpuError::TooLarge {
                        what: format!(
                            "the {} × {} cost matrix of one warping path",
                            pp.q_len, pp.r_len
                        ),
                        needed: pp.q_len as u64 * pp.r_len as u64 * 4,
                        limit_name: "max_storage_buffer_binding_size",
                        limit: bind,
                    }
                    .into());
                }
                let results = run_chunk(gpu, &pipeline, refs, &qc, p, &chunk, cells, steps, opts)?;
                for (c, (k, path)) in results.into_iter().enumerate() {
                    let _ = c;
                    let (q, _) = pairs[mine[start + k].0];
                    out[mine[start + k].0] = Some(WarpPath {
                        cells: path.0,
                        distance: opts.finish(path.1, queries.frames_of(q as usize)),
                    });
                }
            }
        }
    }
    out.into_iter()
        .map(|p| {
            p.ok_or_else(|| {
                EngineError::Gpu(GpuError::Internal {
                    context: "collecting warping paths".into(),
                    message: "a pair was not computed".into(),
                })
            })
        })
        .collect()
}

type PathOut = (Vec<(u32, u32)>, f32);

#[allow(clippy::too_many_arguments)]
fn run_chunk(
    gpu: &Gpu,
    pipeline: &wgpu::ComputePipeline,
    refs: &GpuRefs,
    qc: &crate::gpu::dtw::QueryChunk,
    p: usize,
    chunk: &[PathPair],
    cells: u64,
    steps: u64,
    opts: &DtwOptions,
) -> Result<Vec<(usize, PathOut)>, EngineError> {
    let w = refs.lanes;
    let count = chunk.len() as u32;
    let groups = gpu
        .grid(count.div_ceil(w))
        .ok_or_else(|| GpuError::TooLarge {
            what: format!("{count} warping paths"),
            needed: count as u64,
            limit_name: "max_compute_workgroups_per_dimension²",
            limit: gpu.max_groups_per_dispatch(),
        })?;
    let params = PathParams {
        n_pairs: count,
        band: opts.band.map_or(-1, |b| b.min(i32::MAX as u32 / 4) as i32),
        inf: f32::INFINITY,
        _pad: 0,
    };
    let context = "computing warping paths";
    let path_bytes = steps * 8;
    let res_bytes = count as u64 * 8;
    let (encoder, path_buf, res_buf) = gpu.scoped(context, || -> Result<_, GpuError> {
        let uniform = gpu.uniform_buffer("path params", &params)?;
        let pair_buf = gpu.storage_buffer(
            "path pairs",
            bytemuck::cast_slice(chunk),
            wgpu::BufferUsages::empty(),
        )?;
        let acc = gpu.output_buffer("path costs", cells * 4)?;
        let path_buf = gpu.output_buffer("paths", path_bytes)?;
        let res_buf = gpu.output_buffer("path results", res_bytes)?;
        let buffers = [
            &uniform,
            &refs.parts[p].data,
            &qc.data,
            &pair_buf,
            &acc,
            &path_buf,
            &res_buf,
        ];
        let mut encoder = gpu.encoder(context);
        gpu.record(
            &mut encoder,
            &Dispatch {
                pipeline,
                buffers: &buffers,
                groups,
            },
        );
        Ok((encoder, path_buf, res_buf))
    })??;
    let bytes = gpu.submit_and_read(
        context,
        encoder,
        &[(&path_buf, path_bytes), (&res_buf, res_bytes)],
    )?;
    let (paths, res): (&[[u32; 2]], &[PathResult]) = match bytes.as_slice() {
        [a, b] => (bytemuck::cast_slice(a), bytemuck::cast_slice(b)),
        _ => {
            return Err(GpuError::Readback {
                context: context.into(),
                message: "expected two buffers back".into(),
            }
            .into())
        }
    };
    let mut out = Vec::with_capacity(chunk.len());
    for (k, (pp, r)) in chunk.iter().zip(res).enumerate() {
        let base = pp.path_base as usize;
        let len = (r.len as usize).min(pp.q_len as usize + pp.r_len as usize - 1);
        let mut cells: Vec<(u32, u32)> = paths[base..base + len]
            .iter()
            .map(|c| (c[0], c[1]))
            .collect();
        cells.reverse();
        out.push((k, (cells, r.cost)));
    }
    Ok(out)
}
