//! Segment features and class statistics of the CPU backend against values computed by
//! hand (motions with known speed, acceleration and turning rate) and against an
//! independent f64 two-pass computation.
mod common;

use common::close;
use fmgpu::cpu::CpuBackend;
use fmgpu::engine::{Backend, EngineError, FeatureTable, FrameRange, SegmentBatch};
use fmgpu::rng::Rng;
use glam::{Quat, Vec3};

fn features(
    pos: &[Vec3],
    rot: &[Quat],
    segs: &[FrameRange],
    fps: f32,
) -> Vec<fmgpu::engine::SegmentFeatures> {
    CpuBackend::new()
        .segment_features(&SegmentBatch {
            positions: pos,
            rotations: rot,
            segments: segs,
            fps,
        })
        .unwrap()
}

#[test]
fn constant_velocity_and_turning_rate() {
    // 11 frames at 10 fps: x moves 0.1 m a frame (1 m/s), the wrist turns about z by
    // 0.1 rad a frame (1 rad/s); every other quaternion is stored with its sign flipped.
    let fps = 10.0;
    let pos: Vec<Vec3> = (0..11)
        .map(|t| Vec3::new(0.1 * t as f32, 0.0, 0.0))
        .collect();
    let rot: Vec<Quat> = (0..11)
        .map(|t| {
            let q = Quat::from_rotation_z(0.1 * t as f32);
            if t % 2 == 1 {
                -q
            } else {
                q
            }
        })
        .collect();
    let f = features(&pos, &rot, &[FrameRange { start: 0, len: 11 }], fps)[0];
    assert!(close(f.distance, 1.0, 1e-5, 0.0), "{f:?}");
    assert!(close(f.mean_speed, 1.0, 1e-5, 0.0), "{f:?}");
    assert!(f.mean_acceleration.abs() < 1e-3, "{f:?}");
    assert!(close(f.mean_angular_speed, 1.0, 1e-4, 0.0), "{f:?}");
    assert!(f.mean_angular_acceleration.abs() < 1e-3, "{f:?}");
    // Angles 0..1 rad symmetric about 0.5: the hemisphere-aligned mean is rot_z(0.5).
    let want = Quat::from_rotation_z(0.5);
    assert!(
        f.mean_orientation.dot(want).abs() > 1.0 - 1e-6,
        "{:?} vs {want:?}",
        f.mean_orientation
    );
}

#[test]
fn constant_acceleration_and_angular_acceleration() {
    // x = t²/2 frames² (second difference 1 frame⁻², so fps² m/s²); the angle about y is
    // α/2 (t/fps)², whose per-frame steps grow by α/fps² (so |Δω|·fps = α).
    let fps = 30.0;
    let alpha = 2.0f32;
    let pos: Vec<Vec3> = (0..9)
        .map(|t| Vec3::new(0.5 * (t * t) as f32, 0.0, 0.0))
        .collect();
    let rot: Vec<Quat> = (0..9)
        .map(|t| {
            let s = t as f32 / fps;
            Quat::from_rotation_y(0.5 * alpha * s * s)
        })
        .collect();
    let f = features(&pos, &rot, &[FrameRange { start: 0, len: 9 }], fps)[0];
    assert!(close(f.mean_acceleration, fps * fps, 1e-5, 0.0), "{f:?}");
    // x runs from 0 to 32 over 8 steps at 30 fps.
    assert!(close(f.distance, 32.0, 1e-5, 0.0), "{f:?}");
    assert!(close(f.mean_speed, 32.0 * fps / 8.0, 1e-5, 0.0), "{f:?}");
    assert!(
        close(f.mean_angular_acceleration, alpha, 1e-3, 0.0),
        "{f:?}"
    );
    // Mean angular speed: mean of the per-frame steps α(2t − 1)/(2 fps²), t = 1..8, times fps.
    let want: f32 = (1..9)
        .map(|t| alpha * (2 * t - 1) as f32 / (2.0 * fps * fps))
        .sum::<f32>()
        / 8.0
        * fps;
    assert!(
        close(f.mean_angular_speed, want, 1e-3, 0.0),
        "{} vs {want}",
        f.mean_angular_speed
    );
}

#[test]
fn short_segments() {
    let pos = [
        Vec3::ZERO,
        Vec3::new(0.0, 0.3, 0.4),
        Vec3::new(1.0, 1.0, 1.0),
    ];
    let q1 = Quat::from_rotation_x(0.2);
    let rot = [Quat::IDENTITY, q1, Quat::IDENTITY];
    let segs = [
        FrameRange { start: 0, len: 0 },
        FrameRange { start: 1, len: 1 },
        FrameRange { start: 0, len: 2 },
    ];
    let f = features(&pos, &rot, &segs, 50.0);
    // Empty: all zero, identity orientation.
    assert_eq!(f[0].distance, 0.0);
    assert_eq!(f[0].mean_orientation, Quat::IDENTITY);
    // One frame: its own orientation, no motion.
    assert!(f[1].mean_orientation.dot(q1) > 1.0 - 1e-6);
    assert_eq!(
        (f[1].distance, f[1].mean_speed, f[1].mean_angular_speed),
        (0.0, 0.0, 0.0)
    );
    // Two frames: one step of 0.5 m and 0.2 rad; no accelerations.
    assert!(close(f[2].distance, 0.5, 1e-6, 0.0));
    assert!(close(f[2].mean_speed, 25.0, 1e-6, 0.0));
    assert!(close(f[2].mean_angular_speed, 10.0, 1e-4, 0.0));
    assert_eq!(
        (f[2].mean_acceleration, f[2].mean_angular_acceleration),
        (0.0, 0.0)
    );
}

