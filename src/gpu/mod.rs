//! The GPU backend: one [`Gpu`] context, and for every kernel under `shaders/` a module
//! that uploads its inputs, dispatches it within the adapter's limits and reads it back.
pub mod class_stats;
pub mod context;
pub mod dtw;
pub mod dtw_bounds;
pub mod dtw_path;
pub mod features;
pub mod knn;
pub mod layout;

use std::sync::Arc;

pub use context::{
    chosen_adapter, list_adapters, AdapterSummary, Gpu, GpuError, GpuOptions, KernelLimits,
    LimitOverrides,
};
pub use dtw::GpuRefs;
pub use knn::{GpuPointRefs, KnnPlan};

use crate::engine::{
    check_dtw_inputs, check_knn_inputs, check_pairs, check_point_upload, check_thresholds, Backend,
    ClassStats, DtwOptions, EngineError, FeatureTable, InputError, Neighbor, Pairs, Points,
    ReferenceSet, Result, SegmentBatch, SegmentFeatures, Trajectories, WarpPath,
};
use dtw::TileKernel;

/// The GPU backend over a shared [`Gpu`].
#[derive(Clone)]
pub struct GpuBackend {
    gpu: Arc<Gpu>,
}

impl GpuBackend {
    /// Opens an adapter as `opts` say.
    pub fn open(opts: &GpuOptions) -> Result<Self, GpuError> {
        Ok(GpuBackend {
            gpu: Arc::new(Gpu::new(opts)?),
        })
    }

    /// Runs on an existing context (tests share one).
    pub fn with_gpu(gpu: Arc<Gpu>) -> Self {
        GpuBackend { gpu }
    }

    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// How a [`Backend::knn`] call of `n_queries` queries against `refs` would be cut up.
    pub fn knn_plan(&self, n_queries: usize, refs: &GpuPointRefs, k: usize) -> Result<KnnPlan> {
        knn::plan(&self.gpu, n_queries, refs, k)
    }

    fn check_owner(&self, refs: &GpuRefs) -> Result<()> {
        self.check_owner_of(refs.owner)
    }

    /// `owner` (the address of the `Gpu` a resident set was uploaded to) is this context.
    fn check_owner_of(&self, owner: usize) -> Result<()> {
        if owner != Arc::as_ptr(&self.gpu) as usize {
            return Err(EngineError::Input(InputError::Invalid {
                what: "reference set",
                detail: "was uploaded to a different GPU context".into(),
            }));
        }
        Ok(())
    }
}

impl Backend for GpuBackend {
    type Refs = GpuRefs;

    fn name(&self) -> &'static str {
        "gpu"
    }

    fn segment_features(&self, batch: &SegmentBatch<'_>) -> Result<Vec<SegmentFeatures>> {
        batch.validate()?;
        features::segment_features(&self.gpu, batch)
    }

    fn class_stats(&self, table: &FeatureTable<'_>) -> Result<ClassStats> {
        table.validate()?;
        class_stats::class_stats(&self.gpu, table)
    }

    fn upload(&self, refs: &Trajectories) -> Result<GpuRefs> {
        dtw::upload(&self.gpu, refs)
    }

    fn dtw(
        &self,
        queries: &Trajectories,
        refs: &GpuRefs,
        pairs: Pairs<'_>,
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        self.check_owner(refs)?;
        check_dtw_inputs(queries, refs)?;
        let nr = refs.len();
        match pairs {
            Pairs::Matrix => {
                let mut raw = dtw::matrix(&self.gpu, TileKernel::Dtw, queries, refs, opts)?;
                for (k, v) in raw.iter_mut().enumerate() {
                    *v = opts.finish(*v, queries.frames_of(k / nr.max(1)));
                }
                Ok(raw)
            }
            Pairs::List(list) => {
                check_pairs(list, queries.len(), nr)?;
                let raw = dtw::pair_list(&self.gpu, queries, refs, list, None, opts)?;
                Ok(list
                    .iter()
                    .zip(raw)
                    .map(|(&(q, _), c)| opts.finish(c, queries.frames_of(q as usize)))
                    .collect())
            }
        }
    }

    fn dtw_all_pairs(&self, set: &GpuRefs, opts: &DtwOptions) -> Result<Vec<f32>> {
        self.check_owner(set)?;
        dtw::all_pairs(&self.gpu, set, opts)
    }

    fn warping_paths(
        &self,
        queries: &Trajectories,
        refs: &GpuRefs,
        pairs: &[(u32, u32)],
        opts: &DtwOptions,
    ) -> Result<Vec<WarpPath>> {
        self.check_owner(refs)?;
        check_dtw_inputs(queries, refs)?;
        check_pairs(pairs, queries.len(), refs.len())?;
        dtw_path::warping_paths(&self.gpu, queries, refs, pairs, opts)
    }

    fn lower_bounds(
        &self,
        queries: &Trajectories,
        refs: &GpuRefs,
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        self.check_owner(refs)?;
        check_dtw_inputs(queries, refs)?;
        let mut lbs = dtw::matrix(&self.gpu, TileKernel::Bounds, queries, refs, opts)?;
        dtw_bounds::patch_long_bounds(&self.gpu, &mut lbs, queries, refs, opts);
        Ok(lbs)
    }

    fn dtw_bounded(
        &self,
        queries: &Trajectories,
        refs: &GpuRefs,
        pairs: &[(u32, u32)],
        thresholds: &[f32],
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        self.check_owner(refs)?;
        check_dtw_inputs(queries, refs)?;
        check_pairs(pairs, queries.len(), refs.len())?;
        check_thresholds(thresholds, queries.len())?;
        dtw::pair_list(&self.gpu, queries, refs, pairs, Some(thresholds), opts)
    }

    type PointRefs = GpuPointRefs;

    fn upload_points(&self, points: &Points, groups: &[u32]) -> Result<GpuPointRefs> {
        check_point_upload(points, groups)?;
        knn::upload(&self.gpu, points, groups)
    }

    fn knn(
        &self,
        queries: &Points,
        refs: &GpuPointRefs,
        k: usize,
        exclude: Option<&[u32]>,
    ) -> Result<Vec<Vec<Neighbor>>> {
        self.check_owner_of(refs.owner)?;
        check_knn_inputs(queries, refs, k, exclude)?;
        knn::knn(&self.gpu, queries, refs, k, exclude)
    }
}
