//! Criterion benches of the BVH reader (MB/s of text) and of forward kinematics
//! (joint-frames/s), both on the seeded 51-joint workload of `fmgpu::bench_data`.
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fmgpu::bench_data::{random_motion, skeleton_51};
use fmgpu::mocap::{bvh_to_string, global_poses, parse_bvh, Bvh, WriteOptions};
use std::hint::black_box;
use std::time::Duration;

const FRAMES: usize = 2000;

fn workload() -> Bvh {
    let skeleton = skeleton_51();
    let motion = random_motion(&skeleton, FRAMES, 1);
    Bvh { skeleton, motion }
}

fn parse(c: &mut Criterion) {
    let bvh = workload();
    let mut group = c.benchmark_group("bvh_parse_51_joints_2000_frames");
    group.measurement_time(Duration::from_secs(4));
    // Lossless text is what `fmgpu` writes by default; 6 decimals is typical of exporters.
    for (label, options) in [
        ("lossless", WriteOptions::default()),
        ("6_decimals", WriteOptions { decimals: Some(6) }),
    ] {
        let text = bvh_to_string(&bvh, &options).expect("valid bench data");
        match parse_bvh(text.as_bytes()) {
            Ok(parsed) if parsed.motion.values.len() == bvh.motion.values.len() => {}
            other => panic!("benchmark file does not parse back: {other:?}"),
        }
        group.throughput(Throughput::BytesDecimal(text.len() as u64));
        group.bench_function(label, |b| b.iter(|| parse_bvh(black_box(text.as_bytes()))));
    }
    group.finish();
}

fn fk(c: &mut Criterion) {
    let bvh = workload();
    let mut group = c.benchmark_group("fk_51_joints_2000_frames");
    group.measurement_time(Duration::from_secs(4));
    group.throughput(Throughput::Elements(
        (bvh.skeleton.joints.len() * bvh.motion.num_frames) as u64,
    ));
    group.bench_function("global_poses", |b| {
        b.iter(|| global_poses(black_box(&bvh.skeleton), black_box(&bvh.motion)))
    });
    group.finish();
}

criterion_group!(benches, parse, fk);
criterion_main!(benches);
