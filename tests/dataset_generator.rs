//! The generator beyond the committed seed: the skeleton it writes, determinism (across
//! runs and thread counts), other seeds and frame rates keeping the speed design that the
//! expected segmentation relies on, configuration errors, and the `gen-dataset` command.
mod dataset_support;

use dataset_support::{joint_track, reference_peaks};
use fmgpu::dataset::labels::TakeKind;
use fmgpu::dataset::{
    generate, humanoid_skeleton, segmentation_reference, take_list, DatasetConfig, DatasetError,
    WRITE_OPTIONS,
};
use fmgpu::mocap::{bvh_to_string, Channel};
use glam::Vec3;

fn small(seed: u64) -> DatasetConfig {
    DatasetConfig {
        seed,
        reps: 2,
        freeform: 1,
        fps: 60.0,
        ..DatasetConfig::default()
    }
}

fn texts(config: &DatasetConfig) -> Vec<String> {
    let (takes, m) = generate(config).expect("generate");
    let mut out: Vec<String> = takes
        .iter()
        .map(|t| bvh_to_string(&t.bvh, &WRITE_OPTIONS).unwrap())
        .collect();
    out.push(m.to_json());
    out
}

#[test]
fn skeleton_has_humanik_names_and_adult_proportions() {
    let s = humanoid_skeleton();
    assert_eq!(s.joints.len(), 51);
    let mut names = vec!["Hips", "Spine", "Spine1", "Neck", "Head"]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>();
    for side in ["Left", "Right"] {
        for part in ["Shoulder", "Arm", "ForeArm", "Hand"] {
            names.push(format!("{side}{part}"));
        }
        for digit in ["Thumb", "Index", "Middle", "Ring", "Pinky"] {
            for k in 1..=3 {
                names.push(format!("{side}Hand{digit}{k}"));
            }
        }
        for part in ["UpLeg", "Leg", "Foot", "ToeBase"] {
            names.push(format!("{side}{part}"));
        }
    }
    let mut have: Vec<String> = s.joints.iter().map(|j| j.name.clone()).collect();
    have.sort();
    names.sort();
    assert_eq!(have, names);

    let root = &s.joints[0];
    assert_eq!(root.name, "Hips");
    assert_eq!(root.channels.len(), 6);
    assert_eq!(
        &root.channels[..3],
        &[Channel::Xposition, Channel::Yposition, Channel::Zposition]
    );
    assert!(s.joints[1..]
        .iter()
        .all(|j| j.channels.len() == 3 && j.channels.iter().all(|c| c.is_rotation())));
    // End Sites exactly on the chain ends: head, 10 digits, 2 toes.
    assert_eq!(s.joints.iter().filter(|j| j.end_site.is_some()).count(), 13);

    let off = |n: &str| s.joints[s.find(n).expect("joint")].offset;
    let arm = off("RightForeArm").length() + off("RightHand").length();
    assert!((57.0..=62.0).contains(&arm), "shoulder to wrist {arm} cm");
    for digit in ["Index", "Middle", "Ring", "Pinky", "Thumb"] {
        let j2 = off(&format!("RightHand{digit}2")).length();
        let j3 = off(&format!("RightHand{digit}3")).length();
        let end = s.joints[s.find(&format!("RightHand{digit}3")).expect("joint")]
            .end_site
            .expect("tip")
            .length();
        let len = j2 + j3 + end;
        assert!((7.0..=10.5).contains(&len), "{digit}: {len} cm");
    }
    // Left and right mirror each other through the YZ plane.
    for j in s.joints.iter().filter(|j| j.name.starts_with("Left")) {
        let r = off(&j.name.replacen("Left", "Right", 1));
        assert_eq!(j.offset, Vec3::new(-r.x, r.y, r.z), "{}", j.name);
    }
    // Standing on the floor: the toes' tips at height 0 ± 1 cm in the rest pose.
    let mut y = 0.0;
    for n in ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"] {
        y += off(n).y;
    }
    assert!(y.abs() < 1.0, "toes at {y} cm");
}

#[test]
fn generation_is_deterministic_and_thread_independent() {
    let config = small(77);
    let a = texts(&config);
    let b = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool")
        .install(|| texts(&config));
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        assert!(x == y, "take {i} differs between runs");
    }
    let c = texts(&small(78));
    assert!(
        a.iter().zip(&c).all(|(x, y)| x != y),
        "another seed gives the same take"
    );
}

#[test]
fn other_seeds_keep_the_speed_design() {
    // The expected segmentation must hold for any seed, not only the committed one.
    let reference = segmentation_reference();
    for seed in [1u64, 2, 3] {
        let config = DatasetConfig {
            seed,
            reps: 10,
            freeform: 3,
            fps: 60.0,
            ..DatasetConfig::default()
        };
        let (takes, _) = generate(&config).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert_eq!(takes.len(), 83);
        for t in &takes {
            for h in &t.labels.hands {
                let p: Vec<_> = joint_track(&t.bvh, fmgpu::dataset::labels::wrist_joint(h.hand))
                    .into_iter()
                    .map(|x| x.0)
                    .collect();
                let (found, _) = reference_peaks(&p, t.labels.fps, &reference);
                let expected: Vec<usize> = h.peaks.iter().map(|k| k.frame).collect();
                assert!(
                    found.len() == expected.len()
                        && found
                            .iter()
                            .zip(&expected)
                            .all(|(a, b)| a.abs_diff(*b) <= 3),
                    "seed {seed} {} {:?}: found {found:?}, manifest {expected:?}",
                    t.file,
                    h.hand
                );
            }
        }
    }
}

