//! The GPU context: adapter selection errors that list what exists, the limits the
//! kernels chunk to (the device's, or the overrides) and chunking within them, typed
//! errors from the error scopes, the device-lost path, and bounded waits.
mod common;

use std::sync::Arc;
use std::time::Duration;

use common::*;
use fmgpu::backend::{AnyBackend, BackendChoice};
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{Backend, DtwOptions, EngineError, Pairs};
use fmgpu::gpu::{Gpu, GpuBackend, GpuError, GpuOptions};
use fmgpu::rng::Rng;

#[test]
fn unknown_adapter_name_is_a_typed_error_listing_the_adapters() {
    let Some(gpu) = test_gpu() else { return };
    let opts = GpuOptions {
        adapter_name: Some("no-such-adapter-xyz".into()),
        ..GpuOptions::default()
    };
    match Gpu::new(&opts) {
        Err(e @ GpuError::NoAdapter { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains("no-such-adapter-xyz"), "{msg}");
            assert!(
                msg.contains(&gpu.adapter().name),
                "the message lists the adapters found: {msg}"
            );
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("an adapter matched a nonsense name"),
    }
    // The choice `gpu` turns it into an error, `auto` into the CPU backend plus a warning.
    assert!(AnyBackend::open(BackendChoice::Gpu, &opts).is_err());
    let (b, warning) = AnyBackend::open(BackendChoice::Auto, &opts).unwrap();
    assert_eq!(b.name(), "cpu");
    assert!(warning.is_some_and(|w| w.contains("CPU")));
    let (c, w) = AnyBackend::open(BackendChoice::Cpu, &opts).unwrap();
    assert_eq!((c.name(), w), ("cpu", None));
}

#[test]
fn the_limits_are_the_devices_and_meet_what_the_kernels_need() {
    let Some(gpu) = test_gpu() else { return };
    let a = gpu.adapter();
    assert!(!a.name.is_empty() && !a.backend.is_empty(), "{a:?}");
    // Without overrides the kernels chunk to the device's own limits, nothing lower.
    let (l, d) = (gpu.limits(), gpu.device().limits());
    assert_eq!(
        l.max_storage_buffer_binding_size,
        d.max_storage_buffer_binding_size
    );
    assert_eq!(l.max_buffer_size, d.max_buffer_size);
    assert_eq!(
        l.max_compute_workgroups_per_dimension,
        d.max_compute_workgroups_per_dimension
    );
    assert_eq!(
        l.max_compute_invocations_per_workgroup,
        d.max_compute_invocations_per_workgroup
    );
    assert_eq!(
        l.max_compute_workgroup_size_x,
        d.max_compute_workgroup_size_x
    );
    assert_eq!(
        l.max_uniform_buffer_binding_size,
        d.max_uniform_buffer_binding_size
    );
    assert_eq!(
        l.max_binding(),
        d.max_storage_buffer_binding_size.min(d.max_buffer_size)
    );
    // The device is opened with the adapter's limits, so at least WebGPU's defaults
    // (wgpu::Limits::default(): 128 MiB bindings, 256 MiB buffers, 65,535 workgroups per
    // dimension, 64 KiB uniform bindings; the DTW kernels bind a 64 KiB uniform block).
    assert!(l.max_storage_buffer_binding_size >= 128 << 20, "{l:?}");
    assert!(l.max_buffer_size >= 256 << 20, "{l:?}");
    assert!(l.max_compute_workgroups_per_dimension >= 65_535, "{l:?}");
    assert!(l.max_uniform_buffer_binding_size >= 64 << 10, "{l:?}");
    // One subgroup per workgroup: what QUIRKS says the adapter has, else 1 to 64.
    match known_lanes(&gpu) {
        Some(n) => assert_eq!(l.lanes(), n, "{}", a.name),
        None => assert!((1..=64).contains(&l.lanes()), "{l:?}"),
    }
}

#[test]
fn overrides_lower_the_limits_and_chunking_honours_them() {
    const BYTES: u64 = 32 * 1024;
    let Some(small) = test_gpu_limited(BYTES) else {
        return;
    };
    // What tests/common asked for: 32 KiB bindings and buffers, 7 × 7 workgroups.
    let l = small.limits();
    assert_eq!(l.max_storage_buffer_binding_size, BYTES);
    assert_eq!(l.max_buffer_size, BYTES);
    assert_eq!(l.max_binding(), BYTES);
    assert_eq!(l.max_compute_workgroups_per_dimension, 7);
    // The device itself is opened with the lowered limits (its buffers keep room for the
    // kernels' 64 KiB uniform block), so a binding or a dispatch past them would be a
    // validation error, not a silent success.
    let d = small.device().limits();
    assert_eq!(d.max_storage_buffer_binding_size, BYTES);
    assert_eq!(d.max_compute_workgroups_per_dimension, 7);
    assert_eq!(d.max_buffer_size, 64 * 1024);
    // 400 references of 16 frames: 100 KiB of values, so at least 4 bindings; 8 queries
    // against blocks of at most 64 references: at least 56 tiles, more than one 7 × 7 grid.
    let mut rng = Rng::new(5);
    let q = quat_set(&mut rng, 8, 16..=16);
    let r = quat_set(&mut rng, 400, 16..=16);
    let backend = GpuBackend::with_gpu(Arc::clone(&small));
    let refs = backend.upload(&r).unwrap();
    let raw_bytes = (r.data().len() * 4) as u64;
    assert!(
        refs.part_count() as u64 >= raw_bytes.div_ceil(BYTES),
        "{} parts for {raw_bytes} bytes",
        refs.part_count()
    );
    let opts = DtwOptions::new().cost(fmgpu::engine::FrameCost::Quaternion);
    let got = backend.dtw(&q, &refs, Pairs::Matrix, &opts).unwrap();
    let cpu = CpuBackend::new();
    let want = cpu
        .dtw(&q, &cpu.upload(&r).unwrap(), Pairs::Matrix, &opts)
        .unwrap();
    for (k, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!(close(*g, *w, 1e-4, 1e-6), "pair {k}: gpu {g} cpu {w}");
    }
    small.check_health("after the chunked DTW").unwrap();
}

#[test]
fn validation_errors_are_caught_by_the_scopes() {
    let Some(gpu) = test_gpu() else { return };
    // A buffer with incompatible usages is a validation error, caught and typed.
    let r = gpu.scoped("making a bad buffer", || {
        gpu.device().create_buffer(&wgpu::BufferDescriptor {
            label: Some("bad"),
            size: 64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        })
    });
    match r {
        Err(GpuError::Validation { context, message }) => {
            assert_eq!(context, "making a bad buffer");
            assert!(!message.is_empty());
        }
        other => panic!("expected a validation error, got {:?}", other.map(|_| ())),
    }
    // The context stays usable afterwards.
    gpu.check_health("after").unwrap();
    let huge = gpu.limits().max_binding() + 16;
    assert!(matches!(
        gpu.output_buffer("too big", huge),
        Err(GpuError::TooLarge { .. })
    ));
}

fn workload() -> (fmgpu::engine::Trajectories, fmgpu::engine::Trajectories) {
    let mut rng = Rng::new(4);
    (
        quat_set(&mut rng, 1, 64..=64),
        quat_set(&mut rng, 4000, 64..=64),
    )
}

#[test]
fn a_lost_device_gives_a_typed_error() {
    let Some(gpu) = own_test_gpu(env_options()) else {
        return;
    };
    let backend = GpuBackend::with_gpu(Arc::clone(&gpu));
    let (q, r) = workload();
    let refs = backend.upload(&r).unwrap();
    gpu.device().destroy();
    let err = backend
        .dtw(&q, &refs, Pairs::Matrix, &DtwOptions::new())
        .unwrap_err();
    assert!(
        matches!(err, EngineError::Gpu(GpuError::DeviceLost { .. })),
        "{err}"
    );
    // And it stays lost (no panic on later calls either).
    assert!(backend.upload(&r).is_err());
}

#[test]
fn waits_are_bounded() {
    let opts = GpuOptions {
        poll_timeout: Duration::from_nanos(1),
        ..env_options()
    };
    let Some(gpu) = own_test_gpu(opts) else {
        return;
    };
    let backend = GpuBackend::with_gpu(gpu);
    let (q, r) = workload();
    let refs = backend.upload(&r).unwrap();
    // Pipeline compilation is synchronous, the dispatch is not: 4000 warps cannot finish
    // in a nanosecond.
    let err = backend
        .dtw(&q, &refs, Pairs::Matrix, &DtwOptions::new())
        .unwrap_err();
    assert!(
        matches!(err, EngineError::Gpu(GpuError::Timeout { .. })),
        "{err}"
    );
}

#[test]
fn references_from_another_context_are_rejected() {
    let Some(gpu) = test_backend() else { return };
    let other = GpuBackend::open(&env_options()).unwrap();
    let (q, r) = workload();
    let refs = other
        .upload(&fmgpu::engine::Trajectories::from_slices(4, [r.get(0)]).unwrap())
        .unwrap();
    assert!(gpu
        .dtw(&q, &refs, Pairs::Matrix, &DtwOptions::new())
        .is_err());
}
