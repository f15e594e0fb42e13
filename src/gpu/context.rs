//! The one GPU context every kernel runs on: adapter choice (honouring `WGPU_BACKEND` and
//! `WGPU_ADAPTER_NAME`), the device and queue, the limits the kernels chunk to, and the
//! guarded submit / bounded readback that turns every wgpu failure into a typed [`GpuError`].
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

pub use crate::engine::GpuError;

/// Poll timeout when neither the options nor `FMGPU_GPU_TIMEOUT_S` say otherwise. Generous
/// because lavapipe on two busy cores can take minutes for a large batch; it only exists so
/// that a wedged driver cannot hang the program forever.
pub const DEFAULT_POLL_TIMEOUT: Duration = Duration::from_secs(600);

/// The smallest `max_buffer_size` a device is opened with, whatever the overrides say:
/// the DTW kernels bind a fixed 64 KiB uniform block of query frames.
const MIN_DEVICE_BUFFER: u64 = 64 * 1024;

/// Lower limits than the adapter's, so tests can force the chunked code paths.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LimitOverrides {
    pub max_storage_buffer_binding_size: Option<u64>,
    pub max_buffer_size: Option<u64>,
    pub max_compute_workgroups_per_dimension: Option<u32>,
}

/// How to pick and open the adapter. [`GpuOptions::from_env`] reads the usual variables.
#[derive(Clone, Debug)]
pub struct GpuOptions {
    /// Backends to search; `None` means wgpu's `WGPU_BACKEND`, else every compiled-in one.
    pub backends: Option<wgpu::Backends>,
    /// Case-insensitive substring of the adapter name; `None` means `WGPU_ADAPTER_NAME`.
    pub adapter_name: Option<String>,
    /// Upper bound on any single wait for the GPU.
    pub poll_timeout: Duration,
    pub limits: LimitOverrides,
    /// Loop steps the resumable kernels (DTW distances, segment features) take per
    /// invocation and dispatch; `None`: 49,152, under lavapipe's silent limit of
    /// 65535 loop iterations per invocation. Tests lower it to exercise the resumable
    /// paths, or raise it past the limit to check that truncated invocations are caught.
    pub loop_budget: Option<u32>,
}

impl Default for GpuOptions {
    fn default() -> Self {
        GpuOptions {
            backends: None,
            adapter_name: None,
            poll_timeout: DEFAULT_POLL_TIMEOUT,
            limits: LimitOverrides::default(),
            loop_budget: None,
        }
    }
}

impl GpuOptions {
    /// Options from the environment: `WGPU_BACKEND`, `WGPU_ADAPTER_NAME` and
    /// `FMGPU_GPU_TIMEOUT_S` (seconds, may be fractional).
    pub fn from_env() -> Result<Self, GpuError> {
        let mut o = GpuOptions {
            backends: wgpu::Backends::from_env(),
            adapter_name: std::env::var("WGPU_ADAPTER_NAME")
                .ok()
                .filter(|s| !s.trim().is_empty()),
            ..Default::default()
        };
        if let Ok(v) = std::env::var("FMGPU_GPU_TIMEOUT_S") {
            let secs: f64 = v.trim().parse().map_err(|_| GpuError::BadOption {
                name: "FMGPU_GPU_TIMEOUT_S",
                value: v.clone(),
                why: "not a number of seconds",
            })?;
            if !(secs.is_finite() && secs > 0.0) {
                return Err(GpuError::BadOption {
                    name: "FMGPU_GPU_TIMEOUT_S",
                    value: v,
                    why: "must be a positive number of seconds",
                });
            }
            o.poll_timeout = Duration::from_secs_f64(secs);
        }
        Ok(o)
    }
}

/// The adapter limits the kernels depend on, after any [`LimitOverrides`].
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct KernelLimits {
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
    pub max_compute_workgroups_per_dimension: u32,
    pub max_compute_invocations_per_workgroup: u32,
    pub max_compute_workgroup_size_x: u32,
    pub max_storage_buffers_per_shader_stage: u32,
    pub max_uniform_buffer_binding_size: u64,
    pub min_storage_buffer_offset_alignment: u32,
    pub subgroup_min_size: u32,
    pub subgroup_max_size: u32,
}

