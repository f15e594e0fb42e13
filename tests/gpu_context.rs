//! The GPU context: adapter selection errors that list what exists, typed errors from
//! the error scopes, the device-lost path, and bounded waits.
mod common;

use std::sync::Arc;
use std::time::Duration;

use common::*;
use fmgpu::backend::{AnyBackend, BackendChoice};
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
fn the_adapter_is_described() {
    let Some(gpu) = test_gpu() else { return };
    let a = gpu.adapter();
    assert!(!a.name.is_empty() && !a.backend.is_empty());
    if a.device_type == "Cpu" && a.driver.to_lowercase().contains("llvmpipe") {
        assert!(a.name.contains("llvmpipe"), "{a:?}");
        assert_eq!(gpu.limits().lanes(), 8, "lavapipe's SIMD width");
    }
    let l = gpu.limits();
    assert!(
        l.max_storage_buffer_binding_size >= 128 << 20 || l.max_storage_buffer_binding_size > 0
    );
    assert!(l.lanes() >= 1 && l.lanes() <= 64);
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
    if test_gpu().is_none() {
        return;
    }
    let gpu = Arc::new(Gpu::new(&GpuOptions::from_env().unwrap()).unwrap());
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
    if test_gpu().is_none() {
        return;
    }
    let opts = GpuOptions {
        poll_timeout: Duration::from_nanos(1),
        ..GpuOptions::from_env().unwrap()
    };
    let backend = GpuBackend::open(&opts).unwrap();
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
    let other = GpuBackend::open(&GpuOptions::from_env().unwrap()).unwrap();
    let (q, r) = workload();
    let refs = other
        .upload(&fmgpu::engine::Trajectories::from_slices(4, [r.get(0)]).unwrap())
        .unwrap();
    assert!(gpu
        .dtw(&q, &refs, Pairs::Matrix, &DtwOptions::new())
        .is_err());
}
