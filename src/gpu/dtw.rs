//! Host side of `shaders/dtw.wgsl` (and the layout `dtw_bounds.wgsl` shares): the resident
//! reference layout (length-sorted, blocks of `lanes` references stored dimension-major,
//! split into parts that each fit one storage binding), per-call query upload, and the
//! tile runner that chunks dispatches to the adapter's limits and repeats the dispatches of
//! long tiles, a bounded number of loop steps each, until every lane has its cost.
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;

use crate::engine::bounds::envelopes;
use crate::engine::{
    DtwOptions, EngineError, FrameCost, ReferenceSet, Trajectories, ENVELOPE_BLOCK, STRIPE,
};
use crate::engine::{MAX_DIM, QUATERNION_VALUES};
use crate::gpu::context::{Dispatch, Gpu, GpuError, ShaderSource, LOOP_BUDGET};
use crate::gpu::layout::{const_twin, struct_twin, ConstTwin, StructTwin};

/// The layout `dtw.wgsl` and `dtw_bounds.wgsl` share (the twins below), put in front of each.
macro_rules! with_dtw_layout {
    ($shader:literal) => {
        concat!(
            include_str!("../../shaders/shared/dtw_layout.wgsl"),
            include_str!(concat!("../../shaders/", $shader))
        )
    };
}
pub(crate) use with_dtw_layout;

pub(crate) const DTW_SHADER: ShaderSource = ShaderSource {
    name: "dtw.wgsl",
    source: with_dtw_layout!("dtw.wgsl"),
};

/// The longest reference the shader's private row buffer holds (`MAXM` in dtw.wgsl);
/// longer ones use the scratch-buffer variant.
pub(crate) const SHADER_MAXM: u32 = 256;

/// twin: `DtwParams` in shaders/shared/dtw_layout.wgsl (the bounds kernel reads the fields
/// up to `inf`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub(crate) struct DtwParams {
    pub n_tiles: u32,
    pub grid: u32,
    pub q0: u32,
    pub n_blocks: u32,
    pub band: i32,
    pub use_threshold: u32,
    pub ref_stride: u32,
    pub scratch_cols: u32,
    pub inf: f32,
    pub budget: i32,
    pub col_cost: i32,
    pub stripe_cost: i32,
    pub rows_at: u32,
    pub probe: u32,
    pub _pad: [u32; 2],
}

/// twin: `QueryInfo` in shaders/shared/dtw_layout.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub(crate) struct QueryInfo {
    pub base: u32,
    pub len: u32,
    pub _pad: u32,
    pub threshold: f32,
}

/// Floats in the shaders' uniform query block `qdata` (`QCAP` vec4s = 64 KiB).
pub(crate) const QUERY_BLOCK_FLOATS: usize = 4096 * 4;

/// twin: `BlockInfo` in shaders/shared/dtw_layout.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub(crate) struct BlockInfo {
    pub base: u32,
    pub first: u32,
    pub min_len: u32,
    pub max_len: u32,
    pub env_base: u32,
    pub _pad: [u32; 3],
}

/// The twins of shared/dtw_layout.wgsl's structs, as `shader` (which includes it) sees them.
pub(crate) fn struct_twins(shader: ShaderSource) -> Vec<StructTwin> {
    vec![
        struct_twin!(
            shader,
            DtwParams {
                n_tiles,
                grid,
                q0,
                n_blocks,
                band,
                use_threshold,
                ref_stride,
                scratch_cols,
                inf,
                budget,
                col_cost,
                stripe_cost,
                rows_at,
                probe,
                _pad,
            }
        ),
        struct_twin!(
            shader,
            QueryInfo {
                base,
                len,
                _pad,
                threshold
            }
        ),
        struct_twin!(
            shader,
            BlockInfo {
                base,
                first,
                min_len,
                max_len,
                env_base,
                _pad,
            }
        ),
    ]
}

/// The twins of shared/dtw_layout.wgsl's constants, as `shader` (which includes it) sees them.
pub(crate) fn shared_constant_twins(shader: ShaderSource) -> Vec<ConstTwin> {
    vec![
        const_twin!(shader, "MAXD", MAX_DIM),
        const_twin!(shader, "QUAT_VALUES", QUATERNION_VALUES),
        const_twin!(shader, "QCAP", QUERY_BLOCK_FLOATS / 4),
        const_twin!(shader, "NONE", NONE),
        const_twin!(shader, "TILE_HEADER", TILE_HEADER),
        const_twin!(shader, "EB", ENVELOPE_BLOCK),
    ]
}

/// The twins of dtw.wgsl's own constants.
pub(crate) fn constant_twins() -> Vec<ConstTwin> {
    vec![
        const_twin!(DTW_SHADER, "S", STRIPE),
        const_twin!(DTW_SHADER, "MAXM", SHADER_MAXM),
        const_twin!(DTW_SHADER, "STATE_WORDS", STATE_WORDS),
        const_twin!(DTW_SHADER, "PENDING", PENDING),
        const_twin!(DTW_SHADER, "TRUNCATED", TRUNCATED),
    ]
}

/// A contiguous run of blocks that fits one binding.
pub(crate) struct RefPart {
    /// Global index of the part's first block.
    pub first_block: u32,
    pub blocks: Vec<BlockInfo>,
    pub data: wgpu::Buffer,
    pub block_buf: wgpu::Buffer,
    pub len_buf: wgpu::Buffer,
    /// Floats of this part's envelopes (built on first use).
    pub env_elems: u64,
}

/// A reference set resident on the GPU.
pub struct GpuRefs {
    pub(crate) dim: usize,
    pub(crate) lanes: u32,
    /// Frames per reference, original order.
    pub(crate) lengths: Vec<u32>,
    /// Sorted position → original index.
    pub(crate) perm: Vec<u32>,
    /// Original index → sorted position.
    pub(crate) rank: Vec<u32>,
    pub(crate) parts: Vec<RefPart>,
    /// The set as uploaded, for all-pairs (where the references are also the queries) and
    /// for the envelopes.
    pub(crate) host: Trajectories,
    /// Lower-bound envelopes per part, built and uploaded on the first bound query: plain
    /// boxes (squared Euclidean) and boxes of frames whose quaternion parts are sign-aligned
    /// (quaternion cost).
    pub(crate) envelopes: [Mutex<Option<Arc<Vec<wgpu::Buffer>>>>; 2],
    /// Owner check: the `Gpu` (by address) the buffers live on.
    pub(crate) owner: usize,
}

