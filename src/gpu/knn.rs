//! Host side of `shaders/knn.wgsl`: the resident point layout (64 KiB windows of points,
//! each bound in turn as a uniform block, in parts that each fit one buffer), the
//! [`KnnPlan`] that sizes workgroups, per-dispatch spans and query chunks to the adapter's
//! limits and the loop budget, and the dispatch sequence, one window (or part of one) per
//! dispatch with the heaps kept on the device in between.
use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;

use crate::engine::{merge_best, padded_rows, KNN_NONE, KNN_SUB};
use crate::engine::{EngineError, Neighbor, PointSet, Points};
use crate::gpu::context::{Bind, Gpu, GpuError, ShaderSource};
use crate::gpu::features::workgroup_size;
use crate::gpu::layout::{const_twin, struct_twin, ConstTwin, StructTwin};

pub(crate) const KNN_SHADER: ShaderSource = ShaderSource {
    name: "knn.wgsl",
    source: include_str!("../../shaders/knn.wgsl"),
};

/// vec4s of one window of points (`WINDOW` in knn.wgsl): 64 KiB, the smallest
/// `max_uniform_buffer_binding_size` WebGPU allows.
pub(crate) const WINDOW_VEC4S: u32 = 4096;
/// Bytes of a window's points, and of its groups (one u32 for each of up to 4096 points).
const WINDOW_BYTES: u64 = WINDOW_VEC4S as u64 * 16;
const GROUP_WINDOW_BYTES: u64 = WINDOW_VEC4S as u64 * 4;
/// References per candidate mask (`SUB` in knn.wgsl): spans are whole multiples of it.
pub(crate) const SUB: u32 = KNN_SUB as u32;
/// A lane whose loops the driver cut short (`F_TRUNCATED` in knn.wgsl).
const F_TRUNCATED: u32 = 1;
/// Trip count of the shader's probe loop: any count above 1 tells a cut-short loop.
const PROBE_TRIPS: u32 = 2;

/// twin: `KnnParams` in shaders/knn.wgsl
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct KnnParams {
    n_queries: u32,
    k: u32,
    first: u32,
    last: u32,
    ref_base: u32,
    fresh: u32,
    use_exclude: u32,
    probe: u32,
    inf: f32,
    _pad: [u32; 3],
}

/// The twins of knn.wgsl's structs.
pub(crate) fn struct_twins() -> Vec<StructTwin> {
    vec![struct_twin!(
        KNN_SHADER,
        KnnParams {
            n_queries,
            k,
            first,
            last,
            ref_base,
            fresh,
            use_exclude,
            probe,
            inf,
            _pad,
        }
    )]
}

/// The twins of knn.wgsl's constants.
pub(crate) fn constant_twins() -> Vec<ConstTwin> {
    vec![
        const_twin!(KNN_SHADER, "MAXD4", crate::engine::MAX_POINT_DIM / 4),
        const_twin!(KNN_SHADER, "MAXK", crate::engine::MAX_KNN_K),
        const_twin!(KNN_SHADER, "WINDOW", WINDOW_VEC4S),
        const_twin!(KNN_SHADER, "SUB", SUB),
        const_twin!(KNN_SHADER, "NONE", KNN_NONE),
        const_twin!(KNN_SHADER, "F_TRUNCATED", F_TRUNCATED),
    ]
}

/// Windows that fit one buffer: the points (`per_window` each, zero-padded to 64 KiB) and
/// their groups (padded to 16 KiB).
struct PointPart {
    first: usize,
    data: wgpu::Buffer,
    groups: wgpu::Buffer,
}

/// A point set resident on the GPU.
pub struct GpuPointRefs {
    dim: usize,
    d4: u32,
    len: usize,
    /// Points per window.
    per_window: u32,
    parts: Vec<PointPart>,
    /// Owner check: the `Gpu` (by address) the buffers live on.
    pub(crate) owner: usize,
}

impl PointSet for GpuPointRefs {
    fn len(&self) -> usize {
        self.len
    }

    fn dim(&self) -> usize {
        self.dim
    }
}

impl GpuPointRefs {
    /// How many buffers the set is split over (1 unless it exceeds `max_buffer_size`; 0
    /// when empty).
    pub fn part_count(&self) -> usize {
        self.parts.len()
    }
}

/// Element indices in the shader are u32.
fn max_binding(gpu: &Gpu) -> u64 {
    gpu.limits().max_binding().min(u32::MAX as u64 * 4)
}