impl KernelLimits {
    /// The largest buffer a kernel may bind as one storage array.
    pub fn max_binding(&self) -> u64 {
        self.max_storage_buffer_binding_size
            .min(self.max_buffer_size)
    }

    /// Invocations per workgroup for the per-pair kernels: one subgroup, so that lanes of a
    /// workgroup run in lock step (8 on lavapipe's AVX2 SIMD, 32 on NVIDIA, 64 on AMD).
    pub fn lanes(&self) -> u32 {
        let sub = if self.subgroup_max_size == 0 {
            32
        } else {
            self.subgroup_max_size
        };
        // Capped at 64 because one u64 lane mask per tile is enough, and at the workgroup
        // limits of the adapter.
        sub.clamp(1, 64)
            .min(self.max_compute_invocations_per_workgroup.max(1))
            .min(self.max_compute_workgroup_size_x.max(1))
    }
}

/// A description of the adapter a [`Gpu`] runs on, free of wgpu types for reports.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AdapterSummary {
    pub name: String,
    pub driver: String,
    pub driver_info: String,
    pub device_type: String,
    pub backend: String,
    pub vendor: u32,
    pub device: u32,
}

impl AdapterSummary {
    fn from_info(info: &wgpu::AdapterInfo) -> Self {
        AdapterSummary {
            name: info.name.clone(),
            driver: info.driver.clone(),
            driver_info: info.driver_info.clone(),
            device_type: format!("{:?}", info.device_type),
            backend: info.backend.to_string(),
            vendor: info.vendor,
            device: info.device,
        }
    }
}

/// The GPU context: created once, shared (it is `Send + Sync`), passed to every kernel.
pub struct Gpu {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter: AdapterSummary,
    limits: KernelLimits,
    timeout: Duration,
    loop_budget: u32,
    /// DTW tiles rerun with every loop counted (see [`Gpu::dtw_tiles_rerun`]).
    dtw_reruns: AtomicU64,
    /// Set by the device-lost callback; checked before each submit so a lost device gives
    /// a typed error instead of a hang or a panic inside wgpu.
    lost: Arc<Mutex<Option<String>>>,
    /// Errors that escaped every error scope (wgpu's default handler would panic).
    uncaptured: Arc<Mutex<Vec<String>>>,
    modules: Mutex<HashMap<&'static str, Arc<wgpu::ShaderModule>>>,
    pipelines: Mutex<HashMap<PipelineKey, Arc<wgpu::ComputePipeline>>>,
}

#[derive(Clone, Debug, PartialEq, Eq, Hash)]
struct PipelineKey {
    shader: &'static str,
    entry: &'static str,
    constants: Vec<(&'static str, u64)>,
}

/// A WGSL source compiled into the binary, named for error messages and the pipeline cache.
#[derive(Clone, Copy, Debug)]
pub struct ShaderSource {
    pub name: &'static str,
    pub source: &'static str,
}

/// Each staging buffer's mapping outcome, filled in by the map callbacks.
type MapResults = Arc<Mutex<Vec<Option<Result<(), wgpu::BufferAsyncError>>>>>;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding one of these locks leaves plain data behind; keep going.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn describe(a: &wgpu::Adapter) -> String {
    let i = a.get_info();
    format!("{} ({}, {:?})", i.name, i.backend, i.device_type)
}

fn type_rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

/// Every adapter wgpu finds on the backends `opts` allow (for `fmgpu info`).
pub fn list_adapters(opts: &GpuOptions) -> Vec<AdapterSummary> {
    let backends = opts.backends.unwrap_or_else(|| {
        wgpu::Backends::from_env().unwrap_or(wgpu::Instance::enabled_backend_features())
    });
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends,
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    });
    pollster::block_on(instance.enumerate_adapters(backends))
        .iter()
        .map(|a| AdapterSummary::from_info(&a.get_info()))
        .collect()
}

/// The adapter [`Gpu::new`] would open, without opening a device (so `--backend auto`
/// can pass over a software adapter cheaply).
pub fn chosen_adapter(opts: &GpuOptions) -> Result<AdapterSummary, GpuError> {
    choose_adapter(opts).map(|a| AdapterSummary::from_info(&a.get_info()))
}