impl ReferenceSet for GpuRefs {
    fn len(&self) -> usize {
        self.lengths.len()
    }

    fn dim(&self) -> usize {
        self.dim
    }

    fn frames_of(&self, i: usize) -> usize {
        self.lengths.get(i).map_or(0, |&l| l as usize)
    }
}

impl GpuRefs {
    /// How many storage bindings the set is split over (1 unless it exceeds one).
    pub fn part_count(&self) -> usize {
        self.parts.len()
    }

    /// (part, block within part, lane) of a sorted position.
    pub(crate) fn locate(&self, sorted: u32) -> (usize, u32, u32) {
        let block = sorted / self.lanes;
        let lane = sorted % self.lanes;
        let p = self
            .parts
            .partition_point(|p| p.first_block <= block)
            .saturating_sub(1);
        (p, block - self.parts[p].first_block, lane)
    }
}

/// Element indices in the shaders are u32.
fn max_binding_elems(gpu: &Gpu) -> u64 {
    gpu.limits().max_binding().min(u32::MAX as u64 * 4)
}

struct BlockPlan {
    min_len: u32,
    max_len: u32,
    data_elems: u64,
    env_elems: u64,
}

/// Uploads `set` in the resident layout.
pub(crate) fn upload(gpu: &Gpu, set: &Trajectories) -> Result<GpuRefs, EngineError> {
    set.check_nonempty("reference")?;
    let lanes = gpu.limits().lanes();
    let w = lanes as usize;
    let dim = set.dim();
    let n = set.len();
    let lengths = set.lengths();
    let mut perm: Vec<u32> = (0..n as u32).collect();
    // Similar lengths share a block, so the lanes of a workgroup finish together and
    // little padding is stored.
    perm.sort_by_key(|&i| (lengths[i as usize], i));
    let mut rank = vec![0u32; n];
    for (s, &o) in perm.iter().enumerate() {
        rank[o as usize] = s as u32;
    }
    let n_blocks = n.div_ceil(w);
    let plans: Vec<BlockPlan> = (0..n_blocks)
        .map(|b| {
            let lens = perm[b * w..((b + 1) * w).min(n)]
                .iter()
                .map(|&o| lengths[o as usize]);
            let max_len = lens.clone().max().unwrap_or(0);
            let min_len = lens.min().unwrap_or(0);
            let env_blocks = (max_len as usize).div_ceil(ENVELOPE_BLOCK) + 1;
            BlockPlan {
                min_len,
                max_len,
                data_elems: max_len as u64 * dim as u64 * w as u64,
                env_elems: (env_blocks * dim * 2 * w) as u64,
            }
        })
        .collect();
    let limit = max_binding_elems(gpu) / 4;
    let per_block_table = (std::mem::size_of::<BlockInfo>() / 4) as u64;
    let mut parts = Vec::new();
    let mut b = 0usize;
    while b < n_blocks {
        let start = b;
        let (mut data, mut env) = (0u64, 0u64);
        while b < n_blocks {
            let p = &plans[b];
            let fits = data + p.data_elems <= limit
                && env + p.env_elems <= limit
                && ((b - start + 1) as u64) * per_block_table <= limit
                && ((b - start + 1) * w) as u64 <= limit;
            if !fits {
                break;
            }
            data += p.data_elems;
            env += p.env_elems;
            b += 1;
        }
        if b == start {
            return Err(GpuError::TooLarge {
                what: format!(
                    "one block of {w} references of up to {} frames",
                    plans[b].max_len
                ),
                needed: plans[b].data_elems.max(plans[b].env_elems) * 4,
                limit_name: "max_storage_buffer_binding_size",
                limit: gpu.limits().max_binding(),
            }
            .into());
        }
        parts.push(build_part(gpu, set, &perm, &plans, start, b, w, data, env)?);
    }
    Ok(GpuRefs {
        dim,
        lanes,
        lengths,
        perm,
        rank,
        parts,
        host: set.clone(),
        envelopes: Default::default(),
        owner: gpu as *const Gpu as usize,
    })
}

