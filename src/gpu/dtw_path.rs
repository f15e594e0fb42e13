//! Host side of `shaders/dtw_path.wgsl`: warping paths of chosen pairs. Pairs are packed
//! into chunks whose direction bits, rolling rows and paths each fit one binding; each
//! chunk's dispatch is repeated until every pair's resumable state says it is done.
use std::cmp::Reverse;
use std::collections::HashMap;

use bytemuck::{Pod, Zeroable};

use crate::engine::{
    DtwOptions, EngineError, FrameCost, Trajectories, WarpPath, QUATERNION_VALUES,
};
use crate::gpu::context::{Dispatch, Gpu, GpuError, ShaderSource, LOOP_BUDGET};
use crate::gpu::dtw::{upload_queries, GpuRefs, QueryChunk};
use crate::gpu::layout::{const_twin, struct_twin, ConstTwin, StructTwin};

pub(crate) const PATH_SHADER: ShaderSource = ShaderSource {
    name: "dtw_path.wgsl",
    source: include_str!("../../shaders/dtw_path.wgsl"),
};

/// Steps (cells filled or path cells followed) per invocation and dispatch. A driver that
/// does not unroll the frame-cost loop spends `dim` more iterations per cell. A multiple of
/// 16, so each dispatch of a fill starts on a fresh direction word.
fn steps_per_dispatch(dim: usize) -> u32 {
    ((LOOP_BUDGET / (dim as u32 + 1)) & !15).max(16)
}

/// twin: `PathParams` in shaders/dtw_path.wgsl
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct PathParams {
    n_pairs: u32,
    band: i32,
    inf: f32,
    budget: u32,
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
    dir_base: u32,
    row_base: u32,
    path_base: u32,
}

/// twin: `PathState` in shaders/dtw_path.wgsl
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct PathState {
    phase: u32,
    i: u32,
    j: u32,
    len: u32,
    cost: f32,
}

/// `PathState::phase` of a finished pair (`DONE` in the shader).
const DONE: u32 = 2;

/// The twins of dtw_path.wgsl's structs.
pub(crate) fn struct_twins() -> Vec<StructTwin> {
    vec![
        struct_twin!(
            PATH_SHADER,
            PathParams {
                n_pairs,
                band,
                inf,
                budget,
            }
        ),
        struct_twin!(
            PATH_SHADER,
            PathPair {
                q_base,
                q_len,
                q_stride,
                r_base,
                r_len,
                r_stride,
                dir_base,
                row_base,
                path_base,
            }
        ),
        struct_twin!(
            PATH_SHADER,
            PathState {
                phase,
                i,
                j,
                len,
                cost
            }
        ),
    ]
}

/// The twins of dtw_path.wgsl's constants.
pub(crate) fn constant_twins() -> Vec<ConstTwin> {
    vec![
        const_twin!(PATH_SHADER, "DONE", DONE),
        const_twin!(PATH_SHADER, "QUAT_VALUES", QUATERNION_VALUES),
    ]
}

/// What one pair needs in each of the chunk's buffers.
#[derive(Clone, Copy, Debug, Default)]
struct Need {
    /// Direction words, ⌈n·m / 16⌉.
    words: u64,
    /// Rolling costs, 2·m.
    row_elems: u64,
    /// Path slots, n + m − 1.
    steps: u64,
    /// Loop steps to finish: n·m cells, then at most n + m − 2 moves and the stop.
    iters: u64,
}

impl Need {
    fn of(pp: &PathPair) -> Need {
        let (n, m) = (pp.q_len as u64, pp.r_len as u64);
        Need {
            words: (n * m).div_ceil(16),
            row_elems: 2 * m,
            steps: n + m - 1,
            iters: n * m + n + m - 1,
        }
    }
}

/// The per-buffer byte limits a chunk is packed to.
struct ChunkLimits {
    bind: u64,
    /// Direction bytes: the binding, and 2³² cells (the shader's flat cell index is a u32).
    dir_bytes: u64,
    max_pairs: u64,
}

