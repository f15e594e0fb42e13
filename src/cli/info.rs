//! `fmgpu info`: version, the backend `--backend` resolves to, the adapter and the limits
//! the kernels chunk their work to.
use clap::Args;
use serde::Serialize;

use fmgpu::backend::AnyBackend;
use fmgpu::gpu::{list_adapters, AdapterSummary, GpuOptions, KernelLimits};

use super::Globals;

#[derive(Args)]
#[command(
    about = "Show the chosen compute backend, its adapter and the limits the kernels use",
    after_help = "Examples:\n  fmgpu info\n  fmgpu info --json\n  WGPU_ADAPTER_NAME=llvmpipe fmgpu info --backend gpu"
)]
pub struct InfoArgs {
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct Info {
    version: &'static str,
    requested_backend: String,
    backend: &'static str,
    fallback_reason: Option<String>,
    adapter: Option<AdapterSummary>,
    subgroup_min_size: Option<u32>,
    subgroup_max_size: Option<u32>,
    workgroup_lanes: Option<u32>,
    limits: Option<KernelLimits>,
    adapters_found: Vec<AdapterSummary>,
}

pub fn run(globals: &Globals, args: &InfoArgs) -> anyhow::Result<()> {
    let opts = GpuOptions::from_env()?;
    let (backend, fallback_reason) = AnyBackend::open(globals.backend, &opts)?;
    if let Some(w) = &fallback_reason {
        eprintln!("warning: {w}");
    }
    let gpu = backend.as_gpu().map(|g| g.gpu());
    let adapters_found = if globals.backend == fmgpu::backend::BackendChoice::Cpu {
        Vec::new()
    } else {
        list_adapters(&opts)
    };
    let info = Info {
        version: env!("CARGO_PKG_VERSION"),
        requested_backend: globals.backend.to_string(),
        backend: fmgpu::engine::Backend::name(&backend),
        fallback_reason,
        adapter: gpu.map(|g| g.adapter().clone()),
        subgroup_min_size: gpu.map(|g| g.limits().subgroup_min_size),
        subgroup_max_size: gpu.map(|g| g.limits().subgroup_max_size),
        workgroup_lanes: gpu.map(|g| g.limits().lanes()),
        limits: gpu.map(|g| g.limits().clone()),
        adapters_found,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
        return Ok(());
    }
    println!("fmgpu {}", info.version);
    println!(
        "backend: {} (requested {})",
        info.backend, info.requested_backend
    );
    if let Some(r) = &info.fallback_reason {
        println!("  fallback: {r}");
    }
    if let (Some(a), Some(l)) = (&info.adapter, &info.limits) {
        println!("adapter: {}", a.name);
        println!("  driver: {} ({})", a.driver, a.driver_info);
        println!("  device type: {}, backend: {}", a.device_type, a.backend);
        println!(
            "  subgroup size: {}..{} (workgroup lanes {})",
            l.subgroup_min_size,
            l.subgroup_max_size,
            l.lanes()
        );
        println!("limits the kernels use:");
        println!(
            "  max_storage_buffer_binding_size: {}",
            l.max_storage_buffer_binding_size
        );
        println!("  max_buffer_size: {}", l.max_buffer_size);
        println!(
            "  max_compute_workgroups_per_dimension: {}",
            l.max_compute_workgroups_per_dimension
        );
        println!(
            "  max_compute_invocations_per_workgroup: {}",
            l.max_compute_invocations_per_workgroup
        );
        println!(
            "  max_compute_workgroup_size_x: {}",
            l.max_compute_workgroup_size_x
        );
        println!(
            "  max_storage_buffers_per_shader_stage: {}",
            l.max_storage_buffers_per_shader_stage
        );
        println!(
            "  max_uniform_buffer_binding_size: {}",
            l.max_uniform_buffer_binding_size
        );
    }
    if !info.adapters_found.is_empty() {
        println!("adapters found:");
        for a in &info.adapters_found {
            println!("  {} ({}, {})", a.name, a.backend, a.device_type);
        }
    }
    Ok(())
}