/// Splits `buf` into consecutive slices of the given lengths.
fn split_by<T>(mut buf: &mut [T], lens: impl Iterator<Item = usize>) -> Vec<&mut [T]> {
    let mut out = Vec::new();
    for l in lens {
        let (a, b) = buf.split_at_mut(l);
        out.push(a);
        buf = b;
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn build_part(
    gpu: &Gpu,
    set: &Trajectories,
    perm: &[u32],
    plans: &[BlockPlan],
    start: usize,
    end: usize,
    w: usize,
    data_elems: u64,
    env_elems: u64,
) -> Result<RefPart, EngineError> {
    let n = perm.len();
    let mut data = vec![0.0f32; data_elems as usize];
    let mut lens = vec![0u32; (end - start) * w];
    let mut blocks = Vec::with_capacity(end - start);
    let (mut base, mut env_base) = (0usize, 0usize);
    for (bl, plan) in plans[start..end].iter().enumerate() {
        blocks.push(BlockInfo {
            base: base as u32,
            first: (bl * w) as u32,
            min_len: plan.min_len,
            max_len: plan.max_len,
            env_base: env_base as u32,
            _pad: [0; 3],
        });
        for lane in 0..w {
            let s = (start + bl) * w + lane;
            if s < n {
                lens[bl * w + lane] = set.frames_of(perm[s] as usize) as u32;
            }
        }
        base += plan.data_elems as usize;
        env_base += plan.env_elems as usize;
    }
    // Interleave each block's lanes dimension-major: value (f, d) of lane l at
    // (f · dim + d) · w + l.
    let slices = split_by(
        &mut data,
        plans[start..end].iter().map(|p| p.data_elems as usize),
    );
    slices.into_par_iter().enumerate().for_each(|(bl, out)| {
        for lane in 0..w {
            let s = (start + bl) * w + lane;
            if s >= n {
                break;
            }
            let frames = set.get(perm[s] as usize);
            for (k, &v) in frames.iter().enumerate() {
                out[k * w + lane] = v;
            }
        }
    });
    let part = gpu.scoped(
        "uploading the reference set",
        || -> Result<RefPart, GpuError> {
            Ok(RefPart {
                first_block: start as u32,
                data: gpu.storage_buffer(
                    "ref data",
                    bytemuck::cast_slice(&data),
                    wgpu::BufferUsages::empty(),
                )?,
                block_buf: gpu.storage_buffer(
                    "ref blocks",
                    bytemuck::cast_slice(&blocks),
                    wgpu::BufferUsages::empty(),
                )?,
                len_buf: gpu.storage_buffer(
                    "ref lengths",
                    bytemuck::cast_slice(&lens),
                    wgpu::BufferUsages::empty(),
                )?,
                blocks,
                env_elems,
            })
        },
    )??;
    Ok(part)
}

/// The envelope buffers (one per part) for `cost`, built and uploaded on first use.
pub(crate) fn envelope_buffers(
    gpu: &Gpu,
    refs: &GpuRefs,
    cost: FrameCost,
) -> Result<Arc<Vec<wgpu::Buffer>>, EngineError> {
    let aligned = cost == FrameCost::Quaternion;
    let slot = &refs.envelopes[aligned as usize];
    let mut guard = slot.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(b) = guard.as_ref() {
        return Ok(Arc::clone(b));
    }
    let dim = refs.dim;
    let w = refs.lanes as usize;
    let n = refs.len();
    let mut buffers = Vec::with_capacity(refs.parts.len());
    for part in &refs.parts {
        let mut env = vec![0.0f32; part.env_elems as usize];
        let sizes = part.blocks.iter().enumerate().map(|(bl, b)| {
            let next = part
                .blocks
                .get(bl + 1)
                .map_or(part.env_elems as usize, |nb| nb.env_base as usize);
            next - b.env_base as usize
        });
        let slices = split_by(&mut env, sizes);
        slices.into_par_iter().enumerate().for_each(|(bl, out)| {
            let blk = &part.blocks[bl];
            let nfb = (blk.max_len as usize).div_ceil(ENVELOPE_BLOCK);
            for lane in 0..w {
                let s = (part.first_block as usize + bl) * w + lane;
                if s >= n {
                    break;
                }
                let frames = refs.host.get(refs.perm[s] as usize);
                let own = (frames.len() / dim).div_ceil(ENVELOPE_BLOCK);
                let e = envelopes(frames, dim, aligned);
                for fb in 0..own {
                    for k in 0..dim * 2 {
                        out[(fb * dim * 2 + k) * w + lane] = e[fb * dim * 2 + k];
                    }
                }
                // The whole-trajectory box sits after the block's longest envelope.
                for k in 0..dim * 2 {
                    out[(nfb * dim * 2 + k) * w + lane] = e[own * dim * 2 + k];
                }
            }
        });
        buffers.push(gpu.scoped("uploading envelopes", || {
            gpu.storage_buffer(
                "ref envelopes",
                bytemuck::cast_slice(&env),
                wgpu::BufferUsages::empty(),
            )
        })??);
    }
    let b = Arc::new(buffers);
    *guard = Some(Arc::clone(&b));
    Ok(b)
}

/// The query side of a tile run: frame data (frame-major, queries back to back), one
/// `QueryInfo` per query, and which caller query each local entry stands for.
pub(crate) struct QueryChunk {
    /// The frames as a storage buffer (read by the path kernel, and by the tile kernels
    /// when `in_storage`).
    pub data: wgpu::Buffer,
    /// The same frames in the 64 KiB uniform block the tile kernels prefer.
    pub block: wgpu::Buffer,
    /// The chunk is too large for `block`; the tile kernels read `data`.
    pub in_storage: bool,
    pub table: wgpu::Buffer,
    pub infos: Vec<QueryInfo>,
    /// Local index → caller's query index.
    pub ids: Vec<u32>,
}

/// Uploads the queries `ids` in chunks: as many as fit the 64 KiB uniform block, or, for
/// a query longer than that, as many as fit one storage binding. Thresholds are per
/// caller query (+inf when none).
pub(crate) fn upload_queries(
    gpu: &Gpu,
    queries: &Trajectories,
    ids: &[u32],
    thresholds: Option<&[f32]>,
) -> Result<Vec<QueryChunk>, EngineError> {
    let dim = queries.dim();
    let storage_limit = max_binding_elems(gpu) / 4;
    let block_ok = gpu.limits().max_uniform_buffer_binding_size >= (QUERY_BLOCK_FLOATS * 4) as u64
        && gpu.device().limits().max_buffer_size >= (QUERY_BLOCK_FLOATS * 4) as u64;
    let table_per = (std::mem::size_of::<QueryInfo>() / 4) as u64;
    let elems_of = |q: u32| (queries.frames_of(q as usize) * dim) as u64;
    let mut chunks = Vec::new();
    let mut i = 0;
    while i < ids.len() {
        let start = i;
        let in_storage = !block_ok || elems_of(ids[i]) > QUERY_BLOCK_FLOATS as u64;
        // The frames also go to a storage buffer (the path kernel reads that one).
        let limit = if in_storage {
            storage_limit
        } else {
            storage_limit.min(QUERY_BLOCK_FLOATS as u64)
        };
        let mut elems = 0u64;
        while i < ids.len() {
            let e = elems_of(ids[i]);
            let fits = elems + e <= limit && (i - start + 1) as u64 * table_per <= storage_limit;
            // A storage chunk takes only queries that need it; short ones go in blocks.
            if !fits || (in_storage && block_ok && e <= QUERY_BLOCK_FLOATS as u64 && i > start) {
                break;
            }
            elems += e;
            i += 1;
        }
        if i == start {
            return Err(GpuError::TooLarge {
                what: format!(
                    "query {} ({} frames)",
                    ids[i],
                    queries.frames_of(ids[i] as usize)
                ),
                needed: elems_of(ids[i]) * 4,
                limit_name: "max_storage_buffer_binding_size",
                limit: gpu.limits().max_binding(),
            }
            .into());
        }
        let mut data = Vec::with_capacity(elems as usize);
        let mut infos = Vec::with_capacity(i - start);
        for &q in &ids[start..i] {
            infos.push(QueryInfo {
                base: data.len() as u32,
                len: queries.frames_of(q as usize) as u32,
                _pad: 0,
                threshold: thresholds.map_or(f32::INFINITY, |t| t[q as usize]),
            });
            data.extend_from_slice(queries.get(q as usize));
        }
        let mut block = vec![0.0f32; QUERY_BLOCK_FLOATS];
        if !in_storage {
            block[..data.len()].copy_from_slice(&data);
        }
        let (data_buf, block_buf, table) =
            gpu.scoped("uploading queries", || -> Result<_, GpuError> {
                Ok((
                    gpu.storage_buffer(
                        "query data",
                        bytemuck::cast_slice(&data),
                        wgpu::BufferUsages::empty(),
                    )?,
                    gpu.uniform_bytes("query block", bytemuck::cast_slice(&block))?,
                    gpu.storage_buffer(
                        "query table",
                        bytemuck::cast_slice(&infos),
                        wgpu::BufferUsages::empty(),
                    )?,
                ))
            })??;
        chunks.push(QueryChunk {
            data: data_buf,
            block: block_buf,
            in_storage,
            table,
            infos,
            ids: ids[start..i].to_vec(),
        });
    }
    Ok(chunks)
}

/// Which tiles to run.
pub(crate) enum Tiles {
    /// Every local query against every block of the part.
    Grid { n_queries: u32 },
    /// Explicit tiles: a local query and up to `lanes` sorted positions of the part.
    Packed(Vec<PackedTile>),
}

/// One workgroup's work in packed mode: a query against up to `lanes` references.
#[derive(Clone, Debug)]
pub(crate) struct PackedTile {
    pub query: u32,
    /// Part-local sorted positions, one per lane.
    pub lanes: Vec<u32>,
}

/// Header words before the lanes of a packed tile (`TILE_HEADER` in the shaders).
const TILE_HEADER: usize = 4;
/// An idle lane (`NONE` in the shaders).
const NONE: u32 = u32::MAX;

/// Packs references `sorted` (part-local sorted positions, ascending: similar lengths
/// end up in the same tile) of one query into tiles of `lanes`.
pub(crate) fn pack(query: u32, sorted: &[u32], lanes: usize, out: &mut Vec<PackedTile>) {
    for c in sorted.chunks(lanes) {
        out.push(PackedTile {
            query,
            lanes: c.to_vec(),
        });
    }
}

/// The two kernels that run over tiles.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum TileKernel {
    Dtw,
    Bounds,
}

// At `LOOP_BUDGET` steps a dispatch, every pair up to 876 × 876 frames (D ≤ 6) finishes in
// one; the single-dispatch kernel this replaced returned wrong costs on lavapipe from about
// 1023 × 1023 frames (241 × 241 with 7 to 16 values per frame), and for short pairs in a
// tile with such a reference.

/// Values per lane of the kernel's resumable state in `scratch` (`STATE_WORDS`).
const STATE_WORDS: u32 = 5 + STRIPE as u32;

/// `out` of a lane that has more dispatches to come (`PENDING` in dtw.wgsl).
const PENDING: f32 = -1.0;
/// `out` of a lane whose loops the driver ended early (`TRUNCATED` in dtw.wgsl).
const TRUNCATED: f32 = -2.0;

/// Trip count of the shader's probe loop: any count above 1 tells a cut-short loop.
const PROBE_TRIPS: u32 = 2;

/// What the kernel charges its step budget, in loop iterations of the driver's count.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct StepCosts {
    /// Per column of a stripe.
    col: u32,
    /// Per stripe entered (its rows loaded, and on resuming its cells restored).
    stripe: u32,
}