impl ChunkLimits {
    fn new(gpu: &Gpu, lanes: u32) -> ChunkLimits {
        // Element indices in the shader are u32.
        let bind = gpu.limits().max_binding().min(u32::MAX as u64 * 4);
        let per_pair = std::mem::size_of::<PathPair>().max(std::mem::size_of::<PathState>());
        ChunkLimits {
            bind,
            dir_bytes: bind.min((1u64 << 32) / 16 * 4),
            max_pairs: (gpu.max_groups_per_dispatch() * lanes as u64)
                .min(bind / per_pair as u64)
                .max(1),
        }
    }

    /// Whether a chunk already holding `total` can take `next` as well.
    fn fits(&self, total: &Need, next: &Need, count: u64) -> bool {
        count < self.max_pairs
            && (total.words + next.words) * 4 <= self.dir_bytes
            && (total.row_elems + next.row_elems) * 4 <= self.bind
            && (total.steps + next.steps) * 8 <= self.bind
    }

    /// The error for a pair that does not fit a chunk on its own.
    fn too_large(&self, pp: &PathPair) -> GpuError {
        let need = Need::of(pp);
        let what =
            |part: &str| format!("the {part} of one {} × {} warping path", pp.q_len, pp.r_len);
        if need.words * 4 > self.dir_bytes {
            GpuError::TooLarge {
                what: what("direction bits (2 per cell, at most 2³² cells)"),
                needed: need.words * 4,
                limit_name: "max_storage_buffer_binding_size",
                limit: self.dir_bytes,
            }
        } else if need.row_elems * 4 > self.bind {
            GpuError::TooLarge {
                what: what("two cost rows"),
                needed: need.row_elems * 4,
                limit_name: "max_storage_buffer_binding_size",
                limit: self.bind,
            }
        } else {
            GpuError::TooLarge {
                what: what("cells"),
                needed: need.steps * 8,
                limit_name: "max_storage_buffer_binding_size",
                limit: self.bind,
            }
        }
    }
}

