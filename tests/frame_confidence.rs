//! The per-frame method knows when it does not know: a held-out take of gestures the
//! library holds is judged confident (≥ 0.75) on most frames of both hands (each frame
//! against the density of its nearest neighbour's class, so a hand that idles most of the
//! time does not make its strokes look like outliers), the same take played eight times
//! faster (wrist motion unlike any library frame) is not, a frame of confidence 0 gets
//! exactly the library's median pose (the fit's fallback), and a pull of ½ goes half as far
//! from it.
use fmgpu::cpu::CpuBackend;
use fmgpu::estimate::frames::FrameOptions;
use fmgpu::estimate::pipeline::{EstimateOptions, Estimator, FrameTune, Method};
use fmgpu::estimate::stats::angle_between;
use fmgpu::library::build::{build_library, BuildOptions, LabelSource};
use fmgpu::mocap::{detect_hands, read_bvh, Bvh, HandSide, Motion};
use fmgpu::motion::analysis::{analyze_hand, take_features};
use std::path::{Path, PathBuf};

fn mini() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets_mini")
}

/// `bvh` with every `step`-th frame kept at the same frame time: the motion `step` times
/// faster.
fn faster(bvh: &Bvh, step: usize) -> Bvh {
    let m = &bvh.motion;
    let frames: Vec<usize> = (0..m.num_frames).step_by(step).collect();
    let values = frames.iter().flat_map(|&f| m.frame(f)).copied().collect();
    Bvh {
        skeleton: bvh.skeleton.clone(),
        motion: Motion {
            frame_time: m.frame_time,
            num_frames: frames.len(),
            channels_per_frame: m.channels_per_frame,
            values,
        },
    }
}

#[test]
fn known_gestures_are_confident_unknown_motion_is_not_and_falls_to_the_median_pose() {
    let backend = CpuBackend::new();
    let mut files: Vec<PathBuf> = std::fs::read_dir(mini().join("gestures"))
        .expect("datasets_mini/gestures")
        .map(|e| e.expect("entry").path())
        .collect();
    files.sort();
    let held_out = files.remove(10);
    let labels = LabelSource::from_csv(&mini().join("labels.csv")).expect("labels.csv");
    let (lib, report) = build_library(
        &backend,
        &files,
        &labels,
        &BuildOptions::default(),
        &|_, _| {},
    )
    .expect("build");
    assert!(report.failed.is_empty(), "{:?}", report.failed);
    let take_bvh = read_bvh(&held_out).expect("held-out take");
    let options = EstimateOptions {
        method: Method::Frames,
        frames_tune: FrameTune::Off,
        frames: FrameOptions {
            smoothing_s: 0.0,
            ..FrameOptions::default()
        },
        ..EstimateOptions::default()
    };
    let mut unsure_frames = 0;
    for side in HandSide::ALL {
        let estimator = Estimator::new(&backend, &lib, side, options).expect("fit");
        let fit = estimator.frames.as_ref().expect("frame fit");
        assert!(fit.distance_scale > 0.0);
        let run_with = |estimator: &Estimator<'_, CpuBackend>, bvh: &Bvh| {
            let hands = detect_hands(&bvh.skeleton).expect("hands");
            let take = analyze_hand(bvh, hands.get(side).expect("hand"), &lib.build.analysis)
                .expect("analysis");
            let features = take_features(&backend, &[&take])
                .expect("features")
                .remove(0);
            estimator.estimate(&take, &features).expect("estimate")
        };
        let run = |bvh: &Bvh| run_with(&estimator, bvh);
        let share_at_least =
            |c: &[f32], x: f32| c.iter().filter(|&&c| c >= x).count() as f32 / c.len() as f32;
        let mean = |c: &[f32]| c.iter().sum::<f32>() / c.len() as f32;
        let known = run(&take_bvh);
        let c_known = known.confidence.as_ref().expect("confidence");
        assert!(
            share_at_least(c_known, 0.75) >= 0.9,
            "{side}: {} of the known take's frames at confidence ≥ 0.75",
            share_at_least(c_known, 0.75)
        );

        // Eight times faster: at most half the frames fully confident, and clearly less
        // confident on the whole (an idle hand sped up still looks much like an idle hand).
        let unknown = run(&faster(&take_bvh, 8));
        let c = unknown.confidence.as_ref().expect("confidence");
        assert!(
            share_at_least(c, 1.0) <= 0.5,
            "{side}: {} of the faster take's frames fully confident",
            share_at_least(c, 1.0)
        );
        assert!(
            mean(c) <= mean(c_known) - 0.2,
            "{side}: mean confidence {} faster against {} known",
            mean(c),
            mean(c_known)
        );
        let fingers = unknown.fingers.as_ref().expect("fingers");
        let joints = fit.fallback_pose.len();
        // Each pose is slerped from the fallback pose by the frame's confidence: no further
        // from it than c × 180° (exactly the fallback at 0).
        for (t, &ct) in c.iter().enumerate() {
            for (q, m) in fingers[t * joints..(t + 1) * joints]
                .iter()
                .zip(&fit.fallback_pose)
            {
                let bound = ct * std::f32::consts::PI + 1e-3;
                assert!(
                    angle_between(*q, *m) <= bound,
                    "{side} frame {t} (confidence {ct}): too far from the fallback pose"
                );
            }
        }
        unsure_frames += c.iter().filter(|&&c| c == 0.0).count();

        // A pull of ½ goes half as far from the fallback pose along the same arc, frame by
        // frame and joint by joint (the known take: mostly confident frames).
        let half = EstimateOptions {
            frames: FrameOptions {
                pull: 0.5,
                ..options.frames
            },
            ..options
        };
        let half_estimator = Estimator::new(&backend, &lib, side, half).expect("fit");
        let halfway = run_with(&half_estimator, &take_bvh);
        let full = known.fingers.as_ref().expect("fingers");
        let halfway = halfway.fingers.as_ref().expect("fingers");
        let mut moved = 0;
        for (t, (f, h)) in full.chunks(joints).zip(halfway.chunks(joints)).enumerate() {
            for ((f, h), m) in f.iter().zip(h).zip(&fit.fallback_pose) {
                let (far, near) = (angle_between(*f, *m), angle_between(*h, *m));
                assert!(
                    (near - 0.5 * far).abs() <= 2e-3,
                    "{side} frame {t}: {near} rad from the fallback at pull ½, {far} at 1"
                );
                moved += (far > 0.05) as usize;
            }
        }
        assert!(moved > 0, "{side}: no joint away from the fallback pose");
    }
    assert!(
        unsure_frames > 0,
        "no frame of confidence 0: the bound tested nothing"
    );
}
