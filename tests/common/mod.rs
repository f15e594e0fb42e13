//! Shared helpers of the integration tests: the one GPU context every GPU test uses, the
//! skip rule, the adapter quirks tests expect (as data), seeded inputs and tolerance checks.
#![allow(dead_code)]

use std::sync::{Arc, OnceLock};

use fmgpu::engine::{synthetic, Trajectories};
use fmgpu::gpu::{Gpu, GpuBackend, GpuOptions, LimitOverrides};
use fmgpu::rng::Rng;

/// Set to 1 to skip GPU tests on a machine without any adapter (they fail otherwise).
pub const SKIP_VAR: &str = "FMGPU_SKIP_GPU_TESTS";

fn skipping() -> bool {
    std::env::var(SKIP_VAR).is_ok_and(|v| v.trim() == "1")
}

fn open(limits: LimitOverrides) -> Option<Arc<Gpu>> {
    open_with(GpuOptions {
        limits,
        ..env_options()
    })
}

fn open_with(opts: GpuOptions) -> Option<Arc<Gpu>> {
    match Gpu::new(&opts) {
        Ok(g) => Some(Arc::new(g)),
        Err(e) if skipping() => {
            eprintln!("skipping GPU test ({SKIP_VAR}=1): {e}");
            None
        }
        Err(e) => panic!(
            "no GPU adapter for the GPU tests: {e}\n\
             (install mesa-vulkan-drivers for lavapipe, or set {SKIP_VAR}=1 to skip)"
        ),
    }
}

/// The shared GPU context, or `None` (after printing why) when the skip variable is set
/// and no adapter exists. Without the variable, a missing adapter fails the test.
pub fn test_gpu() -> Option<Arc<Gpu>> {
    static GPU: OnceLock<Option<Arc<Gpu>>> = OnceLock::new();
    GPU.get_or_init(|| open(LimitOverrides::default())).clone()
}

/// A second context whose binding and buffer limits are lowered to `bytes` (and the
/// dispatch grid to 7 × 7 workgroups), so that modest inputs need several dispatches.
pub fn test_gpu_limited(bytes: u64) -> Option<Arc<Gpu>> {
    open(LimitOverrides {
        max_storage_buffer_binding_size: Some(bytes),
        max_buffer_size: Some(bytes),
        max_compute_workgroups_per_dimension: Some(7),
    })
}

/// A context with the adapter's buffer limits but only `n` × `n` workgroups per dispatch.
pub fn test_gpu_small_grid(n: u32) -> Option<Arc<Gpu>> {
    open(LimitOverrides {
        max_compute_workgroups_per_dimension: Some(n),
        ..LimitOverrides::default()
    })
}

/// A context of its own with `budget` loop steps per dispatch for the resumable kernels
/// (`None`: the default) and at most `grid` × `grid` workgroups per dispatch.
pub fn test_backend_with_budget(budget: Option<u32>, grid: Option<u32>) -> Option<GpuBackend> {
    open_with(GpuOptions {
        loop_budget: budget,
        limits: LimitOverrides {
            max_compute_workgroups_per_dimension: grid,
            ..LimitOverrides::default()
        },
        ..env_options()
    })
    .map(GpuBackend::with_gpu)
}

pub fn test_backend() -> Option<GpuBackend> {
    test_gpu().map(GpuBackend::with_gpu)
}

/// A context of its own, opened with `opts` (the skip rule as for [`test_gpu`]), for tests
/// that break or time out their device.
pub fn own_test_gpu(opts: GpuOptions) -> Option<Arc<Gpu>> {
    open_with(opts)
}

/// [`GpuOptions::from_env`], which the GPU tests honour.
pub fn env_options() -> GpuOptions {
    GpuOptions::from_env().unwrap_or_else(|e| panic!("bad GPU environment: {e}"))
}

/// A behaviour of one adapter family that tests must expect (wgpu's test harness declares
/// these as `FailureCase::adapter(..)`; here they are data, looked up by [`quirks`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quirk {
    /// The driver silently ends an invocation's loops after this many iterations in total
    /// (llvmpipe's LP_MAX_TGSI_LOOP_ITERATIONS): a kernel run without a loop budget returns
    /// partial results for long inputs instead of failing.
    LoopLimit(u64),
    /// Lanes per subgroup, which `KernelLimits::lanes` must report.
    Lanes(u32),
}

/// Known quirks, by a case-insensitive substring of the adapter name. An adapter that
/// matches no entry is expected to have none: no loop limit, and whatever lanes its
/// subgroup size gives.
pub const QUIRKS: &[(&str, Quirk)] = &[
    ("llvmpipe", Quirk::LoopLimit(65_535)),
    // lavapipe's usual 256-bit (AVX2) build: 8 f32 lanes.
    ("llvmpipe", Quirk::Lanes(8)),
    ("nvidia", Quirk::Lanes(32)),
];

