//! The estimation pipeline end to end on the committed dataset (CPU backend, so it runs
//! anywhere): the cross-validated figures the issue asks for stay where they were measured,
//! and an input on another skeleton (other joint names, metres, no finger joints) is
//! estimated exactly as the same motion on the library's own skeleton.
mod common;

use fmgpu::cpu::CpuBackend;
use fmgpu::dataset::{generate_take, DatasetConfig, GestureType, TakeSpec};
use fmgpu::estimate::pipeline::{EstimateOptions, Estimator, Method};
use fmgpu::eval::{cross_validate, CvMode, EvalOptions};
use fmgpu::gpu::GpuBackend;
use fmgpu::library::build::{build_library, BuildOptions, LabelSource};
use fmgpu::library::Library;
use fmgpu::mocap::{detect_hands, scale_lengths, Bvh, HandSide, Motion, Skeleton};
use fmgpu::motion::analysis::{analyze_hand, take_features, AnalysisOptions};
use fmgpu::motion::Phase;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn mini() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets_mini")
}

/// The 64 committed gesture clips as one library (built once for all tests).
fn library() -> &'static Library {
    static LIB: OnceLock<Library> = OnceLock::new();
    LIB.get_or_init(|| {
        let dir = mini().join("gestures");
        let mut inputs: Vec<PathBuf> = std::fs::read_dir(&dir)
            .expect("datasets_mini/gestures")
            .map(|e| e.expect("entry").path())
            .collect();
        inputs.sort();
        let labels = LabelSource::from_csv(&mini().join("labels.csv")).expect("labels.csv");
        let (lib, report) = build_library(
            &CpuBackend::new(),
            &inputs,
            &labels,
            &BuildOptions::default(),
            &|_, _| {},
        )
        .expect("build");
        assert!(report.failed.is_empty(), "{:?}", report.failed);
        lib
    })
}

#[test]
fn library_of_the_mini_dataset_has_the_papers_segment_counts() {
    let lib = library();
    let right: Vec<_> = lib
        .segments
        .iter()
        .filter(|s| s.side == HandSide::Right)
        .collect();
    // 64 right-hand gestures: 59 cut in 3 segments, 5 (an extra stroke) in 4, as in the
    // paper's data: 197 segments.
    assert_eq!(right.len(), 197);
    assert_eq!(lib.labels.len(), 8);
    assert_eq!(lib.sources.len(), 64);
    let active = right.iter().filter(|s| s.phase == Phase::Active).count();
    assert_eq!(active, 59 + 2 * 5);
}

#[test]
fn cross_validation_figures_hold() {
    let report = cross_validate(
        &CpuBackend::new(),
        library(),
        &EvalOptions {
            cv: CvMode::Segment,
            oracle: false,
            only: ["mousas/auto", "frames"].map(String::from).to_vec(),
            ..EvalOptions::default()
        },
    )
    .expect("eval");
    let get = |name: &str| {
        report
            .methods
            .iter()
            .find(|m| m.method == name)
            .unwrap_or_else(|| panic!("no {name} row"))
    };
    let ours = get("mousas/auto");
    let phase = ours.phase_accuracy.expect("phase");
    let gesture = ours.type_accuracy.expect("type");
    let fingers = ours.finger_error_deg.expect("fingers");
    // The bars, measured with the defaults (see the closing note for the figures).
    assert!(phase >= 0.98, "phase accuracy {phase}");
    assert!(gesture >= 0.90, "type accuracy {gesture}");
    // On this easy set the retrieval closes most of the gap to the mean pose (4.2° vs 9.5°
    // when measured); a regression that lost it would show.
    let mean_pose = get("mean-pose").finger_error_deg.expect("mean pose");
    assert!(
        fingers < 0.6 * mean_pose,
        "{fingers} vs mean pose {mean_pose}"
    );
    // Every held-out segment is accounted for, on both hands.
    assert_eq!(ours.segments, library().len());
    // The per-frame default closes as much of the gap on this easy set (4.3° measured).
    let frames = get("frames").finger_error_deg.expect("frames");
    assert!(
        frames < 0.6 * mean_pose,
        "{frames} vs mean pose {mean_pose}"
    );
    let speed = get("frames").speed_ratio.expect("speed");
    assert!((0.6..=1.6).contains(&speed), "speed ratio {speed}");
    // Eq. 1 as printed (OR) is biased towards active and loses to the summed rule.
    let choice = |n: &str| {
        report
            .phase_choices
            .iter()
            .find(|c| c.0 == n)
            .map(|c| c.1)
            .expect("phase choice")
    };
    assert!(choice("or") < choice("sum"), "{:?}", report.phase_choices);
}

