//! Segment features and class statistics on the GPU against the CPU mirror: ragged
//! batches, 0/1/2-frame segments, overlapping segments, empty batches, and batches
//! split over several dispatches by lowered limits, segments past lavapipe's loop limit and
//! the resumable kernel stopped every few frames. Tolerance: 1e-4 relative.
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

impl Batch {
    /// The features of every segment at 60 fps on `backend`.
    fn features<B: Backend>(&self, backend: &B) -> fmgpu::engine::Result<Vec<SegmentFeatures>> {
        backend.segment_features(&SegmentBatch {
            positions: &self.pos,
            rotations: &self.rot,
            segments: &self.segs,
            fps: 60.0,
        })
    }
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

/// Segments of the given lengths, back to back.
fn batch_of_lengths(rng: &mut Rng, lens: &[usize]) -> Batch {
    let mut b = Batch {
        pos: Vec::new(),
        rot: Vec::new(),
        segs: Vec::new(),
    };
    for &len in lens {
        b.segs.push(FrameRange {
            start: b.pos.len() as u32,
            len: len as u32,
        });
        b.pos.extend(synthetic::wrist_positions(rng, len));
        b.rot.extend(synthetic::wrist_orientations(rng, len));
    }
    b
}

#[test]
fn segments_past_the_drivers_loop_limit_match_cpu() {
    // lavapipe ends a loop after 65535 iterations without an error; the single-pass kernel
    // this replaced returned the features of the first 65535 frames of these (a whole
    // idle-hand take of 18 or 39 minutes at 60 fps is one segment).
    let Some(gpu) = test_backend() else { return };
    let seed = 70_000;
    let b = batch_of_lengths(&mut Rng::new(seed), &[40, 70_000, 5, 140_000, 2, 65_536]);
    compare(&gpu, seed, &b, 60.0);
}

#[test]
fn resuming_every_few_frames_changes_no_bit() {
    let Some(gpu) = test_backend() else { return };
    let seed = 71;
    let mut rng = Rng::new(seed);
    let mut b = batch(&mut rng, 150, 90);
    b.segs.push(FrameRange { start: 0, len: 1 });
    let want = b.features(&gpu).unwrap();
    // 1 and 2 frames a dispatch cross the first-frame and acceleration starts; 37 and 64
    // stop at odd places; a 2 × 2 grid makes several chunks.
    for (budget, grid) in [(1u32, None), (2, None), (37, None), (64, Some(2u32))] {
        let Some(small) = test_backend_with_budget(Some(budget), grid) else {
            return;
        };
        let got = b.features(&small).unwrap();
        for (k, (g, w)) in got.iter().zip(&want).enumerate() {
            for (x, y) in feature_values(g).iter().zip(feature_values(w)) {
                assert_eq!(
                    x.to_bits(),
                    y.to_bits(),
                    "seed {seed} budget {budget} segment {k} ({:?}): {g:?} vs {w:?}",
                    b.segs[k]
                );
            }
        }
    }
}

#[test]
fn loops_cut_short_by_the_driver_are_an_error_not_features() {
    // A budget far past lavapipe's loop limit: one dispatch per chunk, cut short there.
    let Some(gpu) = test_backend_with_budget(Some(50_000_000), None) else {
        return;
    };
    let b = batch_of_lengths(&mut Rng::new(72), &[30, 70_000]);
    let got = b.features(&gpu);
    // Where QUIRKS lists a loop limit the long segment must be cut short and reported;
    // elsewhere it must finish with the CPU's features.
    if let Some(limit) = loop_limit(gpu.gpu()) {
        let err = got.expect_err("the driver cut the loop short, yet features came back");
        assert!(
            err.to_string().contains("did not finish"),
            "limit {limit}: {err}"
        );
    } else {
        let cpu = b.features(&CpuBackend::new()).unwrap();
        for (g, c) in got.unwrap().iter().zip(&cpu) {
            for (x, y) in feature_values(g).iter().zip(feature_values(c)) {
                assert!(close(*x, y, 1e-4, 1e-5), "{g:?} vs {c:?}");
            }
        }
    }
}