pub(crate) fn warping_paths(
    gpu: &Gpu,
    queries: &Trajectories,
    refs: &GpuRefs,
    pairs: &[(u32, u32)],
    opts: &DtwOptions,
) -> Result<Vec<WarpPath>, EngineError> {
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
    let limits = ChunkLimits::new(gpu, w);
    let budget = steps_per_dispatch(refs.dim);
    let mut used = vec![false; queries.len()];
    for &(q, _) in pairs {
        used[q as usize] = true;
    }
    let ids: Vec<u32> = (0..queries.len() as u32)
        .filter(|&q| used[q as usize])
        .collect();
    let mut out: Vec<Option<WarpPath>> = vec![None; pairs.len()];
    for qc in upload_queries(gpu, queries, &ids, None)? {
        let local: HashMap<u32, usize> = qc.ids.iter().enumerate().map(|(i, &q)| (q, i)).collect();
        for (p, part) in refs.parts.iter().enumerate() {
            // This query chunk's pairs whose reference lives in part p.
            let mut mine: Vec<(usize, PathPair)> = pairs
                .iter()
                .enumerate()
                .filter_map(|(k, &(q, r))| {
                    let qi = qc.infos[*local.get(&q)?];
                    let (rp, b, lane) = refs.locate(refs.rank[r as usize]);
                    (rp == p).then(|| {
                        (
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
                        )
                    })
                })
                .collect();
            // Largest first, so that similar sizes share a chunk (dispatched as often as its
            // largest pair needs) and a workgroup (whose lanes step together).
            mine.sort_by_key(|(k, pp)| (Reverse(Need::of(pp).iters), *k));
            let mut rest = &mine[..];
            while !rest.is_empty() {
                let mut total = Need::default();
                let mut chunk = Vec::new();
                for (_, pp) in rest {
                    let need = Need::of(pp);
                    if !limits.fits(&total, &need, chunk.len() as u64) {
                        break;
                    }
                    chunk.push(PathPair {
                        dir_base: total.words as u32,
                        row_base: total.row_elems as u32,
                        path_base: total.steps as u32,
                        ..*pp
                    });
                    total.words += need.words;
                    total.row_elems += need.row_elems;
                    total.steps += need.steps;
                    total.iters = total.iters.max(need.iters);
                }
                if chunk.is_empty() {
                    return Err(limits.too_large(&rest[0].1).into());
                }
                let results =
                    run_chunk(gpu, &pipeline, refs, &qc, p, &chunk, &total, budget, opts)?;
                let (taken, later) = rest.split_at(chunk.len());
                for (&(k, _), (cells, cost)) in taken.iter().zip(results) {
                    let (q, _) = pairs[k];
                    out[k] = Some(WarpPath {
                        cells,
                        distance: opts.finish(cost, queries.frames_of(q as usize)),
                    });
                }
                rest = later;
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

/// A path from (0, 0) and its raw accumulated cost.
type PathOut = (Vec<(u32, u32)>, f32);

/// Runs one chunk to completion and returns each pair's path (start first) and raw cost.
#[allow(clippy::too_many_arguments)]
fn run_chunk(
    gpu: &Gpu,
    pipeline: &wgpu::ComputePipeline,
    refs: &GpuRefs,
    qc: &QueryChunk,
    p: usize,
    chunk: &[PathPair],
    total: &Need,
    budget: u32,
    opts: &DtwOptions,
) -> Result<Vec<PathOut>, EngineError> {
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
        budget,
    };
    let context = "computing warping paths";
    let path_bytes = total.steps * 8;
    let state_bytes = count as u64 * std::mem::size_of::<PathState>() as u64;
    let (bind, path_buf, state_buf) = gpu.scoped(context, || -> Result<_, GpuError> {
        let uniform = gpu.uniform_buffer("path params", &params)?;
        let pair_buf = gpu.storage_buffer(
            "path pairs",
            bytemuck::cast_slice(chunk),
            wgpu::BufferUsages::empty(),
        )?;
        // wgpu zeroes new buffers: every pair starts filling at (0, 0), and every
        // direction word starts empty.
        let dirs = gpu.output_buffer("path directions", total.words * 4)?;
        let rows = gpu.output_buffer("path cost rows", total.row_elems * 4)?;
        let path_buf = gpu.output_buffer("paths", path_bytes)?;
        let state_buf = gpu.output_buffer("path states", state_bytes)?;
        Ok(([uniform, pair_buf, dirs, rows], path_buf, state_buf))
    })??;
    let [uniform, pair_buf, dirs, rows] = &bind;
    let buffers = [
        uniform,
        &refs.parts[p].data,
        &qc.data,
        pair_buf,
        dirs,
        rows,
        &path_buf,
        &state_buf,
    ];
    let dispatch = Dispatch {
        pipeline,
        buffers: &buffers,
        groups,
    };
    let bytes = gpu.run_repeated(
        context,
        &dispatch,
        total.iters.div_ceil(budget as u64),
        &[(&path_buf, path_bytes), (&state_buf, state_bytes)],
    )?;
    let (paths, states): (&[[u32; 2]], &[PathState]) = match bytes.as_slice() {
        [a, b] => (bytemuck::cast_slice(a), bytemuck::cast_slice(b)),
        _ => {
            return Err(GpuError::Readback {
                context: context.into(),
                message: "expected two buffers back".into(),
            }
            .into())
        }
    };
    chunk
        .iter()
        .zip(states)
        .map(|(pp, s)| {
            let base = pp.path_base as usize;
            let slots = (pp.q_len + pp.r_len - 1) as usize;
            // A pair the kernel did not finish, or a path that does not end at (0, 0), is
            // an error, never a silently short path.
            let len = s.len as usize;
            let cells = paths.get(base..base + len).filter(|_| len <= slots);
            let end = [pp.q_len - 1, pp.r_len - 1];
            match cells {
                Some(c)
                    if s.phase == DONE && c.first() == Some(&end) && c.last() == Some(&[0, 0]) =>
                {
                    Ok((c.iter().rev().map(|c| (c[0], c[1])).collect(), s.cost))
                }
                _ => Err(GpuError::Internal {
                    context: context.into(),
                    message: format!(
                        "the {} × {} path did not finish (phase {}, {} cells); \
                         the driver may have cut the kernel's loops short",
                        pp.q_len, pp.r_len, s.phase, s.len
                    ),
                }
                .into()),
            }
        })
        .collect()
}
