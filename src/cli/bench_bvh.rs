//! `fmgpu bench bvh`: BVH parse throughput (MB/s) and forward-kinematics throughput
//! (joint-frames/s) on the seeded 51-joint workload of `fmgpu::bench_data`, one thread.
use anyhow::{ensure, Result};
use clap::Args;
use fmgpu::bench_data::{random_motion, skeleton_51};
use fmgpu::mocap::{bvh_to_string, global_poses, parse_bvh, Bvh, WriteOptions};
use std::hint::black_box;
use std::time::{Duration, Instant};

/// Measure BVH parsing and forward kinematics on a seeded 51-joint skeleton.
///
/// Each figure is the median of repeated timed runs (at least 5) over about `--seconds`.
/// MB are 10^6 bytes of BVH text, written losslessly (shortest exact f32 text).
///
/// Example: fmgpu bench bvh --frames 2000 --seconds 3 --json
#[derive(Args, Debug, Clone)]
pub struct BenchBvhArgs {
    /// Frames of motion in the generated file (the bench parses the whole file per run).
    #[arg(long, default_value_t = 2000)]
    pub frames: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Time to spend on each of the two measurements, in seconds.
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
}

const MIN_RUNS: usize = 5;

/// Times `f` repeatedly for about `budget` (at least [`MIN_RUNS`] times); median seconds.
fn median_run(budget: Duration, mut f: impl FnMut()) -> (f64, usize) {
    f(); // warm caches and the allocator before timing
    let started = Instant::now();
    let mut times = Vec::new();
    while times.len() < MIN_RUNS || started.elapsed() < budget {
        let t = Instant::now();
        f();
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], times.len())
}

pub fn run(args: &BenchBvhArgs) -> Result<()> {
    ensure!(args.frames > 0, "--frames must be at least 1");
    ensure!(
        args.seconds.is_finite() && args.seconds > 0.0,
        "--seconds must be a positive number"
    );
    let budget = Duration::from_secs_f64(args.seconds);
    let skeleton = skeleton_51();
    let motion = random_motion(&skeleton, args.frames, 1);
    let bvh = Bvh { skeleton, motion };
    let text = bvh_to_string(&bvh, &WriteOptions::default())?;
    // A parser that skipped work would show here, not as a fine figure.
    ensure!(
        parse_bvh(text.as_bytes())? == bvh,
        "parsed benchmark file differs from the generated capture"
    );

    let (parse_s, parse_runs) = median_run(budget, || {
        let _ = black_box(parse_bvh(black_box(text.as_bytes())));
    });
    let (fk_s, fk_runs) = median_run(budget, || {
        black_box(global_poses(
            black_box(&bvh.skeleton),
            black_box(&bvh.motion),
        ));
    });
    let joints = bvh.skeleton.joints.len();
    let mb = text.len() as f64 / 1e6;
    let parse_mb_s = mb / parse_s;
    let joint_frames = (joints * args.frames) as f64;
    let fk_rate = joint_frames / fk_s;

    if args.json {
        let out = serde_json::json!({
            "joints": joints,
            "frames": args.frames,
            "channels_per_frame": bvh.motion.channels_per_frame,
            "file_bytes": text.len(),
            "parse_seconds_median": parse_s,
            "parse_runs": parse_runs,
            "parse_mb_per_s": parse_mb_s,
            "fk_seconds_median": fk_s,
            "fk_runs": fk_runs,
            "fk_joint_frames_per_s": fk_rate,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "workload: {joints} joints, {} frames, {} channels/frame, {:.2} MB of BVH text",
            args.frames, bvh.motion.channels_per_frame, mb
        );
        println!(
            "parse: {parse_mb_s:.1} MB/s (median {:.2} ms over {parse_runs} runs)",
            parse_s * 1e3
        );
        println!(
            "fk:    {:.2} M joint-frames/s (median {:.2} ms over {fk_runs} runs)",
            fk_rate / 1e6,
            fk_s * 1e3
        );
    }
    Ok(())
}