/// Uploads `points` (checked by the caller) with their groups, window by window.
pub(crate) fn upload(
    gpu: &Gpu,
    points: &Points,
    groups: &[u32],
) -> Result<GpuPointRefs, EngineError> {
    let uniform = gpu.limits().max_uniform_buffer_binding_size;
    if uniform < WINDOW_BYTES {
        return Err(GpuError::TooLarge {
            what: "a k-NN window of reference points".into(),
            needed: WINDOW_BYTES,
            limit_name: "max_uniform_buffer_binding_size",
            limit: uniform,
        }
        .into());
    }
    let (d4, rows) = padded_rows(points);
    let per_window = WINDOW_VEC4S as usize / d4;
    let windows = points.len().div_ceil(per_window);
    let per_part = (gpu.limits().max_buffer_size / WINDOW_BYTES) as usize;
    if per_part == 0 && windows > 0 {
        return Err(GpuError::TooLarge {
            what: "a k-NN window of reference points".into(),
            needed: WINDOW_BYTES,
            limit_name: "max_buffer_size",
            limit: gpu.limits().max_buffer_size,
        }
        .into());
    }
    let mut parts = Vec::new();
    let mut w0 = 0;
    while w0 < windows {
        let n = per_part.min(windows - w0);
        let mut data = vec![[0.0f32; 4]; n * WINDOW_VEC4S as usize];
        let mut gdata = vec![0u32; n * WINDOW_VEC4S as usize];
        for w in 0..n {
            let p0 = (w0 + w) * per_window;
            let p1 = (p0 + per_window).min(points.len());
            let at = w * WINDOW_VEC4S as usize;
            data[at..at + (p1 - p0) * d4].copy_from_slice(&rows[p0 * d4..p1 * d4]);
            gdata[at..at + (p1 - p0)].copy_from_slice(&groups[p0..p1]);
        }
        let part = gpu.scoped(
            "uploading the reference points",
            || -> Result<PointPart, GpuError> {
                Ok(PointPart {
                    first: w0,
                    data: gpu.uniform_bytes("point windows", bytemuck::cast_slice(&data))?,
                    groups: gpu.uniform_bytes("point groups", bytemuck::cast_slice(&gdata))?,
                })
            },
        )??;
        parts.push(part);
        w0 += n;
    }
    Ok(GpuPointRefs {
        dim: points.dim(),
        d4: d4 as u32,
        len: points.len(),
        per_window: per_window as u32,
        parts,
        owner: gpu as *const Gpu as usize,
    })
}

/// How one k-NN call is cut up to fit the adapter and the loop budget.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct KnnPlan {
    /// Queries per workgroup.
    pub workgroup: u32,
    /// References per window.
    pub window: u32,
    /// References one dispatch walks at most (a whole number of `SUB`).
    pub span: u32,
    /// Queries per chunk (one set of buffers and dispatches each).
    pub query_chunk: usize,
    /// Dispatches of the whole call, over every query chunk.
    pub dispatches: u64,
}

/// Loop steps an invocation takes per dispatch outside the references (query, heap in and
/// out, probe), and per `SUB` references at worst: every loop iteration of knn.wgsl
/// counted, one more per loop for its exit test, every reference marked and sifted
/// (floor(log2 k) + 1 steps each).
fn step_costs(d4: u32, k: u32) -> (u64, u64) {
    let (d4, k, sub) = (d4 as u64, k as u64, SUB as u64);
    let sift = (63 - k.max(1).leading_zeros() as u64) + 1;
    let per_four = 1 + (d4 + 1) + (4 + 1);
    let per_sub = 1 + (sub / 4) * per_four + 1 + (sub + 1) * (1 + sift + 1);
    let fixed = (d4 + 1) + 2 * (k + 1) + (PROBE_TRIPS as u64 + 1) + 1;
    (fixed, per_sub)
}