fn choose_adapter(opts: &GpuOptions) -> Result<wgpu::Adapter, GpuError> {
    let backends = opts.backends.unwrap_or_else(|| {
        wgpu::Backends::from_env().unwrap_or(wgpu::Instance::enabled_backend_features())
    });
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends,
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    });
    let adapters = pollster::block_on(instance.enumerate_adapters(backends));
    let found: Vec<String> = adapters.iter().map(describe).collect();
    let wanted = opts
        .adapter_name
        .clone()
        .or_else(|| std::env::var("WGPU_ADAPTER_NAME").ok())
        .filter(|s| !s.trim().is_empty());
    let mut candidates: Vec<wgpu::Adapter> = match &wanted {
        Some(w) => {
            let w = w.to_lowercase();
            adapters
                .into_iter()
                .filter(|a| a.get_info().name.to_lowercase().contains(&w))
                .collect()
        }
        None => adapters,
    };
    // Prefer real GPUs; among equals keep wgpu's enumeration order.
    candidates.sort_by_key(|a| type_rank(a.get_info().device_type));
    candidates.into_iter().next().ok_or(GpuError::NoAdapter {
        wanted,
        backends: format!("{backends:?}"),
        found,
    })
}

impl Gpu {
    /// Finds an adapter as `opts` say and opens a device with the adapter's own limits
    /// (lowered by `opts.limits`). Never panics when nothing matches: the error lists what
    /// was found.
    pub fn new(opts: &GpuOptions) -> Result<Gpu, GpuError> {
        Gpu::from_adapter(&choose_adapter(opts)?, opts)
    }

