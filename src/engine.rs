//! The compute engine seen from the host logic: the [`Backend`] trait that the GPU
//! (`gpu::GpuBackend`) and the CPU (`cpu::CpuBackend`) both implement, the plain data it
//! takes and returns, the errors, and what both backends share: the input checks, the
//! kernels' layout constants and the lower bound ([`bounds`]). It imports neither backend
//! (`backend::AnyBackend` chooses one at run time) and names no wgpu type.
//!
//! ```
//! use fmgpu::cpu::CpuBackend;
//! use fmgpu::engine::{Backend, DtwOptions, Pairs, Trajectories};
//! # fn main() -> Result<(), fmgpu::engine::EngineError> {
//! let backend = CpuBackend::new();
//! let library = Trajectories::from_slices(1, [&[0.0f32, 2.0][..], &[0.0, 1.0, 2.0]])?;
//! let refs = backend.upload(&library)?; // resident: reused by every later query
//! let query = Trajectories::from_slices(1, [&[0.0f32, 1.0, 2.0][..]])?;
//! let d = backend.dtw(&query, &refs, Pairs::Matrix, &DtwOptions::new())?;
//! assert_eq!(d, vec![1.0, 0.0]);
//! let nearest = backend.top_k(&query, &refs, 1, &DtwOptions::new())?;
//! assert_eq!(nearest.neighbors[0][0].index, 1);
//! let path = backend.warping_paths(&query, &refs, &[(0, 0)], &DtwOptions::new())?;
//! assert_eq!(path[0].cells, vec![(0, 0), (1, 0), (2, 1)]);
//! # Ok(())
//! # }
//! ```
pub mod bounds;

use glam::{Quat, Vec3};

pub use bounds::ENVELOPE_BLOCK;

/// Reference rows per stripe of the DTW kernel (`S` in shaders/dtw.wgsl): the CPU mirror
/// sweeps the same stripes, and the GPU host sizes its loop budget and lane state by it.
pub const STRIPE: usize = 16;

/// Lanes of one class-statistics reduction (`STATS_WG` in shaders/class_stats.wgsl): the
/// CPU mirror sums in the same lane-strided order.
pub const STATS_LANES: usize = 64;

/// Bad input, detected before any work is done.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    #[error("{what}: {detail}")]
    Invalid { what: &'static str, detail: String },
    #[error("{what} holds a non-finite value at index {index}")]
    NonFinite { what: &'static str, index: usize },
    #[error("trajectory {index} of the {set} set is empty; DTW needs at least one frame")]
    EmptyTrajectory { set: &'static str, index: usize },
    #[error("queries have {query} dimensions per frame but the references have {reference}")]
    DimensionMismatch { query: usize, reference: usize },
    #[error("{what} index {index} is out of range (there are {len})")]
    OutOfRange {
        what: &'static str,
        index: usize,
        len: usize,
    },
}

/// Any failure of a [`Backend`] call.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error(transparent)]
    Input(#[from] InputError),
    #[error(transparent)]
    Gpu(#[from] GpuError),
    #[error("a reference set uploaded to the {uploaded} backend was used with the {used} backend")]
    BackendMismatch {
        uploaded: &'static str,
        used: &'static str,
    },
}

pub type Result<T, E = EngineError> = std::result::Result<T, E>;

/// Everything that can go wrong on the GPU side, with enough context to act on. Defined
/// here, free of wgpu types, so that [`EngineError`] can carry it without `engine`
/// depending on the GPU backend (which re-exports it as `gpu::GpuError`).
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("{}", no_adapter_message(.wanted, .backends, .found))]
    NoAdapter {
        /// The `WGPU_ADAPTER_NAME` (or option) substring that nothing matched, if any.
        wanted: Option<String>,
        /// The backends that were searched, as wgpu names them.
        backends: String,
        /// Every adapter found, described as "name (backend, device type)".
        found: Vec<String>,
    },
    #[error("could not open a device on adapter {adapter:?}: {message}")]
    RequestDevice { adapter: String, message: String },
    #[error("GPU validation error while {context}: {message}")]
    Validation { context: String, message: String },
    #[error("GPU out of memory while {context}: {message}")]
    OutOfMemory { context: String, message: String },
    #[error("GPU internal error while {context}: {message}")]
    Internal { context: String, message: String },
    #[error("the GPU device was lost ({reason}); recreate the context")]
    DeviceLost { reason: String },
    #[error(
        "GPU work did not finish within {seconds:.0} s while {context} \
         (slow adapter? raise FMGPU_GPU_TIMEOUT_S)"
    )]
    Timeout { context: String, seconds: f64 },
    #[error("reading GPU results back failed while {context}: {message}")]
    Readback { context: String, message: String },
    #[error("{what} needs {needed} bytes, more than the adapter's {limit_name} ({limit} bytes)")]
    TooLarge {
        what: String,
        needed: u64,
        limit_name: &'static str,
        limit: u64,
    },
    #[error("invalid GPU option {name}={value:?}: {why}")]
    BadOption {
        name: &'static str,
        value: String,
        why: &'static str,
    },
}