/// The plan for `n_queries` queries against `refs` with `k` neighbours each.
pub fn plan(
    gpu: &Gpu,
    n_queries: usize,
    refs: &GpuPointRefs,
    k: usize,
) -> Result<KnnPlan, EngineError> {
    let wg = workgroup_size(gpu);
    let d4 = refs.d4.max(1) as u64;
    let (fixed, per_sub) = step_costs(d4 as u32, k as u32);
    let subs = (gpu.loop_budget() as u64).saturating_sub(fixed) / per_sub;
    // At least one mask's worth per dispatch, even under a budget lowered below that.
    let span = (subs.max(1) * SUB as u64).min(refs.per_window.next_multiple_of(SUB) as u64);
    let bind = max_binding(gpu);
    let heap_per_tile = k as u64 * 2 * wg as u64 * 4;
    let tiles = (n_queries as u64).div_ceil(wg as u64).max(1);
    let tiles_per_chunk = gpu
        .max_groups_per_dispatch()
        .min(bind / heap_per_tile)
        .min(bind / (wg as u64 * d4 * 16))
        .min(tiles);
    if tiles_per_chunk == 0 {
        return Err(GpuError::TooLarge {
            what: format!("the k-NN heaps and queries of one workgroup ({wg} queries, k = {k})"),
            needed: heap_per_tile.max(wg as u64 * d4 * 16),
            limit_name: "max_storage_buffer_binding_size",
            limit: gpu.limits().max_binding(),
        }
        .into());
    }
    let query_chunk = (tiles_per_chunk * wg as u64) as usize;
    let chunks = n_queries.div_ceil(query_chunk) as u64;
    Ok(KnnPlan {
        workgroup: wg,
        window: refs.per_window,
        span: span as u32,
        query_chunk,
        dispatches: chunks * steps(refs, span as u32).len() as u64,
    })
}

/// One dispatch: references `first .. last` of window `window` (global numbering).
#[derive(Clone, Copy, Debug)]
struct Step {
    window: usize,
    first: u32,
    last: u32,
}

/// Every window cut into spans, in index order.
fn steps(refs: &GpuPointRefs, span: u32) -> Vec<Step> {
    let pw = refs.per_window as usize;
    let windows = refs.len.div_ceil(pw);
    let mut out = Vec::new();
    for window in 0..windows {
        let n = (refs.len - window * pw).min(pw) as u32;
        let mut first = 0;
        while first < n {
            let last = (first + span).min(n);
            out.push(Step {
                window,
                first,
                last,
            });
            first = last;
        }
    }
    out
}

/// The k nearest references of every query (inputs checked by the caller).
pub(crate) fn knn(
    gpu: &Gpu,
    queries: &Points,
    refs: &GpuPointRefs,
    k: usize,
    exclude: Option<&[u32]>,
) -> Result<Vec<Vec<Neighbor>>, EngineError> {
    knn_probed(gpu, queries, refs, k, exclude, PROBE_TRIPS)
}

/// [`knn`] with the probe loop's trip count given (a test makes it long enough for the
/// driver's loop limit to cut it short).
fn knn_probed(
    gpu: &Gpu,
    queries: &Points,
    refs: &GpuPointRefs,
    k: usize,
    exclude: Option<&[u32]>,
    probe: u32,
) -> Result<Vec<Vec<Neighbor>>, EngineError> {
    let nq = queries.len();
    if nq == 0 || refs.len == 0 {
        return Ok(vec![Vec::new(); nq]);
    }
    let plan = plan(gpu, nq, refs, k)?;
    let pipeline = gpu.pipeline(
        KNN_SHADER,
        "knn",
        &[("WG", plan.workgroup as f64), ("D4", refs.d4 as f64)],
    )?;
    let (d4, rows) = padded_rows(queries);
    let steps = steps(refs, plan.span);
    let mut out = Vec::with_capacity(nq);
    for start in (0..nq).step_by(plan.query_chunk) {
        let end = (start + plan.query_chunk).min(nq);
        let chunk = Chunk {
            rows: &rows[start * d4..end * d4],
            exclude: exclude.map(|e| &e[start..end]),
            len: end - start,
        };
        let run = Run {
            plan: &plan,
            refs,
            steps: &steps,
            k: k as u32,
            probe,
        };
        out.extend(run_chunk(gpu, &pipeline, &run, &chunk)?);
    }
    Ok(out)
}

/// What every chunk of a call shares.
struct Run<'a> {
    plan: &'a KnnPlan,
    refs: &'a GpuPointRefs,
    steps: &'a [Step],
    k: u32,
    probe: u32,
}

/// The queries of one chunk.
struct Chunk<'a> {
    rows: &'a [[f32; 4]],
    exclude: Option<&'a [u32]>,
    len: usize,
}