    /// Opens a device on a given adapter (tests and embedders choose their own).
    pub fn from_adapter(adapter: &wgpu::Adapter, opts: &GpuOptions) -> Result<Gpu, GpuError> {
        let mut required = adapter.limits();
        let o = &opts.limits;
        if let Some(v) = o.max_storage_buffer_binding_size {
            required.max_storage_buffer_binding_size =
                required.max_storage_buffer_binding_size.min(v);
        }
        if let Some(v) = o.max_buffer_size {
            // The device keeps room for the kernels' fixed 64 KiB uniform blocks; the
            // kernels themselves chunk to the lowered value (see `from_parts`).
            required.max_buffer_size = required.max_buffer_size.min(v.max(MIN_DEVICE_BUFFER));
        }
        if let Some(v) = o.max_compute_workgroups_per_dimension {
            required.max_compute_workgroups_per_dimension =
                required.max_compute_workgroups_per_dimension.min(v);
        }
        let info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("fmgpu"),
            required_limits: required,
            ..Default::default()
        }))
        .map_err(|e| GpuError::RequestDevice {
            adapter: info.name.clone(),
            message: e.to_string(),
        })?;
        Ok(Gpu::from_parts(&info, device, queue, opts))
    }

    /// Wraps an already opened device (the adapter info says what it is). The limits the
    /// kernels use are the device's, lowered further by `opts.limits`.
    pub fn from_parts(
        info: &wgpu::AdapterInfo,
        device: wgpu::Device,
        queue: wgpu::Queue,
        opts: &GpuOptions,
    ) -> Gpu {
        let l = device.limits();
        let o = &opts.limits;
        let limits = KernelLimits {
            max_storage_buffer_binding_size: o
                .max_storage_buffer_binding_size
                .map_or(l.max_storage_buffer_binding_size, |v| {
                    v.min(l.max_storage_buffer_binding_size)
                }),
            max_buffer_size: o
                .max_buffer_size
                .map_or(l.max_buffer_size, |v| v.min(l.max_buffer_size)),
            max_compute_workgroups_per_dimension: o
                .max_compute_workgroups_per_dimension
                .map_or(l.max_compute_workgroups_per_dimension, |v| {
                    v.min(l.max_compute_workgroups_per_dimension)
                })
                .max(1),
            max_compute_invocations_per_workgroup: l.max_compute_invocations_per_workgroup,
            max_compute_workgroup_size_x: l.max_compute_workgroup_size_x,
            max_storage_buffers_per_shader_stage: l.max_storage_buffers_per_shader_stage,
            max_uniform_buffer_binding_size: l.max_uniform_buffer_binding_size,
            min_storage_buffer_offset_alignment: l.min_storage_buffer_offset_alignment,
            subgroup_min_size: info.subgroup_min_size,
            subgroup_max_size: info.subgroup_max_size,
        };
        let lost = Arc::new(Mutex::new(None));
        let lost_cb = Arc::clone(&lost);
        device.set_device_lost_callback(move |reason, message| {
            *lock(&lost_cb) = Some(format!("{reason:?}: {message}"));
        });
        let uncaptured = Arc::new(Mutex::new(Vec::new()));
        let unc = Arc::clone(&uncaptured);
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            lock(&unc).push(e.to_string());
        }));
        Gpu {
            device,
            queue,
            adapter: AdapterSummary::from_info(info),
            limits,
            timeout: opts.poll_timeout,
            loop_budget: opts.loop_budget.unwrap_or(LOOP_BUDGET).max(1),
            dtw_reruns: AtomicU64::new(0),
            lost,
            uncaptured,
            modules: Mutex::new(HashMap::new()),
            pipelines: Mutex::new(HashMap::new()),
        }
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    pub fn adapter(&self) -> &AdapterSummary {
        &self.adapter
    }

    pub fn limits(&self) -> &KernelLimits {
        &self.limits
    }

    pub fn poll_timeout(&self) -> Duration {
        self.timeout
    }

    /// Loop steps per invocation and dispatch of the resumable kernels
    /// ([`GpuOptions::loop_budget`]).
    pub fn loop_budget(&self) -> u32 {
        self.loop_budget
    }

    /// How many DTW tiles this context has had to rerun with every loop counted because
    /// their first pass did not finish (the driver cut their loops short). Always 0 where
    /// the driver unrolls as lavapipe does, or has no loop limit; the results are right
    /// either way, only slower.
    pub fn dtw_tiles_rerun(&self) -> u64 {
        self.dtw_reruns.load(Ordering::Relaxed)
    }

    pub(crate) fn count_dtw_reruns(&self, tiles: u64) {
        self.dtw_reruns.fetch_add(tiles, Ordering::Relaxed);
    }

    /// Fails if the device was lost or an error escaped the error scopes.
    pub fn check_health(&self, context: &str) -> Result<(), GpuError> {
        // A non-blocking poll runs pending callbacks, the device-lost one included.
        let _ = self.device.poll(wgpu::PollType::Poll);
        if let Some(reason) = lock(&self.lost).clone() {
            return Err(GpuError::DeviceLost { reason });
        }
        let mut unc = lock(&self.uncaptured);
        if !unc.is_empty() {
            let message = unc.join("; ");
            unc.clear();
            return Err(GpuError::Internal {
                context: context.to_string(),
                message,
            });
        }
        Ok(())
    }

    /// Runs `f` inside validation and out-of-memory error scopes and turns whatever they
    /// caught into a [`GpuError`]. Error scopes are per thread, so `f` must not hand wgpu
    /// calls to other threads.
    pub fn scoped<T>(&self, context: &str, f: impl FnOnce() -> T) -> Result<T, GpuError> {
        self.check_health(context)?;
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let val_err = pollster::block_on(val.pop());
        let oom_err = pollster::block_on(oom.pop());
        if let Some(e) = oom_err {
            return Err(GpuError::OutOfMemory {
                context: context.to_string(),
                message: e.to_string(),
            });
        }
        if let Some(e) = val_err {
            return Err(GpuError::Validation {
                context: context.to_string(),
                message: format!("{e:#}"),
            });
        }
        self.check_health(context)?;
        Ok(out)
    }

    /// Compiles (once) and returns a compute pipeline with the given override constants.
    pub fn pipeline(
        &self,
        shader: ShaderSource,
        entry: &'static str,
        constants: &[(&'static str, f64)],
    ) -> Result<Arc<wgpu::ComputePipeline>, GpuError> {
        let key = PipelineKey {
            shader: shader.name,
            entry,
            constants: constants.iter().map(|&(k, v)| (k, v.to_bits())).collect(),
        };
        // Held while compiling: two threads asking for the same pipeline compile it once
        // (compiling is slow on lavapipe).
        let mut cache = lock(&self.pipelines);
        if let Some(p) = cache.get(&key) {
            return Ok(Arc::clone(p));
        }
        let context = format!("building pipeline {}::{entry}", shader.name);
        let module = self.module(shader)?;
        let pipeline = self.scoped(&context, || {
            self.device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(entry),
                    layout: None,
                    module: &module,
                    entry_point: Some(entry),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants,
                        ..Default::default()
                    },
                    cache: None,
                })
        })?;
        let pipeline = Arc::new(pipeline);
        cache.insert(key, Arc::clone(&pipeline));
        Ok(pipeline)
    }

    fn module(&self, shader: ShaderSource) -> Result<Arc<wgpu::ShaderModule>, GpuError> {
        if let Some(m) = lock(&self.modules).get(shader.name) {
            return Ok(Arc::clone(m));
        }
        let context = format!("compiling shader {}", shader.name);
        let module = self.scoped(&context, || {
            let desc = wgpu::ShaderModuleDescriptor {
                label: Some(shader.name),
                source: wgpu::ShaderSource::Wgsl(shader.source.into()),
            };
            // Index bounds checks stay on. Loop bounding (an extra counter and exit in every
            // loop, so a runaway loop cannot hang the GPU) is turned off: it keeps the
            // drivers from unrolling the DTW kernel's register loops, which cost 2.7× its
            // speed on lavapipe. Every loop in shaders/ runs to a bound set by its inputs.
            let checks = wgpu::ShaderRuntimeChecks {
                force_loop_bounding: false,
                ..wgpu::ShaderRuntimeChecks::checked()
            };
            // SAFETY: the only check relaxed is loop bounding, and the shaders are ours:
            // every loop counts up to a length or limit that the host has validated.
            unsafe { self.device.create_shader_module_trusted(desc, checks) }
        })?;
        let module = Arc::new(module);
        lock(&self.modules).insert(shader.name, Arc::clone(&module));
        Ok(module)
    }

    /// A buffer of `size` bytes (≥ data, multiple of 4) holding `data`, zero-padded.
    /// Written through a mapping at creation, but without wgpu's `create_buffer_init`,
    /// which panics when the mapping fails (as it does on a lost device).
    fn init_buffer(
        &self,
        what: &str,
        data: &[u8],
        size: u64,
        usage: wgpu::BufferUsages,
    ) -> Result<wgpu::Buffer, GpuError> {
        let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(what),
            size,
            usage,
            mapped_at_creation: true,
        });
        {
            let mut view = buf.slice(..).get_mapped_range_mut().map_err(|e| {
                if let Err(lost) = self.check_health(what) {
                    return lost;
                }
                GpuError::Internal {
                    context: format!("creating {what}"),
                    message: e.to_string(),
                }
            })?;
            view.slice(..data.len()).copy_from_slice(data);
            if (data.len() as u64) < size {
                let pad = vec![0u8; (size - data.len() as u64) as usize];
                view.slice(data.len()..).copy_from_slice(&pad);
            }
        }
        buf.unmap();
        Ok(buf)
    }

    /// A storage buffer holding `data` (never zero-sized: binding one is invalid), checked
    /// against the binding and buffer limits. Call inside [`Gpu::scoped`].
    pub fn storage_buffer(
        &self,
        what: &str,
        data: &[u8],
        extra_usage: wgpu::BufferUsages,
    ) -> Result<wgpu::Buffer, GpuError> {
        let size = padded_size(data.len() as u64);
        self.check_binding(what, size)?;
        self.init_buffer(what, data, size, wgpu::BufferUsages::STORAGE | extra_usage)
    }

    /// An uninitialised (zeroed by wgpu) storage buffer of at least `bytes` bytes.
    pub fn output_buffer(&self, what: &str, bytes: u64) -> Result<wgpu::Buffer, GpuError> {
        let size = padded_size(bytes);
        self.check_binding(what, size)?;
        Ok(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(what),
            size,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        }))
    }

    /// A uniform buffer holding one `#[repr(C)]` parameter block.
    pub fn uniform_buffer<T: bytemuck::Pod>(
        &self,
        what: &str,
        value: &T,
    ) -> Result<wgpu::Buffer, GpuError> {
        self.uniform_bytes(what, bytemuck::bytes_of(value))
    }

    /// A uniform buffer holding raw bytes (a fixed-size WGSL array, or a parameter block).
    pub fn uniform_bytes(&self, what: &str, bytes: &[u8]) -> Result<wgpu::Buffer, GpuError> {
        let size = padded_size(bytes.len() as u64);
        self.init_buffer(what, bytes, size, wgpu::BufferUsages::UNIFORM)
    }

    /// Fails with [`GpuError::TooLarge`] if a buffer of `bytes` cannot be bound.
    pub fn check_binding(&self, what: &str, bytes: u64) -> Result<(), GpuError> {
        let l = &self.limits;
        if bytes > l.max_buffer_size {
            return Err(GpuError::TooLarge {
                what: what.to_string(),
                needed: bytes,
                limit_name: "max_buffer_size",
                limit: l.max_buffer_size,
            });
        }
        if bytes > l.max_storage_buffer_binding_size {
            return Err(GpuError::TooLarge {
                what: what.to_string(),
                needed: bytes,
                limit_name: "max_storage_buffer_binding_size",
                limit: l.max_storage_buffer_binding_size,
            });
        }
        Ok(())
    }

    /// Workgroup counts (x, y) covering `groups` workgroups within
    /// `max_compute_workgroups_per_dimension`; the shader rebuilds the linear index as
    /// `y * num_workgroups.x + x` and ignores the overshoot. `None` when even a square
    /// grid cannot hold them (the caller chunks).
    pub fn grid(&self, groups: u32) -> Option<(u32, u32)> {
        let max = self.limits.max_compute_workgroups_per_dimension.max(1);
        if groups == 0 {
            return Some((0, 0));
        }
        if groups <= max {
            return Some((groups, 1));
        }
        let y = groups.div_ceil(max);
        (y <= max).then_some((max, y))
    }

    /// The most workgroups one dispatch can have.
    pub fn max_groups_per_dispatch(&self) -> u64 {
        let m = self.limits.max_compute_workgroups_per_dimension.max(1) as u64;
        m * m
    }

    /// Submits `encoder`'s commands after copying `src` (first `bytes` bytes) to a staging
    /// buffer, waits (bounded) and returns the bytes. Call outside any [`Gpu::scoped`] so the
    /// wait is not inside an error scope; errors from recording are caught by the caller.
    pub fn submit_and_read(
        &self,
        context: &str,
        mut encoder: wgpu::CommandEncoder,
        reads: &[(&wgpu::Buffer, u64)],
    ) -> Result<Vec<Vec<u8>>, GpuError> {
        let staging = self.scoped(context, || {
            reads
                .iter()
                .map(|&(src, bytes)| {
                    let size = padded_size(bytes);
                    let st = self.device.create_buffer(&wgpu::BufferDescriptor {
                        label: Some("staging"),
                        size,
                        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                        mapped_at_creation: false,
                    });
                    encoder.copy_buffer_to_buffer(src, 0, &st, 0, size);
                    (st, bytes)
                })
                .collect::<Vec<_>>()
        })?;
        let index = self.scoped(context, || self.queue.submit([encoder.finish()]))?;
        let results: MapResults = Arc::new(Mutex::new(vec![None; staging.len()]));
        for (k, (st, _)) in staging.iter().enumerate() {
            let r = Arc::clone(&results);
            st.map_async(wgpu::MapMode::Read, .., move |res| {
                if let Some(slot) = lock(&r).get_mut(k) {
                    *slot = Some(res);
                }
            });
        }
        self.wait(context, Some(index))?;
        // The context is shared: another thread's poll may be the one running these
        // callbacks, and still be running them when this wait returns. Give it a moment,
        // bounded by the poll timeout.
        let since = std::time::Instant::now();
        while lock(&results).iter().any(Option::is_none) && since.elapsed() < self.timeout {
            let _ = self.device.poll(wgpu::PollType::Poll);
            std::thread::sleep(Duration::from_micros(100));
        }
        let done = lock(&results).clone();
        let mut out = Vec::with_capacity(staging.len());
        for ((st, bytes), res) in staging.iter().zip(done) {
            match res {
                Some(Ok(())) => {}
                Some(Err(e)) => {
                    return Err(GpuError::Readback {
                        context: context.to_string(),
                        message: e.to_string(),
                    })
                }
                None => {
                    return Err(GpuError::Readback {
                        context: context.to_string(),
                        message: "the mapping callback never ran".into(),
                    })
                }
            }
            let view = st.get_mapped_range(..).map_err(|e| GpuError::Readback {
                context: context.to_string(),
                message: e.to_string(),
            })?;
            out.push(view[..*bytes as usize].to_vec());
            drop(view);
            st.unmap();
        }
        self.check_health(context)?;
        Ok(out)
    }

    /// Submits without reading anything back and waits (bounded) for completion.
    pub fn submit_and_wait(
        &self,
        context: &str,
        encoder: wgpu::CommandEncoder,
    ) -> Result<(), GpuError> {
        let index = self.scoped(context, || self.queue.submit([encoder.finish()]))?;
        self.wait(context, Some(index))
    }

    fn wait(&self, context: &str, index: Option<wgpu::SubmissionIndex>) -> Result<(), GpuError> {
        let r = self.device.poll(wgpu::PollType::Wait {
            submission_index: index,
            timeout: Some(self.timeout),
        });
        match r {
            Ok(_) => self.check_health(context),
            Err(wgpu::PollError::Timeout) => Err(GpuError::Timeout {
                context: context.to_string(),
                seconds: self.timeout.as_secs_f64(),
            }),
            Err(e) => {
                self.check_health(context)?;
                Err(GpuError::Internal {
                    context: context.to_string(),
                    message: e.to_string(),
                })
            }
        }
    }

    pub fn encoder(&self, label: &str) -> wgpu::CommandEncoder {
        self.device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) })
    }
}

