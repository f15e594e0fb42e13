//! A backend chosen at run time: [`BackendChoice`] (what `--backend` asks for), and
//! [`AnyBackend`], which opens the GPU or the CPU backend and forwards every [`Backend`]
//! call to it. It sits above `gpu` and `cpu`, so `engine` needs neither.
//!
//! ```
//! use fmgpu::backend::{AnyBackend, BackendChoice};
//! use fmgpu::engine::{Backend, DtwOptions, Trajectories};
//! use fmgpu::gpu::GpuOptions;
//! # fn main() -> Result<(), fmgpu::engine::EngineError> {
//! // `Cpu` never touches wgpu; `Auto` takes any adapter and falls back to the CPU.
//! let (backend, warning) = AnyBackend::open(BackendChoice::Cpu, &GpuOptions::default())?;
//! assert_eq!((backend.name(), warning), ("cpu", None));
//! let refs = backend.upload(&Trajectories::from_slices(1, [&[0.0f32, 2.0][..]])?)?;
//! let query = Trajectories::from_slices(1, [&[0.0f32, 1.0, 2.0][..]])?;
//! assert_eq!(backend.top_k(&query, &refs, 1, &DtwOptions::new())?.neighbors[0][0].index, 0);
//! # Ok(())
//! # }
//! ```
use std::fmt;
use std::str::FromStr;

use crate::cpu::{CpuBackend, CpuPointRefs, CpuRefs};
use crate::engine::{
    Backend, ClassStats, DtwOptions, EngineError, FeatureTable, Neighbor, Pairs, PointSet, Points,
    ReferenceSet, Result, SegmentBatch, SegmentFeatures, Trajectories, WarpPath,
};
use crate::gpu::{GpuBackend, GpuOptions, GpuPointRefs, GpuRefs};

/// What `--backend` asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BackendChoice {
    /// Any GPU adapter (lavapipe included); the CPU backend if there is none.
    #[default]
    Auto,
    /// A GPU adapter or an error.
    Gpu,
    /// The CPU backend; wgpu is never touched.
    Cpu,
}

impl FromStr for BackendChoice {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(BackendChoice::Auto),
            "gpu" => Ok(BackendChoice::Gpu),
            "cpu" => Ok(BackendChoice::Cpu),
            other => Err(format!(
                "unknown backend {other:?} (expected auto, gpu or cpu)"
            )),
        }
    }
}

impl fmt::Display for BackendChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            BackendChoice::Auto => "auto",
            BackendChoice::Gpu => "gpu",
            BackendChoice::Cpu => "cpu",
        })
    }
}

/// A backend chosen at run time.
pub enum AnyBackend {
    Gpu(GpuBackend),
    Cpu(CpuBackend),
}

/// A reference set resident on whichever backend uploaded it.
pub enum AnyRefs {
    Gpu(GpuRefs),
    Cpu(CpuRefs),
}

impl ReferenceSet for AnyRefs {
    fn len(&self) -> usize {
        match self {
            AnyRefs::Gpu(r) => r.len(),
            AnyRefs::Cpu(r) => r.len(),
        }
    }

    fn dim(&self) -> usize {
        match self {
            AnyRefs::Gpu(r) => r.dim(),
            AnyRefs::Cpu(r) => r.dim(),
        }
    }

    fn frames_of(&self, i: usize) -> usize {
        match self {
            AnyRefs::Gpu(r) => r.frames_of(i),
            AnyRefs::Cpu(r) => r.frames_of(i),
        }
    }
}

/// A point set resident on whichever backend uploaded it.
pub enum AnyPointRefs {
    Gpu(GpuPointRefs),
    Cpu(CpuPointRefs),
}

impl PointSet for AnyPointRefs {
    fn len(&self) -> usize {
        match self {
            AnyPointRefs::Gpu(r) => r.len(),
            AnyPointRefs::Cpu(r) => r.len(),
        }
    }

    fn dim(&self) -> usize {
        match self {
            AnyPointRefs::Gpu(r) => r.dim(),
            AnyPointRefs::Cpu(r) => r.dim(),
        }
    }
}

impl AnyBackend {
    /// Opens the backend `choice` asks for. `Auto` takes the CPU backend when there is no
    /// usable adapter, or when the adapter wgpu would use is a software one (lavapipe,
    /// llvmpipe, WARP: it runs the kernels on the same CPU cores, with a driver's overhead;
    /// `eval` on datasets_mini took 9 s there against 2.6 s on the CPU backend); the
    /// second value then says which and why, in one line.
    pub fn open(choice: BackendChoice, opts: &GpuOptions) -> Result<(AnyBackend, Option<String>)> {
        let cpu = || AnyBackend::Cpu(CpuBackend::new());
        match choice {
            BackendChoice::Cpu => Ok((cpu(), None)),
            BackendChoice::Gpu => Ok((AnyBackend::Gpu(GpuBackend::open(opts)?), None)),
            BackendChoice::Auto => match crate::gpu::chosen_adapter(opts) {
                Ok(a) if a.device_type == "Cpu" => Ok((
                    cpu(),
                    Some(format!(
                        "the only GPU adapter is {} (software, on the CPU); using the CPU \
                         backend, which is faster there (--backend gpu uses the adapter)",
                        a.name
                    )),
                )),
                _ => match GpuBackend::open(opts) {
                    Ok(g) => Ok((AnyBackend::Gpu(g), None)),
                    Err(e) => Ok((
                        cpu(),
                        Some(format!("no usable GPU ({e}); using the CPU backend")),
                    )),
                },
            },
        }
    }