/// `bvh` with its finger joints removed (a body-only capture, as fmgpu's inputs are).
fn without_fingers(bvh: &Bvh) -> Bvh {
    let is_finger = |name: &str| {
        ["Thumb", "Index", "Middle", "Ring", "Pinky"]
            .iter()
            .any(|f| name.contains(f))
    };
    let keep: Vec<usize> = (0..bvh.skeleton.joints.len())
        .filter(|&j| !is_finger(&bvh.skeleton.joints[j].name))
        .collect();
    let mut joints = Vec::new();
    let mut columns = Vec::new();
    for &j in &keep {
        let mut joint = bvh.skeleton.joints[j].clone();
        joint.parent = joint
            .parent
            .map(|p| keep.iter().position(|&k| k == p).expect("parent kept"));
        columns.extend(joint.first_channel..joint.first_channel + joint.channels.len());
        joint.first_channel = columns.len() - joint.channels.len();
        if bvh.skeleton.joints[j].name.ends_with("Hand") {
            joint.end_site = Some(glam::Vec3::new(0.0, -8.0, 0.0));
        }
        joints.push(joint);
    }
    let m = &bvh.motion;
    let values = (0..m.num_frames)
        .flat_map(|f| columns.iter().map(move |&c| m.frame(f)[c]))
        .collect();
    Bvh {
        skeleton: Skeleton { joints },
        motion: Motion {
            frame_time: m.frame_time,
            num_frames: m.num_frames,
            channels_per_frame: columns.len(),
            values,
        },
    }
}

#[test]
fn an_input_on_another_skeleton_is_estimated_like_the_original() {
    // A take the library has not seen (another seed), on the library's skeleton...
    let config = DatasetConfig {
        seed: 99,
        ..DatasetConfig::default()
    };
    let spec = TakeSpec::Gesture {
        gesture: GestureType::Wipe,
        rep: 0,
        variant: 0,
        extra_stroke: false,
    };
    let original = generate_take(&config, "input.bvh", &spec)
        .expect("take")
        .bvh;
    // ...and the same motion as a Mixamo-named, metre-scaled, body-only capture.
    let mut other = without_fingers(&original);
    for j in &mut other.skeleton.joints {
        j.name = format!("mixamorig:{}", j.name);
    }
    scale_lengths(&mut other, 0.01);

    let backend = CpuBackend::new();
    let lib = library();
    let estimator = Estimator::new(
        &backend,
        lib,
        HandSide::Right,
        EstimateOptions {
            method: Method::Mousas,
            ..EstimateOptions::default()
        },
    )
    .expect("estimator");
    let run = |bvh: &Bvh| {
        let hands = detect_hands(&bvh.skeleton).expect("hands");
        let map = hands.get(HandSide::Right).expect("right hand");
        let take = analyze_hand(bvh, map, &AnalysisOptions::default()).expect("analysis");
        let features = take_features(&backend, &[&take])
            .expect("features")
            .remove(0);
        estimator
            .estimate(&take, &features)
            .expect("estimate")
            .segments
    };
    let a = run(&original);
    let b = run(&other);
    assert!(a.len() >= 3, "{} segments", a.len());
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.start, x.end), (y.start, y.end));
        let (dx, dy) = (
            x.decision.as_ref().expect("d"),
            y.decision.as_ref().expect("d"),
        );
        assert_eq!(dx.phase.phase, dy.phase.phase);
        assert_eq!(dx.shortlist, dy.shortlist);
        let rx: Vec<u32> = x.retrieved.iter().map(|r| r.segment).collect();
        let ry: Vec<u32> = y.retrieved.iter().map(|r| r.segment).collect();
        assert_eq!(rx, ry);
        for (p, q) in x.retrieved.iter().zip(&y.retrieved) {
            assert!((p.distance - q.distance).abs() <= 1e-4 * p.distance.max(1e-3));
        }
    }
    // The stroke is found and typed as the gesture it is.
    let stroke = a
        .iter()
        .find(|e| {
            e.decision
                .as_ref()
                .is_some_and(|d| d.phase.phase == Phase::Active)
        })
        .expect("an active segment");
    let label = lib.label_of(stroke.retrieved[0].segment as usize);
    assert_eq!(label, Some(GestureType::Wipe.name()));
}