impl StepCosts {
    /// lavapipe (Mesa 22.3) unrolls the loops over frame values and the shader spells out
    /// a column's 16 cells, so a column is one iteration; a stripe is counted as if the
    /// loop that loads its rows were kept (as lavapipe keeps it for 7 or more values).
    const UNROLLED: StepCosts = StepCosts {
        col: 1,
        stripe: STRIPE as u32 + 1,
    };

    /// Every loop counted as written, for a driver that unrolls nothing: the safe costs
    /// a tile is rerun with after its probe saw the loops cut short.
    fn rolled(dim: usize) -> StepCosts {
        let (d, s) = (dim as u32, STRIPE as u32);
        StepCosts {
            col: 1 + d + s * d,
            stripe: 1 + s * (d + 1) + 2 * s,
        }
    }
}

/// How a pass runs its tiles.
#[derive(Clone, Copy, Debug)]
enum Pass {
    /// One dispatch per chunk; the tiles fit the budget (rows in registers when short).
    Once,
    /// Each chunk's dispatch repeated until every tile has spent its steps, at most
    /// `budget` per dispatch.
    Resume { budget: u32, costs: StepCosts },
}

/// The band half-width as the shader gets it (`DtwParams::band`).
fn shader_band(opts: &DtwOptions) -> Option<i32> {
    opts.band.map(|b| b.min(i32::MAX as u32 / 4) as i32)
}

/// Steps the kernel takes to warp an `n`-frame query against a tile whose references have
/// `min_len..=max_len` frames (every lane of a tile sweeps the same stripes and columns):
/// the shader's stripe and band arithmetic, in i64.
fn tile_steps(n: u32, max_len: u32, min_len: u32, band: Option<i32>, costs: StepCosts) -> u64 {
    let s = STRIPE as i64;
    let ns = (max_len as i64 + s - 1) / s;
    let n = n as i64;
    let cols = match band {
        // No band: every stripe sweeps every column.
        None => ns * n,
        Some(b) => {
            let top_min = min_len as i64 - ns * s;
            let top_max = max_len as i64 - ns * s;
            let w = (b as i64)
                .max((n - max_len as i64).abs())
                .max((n - min_len as i64).abs());
            (0..ns)
                .map(|st| {
                    let jlo = (top_min + st * s - w).max(0);
                    let jhi = (n - 1).min(top_max + st * s + s - 1 + w);
                    (jhi - jlo + 1).max(0)
                })
                .sum()
        }
    };
    (ns * costs.stripe as i64 + cols * costs.col as i64) as u64
}

/// A tile's query length and the frame range of its references.
#[derive(Clone, Copy, Debug)]
struct TileShape {
    n: u32,
    max_len: u32,
    min_len: u32,
}

impl TileShape {
    fn steps(&self, band: Option<i32>, costs: StepCosts) -> u64 {
        tile_steps(self.n, self.max_len, self.min_len, band, costs)
    }
}

impl Tiles {
    fn len(&self, nb: u32) -> usize {
        match self {
            Tiles::Grid { n_queries } => *n_queries as usize * nb as usize,
            Tiles::Packed(t) => t.len(),
        }
    }

    /// Tile `t` as a packed tile (grid tile t is query t / nb against block t % nb).
    fn packed(&self, t: usize, refs: &GpuRefs, part: &RefPart) -> PackedTile {
        match self {
            Tiles::Grid { .. } => {
                let nb = part.blocks.len();
                let (q, b) = ((t / nb) as u32, (t % nb) as u32);
                let w = refs.lanes;
                let n = refs.len() as u32;
                let first = part.first_block * w;
                PackedTile {
                    query: q,
                    lanes: (b * w..(b + 1) * w).filter(|&s| first + s < n).collect(),
                }
            }
            Tiles::Packed(list) => list[t].clone(),
        }
    }

