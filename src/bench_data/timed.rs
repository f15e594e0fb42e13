//! A backend decorator that times every call, so a benchmark pass splits into backend work
//! and the host's own work (`fmgpu bench estimate`).
use crate::engine::{
    Backend, ClassStats, DtwOptions, FeatureTable, Neighbor, Pairs, Points, PruneStats, Result,
    SegmentBatch, SegmentFeatures, TopK, Trajectories, WarpPath,
};
use serde::Serialize;
use std::time::Instant;

/// Calls and seconds of one backend entry point.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct KernelTime {
    pub calls: u64,
    pub seconds: f64,
}

/// Where a pass spends its backend time, per entry point, and the work top-k retrieval did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BackendTimes {
    pub kernels: std::collections::BTreeMap<&'static str, KernelTime>,
    pub top_k: PruneStats,
}

impl BackendTimes {
    pub fn add(&mut self, other: &BackendTimes) {
        for (name, k) in &other.kernels {
            let e = self.kernels.entry(name).or_default();
            e.calls += k.calls;
            e.seconds += k.seconds;
        }
        self.top_k.add(&other.top_k);
    }

    /// The mean of `passes` passes' worth of these totals.
    pub fn per_pass(&self, passes: usize) -> BackendTimes {
        let n = passes.max(1);
        let mut out = self.clone();
        for k in out.kernels.values_mut() {
            k.calls /= n as u64;
            k.seconds /= n as f64;
        }
        let t = &mut out.top_k;
        t.pairs /= n as u64;
        t.pruned_by_bound /= n as u64;
        t.abandoned /= n as u64;
        t.completed /= n as u64;
        t.rounds /= n as u32;
        out
    }

    pub fn seconds(&self) -> f64 {
        self.kernels.values().map(|k| k.seconds).sum()
    }
}

/// A backend that passes every call through and records its wall time, so a pass's time
/// splits into backend calls and the estimator's own host work. `top_k` goes to the
/// wrapped backend's own `top_k`, so a backend that specialises it is measured as it runs.
pub struct Timed<B> {
    inner: B,
    times: std::sync::Mutex<BackendTimes>,
}

impl<B: Backend> Timed<B> {
    pub fn new(inner: B) -> Self {
        Timed {
            inner,
            times: std::sync::Mutex::new(BackendTimes::default()),
        }
    }

    fn time<T>(&self, name: &'static str, f: impl FnOnce() -> T) -> T {
        let t = Instant::now();
        let out = f();
        let seconds = t.elapsed().as_secs_f64();
        let mut times = self.times.lock().unwrap_or_else(|p| p.into_inner());
        let k = times.kernels.entry(name).or_default();
        k.calls += 1;
        k.seconds += seconds;
        out
    }

    /// The backend being timed.
    pub fn inner(&self) -> &B {
        &self.inner
    }

    /// What was recorded since the last call.
    pub fn take(&self) -> BackendTimes {
        std::mem::take(&mut *self.times.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

impl<B: Backend> Backend for Timed<B> {
    type Refs = B::Refs;

    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn segment_features(&self, batch: &SegmentBatch<'_>) -> Result<Vec<SegmentFeatures>> {
        self.time("segment_features", || self.inner.segment_features(batch))
    }

    fn class_stats(&self, table: &FeatureTable<'_>) -> Result<ClassStats> {
        self.time("class_stats", || self.inner.class_stats(table))
    }

    fn upload(&self, refs: &Trajectories) -> Result<B::Refs> {
        self.time("upload", || self.inner.upload(refs))
    }

    fn dtw(
        &self,
        queries: &Trajectories,
        refs: &B::Refs,
        pairs: Pairs<'_>,
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        self.time("dtw", || self.inner.dtw(queries, refs, pairs, opts))
    }

    fn dtw_all_pairs(&self, set: &B::Refs, opts: &DtwOptions) -> Result<Vec<f32>> {
        self.time("dtw_all_pairs", || self.inner.dtw_all_pairs(set, opts))
    }

    fn warping_paths(
        &self,
        queries: &Trajectories,
        refs: &B::Refs,
        pairs: &[(u32, u32)],
        opts: &DtwOptions,
    ) -> Result<Vec<WarpPath>> {
        self.time("warping_paths", || {
            self.inner.warping_paths(queries, refs, pairs, opts)
        })
    }

    fn lower_bounds(
        &self,
        queries: &Trajectories,
        refs: &B::Refs,
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        self.time("lower_bounds", || {
            self.inner.lower_bounds(queries, refs, opts)
        })
    }

    fn dtw_bounded(
        &self,
        queries: &Trajectories,
        refs: &B::Refs,
        pairs: &[(u32, u32)],
        thresholds: &[f32],
        opts: &DtwOptions,
    ) -> Result<Vec<f32>> {
        self.time("dtw_bounded", || {
            self.inner
                .dtw_bounded(queries, refs, pairs, thresholds, opts)
        })
    }

    fn top_k(
        &self,
        queries: &Trajectories,
        refs: &B::Refs,
        k: usize,
        opts: &DtwOptions,
    ) -> Result<TopK> {
        let out = self.time("top_k", || self.inner.top_k(queries, refs, k, opts))?;
        self.record_search(&out);
        Ok(out)
    }

    fn top_k_where(
        &self,
        queries: &Trajectories,
        refs: &B::Refs,
        k: usize,
        opts: &DtwOptions,
        allowed: &(dyn Fn(usize, usize) -> bool + Sync),
    ) -> Result<TopK> {
        let out = self.time("top_k", || {
            self.inner.top_k_where(queries, refs, k, opts, allowed)
        })?;
        self.record_search(&out);
        Ok(out)
    }

    type PointRefs = B::PointRefs;

    fn upload_points(&self, points: &Points, groups: &[u32]) -> Result<B::PointRefs> {
        self.time("upload_points", || self.inner.upload_points(points, groups))
    }

    fn knn(
        &self,
        queries: &Points,
        refs: &B::PointRefs,
        k: usize,
        exclude: Option<&[u32]>,
    ) -> Result<Vec<Vec<Neighbor>>> {
        self.time("knn", || self.inner.knn(queries, refs, k, exclude))
    }
}

impl<B> Timed<B> {
    fn record_search(&self, out: &TopK) {
        let mut times = self.times.lock().unwrap_or_else(|p| p.into_inner());
        times.top_k.add(&out.stats);
    }
}