#[test]
fn the_gpu_backend_gives_the_same_cross_validation_as_the_cpu() {
    let Some(gpu) = common::test_gpu() else {
        return;
    };
    let options = EvalOptions {
        cv: CvMode::File,
        oracle: false,
        only: ["mousas/auto", "flat", "joerg2012", "frames", "frames/type"]
            .map(String::from)
            .to_vec(),
        ..EvalOptions::default()
    };
    let on_cpu = cross_validate(&CpuBackend::new(), library(), &options).expect("cpu eval");
    let on_gpu = cross_validate(&GpuBackend::with_gpu(gpu), library(), &options).expect("gpu eval");
    for (c, g) in on_cpu.methods.iter().zip(&on_gpu.methods) {
        assert_eq!(c.method, g.method);
        assert_eq!(c.phase_accuracy, g.phase_accuracy, "{}", c.method);
        assert_eq!(c.type_accuracy, g.type_accuracy, "{}", c.method);
        let (a, b) = (
            c.finger_error_deg.unwrap_or(0.0),
            g.finger_error_deg.unwrap_or(0.0),
        );
        assert!(
            (a - b).abs() <= 1e-3 * a.max(1.0),
            "{}: {a} vs {b}",
            c.method
        );
    }
    assert_eq!(on_cpu.confusion, on_gpu.confusion);
}

#[test]
fn trained_on_gestures_the_default_phase_carries_to_free_form_takes() {
    use fmgpu::dataset::Manifest;
    use fmgpu::estimate::model::PhaseChoice;
    use fmgpu::eval::cross_set::{cross_set, TestTake};
    use fmgpu::library::build::analyse_file;
    let manifest = Manifest::load(&mini().join("labels.json")).expect("manifest");
    let takes: Vec<TestTake> = ["conversation_01", "debate_01", "directions_01"]
        .iter()
        .map(|t| {
            let file = format!("freeform/{t}.bvh");
            TestTake {
                hands: analyse_file(&mini().join(&file), &BuildOptions::default()).expect("take"),
                truth: manifest.file(&file).expect("labels"),
            }
        })
        .collect();
    // The paper's method, whose phase decision this is about.
    let default = EstimateOptions {
        method: Method::Mousas,
        ..EstimateOptions::default()
    };
    let printed = PhaseChoice::parse("or").expect("or");
    let rows = cross_set(
        &CpuBackend::new(),
        library(),
        &takes,
        &default,
        &[default.model.phase, printed],
    )
    .expect("cross-set");
    assert_eq!(rows[0].phase, "knn");
    assert!(rows[0].phase_agreement >= 0.85, "{rows:?}");
    assert!(
        rows[0].phase_agreement > rows[1].phase_agreement + 0.2,
        "{rows:?}"
    );
    assert!(rows[0].type_agreement.expect("types") >= 0.9, "{rows:?}");
}