    fn shape(&self, t: usize, qc: &QueryChunk, refs: &GpuRefs, part: &RefPart) -> TileShape {
        match self {
            Tiles::Grid { .. } => {
                let nb = part.blocks.len();
                let blk = &part.blocks[t % nb];
                TileShape {
                    n: qc.infos[t / nb].len,
                    max_len: blk.max_len,
                    min_len: blk.min_len,
                }
            }
            Tiles::Packed(list) => packed_shape(&list[t], qc, refs, part),
        }
    }
}

fn packed_shape(t: &PackedTile, qc: &QueryChunk, refs: &GpuRefs, part: &RefPart) -> TileShape {
    let lens = t.lanes.iter().map(|&s| part_len(refs, part, s));
    TileShape {
        n: qc.infos[t.query as usize].len,
        max_len: lens.clone().max().unwrap_or(0),
        min_len: lens.min().unwrap_or(0),
    }
}

/// The tiles with a lane that has no cost (costs are ≥ 0 or +∞; PENDING and TRUNCATED
/// are negative).
fn unfinished(vals: &[f32], w: usize) -> Vec<usize> {
    vals.chunks_exact(w)
        .enumerate()
        .filter(|(_, lanes)| lanes.iter().any(|v| v.is_nan() || *v < 0.0))
        .map(|(t, _)| t)
        .collect()
}

/// Runs `kernel` over `tiles` of one query chunk against one part; returns `lanes` values
/// per tile, tile after tile (grid order: query-major).
///
/// DTW tiles that fit the step budget run in one dispatch; longer ones in a resumable
/// pass. Tiles whose probe saw the driver cut their loops short run once more with every
/// loop counted; a tile that still does not finish is an error, never a wrong cost.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_tiles(
    gpu: &Gpu,
    kernel: TileKernel,
    refs: &GpuRefs,
    qc: &QueryChunk,
    p: usize,
    tiles: Tiles,
    opts: &DtwOptions,
    use_threshold: bool,
) -> Result<Vec<f32>, EngineError> {
    let run =
        |tiles: &Tiles, pass| run_pass(gpu, kernel, refs, qc, p, tiles, opts, use_threshold, pass);
    if kernel == TileKernel::Bounds {
        return run(&tiles, Pass::Once);
    }
    let part = &refs.parts[p];
    let w = refs.lanes as usize;
    let nt = tiles.len(part.blocks.len() as u32);
    let band = shader_band(opts);
    let budget = gpu.loop_budget();
    let fast = StepCosts::UNROLLED;
    let steps: Vec<u64> = (0..nt)
        .map(|t| tiles.shape(t, qc, refs, part).steps(band, fast))
        .collect();
    let mut long: Vec<usize> = (0..nt).filter(|&t| steps[t] > budget as u64).collect();
    // Runs the listed tiles as packed tiles and puts their values in place.
    let patch = |vals: &mut [f32], which: &[usize], pass| -> Result<(), EngineError> {
        let list = which.iter().map(|&t| tiles.packed(t, refs, part)).collect();
        let got = run(&Tiles::Packed(list), pass)?;
        for (&t, v) in which.iter().zip(got.chunks_exact(w)) {
            vals[t * w..(t + 1) * w].copy_from_slice(v);
        }
        Ok(())
    };
    let mut vals = if long.is_empty() {
        run(&tiles, Pass::Once)?
    } else {
        let mut vals = vec![0.0f32; nt * w];
        let mut is_long = vec![false; nt];
        for &t in &long {
            is_long[t] = true;
        }
        let short: Vec<usize> = (0..nt).filter(|&t| !is_long[t]).collect();
        if !short.is_empty() {
            patch(&mut vals, &short, Pass::Once)?;
        }
        // Longest first: a chunk is dispatched as often as its longest tile needs.
        long.sort_by_key(|&t| (std::cmp::Reverse(steps[t]), t));
        patch(
            &mut vals,
            &long,
            Pass::Resume {
                budget,
                costs: fast,
            },
        )?;
        vals
    };
    let redo = unfinished(&vals, w);
    if !redo.is_empty() {
        gpu.count_dtw_reruns(redo.len() as u64);
        let pass = Pass::Resume {
            budget: budget.min(LOOP_BUDGET),
            costs: StepCosts::rolled(refs.dim),
        };
        patch(&mut vals, &redo, pass)?;
        check_finished(&vals, w, |t| tiles.shape(t, qc, refs, part))?;
    }
    Ok(vals)
}

/// The error for values with a lane that has no cost, naming the first such tile.
fn check_finished(
    vals: &[f32],
    w: usize,
    shape: impl Fn(usize) -> TileShape,
) -> Result<(), GpuError> {
    let left = unfinished(vals, w);
    let Some(&t) = left.first() else {
        return Ok(());
    };
    let sh = shape(t);
    let count = |x: f32| vals.iter().filter(|&&v| v == x).count();
    Err(GpuError::Internal {
        context: "running the DTW tiles".into(),
        message: format!(
            "{} of {} tiles did not finish, even with every loop counted ({} lanes cut \
             short by the driver's loop limit, {} still pending; the first tile: a \
             {}-frame query against references of {}..={} frames)",
            left.len(),
            vals.len() / w.max(1),
            count(TRUNCATED),
            count(PENDING),
            sh.n,
            sh.min_len,
            sh.max_len
        ),
    })
}