#[test]
fn other_frame_rates_scale_the_timeline() {
    let at = |fps: f64| {
        let (takes, _) = generate(&DatasetConfig { fps, ..small(5) }).expect("generate");
        takes
    };
    let base = at(60.0);
    for fps in [30.0, 120.0] {
        let other = at(fps);
        for (a, b) in base.iter().zip(&other) {
            assert!((b.bvh.motion.frame_time - 1.0 / fps).abs() < 1e-12);
            // The same plan sampled more or less densely: durations agree within a frame.
            let da = a.labels.frames as f64 / 60.0;
            let db = b.labels.frames as f64 / fps;
            assert!(
                (da - db).abs() <= 1.0 / 30.0 + 1e-9,
                "{}: {da} s vs {db} s",
                a.file
            );
            for (ha, hb) in a.labels.hands.iter().zip(&b.labels.hands) {
                assert_eq!(ha.peaks.len(), hb.peaks.len(), "{} at {fps} fps", a.file);
                for (pa, pb) in ha.peaks.iter().zip(&hb.peaks) {
                    let (ta, tb) = (pa.frame as f64 / 60.0, pb.frame as f64 / fps);
                    assert!(
                        (ta - tb).abs() < 0.05,
                        "{}: peak at {ta:.3} s vs {tb:.3} s",
                        a.file
                    );
                }
            }
        }
    }
}

#[test]
fn take_list_names_and_extra_strokes() {
    let big = DatasetConfig {
        seed: 9,
        reps: 200,
        freeform: 30,
        fps: 60.0,
        ..DatasetConfig::default()
    };
    let list = take_list(&big);
    assert_eq!(list.len(), 1630);
    assert_eq!(list[0].0, "gestures/attention_001.bvh");
    assert_eq!(list[1599].0, "gestures/ok_200.bvh");
    assert_eq!(list[1600].0, "freeform/conversation_01.bvh");
    assert_eq!(list[1629].0, "freeform/directions_10.bvh");
    let extra = list
        .iter()
        .filter(|(_, s)| {
            matches!(
                s,
                fmgpu::dataset::TakeSpec::Gesture {
                    extra_stroke: true,
                    ..
                }
            )
        })
        .count();
    assert_eq!(extra, 125, "5/64 of 1600 clips");
    let names: std::collections::BTreeSet<_> = list.iter().map(|(n, _)| n).collect();
    assert_eq!(names.len(), list.len(), "file names collide");
}

#[test]
fn bad_configurations_are_refused() {
    let refused = |c: DatasetConfig| matches!(generate(&c), Err(DatasetError::Config(_)));
    assert!(refused(DatasetConfig {
        reps: 0,
        freeform: 0,
        ..DatasetConfig::default()
    }));
    assert!(refused(DatasetConfig {
        fps: 0.0,
        ..DatasetConfig::default()
    }));
    assert!(refused(DatasetConfig {
        fps: f64::NAN,
        ..DatasetConfig::default()
    }));
    assert!(refused(DatasetConfig {
        reps: 1_000_000,
        ..DatasetConfig::default()
    }));
    for types in [0, fmgpu::dataset::HARD_MAX_TYPES + 1] {
        assert!(refused(DatasetConfig {
            preset: fmgpu::dataset::Preset::Hard { types },
            ..DatasetConfig::hard()
        }));
    }
    let spec = fmgpu::dataset::TakeSpec::Gesture {
        gesture: fmgpu::dataset::GestureType::Ok,
        rep: 0,
        variant: 7,
        extra_stroke: false,
    };
    let e = fmgpu::dataset::generate_take(&DatasetConfig::default(), "x.bvh", &spec).unwrap_err();
    assert!(e.to_string().contains("ok has 2 variants"), "{e}");
    // Free-form only is a valid request.
    let (takes, _) = generate(&DatasetConfig {
        reps: 0,
        freeform: 1,
        ..DatasetConfig::default()
    })
    .expect("free-form only");
    assert_eq!(takes.len(), 1);
    assert_eq!(takes[0].labels.kind, TakeKind::Freeform);
}

#[test]
fn gen_dataset_command_writes_the_library_output() {
    let out = std::env::temp_dir().join(format!("fmgpu-gen-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_fmgpu"))
        .args(["gen-dataset", "--out"])
        .arg(&out)
        .args(["--seed", "5", "--reps", "1", "--freeform", "0", "--quiet"])
        .status()
        .expect("run fmgpu");
    assert!(status.success());
    let config = DatasetConfig {
        seed: 5,
        reps: 1,
        freeform: 0,
        fps: 60.0,
        ..DatasetConfig::default()
    };
    let (takes, m) = generate(&config).expect("generate");
    assert_eq!(takes.len(), 8);
    for t in &takes {
        let written = std::fs::read_to_string(out.join(&t.file)).expect("written file");
        assert_eq!(
            written,
            bvh_to_string(&t.bvh, &WRITE_OPTIONS).unwrap(),
            "{}",
            t.file
        );
    }
    assert_eq!(
        std::fs::read_to_string(out.join("labels.json")).expect("labels"),
        m.to_json()
    );
    std::fs::remove_dir_all(&out).expect("clean up");

    let help = std::process::Command::new(env!("CARGO_BIN_EXE_fmgpu"))
        .args(["gen-dataset", "--help"])
        .output()
        .expect("run fmgpu");
    let text = String::from_utf8_lossy(&help.stdout);
    assert!(
        text.contains("Example") && text.contains("--reps 200"),
        "{text}"
    );

    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_fmgpu"))
        .args(["gen-dataset", "--out", "/dev/null/x", "--fps", "0"])
        .output()
        .expect("run fmgpu");
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("fps"));
}