/// Buffer sizes are rounded up to 16 bytes and never zero: wgpu rejects binding an empty
/// buffer, copies must be multiples of 4, and uniform blocks multiples of 16.
pub fn padded_size(bytes: u64) -> u64 {
    bytes.max(16).div_ceil(16) * 16
}

/// One compute dispatch: pipeline, the buffers bound to group 0 in binding order, and the
/// workgroup grid.
pub struct Dispatch<'a> {
    pub pipeline: &'a wgpu::ComputePipeline,
    pub buffers: &'a [&'a wgpu::Buffer],
    pub groups: (u32, u32),
}

/// One binding of a [`Gpu::run_steps`] dispatch: a whole buffer, or `size` bytes of one
/// from `offset` (a multiple of `min_uniform_buffer_offset_alignment` for a uniform block).
#[derive(Clone, Copy, Debug)]
pub enum Bind<'a> {
    Whole(&'a wgpu::Buffer),
    Window {
        buffer: &'a wgpu::Buffer,
        offset: u64,
        size: u64,
    },
}

impl<'a> Bind<'a> {
    fn resource(&self) -> wgpu::BindingResource<'a> {
        match *self {
            Bind::Whole(b) => b.as_entire_binding(),
            Bind::Window {
                buffer,
                offset,
                size,
            } => wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer,
                offset,
                size: wgpu::BufferSize::new(size),
            }),
        }
    }
}