/// One pass of `kernel` over `tiles`, chunked to the adapter's limits.
#[allow(clippy::too_many_arguments)]
fn run_pass(
    gpu: &Gpu,
    kernel: TileKernel,
    refs: &GpuRefs,
    qc: &QueryChunk,
    p: usize,
    tiles: &Tiles,
    opts: &DtwOptions,
    use_threshold: bool,
    pass: Pass,
) -> Result<Vec<f32>, EngineError> {
    let part = &refs.parts[p];
    let w = refs.lanes;
    let nb = part.blocks.len() as u32;
    let resumable = kernel == TileKernel::Dtw && matches!(pass, Pass::Resume { .. });
    // The row buffer runs along the query; a resumable pass keeps it (and each lane's
    // state) in `scratch` between dispatches.
    let max_query = qc.infos.iter().map(|q| q.len).max().unwrap_or(0);
    let in_scratch = kernel == TileKernel::Dtw && (resumable || max_query > SHADER_MAXM);
    let scratch_cols = if in_scratch { max_query } else { 0 };
    let state_words = if resumable { STATE_WORDS } else { 0 };
    let pipeline = match kernel {
        TileKernel::Dtw => gpu.pipeline(
            DTW_SHADER,
            "dtw_tiles",
            &[
                ("WG", w as f64),
                ("D", refs.dim as f64),
                ("QUAT", (opts.cost == FrameCost::Quaternion) as u32 as f64),
                ("BANDED", opts.band.is_some() as u32 as f64),
                ("ROW_IN_SCRATCH", in_scratch as u32 as f64),
                ("QUERY_IN_STORAGE", qc.in_storage as u32 as f64),
                ("RESUMABLE", resumable as u32 as f64),
            ],
        )?,
        TileKernel::Bounds => crate::gpu::dtw_bounds::pipeline(gpu, refs, opts, qc.in_storage)?,
    };
    let n_tiles_total = tiles.len(nb) as u64;
    if n_tiles_total == 0 {
        return Ok(Vec::new());
    }
    // Tiles per dispatch: the output, tile list and scratch must each fit one binding
    // (with u32 element indices), and the workgroups one dispatch grid.
    let bind = max_binding_elems(gpu);
    let tile_words = (TILE_HEADER + w as usize) as u64;
    let scratch_per_tile = (scratch_cols + state_words) as u64 * w as u64 * 4;
    let mut per = gpu.max_groups_per_dispatch();
    per = per.min(bind / (w as u64 * 4));
    per = per.min(bind / (tile_words * 4));
    if in_scratch {
        // One spare tile for the overshooting workgroups of a 2-D grid.
        per = per.min((bind / scratch_per_tile.max(1)).saturating_sub(1));
    }
    if per == 0 {
        return Err(GpuError::TooLarge {
            what: "one DTW tile's output, and its row buffer with a spare one".into(),
            needed: (2 * scratch_per_tile).max(w as u64 * 4),
            limit_name: "max_storage_buffer_binding_size",
            limit: gpu.limits().max_binding(),
        }
        .into());
    }
    // Grid tiles go in whole query rows; a row too long for one dispatch becomes packed
    // tiles of the same blocks.
    let repacked;
    let tiles = match tiles {
        Tiles::Grid { .. } if (nb as u64) > per || resumable => {
            repacked = Tiles::Packed(
                (0..n_tiles_total as usize)
                    .map(|t| tiles.packed(t, refs, part))
                    .collect(),
            );
            &repacked
        }
        t => t,
    };
    let envs = match kernel {
        TileKernel::Bounds => Some(envelope_buffers(gpu, refs, opts.cost)?),
        TileKernel::Dtw => None,
    };
    let band = shader_band(opts);
    let mut out = Vec::with_capacity((n_tiles_total * w as u64) as usize);
    let mut done = 0u64;
    while done < n_tiles_total {
        let mut most_steps = 0u64;
        let (params, words): (DtwParams, Vec<u32>) = match tiles {
            Tiles::Grid { .. } => {
                let rows = (per / nb as u64).max(1);
                let q0 = done / nb as u64;
                let count = (rows * nb as u64).min(n_tiles_total - done);
                (
                    DtwParams {
                        n_tiles: count as u32,
                        grid: 1,
                        q0: q0 as u32,
                        n_blocks: nb,
                        ..Default::default()
                    },
                    Vec::new(),
                )
            }
            Tiles::Packed(list) => {
                let count = per.min(n_tiles_total - done);
                let chunk = &list[done as usize..(done + count) as usize];
                let mut words = Vec::with_capacity(chunk.len() * tile_words as usize);
                for t in chunk {
                    let sh = packed_shape(t, qc, refs, part);
                    if let Pass::Resume { costs, .. } = pass {
                        most_steps = most_steps.max(sh.steps(band, costs));
                    }
                    words.extend_from_slice(&[t.query, sh.max_len, sh.min_len, 0]);
                    words.extend(t.lanes.iter().copied());
                    words.extend(std::iter::repeat_n(NONE, w as usize - t.lanes.len()));
                }
                (
                    DtwParams {
                        n_tiles: count as u32,
                        grid: 0,
                        n_blocks: nb,
                        ..Default::default()
                    },
                    words,
                )
            }
        };
        let (budget, costs, times) = match pass {
            Pass::Once => (0, StepCosts { col: 0, stripe: 0 }, 1),
            Pass::Resume { budget, costs } => {
                // Each dispatch but the last spends at least `budget` steps, of which at
                // most one stripe entry re-enters a stripe begun by the one before.
                let budget = budget.max(costs.stripe + costs.col);
                let progress = (budget - costs.stripe) as u64;
                (budget, costs, most_steps.div_ceil(progress).max(1))
            }
        };
        let count = params.n_tiles;
        let params = DtwParams {
            band: band.unwrap_or(-1),
            use_threshold: use_threshold as u32,
            ref_stride: w,
            scratch_cols,
            inf: f32::INFINITY,
            budget: budget.min(i32::MAX as u32) as i32,
            col_cost: costs.col as i32,
            stripe_cost: costs.stripe as i32,
            rows_at: (count + 1) * state_words * w,
            probe: PROBE_TRIPS,
            ..params
        };
        let groups = gpu.grid(count).ok_or_else(|| GpuError::TooLarge {
            what: format!("{count} workgroups"),
            needed: count as u64,
            limit_name: "max_compute_workgroups_per_dimension²",
            limit: gpu.max_groups_per_dispatch(),
        })?;
        let out_bytes = count as u64 * w as u64 * 4;
        let context = "running the DTW tiles";
        let (bufs, out_buf) = gpu.scoped(context, || -> Result<_, GpuError> {
            let uniform = gpu.uniform_buffer("dtw params", &params)?;
            let tile_buf = gpu.storage_buffer(
                "tiles",
                bytemuck::cast_slice(&words),
                wgpu::BufferUsages::empty(),
            )?;
            let out_buf = gpu.output_buffer("dtw out", out_bytes)?;
            // wgpu zeroes new buffers: every lane's state starts at stripe 0, not begun.
            let scratch = if in_scratch {
                gpu.output_buffer("dtw scratch", (count as u64 + 1) * scratch_per_tile)?
            } else {
                gpu.output_buffer("dtw scratch", 0)?
            };
            Ok(([uniform, tile_buf, scratch], out_buf))
        })??;
        let [uniform, tile_buf, scratch] = &bufs;
        let last = match &envs {
            Some(e) => &e[p],
            None => scratch,
        };
        let buffers = [
            uniform,
            &part.data,
            &part.block_buf,
            &part.len_buf,
            &qc.data,
            &qc.table,
            tile_buf,
            &out_buf,
            last,
            &qc.block,
        ];
        let dispatch = Dispatch {
            pipeline: &pipeline,
            buffers: &buffers,
            groups,
        };
        let bytes = gpu.run_repeated(context, &dispatch, times, &[(&out_buf, out_bytes)])?;
        let chunk = bytes.into_iter().next().unwrap_or_default();
        out.extend_from_slice(bytemuck::cast_slice::<u8, f32>(&chunk));
        done += count as u64;
    }
    Ok(out)
}