#[test]
fn takes_estimated_in_one_batch_match_one_by_one() {
    use fmgpu::library::build::analyse_file;
    // Free-form takes (passives between strokes, so contexts reach across segments) and
    // two clips, right hand; blending 2 so every segment has several retrievals.
    let files = [
        "freeform/conversation_01.bvh",
        "gestures/ok_03.bvh",
        "freeform/debate_01.bvh",
        "gestures/turn_05.bvh",
    ];
    let backend = CpuBackend::new();
    let takes: Vec<_> = files
        .iter()
        .map(|f| {
            let hands = analyse_file(&mini().join(f), &BuildOptions::default()).expect(f);
            hands
                .into_iter()
                .find(|h| h.side == HandSide::Right)
                .expect("right hand")
        })
        .collect();
    let refs: Vec<_> = takes.iter().collect();
    let features = take_features(&backend, &refs).expect("features");
    let batch: Vec<_> = takes
        .iter()
        .zip(&features)
        .map(|(t, f)| (t, &f[..]))
        .collect();
    for method in Method::ALL {
        let options = EstimateOptions {
            method,
            blend: 2,
            ..EstimateOptions::default()
        };
        let estimator =
            Estimator::new(&backend, library(), HandSide::Right, options).expect("estimator");
        let together = estimator.estimate_takes(&batch).expect("batch");
        assert_eq!(together.len(), takes.len());
        for (t, ((take, feats), got)) in batch.iter().zip(&together).enumerate() {
            let alone = estimator.estimate(take, feats).expect("alone");
            // The per-frame method gives the take's motion itself, the same either way.
            assert_eq!(got.fingers, alone.fingers, "{method:?} take {t}");
            if method == Method::Frames {
                let layout = library().working_layout(HandSide::Right).expect("layout");
                let frames = take.wrist.positions.len();
                let fingers = got.fingers.as_ref().expect("per-frame motion");
                assert_eq!(fingers.len(), frames * layout.joints.len());
            }
            let (got, alone) = (&got.segments, &alone.segments);
            assert_eq!(got.len(), alone.len(), "{method:?} take {t}");
            for (s, (a, b)) in got.iter().zip(alone).enumerate() {
                let at = format!("{method:?} take {t} segment {s}");
                assert_eq!((a.start, a.end), (b.start, b.end), "{at}");
                assert_eq!((a.phase, a.gesture), (b.phase, b.gesture), "{at}");
                assert_eq!(a.decision, b.decision, "{at}");
                assert_eq!(a.retrieved.len(), b.retrieved.len(), "{at}");
                if method == Method::Frames {
                    continue;
                }
                assert!(!a.retrieved.is_empty(), "{at}: nothing retrieved");
                for (x, y) in a.retrieved.iter().zip(&b.retrieved) {
                    assert_eq!((x.segment, &x.frames), (y.segment, &y.frames), "{at}");
                    assert_eq!(x.distance.to_bits(), y.distance.to_bits(), "{at}");
                }
                // The finger motion covers the input segment's frames, every joint.
                let lib = library();
                let best = a.retrieved[0].segment as usize;
                let layout = &lib.layouts[lib.segments[best].layout as usize];
                let rotations = estimator.fingers(a, layout).expect("fingers");
                assert_eq!(
                    rotations.len(),
                    (a.end - a.start + 1) * layout.joints.len(),
                    "{at}"
                );
            }
        }
    }
    // A feature list that does not belong to its take is refused, not truncated.
    let estimator = Estimator::new(
        &backend,
        library(),
        HandSide::Right,
        EstimateOptions::default(),
    )
    .expect("estimator");
    let short = &features[0][..features[0].len() - 1];
    let err = estimator
        .estimate_takes(&[(&takes[0], short)])
        .expect_err("mismatch");
    assert!(err.to_string().contains("feature rows"), "{err}");
}

#[test]
fn cross_validation_reports_every_stage_as_it_goes() {
    use fmgpu::eval::cross_validate_with_progress;
    use std::sync::Mutex;
    let seen: Mutex<Vec<(String, usize, usize)>> = Mutex::new(Vec::new());
    let options = EvalOptions {
        sides: vec![HandSide::Right],
        only: [
            "mousas/auto",
            "mousas/printed",
            "flat",
            "joerg2012",
            "frames",
        ]
        .map(String::from)
        .to_vec(),
        ..EvalOptions::default()
    };
    let report = cross_validate_with_progress(
        &CpuBackend::new(),
        library(),
        &options,
        &|what, done, total| seen.lock().unwrap().push((what.to_string(), done, total)),
    )
    .expect("eval");
    let seen = seen.into_inner().unwrap();
    let last = |stage: &str| {
        seen.iter()
            .filter(|(w, _, _)| w == stage)
            .map(|&(_, d, t)| (d, t))
            .max()
    };
    // Every method's folds (one per held-out segment) and every oracle segment of the 197
    // right-hand segments are reported.
    assert_eq!(report.segments, 197);
    for method in [
        "mousas/auto",
        "mousas/printed",
        "flat",
        "joerg2012",
        "frames",
    ] {
        let stage = format!("right hand: {method}");
        assert_eq!(last(&stage), Some((197, 197)), "{stage} in {seen:?}");
    }
    assert_eq!(last("right hand: oracle"), Some((197, 197)));
    assert_eq!(last("right hand: DTW of every pair"), Some((1, 1)));
}

