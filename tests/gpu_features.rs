//! Segment features and class statistics on the GPU against the CPU mirror: ragged
//! batches, 0/1/2-frame segments, overlapping segments, empty batches, and batches
//! split over several dispatches by lowered limits. Tolerance: 1e-4 relative.
mod common;

use common::*;
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{synthetic, Backend, FeatureTable, FrameRange, SegmentBatch, SegmentFeatures};
use fmgpu::gpu::GpuBackend;
use fmgpu::rng::Rng;
use glam::{Quat, Vec3};

struct Batch {
    pos: Vec<Vec3>,
    rot: Vec<Quat>,
    segs: Vec<FrameRange>,
}

fn batch(rng: &mut Rng, n_segs: usize, max_len: usize) -> Batch {
    let mut b = Batch {
        pos: Vec::new(),
        rot: Vec::new(),
        segs: Vec::new(),
    };
    for _ in 0..n_segs {
        let len = match rng.below(6) {
            0 => rng.below(3), // 0, 1 or 2 frames
            _ => 3 + rng.below(max_len),
        };
        b.segs.push(FrameRange {
            start: b.pos.len() as u32,
            len: len as u32,
        });
        b.pos.extend(synthetic::wrist_positions(rng, len));
        b.rot.extend(synthetic::wrist_orientations(rng, len));
    }
    // An overlapping segment over the middle of the batch.
    if b.pos.len() > 10 {
        b.segs.push(FrameRange { start: 3, len: 7 });
    }
    b
}

fn feature_values(f: &SegmentFeatures) -> [f32; 9] {
    let q = f.mean_orientation;
    [
        f.distance,
        q.x,
        q.y,
        q.z,
        q.w,
        f.mean_speed,
        f.mean_angular_speed,
        f.mean_acceleration,
        f.mean_angular_acceleration,
    ]
}

fn compare(gpu: &GpuBackend, seed: u64, b: &Batch, fps: f32) {
    let sb = SegmentBatch {
        positions: &b.pos,
        rotations: &b.rot,
        segments: &b.segs,
        fps,
    };
    let g = gpu.segment_features(&sb).unwrap();
    let c = CpuBackend::new().segment_features(&sb).unwrap();
    assert_eq!(g.len(), b.segs.len());
    for (k, (a, e)) in g.iter().zip(&c).enumerate() {
        // Quaternion components live in [-1, 1]; an absolute floor of 1e-5 covers the
        // ones near zero.
        for (x, y) in feature_values(a).iter().zip(feature_values(e)) {
            assert!(
                close(*x, y, 1e-4, 1e-5),
                "seed {seed} segment {k} ({:?}): gpu {a:?} cpu {e:?}",
                b.segs[k]
            );
        }
    }
}

#[test]
fn features_match_cpu() {
    let Some(gpu) = test_backend() else { return };
    for seed in 0..5u64 {
        let mut rng = Rng::new(seed);
        let n = [1usize, 7, 65, 200, 333][seed as usize];
        let b = batch(&mut rng, n, 150);
        compare(&gpu, seed, &b, [30.0, 60.0, 120.0][seed as usize % 3]);
    }
}

#[test]
fn empty_batch() {
    let Some(gpu) = test_backend() else { return };
    let out = gpu
        .segment_features(&SegmentBatch {
            positions: &[],
            rotations: &[],
            segments: &[],
            fps: 60.0,
        })
        .unwrap();
    assert!(out.is_empty());
}

#[test]
fn chunked_features_match_cpu() {
    // 4 KiB bindings hold 256 frames of rotations: the batch needs many dispatches.
    let Some(small) = test_gpu_limited(4 * 1024).map(GpuBackend::with_gpu) else {
        return;
    };
    let mut rng = Rng::new(9);
    let b = batch(&mut rng, 120, 60);
    assert!(b.pos.len() > 4 * 256);
    compare(&small, 9, &b, 60.0);
    // One segment over the binding is a typed error.
    let long = batch(&mut rng, 0, 0);
    let mut long = long;
    long.pos = synthetic::wrist_positions(&mut rng, 300);
    long.rot = synthetic::wrist_orientations(&mut rng, 300);
    long.segs = vec![FrameRange { start: 0, len: 300 }];
    let err = small
        .segment_features(&SegmentBatch {
            positions: &long.pos,
            rotations: &long.rot,
            segments: &long.segs,
            fps: 60.0,
        })
        .unwrap_err();
    assert!(
        err.to_string().contains("max_storage_buffer_binding_size"),
        "{err}"
    );
}

#[test]
fn class_stats_match_cpu() {
    let Some(gpu) = test_backend() else { return };
    class_stats_case(&gpu, 0..6);
}

#[test]
fn chunked_class_stats_match_cpu() {
    // 7 × 7 workgroups per dispatch: tables with more than 49 (class, feature) cells need
    // several dispatches.
    let Some(small) = test_gpu_limited(64 * 1024).map(GpuBackend::with_gpu) else {
        return;
    };
    class_stats_case(&small, 6..12);
}

fn class_stats_case(gpu: &GpuBackend, seeds: std::ops::Range<u64>) {
    let cpu = CpuBackend::new();
    for seed in seeds {
        let mut rng = Rng::new(seed);
        let rows = [0usize, 1, 63, 64, 65, 1000][seed as usize % 6];
        let (nf, nc) = if seed >= 6 {
            (9, 8)
        } else {
            (1 + rng.below(9), 1 + rng.below(7))
        };
        let values: Vec<f32> = (0..rows * nf)
            .map(|_| 50.0 + 3.0 * rng.normal() as f32)
            .collect();
        let classes: Vec<u32> = (0..rows).map(|_| rng.below(nc) as u32).collect();
        let table = FeatureTable {
            values: &values,
            n_features: nf,
            classes: &classes,
            n_classes: nc,
        };
        let g = gpu.class_stats(&table).unwrap();
        let c = cpu.class_stats(&table).unwrap();
        assert_eq!(g.count, c.count, "seed {seed}");
        for k in 0..nc * nf {
            assert!(
                close(g.mean[k], c.mean[k], 1e-4, 1e-6),
                "seed {seed} cell {k}: {} vs {}",
                g.mean[k],
                c.mean[k]
            );
            assert!(
                close(g.std[k], c.std[k], 1e-4, 1e-6),
                "seed {seed} cell {k}: {} vs {}",
                g.std[k],
                c.std[k]
            );
            assert!(g.mean[k].is_finite() && g.std[k].is_finite());
        }
    }
}