/// Loop iterations a kernel may run per invocation and dispatch, over all its loops.
/// lavapipe silently ends an invocation's loops after 65535 iterations in total (llvmpipe's
/// `LP_MAX_TGSI_LOOP_ITERATIONS`, one counter shared by every loop of the shader and by the
/// lanes of its SIMD group), so the DTW kernels whose work grows with the pair's size are
/// resumable and take at most this many steps per dispatch. A quarter of the limit is left
/// for the loops a step count leaves out (state, probes, exits). A real GPU has no such
/// limit; the budget still lets ordinary pairs finish in one dispatch.
pub(crate) const LOOP_BUDGET: u32 = 49_152;

/// Dispatches recorded per submit when one is repeated, so one wait never covers an
/// unbounded amount of work.
const DISPATCHES_PER_SUBMIT: u64 = 1024;

impl Gpu {
    /// Records one dispatch into `encoder` (inside the caller's error scope).
    pub fn record(&self, encoder: &mut wgpu::CommandEncoder, d: &Dispatch<'_>) {
        self.record_repeated(encoder, d, 1);
    }

    /// Records the same dispatch `times` times in one pass, for kernels that advance a
    /// resumable state by a bounded amount each time. wgpu puts a barrier between the
    /// dispatches of a pass that write a storage buffer, so each sees the last one's writes.
    pub fn record_repeated(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        d: &Dispatch<'_>,
        times: u32,
    ) {
        if d.groups.0 == 0 || d.groups.1 == 0 || times == 0 {
            return;
        }
        let layout = d.pipeline.get_bind_group_layout(0);
        let entries: Vec<wgpu::BindGroupEntry<'_>> = d
            .buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        let bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &layout,
            entries: &entries,
        });
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
        pass.set_pipeline(d.pipeline);
        pass.set_bind_group(0, &bind, &[]);
        for _ in 0..times {
            pass.dispatch_workgroups(d.groups.0, d.groups.1, 1);
        }
    }

    /// Runs one dispatch of `pipeline` over `groups` per entry of `steps`, in order, each
    /// with its own bindings (group 0, in binding order), in submits of at most
    /// `DISPATCHES_PER_SUBMIT` dispatches each waited for, and reads `reads` back after
    /// the last: for kernels that walk their input a window at a time.
    pub fn run_steps(
        &self,
        context: &str,
        pipeline: &wgpu::ComputePipeline,
        groups: (u32, u32),
        steps: &[Vec<Bind<'_>>],
        reads: &[(&wgpu::Buffer, u64)],
    ) -> Result<Vec<Vec<u8>>, GpuError> {
        let layout = pipeline.get_bind_group_layout(0);
        let batches: Vec<&[Vec<Bind<'_>>]> = steps.chunks(DISPATCHES_PER_SUBMIT as usize).collect();
        for (b, batch) in batches.iter().enumerate() {
            let encoder = self.scoped(context, || {
                let binds: Vec<wgpu::BindGroup> = batch
                    .iter()
                    .map(|step| {
                        let entries: Vec<wgpu::BindGroupEntry<'_>> = step
                            .iter()
                            .enumerate()
                            .map(|(i, b)| wgpu::BindGroupEntry {
                                binding: i as u32,
                                resource: b.resource(),
                            })
                            .collect();
                        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                            label: None,
                            layout: &layout,
                            entries: &entries,
                        })
                    })
                    .collect();
                let mut encoder = self.encoder(context);
                if groups.0 > 0 && groups.1 > 0 {
                    let mut pass =
                        encoder.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
                    pass.set_pipeline(pipeline);
                    for bind in &binds {
                        pass.set_bind_group(0, bind, &[]);
                        pass.dispatch_workgroups(groups.0, groups.1, 1);
                    }
                }
                encoder
            })?;
            if b + 1 == batches.len() {
                return self.submit_and_read(context, encoder, reads);
            }
            self.submit_and_wait(context, encoder)?;
        }
        self.submit_and_read(context, self.encoder(context), reads)
    }

    /// Runs dispatch `d` `times` times (at least once), in submits of at most
    /// `DISPATCHES_PER_SUBMIT` dispatches each waited for, and reads `reads` back after the
    /// last: the driver loop of the resumable kernels.
    pub fn run_repeated(
        &self,
        context: &str,
        d: &Dispatch<'_>,
        times: u64,
        reads: &[(&wgpu::Buffer, u64)],
    ) -> Result<Vec<Vec<u8>>, GpuError> {
        let mut left = times.max(1);
        loop {
            let now = left.min(DISPATCHES_PER_SUBMIT);
            left -= now;
            let encoder = self.scoped(context, || {
                let mut encoder = self.encoder(context);
                self.record_repeated(&mut encoder, d, now as u32);
                encoder
            })?;
            if left == 0 {
                return self.submit_and_read(context, encoder, reads);
            }
            self.submit_and_wait(context, encoder)?;
        }
    }
}

/// The GPU context of the crate's own unit tests: `None` (after saying why) when
/// `FMGPU_SKIP_GPU_TESTS=1` and no adapter exists; without that variable a missing
/// adapter fails the test.
#[cfg(test)]
pub(crate) fn open_test_gpu() -> Option<Gpu> {
    let skip = std::env::var("FMGPU_SKIP_GPU_TESTS").is_ok_and(|v| v.trim() == "1");
    match GpuOptions::from_env().and_then(|o| Gpu::new(&o)) {
        Ok(g) => Some(g),
        Err(e) if skip => {
            eprintln!("skipping GPU test (FMGPU_SKIP_GPU_TESTS=1): {e}");
            None
        }
        Err(e) => panic!("no GPU adapter for the GPU tests: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_size_is_never_zero_and_aligned() {
        assert_eq!(padded_size(0), 16);
        assert_eq!(padded_size(1), 16);
        assert_eq!(padded_size(16), 16);
        assert_eq!(padded_size(17), 32);
    }
}