/// The quirks [`QUIRKS`] lists for `gpu`'s adapter.
pub fn quirks(gpu: &Gpu) -> Vec<Quirk> {
    let name = gpu.adapter().name.to_lowercase();
    QUIRKS
        .iter()
        .filter(|(family, _)| name.contains(family))
        .map(|&(_, q)| q)
        .collect()
}

/// The adapter's silent loop limit, if [`QUIRKS`] lists one.
pub fn loop_limit(gpu: &Gpu) -> Option<u64> {
    quirks(gpu).into_iter().find_map(|q| match q {
        Quirk::LoopLimit(n) => Some(n),
        _ => None,
    })
}

/// The lanes per subgroup [`QUIRKS`] says the adapter has, if it says.
pub fn known_lanes(gpu: &Gpu) -> Option<u32> {
    quirks(gpu).into_iter().find_map(|q| match q {
        Quirk::Lanes(n) => Some(n),
        _ => None,
    })
}

/// |a − b| ≤ rel · max(|a|, |b|) + abs_floor, both infinite, or both NaN.
pub fn close(a: f32, b: f32, rel: f32, abs_floor: f32) -> bool {
    if a == b {
        return true;
    }
    if a.is_nan() && b.is_nan() {
        return true;
    }
    (a - b).abs() <= rel * a.abs().max(b.abs()) + abs_floor
}

/// `n` wrist-orientation trajectories with lengths drawn from `lens`.
pub fn quat_set(rng: &mut Rng, n: usize, lens: std::ops::RangeInclusive<usize>) -> Trajectories {
    let mut t = Trajectories::new(4).unwrap_or_else(|e| panic!("{e}"));
    for _ in 0..n {
        let len = lens.start() + rng.below(lens.end() - lens.start() + 1);
        t.push_quats(&synthetic::wrist_orientations(rng, len))
            .unwrap_or_else(|e| panic!("{e}"));
    }
    t
}

/// `n` smooth `dim`-dimensional trajectories (random walks) with lengths from `lens`.
pub fn walk_set(
    rng: &mut Rng,
    n: usize,
    dim: usize,
    lens: std::ops::RangeInclusive<usize>,
) -> Trajectories {
    let mut t = Trajectories::new(dim).unwrap_or_else(|e| panic!("{e}"));
    for _ in 0..n {
        let len = lens.start() + rng.below(lens.end() - lens.start() + 1);
        let mut x: Vec<f32> = (0..dim).map(|_| rng.range_f32(-1.0, 1.0)).collect();
        let mut v = Vec::with_capacity(len * dim);
        for _ in 0..len {
            for xi in x.iter_mut() {
                *xi += 0.1 * rng.normal() as f32;
            }
            v.extend_from_slice(&x);
        }
        t.push(&v).unwrap_or_else(|e| panic!("{e}"));
    }
    t
}

/// `n` trajectories of 7 values per frame, as retrieval with a position weight compares
/// them: a wrist orientation (unit quaternion, its sign picked freely per frame, as
/// capture systems do) then a smooth wrist position (a random walk, about ±1).
pub fn quat_tail_set(
    rng: &mut Rng,
    n: usize,
    lens: std::ops::RangeInclusive<usize>,
) -> Trajectories {
    let mut t = Trajectories::new(7).unwrap_or_else(|e| panic!("{e}"));
    for _ in 0..n {
        let len = lens.start() + rng.below(lens.end() - lens.start() + 1);
        t.push(&quat_tail_frames(rng, len))
            .unwrap_or_else(|e| panic!("{e}"));
    }
    t
}

/// The `len × 7` values of one [`quat_tail_set`] trajectory.
pub fn quat_tail_frames(rng: &mut Rng, len: usize) -> Vec<f32> {
    let quats = synthetic::wrist_orientations(rng, len);
    let mut p: Vec<f32> = (0..3).map(|_| rng.range_f32(-0.5, 0.5)).collect();
    let mut v = Vec::with_capacity(len * 7);
    for q in quats {
        for x in p.iter_mut() {
            *x += 0.05 * rng.normal() as f32;
        }
        v.extend_from_slice(&q.to_array());
        v.extend_from_slice(&p);
    }
    v
}

/// `set` with the sign of each frame's quaternion part (its first four values) flipped
/// where `flip(trajectory, frame)` says so; the tail is left alone.
pub fn flip_quaternion_parts(
    set: &Trajectories,
    flip: &mut dyn FnMut(usize, usize) -> bool,
) -> Trajectories {
    let dim = set.dim();
    let mut t = Trajectories::new(dim).unwrap_or_else(|e| panic!("{e}"));
    for i in 0..set.len() {
        let mut v = set.get(i).to_vec();
        for (f, frame) in v.chunks_exact_mut(dim).enumerate() {
            if flip(i, f) {
                frame[..4.min(dim)].iter_mut().for_each(|x| *x = -*x);
            }
        }
        t.push(&v).unwrap_or_else(|e| panic!("{e}"));
    }
    t
}