/// Frames of the reference at part-local sorted position `s`.
fn part_len(refs: &GpuRefs, part: &RefPart, s: u32) -> u32 {
    let g = (part.first_block * refs.lanes + s) as usize;
    refs.perm.get(g).map_or(0, |&o| refs.lengths[o as usize])
}

/// Raw costs (or bounds) of every query × reference, row-major in original order.
pub(crate) fn matrix(
    gpu: &Gpu,
    kernel: TileKernel,
    queries: &Trajectories,
    refs: &GpuRefs,
    opts: &DtwOptions,
) -> Result<Vec<f32>, EngineError> {
    let (nq, nr) = (queries.len(), refs.len());
    let mut result = vec![0.0f32; nq * nr];
    if nq == 0 || nr == 0 {
        return Ok(result);
    }
    let ids: Vec<u32> = (0..nq as u32).collect();
    let w = refs.lanes as usize;
    for qc in upload_queries(gpu, queries, &ids, None)? {
        for (p, part) in refs.parts.iter().enumerate() {
            let nb = part.blocks.len();
            let vals = run_tiles(
                gpu,
                kernel,
                refs,
                &qc,
                p,
                Tiles::Grid {
                    n_queries: qc.ids.len() as u32,
                },
                opts,
                false,
            )?;
            // Grid and its packed fallback both give query-major, block-major lanes.
            for (t, lanes) in vals.chunks_exact(w).enumerate() {
                let q = qc.ids[t / nb] as usize;
                let b = part.first_block as usize + t % nb;
                for (lane, &v) in lanes.iter().enumerate() {
                    let s = b * w + lane;
                    if s < nr {
                        result[q * nr + refs.perm[s] as usize] = v;
                    }
                }
            }
        }
    }
    Ok(result)
}

/// Raw costs of a list of (query, reference) pairs, optionally abandoning against
/// per-query thresholds. Each query's references are packed densely, in length order,
/// into tiles.
pub(crate) fn pair_list(
    gpu: &Gpu,
    queries: &Trajectories,
    refs: &GpuRefs,
    pairs: &[(u32, u32)],
    thresholds: Option<&[f32]>,
    opts: &DtwOptions,
) -> Result<Vec<f32>, EngineError> {
    let mut result = vec![f32::INFINITY; pairs.len()];
    if pairs.is_empty() {
        return Ok(result);
    }
    let w = refs.lanes as usize;
    let mut used = vec![false; queries.len()];
    for &(q, _) in pairs {
        used[q as usize] = true;
    }
    let ids: Vec<u32> = (0..queries.len() as u32)
        .filter(|&q| used[q as usize])
        .collect();
    for qc in upload_queries(gpu, queries, &ids, thresholds)? {
        let local: HashMap<u32, u32> = qc
            .ids
            .iter()
            .enumerate()
            .map(|(i, &q)| (q, i as u32))
            .collect();
        // Per part: (local query, part-local sorted position, pair index), sorted so that
        // each query's references come in length order and duplicates are adjacent.
        let mut per_part: Vec<Vec<(u32, u32, usize)>> = vec![Vec::new(); refs.parts.len()];
        for (k, &(q, r)) in pairs.iter().enumerate() {
            let Some(&lq) = local.get(&q) else { continue };
            let s = refs.rank[r as usize];
            let (p, _, _) = refs.locate(s);
            per_part[p].push((lq, s - refs.parts[p].first_block * refs.lanes, k));
        }
        for (p, mut items) in per_part.into_iter().enumerate() {
            if items.is_empty() {
                continue;
            }
            items.sort_unstable();
            let mut tiles = Vec::new();
            let mut slot = vec![0usize; items.len()];
            let mut i = 0;
            while i < items.len() {
                let q = items[i].0;
                let mut uniq: Vec<u32> = Vec::new();
                while i < items.len() && items[i].0 == q {
                    if uniq.last() != Some(&items[i].1) {
                        uniq.push(items[i].1);
                    }
                    slot[i] = (tiles.len() + (uniq.len() - 1) / w) * w + (uniq.len() - 1) % w;
                    i += 1;
                }
                pack(q, &uniq, w, &mut tiles);
            }
            let vals = run_tiles(
                gpu,
                TileKernel::Dtw,
                refs,
                &qc,
                p,
                Tiles::Packed(tiles),
                opts,
                thresholds.is_some(),
            )?;
            for (it, &at) in items.iter().zip(&slot) {
                result[it.2] = vals[at];
            }
        }
    }
    Ok(result)
}