fn no_adapter_message(wanted: &Option<String>, backends: &str, found: &[String]) -> String {
    let mut s = match wanted {
        Some(w) => {
            format!("no GPU adapter matches {w:?} (WGPU_ADAPTER_NAME) on backends {backends}")
        }
        None => format!("no GPU adapter found on backends {backends}"),
    };
    if found.is_empty() {
        s.push_str("; none were found at all (on Debian/Ubuntu, `apt-get install mesa-vulkan-drivers` provides lavapipe)");
    } else {
        s.push_str("; found: ");
        s.push_str(&found.join(", "));
    }
    s
}

fn invalid(what: &'static str, detail: impl Into<String>) -> EngineError {
    EngineError::Input(InputError::Invalid {
        what,
        detail: detail.into(),
    })
}

fn check_finite(what: &'static str, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(InputError::NonFinite { what, index }.into()),
        None => Ok(()),
    }
}

// ---------------------------------------------------------------------------------------
// Segment features

/// A run of frames `start .. start + len` in a packed batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct FrameRange {
    pub start: u32,
    pub len: u32,
}

/// A packed, ragged batch of segments: one wrist position and one unit quaternion (glam's
/// xyzw order) per frame, and the frame range of each segment.
#[derive(Clone, Copy, Debug)]
pub struct SegmentBatch<'a> {
    pub positions: &'a [Vec3],
    pub rotations: &'a [Quat],
    pub segments: &'a [FrameRange],
    /// Frames per second, to turn per-frame differences into per-second rates.
    pub fps: f32,
}

impl SegmentBatch<'_> {
    /// Checks lengths, ranges, finiteness and the frame rate.
    pub fn validate(&self) -> Result<()> {
        if self.positions.len() != self.rotations.len() {
            return Err(invalid(
                "segment batch",
                format!(
                    "{} positions but {} rotations",
                    self.positions.len(),
                    self.rotations.len()
                ),
            ));
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(invalid(
                "segment batch",
                format!("frame rate must be positive, got {}", self.fps),
            ));
        }
        let frames = self.positions.len() as u64;
        for (i, s) in self.segments.iter().enumerate() {
            if s.start as u64 + s.len as u64 > frames {
                return Err(invalid(
                    "segment batch",
                    format!(
                        "segment {i} covers frames {}..{} but the batch has {frames}",
                        s.start,
                        s.start as u64 + s.len as u64
                    ),
                ));
            }
        }
        check_finite("segment positions", bytemuck::cast_slice(self.positions))?;
        check_finite("segment rotations", bytemuck::cast_slice(self.rotations))?;
        Ok(())
    }
}

/// The six wrist features of one segment (METHOD.md §3), in units per second.
///
/// With `n` frames, `p` positions, `q` rotations and `r_t = q_t q_{t-1}^{-1}`:
/// - `distance` = Σ_{t=1}^{n-1} |p_t − p_{t−1}|
/// - `mean_orientation`: every `q_t` flipped into the hemisphere of `q_0`, summed and
///   normalised (`q_0` if the sum vanishes; identity for an empty segment)
/// - `mean_speed` = mean_{t=1}^{n-1} |p_t − p_{t−1}|·fps (0 if n < 2)
/// - `mean_angular_speed` = mean_{t=1}^{n-1} angle(r_t)·fps with
///   angle(r) = 2·atan2(|r.xyz|, |r.w|) (0 if n < 2)
/// - `mean_acceleration` = mean_{t=1}^{n-2} |p_{t+1} − 2p_t + p_{t−1}|·fps² (0 if n < 3)
/// - `mean_angular_acceleration` = mean_{t=2}^{n-1} |ω_t − ω_{t−1}|·fps, where
///   ω_t = axis(r_t)·angle(r_t)·fps with r_t flipped to w ≥ 0 — the n − 2 differences of
///   consecutive angular velocities (0 if n < 3)
///
/// Input quaternions are normalised before use.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentFeatures {
    pub distance: f32,
    pub mean_orientation: Quat,
    pub mean_speed: f32,
    pub mean_angular_speed: f32,
    pub mean_acceleration: f32,
    pub mean_angular_acceleration: f32,
}

// ---------------------------------------------------------------------------------------
// Class statistics

/// N rows of F features with a class id per row, for [`Backend::class_stats`].
#[derive(Clone, Copy, Debug)]
pub struct FeatureTable<'a> {
    /// Row-major, `classes.len() × n_features` values.
    pub values: &'a [f32],
    pub n_features: usize,
    pub classes: &'a [u32],
    pub n_classes: usize,
}

impl FeatureTable<'_> {
    pub fn n_rows(&self) -> usize {
        self.classes.len()
    }

    pub fn validate(&self) -> Result<()> {
        let rows = self.classes.len();
        let need = rows
            .checked_mul(self.n_features)
            .ok_or_else(|| invalid("feature table", "rows × features overflows"))?;
        if self.values.len() != need {
            return Err(invalid(
                "feature table",
                format!(
                    "{} values for {rows} rows of {} features (need {need})",
                    self.values.len(),
                    self.n_features
                ),
            ));
        }
        if let Some((index, &c)) = self
            .classes
            .iter()
            .enumerate()
            .find(|(_, &c)| c as usize >= self.n_classes)
        {
            return Err(invalid(
                "feature table",
                format!(
                    "row {index} has class {c} but there are {} classes",
                    self.n_classes
                ),
            ));
        }
        check_finite("feature table values", self.values)
    }

    /// Row indices grouped by class (stable), with each class's `(start, count)` in that
    /// order: what the reduction kernel walks. Rows with an out-of-range class (which
    /// [`FeatureTable::validate`] rejects) are left out.
    pub fn class_order(&self) -> (Vec<u32>, Vec<(u32, u32)>) {
        let mut counts = vec![0u32; self.n_classes];
        for &c in self.classes {
            if let Some(n) = counts.get_mut(c as usize) {
                *n += 1;
            }
        }
        let mut ranges = Vec::with_capacity(self.n_classes);
        let mut start = 0u32;
        for &c in &counts {
            ranges.push((start, c));
            start += c;
        }
        let mut fill: Vec<u32> = ranges.iter().map(|r| r.0).collect();
        let mut order = vec![0u32; start as usize];
        for (row, &c) in self.classes.iter().enumerate() {
            if let Some(f) = fill.get_mut(c as usize) {
                order[*f as usize] = row as u32;
                *f += 1;
            }
        }
        (order, ranges)
    }
}