/// The one-path property: cross-validation estimates a held-out file with the estimator
/// fitted on the library minus that file, so its answers are exactly those of `estimate`
/// run on the file against a library built without it (compared by source and frames,
/// since library indices differ; distances to the bit). Also with a position weight,
/// whose frames (quaternion + position) must not depend on which segments are in the
/// library.
#[test]
fn cross_validation_answers_as_estimate_does_for_a_held_out_file() {
    for position_weight in [0.0, 1.0] {
        held_out_file_case(position_weight);
    }
}

fn held_out_file_case(position_weight: f32) {
    use fmgpu::estimate::model::ScorerChoice;
    use fmgpu::library::build::analyse_file;
    let backend = CpuBackend::new();
    let lib = library();
    let report = cross_validate(
        &backend,
        lib,
        &EvalOptions {
            cv: CvMode::File,
            sides: vec![HandSide::Right],
            estimate: EstimateOptions {
                position_weight,
                ..EstimateOptions::default()
            },
            scorers: vec![ScorerChoice::Auto],
            oracle: false,
            details: true,
            only: ["mousas/auto", "flat", "joerg2012"]
                .map(String::from)
                .to_vec(),
            ..EvalOptions::default()
        },
    )
    .expect("eval");
    let labels = LabelSource::from_csv(&mini().join("labels.csv")).expect("labels.csv");
    let all: Vec<PathBuf> = lib.sources.iter().map(PathBuf::from).collect();
    let mut compared = 0;
    for held in ["wipe_03.bvh", "ok_05.bvh", "doubt_shrug_01.bvh"] {
        let path = mini().join("gestures").join(held);
        let rest: Vec<PathBuf> = all.iter().filter(|p| **p != path).cloned().collect();
        assert_eq!(rest.len(), all.len() - 1, "{held} is in the library");
        let (sub, _) = build_library(
            &backend,
            &rest,
            &labels,
            &BuildOptions::default(),
            &|_, _| {},
        )
        .expect("library without the held-out file");
        let take = analyse_file(&path, &BuildOptions::default())
            .expect("held-out take")
            .into_iter()
            .find(|h| h.side == HandSide::Right)
            .expect("right hand");
        let features = take_features(&backend, &[&take])
            .expect("features")
            .remove(0);
        let source = lib
            .sources
            .iter()
            .position(|s| Path::new(s) == path)
            .expect("source") as u32;
        let held_segments = lib.take_segments(source, HandSide::Right);
        for (row, method) in [
            ("mousas/auto", Method::Mousas),
            ("flat", Method::Flat),
            ("joerg2012", Method::Joerg2012),
        ] {
            let options = EstimateOptions {
                method,
                position_weight,
                ..EstimateOptions::default()
            };
            let estimator =
                Estimator::new(&backend, &sub, HandSide::Right, options).expect("estimator");
            let estimates = estimator
                .estimate(&take, &features)
                .expect("estimate")
                .segments;
            let outcomes = &report
                .methods
                .iter()
                .find(|m| m.method == row)
                .expect("method row")
                .outcomes;
            assert_eq!(estimates.len(), held_segments.len(), "{held} {row}");
            for (e, &g) in estimates.iter().zip(&held_segments) {
                let at = format!(
                    "{held} {row} weight {position_weight} frames {}..={}",
                    e.start, e.end
                );
                let o = outcomes.iter().find(|o| o.segment == g).expect("outcome");
                assert_eq!(o.estimated_phase, Some(e.phase), "{at}");
                let name = |l: &Library, x: Option<u32>| x.map(|x| l.labels[x as usize].clone());
                assert_eq!(name(lib, o.estimated_label), name(&sub, e.gesture), "{at}");
                let best = &e.retrieved[0];
                let (a, b) = (
                    &lib.segments[o.retrieved.expect("retrieved") as usize],
                    &sub.segments[best.segment as usize],
                );
                assert_eq!(
                    (&lib.sources[a.source as usize], a.start, a.end),
                    (&sub.sources[b.source as usize], b.start, b.end),
                    "{at}"
                );
                assert_eq!(
                    o.retrieved_distance.map(f32::to_bits),
                    Some(best.distance.to_bits()),
                    "{at}"
                );
                compared += 1;
            }
        }
    }
    assert!(compared >= 27, "{compared} segments compared");
}