/// Raw costs of every pair i < j (original indices) of a resident set, condensed order.
/// Each unordered pair is warped once, with the sorted-earlier trajectory as the query
/// (DTW is symmetric, bit for bit: swapping the roles transposes the cost matrix).
pub(crate) fn all_pairs(
    gpu: &Gpu,
    refs: &GpuRefs,
    opts: &DtwOptions,
) -> Result<Vec<f32>, EngineError> {
    let n = refs.len();
    let mut result = vec![0.0f32; n * n.saturating_sub(1) / 2];
    if n < 2 {
        return Ok(result);
    }
    let w = refs.lanes as usize;
    let condensed = |i: usize, j: usize| i * (2 * n - i - 1) / 2 + (j - i - 1);
    // Queries in sorted order; query s is warped against the sorted positions after it.
    for qc in upload_queries(gpu, &refs.host, &refs.perm, None)? {
        for (p, part) in refs.parts.iter().enumerate() {
            let first = (part.first_block * refs.lanes) as usize;
            let len = (part.blocks.len() * w).min(n - first);
            let mut tiles = Vec::new();
            for (lq, &orig) in qc.ids.iter().enumerate() {
                let s = refs.rank[orig as usize] as usize;
                let from = (s + 1).max(first) - first;
                let later: Vec<u32> = (from..len).map(|x| x as u32).collect();
                pack(lq as u32, &later, w, &mut tiles);
            }
            if tiles.is_empty() {
                continue;
            }
            let lanes: Vec<(u32, Vec<u32>)> =
                tiles.iter().map(|t| (t.query, t.lanes.clone())).collect();
            let vals = run_tiles(
                gpu,
                TileKernel::Dtw,
                refs,
                &qc,
                p,
                Tiles::Packed(tiles),
                opts,
                false,
            )?;
            for (t, (lq, ls)) in lanes.iter().enumerate() {
                let a = qc.ids[*lq as usize] as usize;
                for (lane, &sl) in ls.iter().enumerate() {
                    let b = refs.perm[first + sl as usize] as usize;
                    let (i, j) = if a < b { (a, b) } else { (b, a) };
                    result[condensed(i, j)] =
                        opts.finish(vals[t * w + lane], refs.lengths[i] as usize);
                }
            }
        }
    }
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::dtw::{dtw_raw, DtwScratch};
    use crate::engine::synthetic;
    use crate::gpu::context::open_test_gpu;
    use crate::rng::Rng;

    /// Columns of stripe `st` by their definition: every query frame within the block's
    /// band of some row the stripe covers in some lane (of any length in the tile's range).
    fn brute_steps(n: u32, max_len: u32, min_len: u32, band: i32, costs: StepCosts) -> u64 {
        let s = STRIPE as i64;
        let ns = (max_len as i64 + s - 1) / s;
        let ni = n as i64;
        let w = (band as i64)
            .max((ni - max_len as i64).abs())
            .max((ni - min_len as i64).abs());
        let mut cols = 0u64;
        for st in 0..ns {
            for j in 0..ni {
                let hit = (min_len..=max_len)
                    .any(|m| (0..s).any(|k| (m as i64 - ns * s + st * s + k - j).abs() <= w));
                cols += hit as u64;
            }
        }
        ns as u64 * costs.stripe as u64 + cols * costs.col as u64
    }

    #[test]
    fn tile_steps_count_the_columns_the_shader_sweeps() {
        let c = StepCosts::UNROLLED;
        // 75 stripes of 17 + 1200 steps: two dispatches at the default budget.
        assert_eq!(tile_steps(1200, 1200, 1200, None, c), 75 * (17 + 1200));
        assert_eq!(tile_steps(5, 0, 0, None, c), 0);
        assert_eq!(tile_steps(0, 40, 3, None, c), 3 * 17);
        let seed = 77;
        let mut rng = Rng::new(seed);
        for case in 0..300 {
            let max_len = 1 + rng.below(90) as u32;
            let min_len = 1 + rng.below(max_len as usize) as u32;
            let n = 1 + rng.below(90) as u32;
            let band = rng.below(12) as i32;
            let costs = if case % 2 == 0 {
                c
            } else {
                StepCosts::rolled(1 + rng.below(16))
            };
            assert_eq!(
                tile_steps(n, max_len, min_len, Some(band), costs),
                brute_steps(n, max_len, min_len, band, costs),
                "seed {seed} case {case}: n {n}, lengths {min_len}..={max_len}, band {band}"
            );
        }
    }

    #[test]
    fn unfinished_tiles_are_those_with_a_negative_or_nan_lane() {
        let vals = [
            0.0,
            f32::INFINITY,
            3.5,
            1.0,
            PENDING,
            2.0,
            0.5,
            TRUNCATED,
            f32::NAN,
            7.0,
        ];
        assert_eq!(unfinished(&vals, 2), vec![2, 3, 4]);
        assert!(unfinished(&vals[..4], 2).is_empty());
    }

    /// The probe is what turns lavapipe's silent loop limit into an error: a 1200 × 1200
    /// pair (91,275 steps) run in one unbounded dispatch must come back TRUNCATED there,
    /// and right everywhere else; the resumable path gets it right without a rerun.
    #[test]
    fn the_probe_reports_loops_the_driver_cut_short() {
        let Some(gpu) = open_test_gpu() else { return };
        let seed = 1200;
        let mut rng = Rng::new(seed);
        let mut set = Trajectories::new(4).unwrap_or_else(|e| panic!("{e}"));
        for _ in 0..2 {
            set.push_quats(&synthetic::wrist_orientations(&mut rng, 1200))
                .unwrap_or_else(|e| panic!("{e}"));
        }
        let refs = upload(&gpu, &set).unwrap_or_else(|e| panic!("{e}"));
        let qc = upload_queries(&gpu, &set, &[0], None).unwrap_or_else(|e| panic!("{e}"));
        let qc = &qc[0];
        let opts = DtwOptions::new().cost(FrameCost::Quaternion);
        let want = dtw_raw(
            set.get(0),
            set.get(1),
            4,
            &opts,
            f32::INFINITY,
            &mut DtwScratch::default(),
        );
        let tiles_list = vec![PackedTile {
            query: 0,
            lanes: vec![refs.rank[1]],
        }];
        let tiles = || Tiles::Packed(tiles_list.clone());
        let lavapipe = gpu.adapter().name.to_lowercase().contains("llvmpipe");
        let unbounded = [
            Pass::Once,
            Pass::Resume {
                budget: 1 << 30,
                costs: StepCosts::UNROLLED,
            },
        ];
        for pass in unbounded {
            let v = run_pass(
                &gpu,
                TileKernel::Dtw,
                &refs,
                qc,
                0,
                &tiles(),
                &opts,
                false,
                pass,
            )
            .unwrap_or_else(|e| panic!("{e}"));
            if lavapipe {
                assert_eq!(v[0], TRUNCATED, "seed {seed} {pass:?}: {v:?}");
                // Were it left like that, the caller would get a typed error.
                let shape = |_| packed_shape(&tiles_list[0], qc, &refs, &refs.parts[0]);
                match check_finished(&v, v.len(), shape) {
                    Err(GpuError::Internal { message, .. }) => assert!(
                        message.contains("lanes cut short by the driver's loop limit")
                            && message
                                .contains("a 1200-frame query against references of 1200..=1200"),
                        "{message}"
                    ),
                    other => panic!("not an internal error: {other:?}"),
                }
            } else {
                assert!(
                    (v[0] - want).abs() <= 1e-4 * want,
                    "seed {seed} {pass:?}: {v:?}"
                );
            }
        }
        let v = run_tiles(&gpu, TileKernel::Dtw, &refs, qc, 0, tiles(), &opts, false)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(
            (v[0] - want).abs() <= 1e-4 * want,
            "seed {seed}: gpu {} cpu {want}",
            v[0]
        );
        assert_eq!(
            gpu.dtw_tiles_rerun(),
            0,
            "the resumable path needed a rerun"
        );
    }
}