/// Per (class, feature): count, mean and population standard deviation
/// sqrt(Σ(f − μ)²/N), computed in two passes. An empty class has count 0, mean 0, std 0.
#[derive(Clone, Debug, PartialEq)]
pub struct ClassStats {
    pub n_classes: usize,
    pub n_features: usize,
    /// Rows per class.
    pub count: Vec<u32>,
    /// `n_classes × n_features`, row-major by class.
    pub mean: Vec<f32>,
    /// `n_classes × n_features`, row-major by class.
    pub std: Vec<f32>,
}

impl ClassStats {
    pub fn mean(&self, class: usize, feature: usize) -> Option<f32> {
        self.mean.get(class * self.n_features + feature).copied()
    }

    pub fn std(&self, class: usize, feature: usize) -> Option<f32> {
        self.std.get(class * self.n_features + feature).copied()
    }
}

// ---------------------------------------------------------------------------------------
// Trajectories and DTW

/// A ragged set of trajectories with `dim` values per frame, stored frame after frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectories {
    dim: usize,
    data: Vec<f32>,
    /// Frame offsets; trajectory `i` is frames `offsets[i] .. offsets[i + 1]`.
    offsets: Vec<usize>,
}

/// The largest frame dimension the kernels are compiled for.
pub const MAX_DIM: usize = 16;

impl Trajectories {
    /// An empty set of `dim`-dimensional trajectories (1 ≤ dim ≤ [`MAX_DIM`]).
    pub fn new(dim: usize) -> Result<Self> {
        if dim == 0 || dim > MAX_DIM {
            return Err(invalid(
                "trajectories",
                format!("frame dimension must be 1..={MAX_DIM}, got {dim}"),
            ));
        }
        Ok(Trajectories {
            dim,
            data: Vec::new(),
            offsets: vec![0],
        })
    }

    /// Appends one trajectory given as `frames × dim` values.
    pub fn push(&mut self, frames: &[f32]) -> Result<()> {
        if !frames.len().is_multiple_of(self.dim) {
            return Err(invalid(
                "trajectories",
                format!(
                    "{} values is not a whole number of {}-dimensional frames",
                    frames.len(),
                    self.dim
                ),
            ));
        }
        check_finite("trajectory values", frames)?;
        self.data.extend_from_slice(frames);
        self.offsets.push(self.data.len() / self.dim);
        Ok(())
    }

    /// Appends one trajectory of unit quaternions (dim must be 4).
    pub fn push_quats(&mut self, frames: &[Quat]) -> Result<()> {
        if self.dim != 4 {
            return Err(invalid(
                "trajectories",
                format!("quaternion frames need dim 4, the set has {}", self.dim),
            ));
        }
        self.push(bytemuck::cast_slice(frames))
    }

    /// Builds a set from an iterator of `frames × dim` slices.
    pub fn from_slices<'a>(dim: usize, items: impl IntoIterator<Item = &'a [f32]>) -> Result<Self> {
        let mut t = Trajectories::new(dim)?;
        for s in items {
            t.push(s)?;
        }
        Ok(t)
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Frames of trajectory `i`.
    pub fn frames_of(&self, i: usize) -> usize {
        match (self.offsets.get(i), self.offsets.get(i + 1)) {
            (Some(a), Some(b)) => b - a,
            _ => 0,
        }
    }

    /// The `frames × dim` values of trajectory `i` (empty if out of range).
    pub fn get(&self, i: usize) -> &[f32] {
        match (self.offsets.get(i), self.offsets.get(i + 1)) {
            (Some(&a), Some(&b)) => &self.data[a * self.dim..b * self.dim],
            _ => &[],
        }
    }

    /// Every trajectory's frame count.
    pub fn lengths(&self) -> Vec<u32> {
        self.offsets
            .windows(2)
            .map(|w| (w[1] - w[0]) as u32)
            .collect()
    }

    /// All values, trajectory after trajectory.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    pub fn offsets(&self) -> &[usize] {
        &self.offsets
    }

    pub fn total_frames(&self) -> usize {
        self.offsets.last().copied().unwrap_or(0)
    }

    /// Fails on the first empty trajectory (DTW is undefined for it).
    pub fn check_nonempty(&self, set: &'static str) -> Result<()> {
        match (0..self.len()).find(|&i| self.frames_of(i) == 0) {
            Some(index) => Err(InputError::EmptyTrajectory { set, index }.into()),
            None => Ok(()),
        }
    }
}

/// Values per frame that [`FrameCost::Quaternion`] compares up to sign (a unit quaternion).
pub const QUATERNION_VALUES: usize = 4;