fn run_chunk(
    gpu: &Gpu,
    pipeline: &wgpu::ComputePipeline,
    run: &Run<'_>,
    chunk: &Chunk<'_>,
) -> Result<Vec<Vec<Neighbor>>, EngineError> {
    let Run {
        plan,
        refs,
        steps,
        k,
        probe,
    } = *run;
    let wg = plan.workgroup;
    let n_tiles = chunk.len.div_ceil(wg as usize) as u32;
    let groups = gpu.grid(n_tiles).ok_or_else(|| GpuError::TooLarge {
        what: format!("{n_tiles} k-NN workgroups"),
        needed: n_tiles as u64,
        limit_name: "max_compute_workgroups_per_dimension²",
        limit: gpu.max_groups_per_dispatch(),
    })?;
    let heap_bytes = n_tiles as u64 * k as u64 * 2 * wg as u64 * 4;
    let flag_bytes = chunk.len as u64 * 4;
    // One parameter block per dispatch, each at an offset a uniform binding may start at,
    // in buffers of at most `max_buffer_size`.
    let align = (gpu.device().limits().min_uniform_buffer_offset_alignment as u64).max(16);
    let stride = (std::mem::size_of::<KnnParams>() as u64).next_multiple_of(align);
    let per_buffer = (gpu.limits().max_buffer_size / stride).max(1) as usize;
    let blocks: Vec<Vec<u8>> = steps
        .chunks(per_buffer)
        .enumerate()
        .map(|(b, batch)| {
            let mut bytes = vec![0u8; batch.len() * stride as usize];
            for (i, st) in batch.iter().enumerate() {
                let p = KnnParams {
                    n_queries: chunk.len as u32,
                    k,
                    first: st.first,
                    last: st.last,
                    ref_base: st.window as u32 * refs.per_window,
                    fresh: (b == 0 && i == 0) as u32,
                    use_exclude: chunk.exclude.is_some() as u32,
                    probe,
                    inf: f32::INFINITY,
                    _pad: [0; 3],
                };
                let at = i * stride as usize;
                bytes[at..at + std::mem::size_of::<KnnParams>()]
                    .copy_from_slice(bytemuck::bytes_of(&p));
            }
            bytes
        })
        .collect();
    let context = "finding k nearest neighbours";
    let (params, bufs, heap, flags) = gpu.scoped(context, || -> Result<_, GpuError> {
        let params = blocks
            .iter()
            .map(|b| gpu.uniform_bytes("knn params", b))
            .collect::<Result<Vec<_>, _>>()?;
        let q = gpu.storage_buffer(
            "knn queries",
            bytemuck::cast_slice(chunk.rows),
            wgpu::BufferUsages::empty(),
        )?;
        let ex = gpu.storage_buffer(
            "knn exclude",
            bytemuck::cast_slice(chunk.exclude.unwrap_or(&[])),
            wgpu::BufferUsages::empty(),
        )?;
        // wgpu zeroes new buffers: no lane flagged.
        let heap = gpu.output_buffer("knn heaps", heap_bytes)?;
        let flags = gpu.output_buffer("knn flags", flag_bytes)?;
        Ok((params, [q, ex], heap, flags))
    })??;
    let [q, ex] = &bufs;
    let bindings: Vec<Vec<Bind<'_>>> = steps
        .iter()
        .enumerate()
        .map(|(s, st)| {
            let part = refs
                .parts
                .iter()
                .rfind(|p| p.first <= st.window)
                .unwrap_or(&refs.parts[0]);
            let w = (st.window - part.first) as u64;
            vec![
                Bind::Window {
                    buffer: &params[s / per_buffer],
                    offset: (s % per_buffer) as u64 * stride,
                    size: std::mem::size_of::<KnnParams>() as u64,
                },
                Bind::Window {
                    buffer: &part.data,
                    offset: w * WINDOW_BYTES,
                    size: WINDOW_BYTES,
                },
                Bind::Window {
                    buffer: &part.groups,
                    offset: w * GROUP_WINDOW_BYTES,
                    size: GROUP_WINDOW_BYTES,
                },
                Bind::Whole(q),
                Bind::Whole(ex),
                Bind::Whole(&heap),
                Bind::Whole(&flags),
            ]
        })
        .collect();
    let bytes = gpu.run_steps(
        context,
        pipeline,
        groups,
        &bindings,
        &[(&heap, heap_bytes), (&flags, flag_bytes)],
    )?;
    let (heap, flags): (&[u32], &[u32]) = match bytes.as_slice() {
        [h, f] => (bytemuck::cast_slice(h), bytemuck::cast_slice(f)),
        _ => {
            return Err(GpuError::Readback {
                context: context.into(),
                message: "the heaps were not read back".into(),
            }
            .into())
        }
    };
    let cut = flags.iter().filter(|&&f| f & F_TRUNCATED != 0).count();
    if cut > 0 {
        return Err(GpuError::Internal {
            context: context.into(),
            message: format!(
                "{cut} invocations were cut short by the driver's loop limit (the loop \
                 budget is {} steps per dispatch; lower GpuOptions::loop_budget)",
                gpu.loop_budget()
            ),
        }
        .into());
    }
    let (k, w) = (k as usize, wg as usize);
    Ok((0..chunk.len)
        .into_par_iter()
        .map(|qi| {
            let (t, lane) = (qi / w, qi % w);
            let entries = (0..k).map(|j| {
                let at = |field: usize| ((t * k + j) * 2 + field) * w + lane;
                (f32::from_bits(heap[at(0)]), heap[at(1)])
            });
            merge_best(entries, k)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::context::open_test_gpu;
    use crate::rng::Rng;

    /// Adapters whose driver silently ends an invocation's loops after 65,535 iterations
    /// in total (llvmpipe's `LP_MAX_TGSI_LOOP_ITERATIONS`).
    const LOOP_LIMITED_ADAPTERS: &[&str] = &["llvmpipe"];

    /// A probe of 70,000 trips is itself past lavapipe's loop limit: the driver cuts it
    /// short, and the call must fail with the typed error rather than return the heaps.
    /// Elsewhere the probe completes and the answer is the normal one.
    #[test]
    fn the_probe_turns_loops_cut_short_into_an_error() {
        let Some(gpu) = open_test_gpu() else { return };
        let seed = 1010;
        let mut rng = Rng::new(seed);
        let mut pts = |n: usize| {
            Points::from_vec(3, (0..n * 3).map(|_| rng.normal() as f32).collect())
                .unwrap_or_else(|e| panic!("{e}"))
        };
        let (q, r) = (pts(5), pts(50));
        let refs = upload(&gpu, &r, &[0; 50]).unwrap_or_else(|e| panic!("{e}"));
        let want = knn(&gpu, &q, &refs, 3, None).unwrap_or_else(|e| panic!("{e}"));
        let limited = {
            let name = gpu.adapter().name.to_lowercase();
            LOOP_LIMITED_ADAPTERS.iter().any(|a| name.contains(a))
        };
        match knn_probed(&gpu, &q, &refs, 3, None, 70_000) {
            Err(EngineError::Gpu(GpuError::Internal { message, .. })) if limited => assert!(
                message.contains("5 invocations were cut short by the driver's loop limit"),
                "{message}"
            ),
            Ok(got) if !limited => assert_eq!(got, want, "seed {seed}"),
            other => panic!("seed {seed} on {}: {other:?}", gpu.adapter().name),
        }
    }

    /// A whole window at its worst (every reference sifted) fits the default budget for
    /// every dimension and k, so a dispatch never needs more than one window and a raised
    /// budget cannot take a dispatch past lavapipe's limit.
    #[test]
    fn a_window_at_its_worst_fits_the_default_budget() {
        for d4 in 1..=32u32 {
            for k in 1..=crate::engine::MAX_KNN_K as u32 {
                let (fixed, per_sub) = step_costs(d4, k);
                let subs = (WINDOW_VEC4S / d4).div_ceil(SUB) as u64;
                let worst = fixed + subs * per_sub;
                assert!(
                    worst <= crate::gpu::context::LOOP_BUDGET as u64,
                    "d4 {d4} k {k}: {worst} steps"
                );
            }
        }
    }

    #[test]
    fn step_costs_count_every_loop() {
        // 12 vec4s, k = 10 (sift: 3 + 1 steps).
        let (fixed, per_sub) = step_costs(12, 10);
        assert_eq!(fixed, 13 + 22 + 3 + 1);
        assert_eq!(per_sub, 1 + 8 * (1 + 13 + 5) + 1 + 33 * 6);
        // k = 1: the sift loop exits at once (one step).
        assert_eq!(step_costs(1, 1).1, 1 + 8 * (1 + 2 + 5) + 1 + 33 * 3);
    }
}