    pub fn as_gpu(&self) -> Option<&GpuBackend> {
        match self {
            AnyBackend::Gpu(g) => Some(g),
            AnyBackend::Cpu(_) => None,
        }
    }
}

fn mismatch(uploaded: &'static str, used: &'static str) -> EngineError {
    EngineError::BackendMismatch { uploaded, used }
}

/// Forwards a call to the backend that matches the reference set.
macro_rules! with_refs {
    ($self:expr, $refs:expr, |$b:ident, $r:ident| $body:expr) => {
        match ($self, $refs) {
            (AnyBackend::Gpu($b), AnyRefs::Gpu($r)) => $body,
            (AnyBackend::Cpu($b), AnyRefs::Cpu($r)) => $body,
            (AnyBackend::Gpu(_), AnyRefs::Cpu(_)) => Err(mismatch("cpu", "gpu")),
            (AnyBackend::Cpu(_), AnyRefs::Gpu(_)) => Err(mismatch("gpu", "cpu")),
        }
    };
}

impl Backend for AnyBackend {
    type Refs = AnyRefs;

    fn name(&self) -> &'static str {
        match self {
            AnyBackend::Gpu(b) => b.name(),
            AnyBackend::Cpu(b) => b.name(),
        }
    }

    fn segment_features(&self, batch: &SegmentBatch<'_>) -> Result<Vec<SegmentFeatures>> {
        match self {
            AnyBackend::Gpu(b) => b.segment_features(batch),
            AnyBackend::Cpu(b) => b.segment_features(batch),
        }
    }

    fn class_stats(&self, table: &FeatureTable<'_>) -> Result<ClassStats> {
        match self {
            AnyBackend::Gpu(b) => b.class_stats(table),
            AnyBackend::Cpu(b) => b.class_stats(table),
        }
    }

    fn upload(&self, refs: &Trajectories) -> Result<AnyRefs> {
        match self {
            AnyBackend::Gpu(b) => b.upload(refs).map(AnyRefs::Gpu),
            AnyBackend::Cpu(b) => b.upload(refs).map(AnyRefs::Cpu),
        }
    }

    fn dtw(
        &self,
        queries: &Trajectories,
        refs: &AnyRefs,
        pairs: Pairs<'_>,
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        with_refs!(self, refs, |b, r| b.dtw(queries, r, pairs, opts))
    }

    fn dtw_all_pairs(&self, set: &AnyRefs, opts: &DtwOptions) -> Result<Vec<f32>> {
        with_refs!(self, set, |b, r| b.dtw_all_pairs(r, opts))
    }

    fn warping_paths(
        &self,
        queries: &Trajectories,
        refs: &AnyRefs,
        pairs: &[(u32, u32)],
        opts: &DtwOptions,
    ) -> Result<Vec<WarpPath>> {
        with_refs!(self, refs, |b, r| b.warping_paths(queries, r, pairs, opts))
    }

    fn lower_bounds(
        &self,
        queries: &Trajectories,
        refs: &AnyRefs,
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        with_refs!(self, refs, |b, r| b.lower_bounds(queries, r, opts))
    }

    fn dtw_bounded(
        &self,
        queries: &Trajectories,
        refs: &AnyRefs,
        pairs: &[(u32, u32)],
        thresholds: &[f32],
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        with_refs!(self, refs, |b, r| b
            .dtw_bounded(queries, r, pairs, thresholds, opts))
    }

    type PointRefs = AnyPointRefs;

    fn upload_points(&self, points: &Points, groups: &[u32]) -> Result<AnyPointRefs> {
        match self {
            AnyBackend::Gpu(b) => b.upload_points(points, groups).map(AnyPointRefs::Gpu),
            AnyBackend::Cpu(b) => b.upload_points(points, groups).map(AnyPointRefs::Cpu),
        }
    }

    fn knn(
        &self,
        queries: &Points,
        refs: &AnyPointRefs,
        k: usize,
        exclude: Option<&[u32]>,
    ) -> Result<Vec<Vec<Neighbor>>> {
        match (self, refs) {
            (AnyBackend::Gpu(b), AnyPointRefs::Gpu(r)) => b.knn(queries, r, k, exclude),
            (AnyBackend::Cpu(b), AnyPointRefs::Cpu(r)) => b.knn(queries, r, k, exclude),
            (AnyBackend::Gpu(_), AnyPointRefs::Cpu(_)) => Err(mismatch("cpu", "gpu")),
            (AnyBackend::Cpu(_), AnyPointRefs::Gpu(_)) => Err(mismatch("gpu", "cpu")),
        }
    }
}