/// The per-frame cost DTW accumulates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize)]
pub enum FrameCost {
    /// Σ_d (a_d − b_d)².
    #[default]
    SquaredEuclidean,
    /// The first [`QUATERNION_VALUES`] values are a unit quaternion compared up to sign (q
    /// and −q are one rotation), the rest plainly: min(|a_q − b_q|², |a_q + b_q|²) +
    /// |a_t − b_t|², where `_q` is the first four values and `_t` the tail (empty for
    /// orientation-only frames; e.g. a scaled wrist position).
    Quaternion,
}

impl FrameCost {
    /// The cost between frames `a` and `b` (of equal length). The DTW tile kernels inline a
    /// fixed-width copy of the same sums for speed (`cpu::dtw::frame_cost`); this one
    /// serves the warping paths and the lower bounds.
    pub fn between(self, a: &[f32], b: &[f32]) -> f32 {
        let squared = |a: &[f32], b: &[f32]| {
            a.iter().zip(b).fold(0.0f32, |s, (x, y)| {
                let e = x - y;
                s + e * e
            })
        };
        match self {
            FrameCost::SquaredEuclidean => squared(a, b),
            FrameCost::Quaternion => {
                let q = QUATERNION_VALUES.min(a.len()).min(b.len());
                let (mut sm, mut sp) = (0.0f32, 0.0f32);
                for (x, y) in a[..q].iter().zip(&b[..q]) {
                    let e = x - y;
                    let f = x + y;
                    sm += e * e;
                    sp += f * f;
                }
                sm.min(sp) + squared(&a[q..], &b[q..])
            }
        }
    }
}

/// DTW settings (builder style: `DtwOptions::new().cost(..).band(..).normalize(true)`).
///
/// Step pattern (i−1, j), (i, j−1), (i−1, j−1), each cell's cost added once, so
/// DTW(a, b) = min over warping paths of the summed frame costs.
///
/// Band: with half-width `w`, a query of `n` and a reference of `m` frames, cell (i, j) is
/// allowed when |i − j| ≤ max(w, |n − m|). The widening by |n − m| guarantees that a path
/// from (0, 0) to (n − 1, m − 1) exists and keeps the band symmetric in the two sequences.
///
/// Normalisation (the paper's Eq. 10): the distance is divided by the query's frame count.
#[derive(Clone, Copy, Debug, PartialEq, Default, serde::Serialize)]
pub struct DtwOptions {
    pub cost: FrameCost,
    pub band: Option<u32>,
    pub normalize: bool,
}

impl DtwOptions {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn cost(mut self, cost: FrameCost) -> Self {
        self.cost = cost;
        self
    }

    pub fn band(mut self, half_width: u32) -> Self {
        self.band = Some(half_width);
        self
    }

    pub fn no_band(mut self) -> Self {
        self.band = None;
        self
    }

    pub fn normalize(mut self, on: bool) -> Self {
        self.normalize = on;
        self
    }

    /// The band half-width actually used for an `n × m` pair (`None`: unbanded).
    pub fn effective_band(&self, n: usize, m: usize) -> Option<usize> {
        self.band.map(|w| (w as usize).max(n.abs_diff(m)))
    }

    /// Turns a raw accumulated cost into the reported distance.
    pub fn finish(&self, raw: f32, query_frames: usize) -> f32 {
        if self.normalize && query_frames > 0 {
            raw / query_frames as f32
        } else {
            raw
        }
    }
}

/// Which (query, reference) pairs [`Backend::dtw`] computes.
#[derive(Clone, Copy, Debug)]
pub enum Pairs<'a> {
    /// Every query against every reference: a Q × R row-major matrix.
    Matrix,
    /// These (query, reference) pairs, results in the same order.
    List(&'a [(u32, u32)]),
}

/// A warping path from (0, 0) to (n − 1, m − 1) as (query frame, reference frame) cells.
///
/// Backtracking from the end takes the predecessor with the smallest accumulated cost;
/// ties prefer the diagonal (i−1, j−1), then (i−1, j), then (i, j−1). Both backends use
/// this rule, so they return the same path.
#[derive(Clone, Debug, PartialEq)]
pub struct WarpPath {
    pub cells: Vec<(u32, u32)>,
    /// The pair's distance (normalised if the options say so).
    pub distance: f32,
}

/// One retrieved reference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbor {
    pub index: u32,
    pub distance: f32,
}

/// How much work top-k retrieval avoided.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct PruneStats {
    /// Query × reference pairs in the problem.
    pub pairs: u64,
    /// Pairs never warped because their lower bound exceeded the k-th best so far.
    pub pruned_by_bound: u64,
    /// Pairs whose warping stopped early (every path already cost more than the k-th best).
    pub abandoned: u64,
    /// Pairs warped to the end.
    pub completed: u64,
    /// Batches sent to the backend.
    pub rounds: u32,
}

impl PruneStats {
    /// Adds another search's counts to these.
    pub fn add(&mut self, other: &PruneStats) {
        self.pairs += other.pairs;
        self.pruned_by_bound += other.pruned_by_bound;
        self.abandoned += other.abandoned;
        self.completed += other.completed;
        self.rounds += other.rounds;
    }
}

/// The k nearest references of every query, nearest first (ties by reference index).
#[derive(Clone, Debug, PartialEq)]
pub struct TopK {
    pub neighbors: Vec<Vec<Neighbor>>,
    pub stats: PruneStats,
}