#[test]
fn bad_batches_are_rejected() {
    let cpu = CpuBackend::new();
    let pos = [Vec3::ZERO; 3];
    let rot = [Quat::IDENTITY; 3];
    let bad_range = SegmentBatch {
        positions: &pos,
        rotations: &rot,
        segments: &[FrameRange { start: 2, len: 2 }],
        fps: 30.0,
    };
    assert!(matches!(
        cpu.segment_features(&bad_range),
        Err(EngineError::Input(_))
    ));
    let bad_fps = SegmentBatch {
        segments: &[],
        fps: 0.0,
        ..bad_range
    };
    assert!(cpu.segment_features(&bad_fps).is_err());
    let nan = [Vec3::new(f32::NAN, 0.0, 0.0), Vec3::ZERO, Vec3::ZERO];
    let bad_value = SegmentBatch {
        positions: &nan,
        segments: &[],
        ..bad_range
    };
    assert!(cpu.segment_features(&bad_value).is_err());
    let short = SegmentBatch {
        rotations: &rot[..2],
        segments: &[],
        ..bad_range
    };
    assert!(cpu.segment_features(&short).is_err());
}

/// Mean and population standard deviation in f64, two passes, straight from the definition.
fn reference_stats(
    values: &[f32],
    nf: usize,
    classes: &[u32],
    c: u32,
    f: usize,
) -> (usize, f64, f64) {
    let xs: Vec<f64> = classes
        .iter()
        .enumerate()
        .filter(|(_, &k)| k == c)
        .map(|(row, _)| values[row * nf + f] as f64)
        .collect();
    if xs.is_empty() {
        return (0, 0.0, 0.0);
    }
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
    (xs.len(), mean, var.sqrt())
}

#[test]
fn class_stats_match_the_definition() {
    let cpu = CpuBackend::new();
    for seed in 0..10u64 {
        let mut rng = Rng::new(seed);
        let rows = rng.below(300);
        let nf = 1 + rng.below(8);
        let nc = 1 + rng.below(6);
        // A large offset with a small spread: Σf² − Nμ² would lose the spread entirely.
        let values: Vec<f32> = (0..rows * nf)
            .map(|_| 1000.0 + rng.range_f32(-0.01, 0.01))
            .collect();
        // With several classes the last stays empty; small tables leave one-row classes.
        let classes: Vec<u32> = (0..rows).map(|_| rng.below(nc.max(2) - 1) as u32).collect();
        let table = FeatureTable {
            values: &values,
            n_features: nf,
            classes: &classes,
            n_classes: nc,
        };
        let s = cpu.class_stats(&table).unwrap();
        for c in 0..nc {
            for f in 0..nf {
                let (count, mean, sd) = reference_stats(&values, nf, &classes, c as u32, f);
                assert_eq!(s.count[c] as usize, count, "seed {seed}");
                let (m, d) = (s.mean(c, f).unwrap() as f64, s.std(c, f).unwrap() as f64);
                assert!(
                    (m - mean).abs() <= 1e-6 * mean.abs(),
                    "seed {seed} class {c} feature {f}: mean {m} vs {mean}"
                );
                // Spread ~0.006 on values of 1000: f32 carries ~6e-5 absolute.
                assert!(
                    (d - sd).abs() <= 1e-4,
                    "seed {seed} class {c} feature {f}: std {d} vs {sd}"
                );
                assert!(d.is_finite() && m.is_finite());
            }
        }
    }
}

#[test]
fn class_stats_hand_example_and_errors() {
    let cpu = CpuBackend::new();
    // Class 0 rows: 1, 3 (mean 2, std 1); class 1: 10 (std 0); class 2 empty.
    let values = [1.0, 10.0, 3.0];
    let classes = [0, 1, 0];
    let table = FeatureTable {
        values: &values,
        n_features: 1,
        classes: &classes,
        n_classes: 3,
    };
    let s = cpu.class_stats(&table).unwrap();
    assert_eq!(s.count, vec![2, 1, 0]);
    assert_eq!(s.mean, vec![2.0, 10.0, 0.0]);
    assert_eq!(s.std, vec![1.0, 0.0, 0.0]);
    let bad = FeatureTable {
        classes: &[0, 3, 0],
        ..table
    };
    assert!(cpu.class_stats(&bad).is_err());
    let ragged = FeatureTable {
        values: &values[..2],
        ..table
    };
    assert!(cpu.class_stats(&ragged).is_err());
}
