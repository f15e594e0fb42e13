//! The whole path on datasets_mini: a library of the gesture clips, a free-form take with
//! its fingers stripped, estimated with the default `Estimator`, assembled with local
//! transitions, given hands and written; read back, its fingers are nearer the take's true
//! fingers than the library's mean hand pose, and move.
use fmgpu::cpu::CpuBackend;
use fmgpu::estimate::pipeline::{EstimateOptions, Estimator};
use fmgpu::estimate::stats::{angle_between, mean_quat};
use fmgpu::library::build::{build_library, BuildOptions, LabelSource};
use fmgpu::mocap::{
    bvh_to_string, detect_hands, parse_bvh, read_bvh, remove_subtrees, HandSide, WriteOptions,
};
use fmgpu::motion::analysis::{analyze_hand, take_features, AnalysisOptions};
use fmgpu::motion::fingers::finger_rotations;
use fmgpu::synth::{assemble, write_fingers, HandFingers, Piece, SynthOptions};
use glam::Quat;
use std::path::{Path, PathBuf};

#[test]
fn a_stripped_free_form_take_gets_fingers_nearer_the_truth_than_the_mean_pose() {
    let mini = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets_mini");
    let mut inputs: Vec<PathBuf> = std::fs::read_dir(mini.join("gestures"))
        .expect("gestures")
        .map(|e| e.expect("entry").path())
        .collect();
    inputs.sort();
    let labels = LabelSource::from_csv(&mini.join("labels.csv")).expect("labels");
    let backend = CpuBackend::new();
    let (lib, _) = build_library(
        &backend,
        &inputs,
        &labels,
        &BuildOptions::default(),
        &|_, _| {},
    )
    .expect("library");

    let original = read_bvh(&mini.join("freeform/conversation_01.bvh")).expect("take");
    let hands = detect_hands(&original.skeleton).expect("hands");
    let roots: Vec<usize> = hands
        .iter()
        .flat_map(|m| finger_roots(&original, m))
        .collect();
    let input = remove_subtrees(&original, &roots).expect("strip");
    let input_hands = detect_hands(&input.skeleton).expect("body hands");
    assert!(!input_hands.has_fingers());

    let side = HandSide::Right;
    let map = input_hands.get(side).expect("right");
    let take = analyze_hand(&input, map, &AnalysisOptions::default()).expect("analysis");
    let features = take_features(&backend, &[&take])
        .expect("features")
        .remove(0);
    let estimator = Estimator::new(&backend, &lib, side, EstimateOptions::default()).expect("fit");
    let estimates = estimator
        .estimate(&take, &features)
        .expect("estimate")
        .segments;
    let pieces: Vec<Piece> = estimates
        .iter()
        .map(|e| Piece {
            start: e.start,
            end: e.end,
            phase: e.decision.as_ref().expect("decision").phase.phase,
            retrieved: &e.retrieved,
        })
        .collect();
    let layout = lib.working_layout(side).expect("layout");
    let frames = input.motion.num_frames;
    let a = assemble(
        &lib,
        &pieces,
        frames,
        input.motion.fps() as f32,
        layout,
        &SynthOptions::default(),
    )
    .expect("assemble");
    assert_eq!(a.transitions.len(), pieces.len() - 1);
    assert!(a.transitions.iter().all(|t| t.local_cost <= t.global_cost));
    let out = write_fingers(
        &input,
        &input_hands,
        &[HandFingers {
            side,
            layout: a.layout.clone(),
            rotations: a.rotations.clone(),
        }],
    )
    .expect("write");
    assert_eq!(out.added, vec![side]);
    let text = bvh_to_string(&out.bvh, &WriteOptions::default()).expect("text");
    let back = parse_bvh(text.as_bytes()).expect("read back");
    let found = detect_hands(&back.skeleton).expect("hands in the output");
    let got = finger_rotations(
        &back.skeleton,
        &back.motion,
        found.get(side).expect("right"),
    );
    let truth = finger_rotations(
        &original.skeleton,
        &original.motion,
        hands.get(side).unwrap(),
    );
    assert_eq!(got.len(), truth.len());

    let j = layout.joints.len();
    let error = |p: &[Quat]| -> f32 {
        p.iter()
            .zip(&truth)
            .map(|(a, b)| angle_between(*a, *b).to_degrees())
            .sum::<f32>()
            / truth.len() as f32
    };
    // The library's mean pose, per joint, over every right-hand library frame.
    let mut all: Vec<Vec<Quat>> = vec![Vec::new(); j];
    for (i, _) in lib
        .segments
        .iter()
        .enumerate()
        .filter(|(_, s)| s.side == side)
    {
        for (k, q) in lib.fingers(i).expect("fingers").iter().enumerate() {
            all[k % j].push(*q);
        }
    }
    let mean: Vec<Quat> = all
        .iter()
        .map(|v| mean_quat(v.iter().copied()).expect("mean"))
        .collect();
    let mean_pose: Vec<Quat> = (0..frames).flat_map(|_| mean.iter().copied()).collect();
    let (e_synth, e_mean) = (error(&got), error(&mean_pose));
    eprintln!("synthesised {e_synth:.2}°, mean pose {e_mean:.2}°");
    assert!(
        e_synth < e_mean,
        "synthesised {e_synth}° vs mean pose {e_mean}°"
    );
    // And not lifeless: the fingers move at least half as fast as the true ones.
    let speed = |r: &[Quat]| -> f32 {
        (1..frames)
            .map(|t| {
                (0..j)
                    .map(|k| angle_between(r[(t - 1) * j + k], r[t * j + k]))
                    .sum::<f32>()
            })
            .sum()
    };
    let ratio = speed(&got) / speed(&truth);
    assert!(ratio > 0.5, "finger speed ratio {ratio}");
}

/// The first joint of each finger chain of a hand (what stripping its fingers removes).
fn finger_roots(bvh: &fmgpu::mocap::Bvh, map: &fmgpu::mocap::HandMap) -> Vec<usize> {
    map.finger_joints()
        .into_iter()
        .filter(|&j| bvh.skeleton.joints[j].parent == Some(map.wrist()))
        .collect()
}