/// What a resident (uploaded) reference set can say about itself.
pub trait ReferenceSet: Send + Sync {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn dim(&self) -> usize;
    /// Frame count of reference `i` (original order).
    fn frames_of(&self, i: usize) -> usize;
}

/// Relative margin that covers float rounding in the comparison "lower bound > best so
/// far" for an `n × m` pair: both sides are sums of at most n + m non-negative terms.
pub fn bound_margin(n: usize, m: usize) -> f32 {
    1.0 + 4.0 * (n + m) as f32 * f32::EPSILON
}

// ---------------------------------------------------------------------------------------
// k nearest neighbours over feature vectors

/// The largest point dimension the k-NN kernel is compiled for: a query lives in one
/// invocation's private array of `MAX_POINT_DIM / 4` vec4s, and a reference tile of
/// `TILE_VEC4S` vec4s in workgroup memory holds 24 such points (shaders/knn.wgsl). The
/// feature windows the estimator builds have 24–96 values.
pub const MAX_POINT_DIM: usize = 128;

/// The most neighbours one k-NN query may ask for: each invocation keeps its k best in a
/// private max-heap of `MAX_KNN_K` entries (registers or local memory), and the kernel's
/// state holds k entries per query and slice. Neighbour averaging uses k ≈ 5–50.
pub const MAX_KNN_K: usize = 64;

/// The index of an empty heap slot (`NONE` in knn.wgsl): both backends' heaps start so.
pub const KNN_NONE: u32 = u32::MAX;

/// References per candidate mask (`SUB` in knn.wgsl), in the GPU kernel's inner loop.
pub const KNN_SUB: usize = 32;

/// Points padded with zeros to whole vec4s, as both backends store them: zeros add
/// nothing to a squared difference, so the distance is that of the original values.
pub fn padded_rows(points: &Points) -> (usize, Vec<[f32; 4]>) {
    let dim = points.dim();
    let d4 = dim.div_ceil(4);
    let mut rows = vec![[0.0f32; 4]; points.len() * d4];
    for (i, out) in rows.chunks_exact_mut(d4.max(1)).enumerate() {
        for (x, &v) in points.row(i).iter().enumerate() {
            out[x / 4][x % 4] = v;
        }
    }
    (d4, rows)
}

/// The `k` first of a query's heap entries (several slices' worth), nearest first, ties
/// by index, empty slots dropped.
pub fn merge_best(entries: impl IntoIterator<Item = (f32, u32)>, k: usize) -> Vec<Neighbor> {
    let mut all: Vec<(f32, u32)> = entries.into_iter().filter(|e| e.1 != KNN_NONE).collect();
    all.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    all.truncate(k);
    all.into_iter()
        .map(|(distance, index)| Neighbor { index, distance })
        .collect()
}

/// `len` points of `dim` values each, row-major (1 ≤ dim ≤ [`MAX_POINT_DIM`]; every value
/// finite).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Points {
    dim: usize,
    data: Vec<f32>,
}

impl Points {
    /// An empty set of `dim`-dimensional points.
    pub fn new(dim: usize) -> Result<Self> {
        if dim == 0 || dim > MAX_POINT_DIM {
            return Err(invalid(
                "points",
                format!("point dimension must be 1..={MAX_POINT_DIM}, got {dim}"),
            ));
        }
        Ok(Points {
            dim,
            data: Vec::new(),
        })
    }

    /// Appends one point of `dim` values.
    pub fn push(&mut self, point: &[f32]) -> Result<()> {
        if point.len() != self.dim {
            return Err(invalid(
                "points",
                format!(
                    "point {} has {} values, the set has {} per point",
                    self.len(),
                    point.len(),
                    self.dim
                ),
            ));
        }
        check_finite_rows("points", point, self.dim, self.len())?;
        self.data.extend_from_slice(point);
        Ok(())
    }

    /// Takes `data.len() / dim` points stored row-major.
    pub fn from_vec(dim: usize, data: Vec<f32>) -> Result<Self> {
        let empty = Points::new(dim)?;
        if !data.len().is_multiple_of(dim) {
            return Err(invalid(
                "points",
                format!(
                    "{} values is not a whole number of {dim}-dimensional points",
                    data.len()
                ),
            ));
        }
        check_finite_rows("points", &data, dim, 0)?;
        Ok(Points { data, ..empty })
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn len(&self) -> usize {
        self.data.len() / self.dim.max(1)
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The `dim` values of point `i` (empty if out of range).
    pub fn row(&self, i: usize) -> &[f32] {
        self.data
            .get(i * self.dim..(i + 1) * self.dim)
            .unwrap_or(&[])
    }

    /// All values, point after point.
    pub fn data(&self) -> &[f32] {
        &self.data
    }
}

/// Fails on the first non-finite value, naming its point (`first` is the index of the
/// first row given) and position.
fn check_finite_rows(what: &'static str, values: &[f32], dim: usize, first: usize) -> Result<()> {
    // The common case in one branch-free pass; the first bad value is looked for only then.
    if values.iter().fold(true, |ok, v| ok & v.is_finite()) {
        return Ok(());
    }
    match values.iter().position(|v| !v.is_finite()) {
        Some(at) => Err(invalid(
            what,
            format!(
                "value {} of point {} is {} (values must be finite)",
                at % dim,
                first + at / dim,
                values[at]
            ),
        )),
        None => Ok(()),
    }
}

/// What a resident (uploaded) point set can say about itself.
pub trait PointSet: Send + Sync {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn dim(&self) -> usize;
}

/// Checks shared by both backends' k-NN entry points: matching dimensions, k in
/// 1..=[`MAX_KNN_K`], and one excluded group per query.
pub fn check_knn_inputs<R: PointSet + ?Sized>(
    queries: &Points,
    refs: &R,
    k: usize,
    exclude: Option<&[u32]>,
) -> Result<()> {
    if queries.dim() != refs.dim() {
        return Err(InputError::DimensionMismatch {
            query: queries.dim(),
            reference: refs.dim(),
        }
        .into());
    }
    if k == 0 || k > MAX_KNN_K {
        return Err(invalid(
            "k nearest neighbours",
            format!("k must be 1..={MAX_KNN_K}, got {k}"),
        ));
    }
    if let Some(ex) = exclude {
        if ex.len() != queries.len() {
            return Err(invalid(
                "k nearest neighbours",
                format!(
                    "{} excluded groups for {} queries (one per query)",
                    ex.len(),
                    queries.len()
                ),
            ));
        }
    }
    Ok(())
}

/// Checks an upload: one group per point, and indices that fit the kernels' u32 (with
/// `u32::MAX` kept for "no neighbour").
pub fn check_point_upload(points: &Points, groups: &[u32]) -> Result<()> {
    if groups.len() != points.len() {
        return Err(invalid(
            "reference points",
            format!(
                "{} groups for {} points (one per point)",
                groups.len(),
                points.len()
            ),
        ));
    }
    if points.len() >= u32::MAX as usize {
        return Err(invalid(
            "reference points",
            format!("{} points; at most {} fit", points.len(), u32::MAX - 1),
        ));
    }
    Ok(())
}

/// The compute engine. Every method has the same meaning on both backends; the GPU and CPU
/// results agree to float rounding (see the tests).
pub trait Backend: Send + Sync {
    /// The backend's resident form of a reference set.
    type Refs: ReferenceSet;

    /// "gpu" or "cpu".
    fn name(&self) -> &'static str;

    /// The six features of every segment of a batch.
    fn segment_features(&self, batch: &SegmentBatch<'_>) -> Result<Vec<SegmentFeatures>>;

    /// Count, mean and standard deviation per (class, feature).
    fn class_stats(&self, table: &FeatureTable<'_>) -> Result<ClassStats>;

    /// Uploads a reference set once, to be reused by many calls.
    fn upload(&self, refs: &Trajectories) -> Result<Self::Refs>;

    /// DTW distances of the chosen (query, reference) pairs.
    fn dtw(
        &self,
        queries: &Trajectories,
        refs: &Self::Refs,
        pairs: Pairs<'_>,
        opts: &DtwOptions,
    ) -> Result<Vec<f32>>;

    /// DTW distances of every pair i < j of one resident set, in the order
    /// (0,1), (0,2), …, (0,n−1), (1,2), … (like SciPy's condensed `pdist`); with
    /// normalisation, trajectory i is the query.
    fn dtw_all_pairs(&self, set: &Self::Refs, opts: &DtwOptions) -> Result<Vec<f32>>;

    /// Warping paths (and distances) of the chosen pairs.
    fn warping_paths(
        &self,
        queries: &Trajectories,
        refs: &Self::Refs,
        pairs: &[(u32, u32)],
        opts: &DtwOptions,
    ) -> Result<Vec<WarpPath>>;

    /// Lower bounds of the raw (unnormalised) DTW cost for every query × reference,
    /// row-major: max(LB_Kim, LB_Keogh) with envelopes over the band.
    fn lower_bounds(
        &self,
        queries: &Trajectories,
        refs: &Self::Refs,
        opts: &DtwOptions,
    ) -> Result<Vec<f32>>;

    /// Raw DTW costs of the chosen pairs, abandoning a pair (result +∞) as soon as every
    /// path costs more than its query's `thresholds[q]`. A pair whose cost is at most the
    /// threshold is always returned exactly.
    fn dtw_bounded(
        &self,
        queries: &Trajectories,
        refs: &Self::Refs,
        pairs: &[(u32, u32)],
        thresholds: &[f32],
        opts: &DtwOptions,
    ) -> Result<Vec<f32>>;

    /// The `k` nearest references of every query: exact (the same as ranking every DTW
    /// distance), but most references are rejected by their lower bound or abandoned
    /// mid-warp. Candidates are visited in order of lower bound, in rounds of growing size.
    fn top_k(
        &self,
        queries: &Trajectories,
        refs: &Self::Refs,
        k: usize,
        opts: &DtwOptions,
    ) -> Result<TopK> {
        top_k_by_rounds(self, queries, refs, k, opts, None)
    }

    /// [`Backend::top_k`] over the pairs `allowed(query, reference)` keeps: a set uploaded
    /// once serves every fold of a cross-validation, each query skipping its fold's
    /// held-out references. Pairs left out count as pruned.
    fn top_k_where(
        &self,
        queries: &Trajectories,
        refs: &Self::Refs,
        k: usize,
        opts: &DtwOptions,
        allowed: &(dyn Fn(usize, usize) -> bool + Sync),
    ) -> Result<TopK> {
        top_k_by_rounds(self, queries, refs, k, opts, Some(allowed))
    }

    // k nearest neighbours over feature vectors

    /// The backend's resident form of a point set.
    type PointRefs: PointSet;

    /// Uploads reference points once, with one group id per point (e.g. the take it came
    /// from), to be reused by many [`Backend::knn`] calls.
    fn upload_points(&self, points: &Points, groups: &[u32]) -> Result<Self::PointRefs>;

    /// The `k` nearest references of every query under squared Euclidean distance
    /// (`Neighbor::distance` is that squared distance), nearest first, ties by reference
    /// index. With `exclude`, query `i` skips the references whose group equals
    /// `exclude[i]` (cross-validation holds a take out without re-uploading). A query gets
    /// fewer than `k` when fewer references qualify. 1 ≤ k ≤ [`MAX_KNN_K`].
    fn knn(
        &self,
        queries: &Points,
        refs: &Self::PointRefs,
        k: usize,
        exclude: Option<&[u32]>,
    ) -> Result<Vec<Vec<Neighbor>>>;
}

/// Best-k list of one query, sorted by (reported distance, index) like the exhaustive
/// ranking; the raw cost is kept for the abandoning threshold.
#[derive(Clone, Debug, Default)]
struct Best {
    k: usize,
    items: Vec<(f32, u32, f32)>,
}

impl Best {
    fn offer(&mut self, raw: f32, reported: f32, index: u32) {
        if self.k == 0 || !raw.is_finite() {
            return;
        }
        let pos = self
            .items
            .partition_point(|&(d, i, _)| (d, i) < (reported, index));
        if pos < self.k {
            self.items.insert(pos, (reported, index, raw));
            self.items.truncate(self.k);
        }
    }

    /// The raw cost above which a candidate cannot enter the list. Inflated by a few ulps:
    /// normalising may map a slightly larger raw cost onto the same reported distance,
    /// and such a candidate could still win its tie by index.
    fn threshold(&self) -> f32 {
        if self.items.len() < self.k {
            return f32::INFINITY;
        }
        let worst = self.items.iter().fold(0.0f32, |m, x| m.max(x.2));
        worst * (1.0 + 8.0 * f32::EPSILON)
    }
}

/// Sorts `distances` (one query's row) and keeps the `k` best, ties by index: the
/// exhaustive answer top-k retrieval must equal.
pub fn select_top_k(distances: &[f32], k: usize) -> Vec<Neighbor> {
    let mut idx: Vec<u32> = (0..distances.len() as u32).collect();
    idx.sort_by(|&a, &b| {
        distances[a as usize]
            .total_cmp(&distances[b as usize])
            .then(a.cmp(&b))
    });
    idx.into_iter()
        .take(k)
        .map(|i| Neighbor {
            index: i,
            distance: distances[i as usize],
        })
        .collect()
}

fn top_k_by_rounds<B: Backend + ?Sized>(
    backend: &B,
    queries: &Trajectories,
    refs: &B::Refs,
    k: usize,
    opts: &DtwOptions,
    allowed: Option<&(dyn Fn(usize, usize) -> bool + Sync)>,
) -> Result<TopK> {
    let nq = queries.len();
    let nr = refs.len();
    let mut stats = PruneStats {
        pairs: nq as u64 * nr as u64,
        ..Default::default()
    };
    if nq == 0 || nr == 0 || k == 0 {
        return Ok(TopK {
            neighbors: vec![Vec::new(); nq],
            stats: PruneStats {
                pruned_by_bound: stats.pairs,
                ..stats
            },
        });
    }
    let lbs = backend.lower_bounds(queries, refs, opts)?;
    // Each query's references in increasing lower bound (ties by index).
    let orders: Vec<Vec<u32>> = (0..nq)
        .map(|q| {
            let row = &lbs[q * nr..(q + 1) * nr];
            let mut o: Vec<u32> = (0..nr as u32)
                .filter(|&r| allowed.is_none_or(|a| a(q, r as usize)))
                .collect();
            o.sort_by(|&a, &b| row[a as usize].total_cmp(&row[b as usize]).then(a.cmp(&b)));
            o
        })
        .collect();
    let mut best: Vec<Best> = (0..nq)
        .map(|_| Best {
            k,
            items: Vec::new(),
        })
        .collect();
    let mut next = vec![0usize; nq];
    let mut done = vec![false; nq];
    let candidates: Vec<usize> = orders.iter().map(Vec::len).collect();
    let mut batch = k.max(16);
    loop {
        let mut pairs = Vec::new();
        let mut thresholds = vec![f32::INFINITY; nq];
        for q in 0..nq {
            if done[q] {
                continue;
            }
            let thr = best[q].threshold();
            thresholds[q] = thr;
            let n = queries.frames_of(q);
            let mut taken = 0;
            while next[q] < candidates[q] && taken < batch {
                let r = orders[q][next[q]];
                let lb = lbs[q * nr + r as usize];
                if lb > thr * bound_margin(n, refs.frames_of(r as usize)) {
                    // Sorted by bound: every later candidate is rejected too.
                    next[q] = candidates[q];
                    break;
                }
                pairs.push((q as u32, r));
                next[q] += 1;
                taken += 1;
            }
            if next[q] >= candidates[q] && taken == 0 {
                done[q] = true;
            }
        }
        if pairs.is_empty() {
            break;
        }
        stats.rounds += 1;
        let raw = backend.dtw_bounded(queries, refs, &pairs, &thresholds, opts)?;
        for (&(q, r), &c) in pairs.iter().zip(&raw) {
            if c.is_finite() {
                stats.completed += 1;
                let d = opts.finish(c, queries.frames_of(q as usize));
                best[q as usize].offer(c, d, r);
            } else {
                stats.abandoned += 1;
            }
        }
        batch = batch.saturating_mul(4);
    }
    stats.pruned_by_bound = stats.pairs - stats.completed - stats.abandoned;
    let neighbors = best
        .into_iter()
        .map(|b| {
            b.items
                .into_iter()
                .map(|(d, i, _)| Neighbor {
                    index: i,
                    distance: d,
                })
                .collect()
        })
        .collect();
    Ok(TopK { neighbors, stats })
}

/// Checks shared by both backends' DTW entry points.
pub fn check_dtw_inputs<R: ReferenceSet + ?Sized>(queries: &Trajectories, refs: &R) -> Result<()> {
    if !queries.is_empty() && !refs.is_empty() && queries.dim() != refs.dim() {
        return Err(InputError::DimensionMismatch {
            query: queries.dim(),
            reference: refs.dim(),
        }
        .into());
    }
    queries.check_nonempty("query")
}

/// Checks a pair list against the set sizes.
pub fn check_pairs(pairs: &[(u32, u32)], nq: usize, nr: usize) -> Result<()> {
    for &(q, r) in pairs {
        if q as usize >= nq {
            return Err(InputError::OutOfRange {
                what: "query",
                index: q as usize,
                len: nq,
            }
            .into());
        }
        if r as usize >= nr {
            return Err(InputError::OutOfRange {
                what: "reference",
                index: r as usize,
                len: nr,
            }
            .into());
        }
    }
    Ok(())
}

/// Checks that there is one abandoning threshold per query.
pub fn check_thresholds(thresholds: &[f32], nq: usize) -> Result<()> {
    if thresholds.len() != nq {
        return Err(invalid(
            "thresholds",
            format!("{} thresholds for {nq} queries", thresholds.len()),
        ));
    }
    Ok(())
}

/// Seeded synthetic trajectories for tests and benchmarks.
pub mod synthetic {
    use glam::{Quat, Vec3};

    use crate::rng::Rng;

    /// A smooth random walk of unit quaternions, like a wrist's orientation: it starts
    /// within ~45° of a common rest orientation and turns with an angular velocity that
    /// drifts smoothly (an Ornstein–Uhlenbeck process, up to a few rad/s at 60 fps), so
    /// neighbouring frames are close and different trajectories differ in shape — not
    /// white noise, which would make lower-bound pruning look unrealistically good or bad.
    pub fn wrist_orientations(rng: &mut Rng, frames: usize) -> Vec<Quat> {
        let rest = Quat::from_rotation_x(-0.6) * Quat::from_rotation_z(0.3);
        let axis = random_unit(rng);
        let mut q = (Quat::from_axis_angle(axis, rng.range_f32(0.0, 0.8)) * rest).normalize();
        let mut omega = random_unit(rng) * rng.range_f32(0.0, 3.0);
        let dt = 1.0 / 60.0;
        let mut out = Vec::with_capacity(frames);
        for _ in 0..frames {
            out.push(q);
            let kick = Vec3::new(
                rng.normal() as f32,
                rng.normal() as f32,
                rng.normal() as f32,
            );
            omega = omega * 0.95 + kick * 0.6;
            let step = omega * dt;
            let angle = step.length();
            if angle > 0.0 {
                q = (Quat::from_axis_angle(step / angle, angle) * q).normalize();
            }
        }
        // Capture systems pick the sign of each quaternion freely.
        for p in out.iter_mut() {
            if rng.next_f32() < 0.05 {
                *p = -*p;
            }
        }
        out
    }

    /// A smooth wrist path (positions in metres) matching [`wrist_orientations`].
    pub fn wrist_positions(rng: &mut Rng, frames: usize) -> Vec<Vec3> {
        let mut p = Vec3::new(
            rng.range_f32(-0.3, 0.3),
            rng.range_f32(0.8, 1.4),
            rng.range_f32(0.1, 0.5),
        );
        let mut v = Vec3::ZERO;
        let mut out = Vec::with_capacity(frames);
        for _ in 0..frames {
            out.push(p);
            let kick = Vec3::new(
                rng.normal() as f32,
                rng.normal() as f32,
                rng.normal() as f32,
            );
            v = v * 0.9 + kick * 0.02;
            p += v;
        }
        out
    }

    fn random_unit(rng: &mut Rng) -> Vec3 {
        loop {
            let v = Vec3::new(
                rng.range_f32(-1.0, 1.0),
                rng.range_f32(-1.0, 1.0),
                rng.range_f32(-1.0, 1.0),
            );
            let l = v.length();
            if l > 1e-3 && l <= 1.0 {
                return v / l;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_adapter_message_lists_what_was_found() {
        let e = GpuError::NoAdapter {
            wanted: Some("radeon".into()),
            backends: "VULKAN".into(),
            found: vec!["llvmpipe (LLVM 15) (Vulkan, Cpu)".into()],
        };
        let m = e.to_string();
        assert!(m.contains("\"radeon\"") && m.contains("VULKAN"), "{m}");
        assert!(m.contains("found: llvmpipe"), "{m}");
    }
}
