//! The hard preset's promises, measured on generated takes with the crate's own reader-side
//! code (forward kinematics, the take analysis), not with the generator's internals:
//! deterministic for a seed; 20–40 types of 1–4 sub-gestures that really differ in finger
//! shape; fingers that move on their own in holds and at rest; strokes that are often the
//! fastest part; consistent labels; finger motion inside anatomical speeds; and wrist
//! windows that still tell sub-gestures apart (the data stays learnable).
mod dataset_support;

use dataset_support::*;
use fmgpu::dataset::labels::{Phase, TakeKind};
use fmgpu::dataset::{
    generate, hard_vocabulary, take_list, DatasetConfig, Preset, Take, TakeSpec,
    HARD_DEFAULT_TYPES, HARD_MAX_TYPES, WRITE_OPTIONS,
};
use fmgpu::library::build::{analyse_bvh, BuildOptions};
use fmgpu::mocap::{bvh_to_string, HandSide};
use glam::{DQuat, DVec4, Quat, Vec3};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

fn hard(seed: u64, types: usize, reps: usize, freeform: usize) -> DatasetConfig {
    DatasetConfig {
        seed,
        reps,
        freeform,
        preset: Preset::Hard { types },
        ..DatasetConfig::hard()
    }
}

fn texts(takes: &[Take]) -> Vec<String> {
    takes
        .iter()
        .map(|t| bvh_to_string(&t.bvh, &WRITE_OPTIONS).expect("writable"))
        .collect()
}

/// The right hand's finger joints (15, thumb first), by name.
fn right_finger_joints(take: &Take) -> Vec<usize> {
    let s = &take.bvh.skeleton;
    ["Thumb", "Index", "Middle", "Ring", "Pinky"]
        .iter()
        .flat_map(|d| (1..=3).map(move |k| format!("RightHand{d}{k}")))
        .map(|n| s.find(&n).unwrap_or_else(|| panic!("joint {n}")))
        .collect()
}

/// Mean rotation (sign-aligned, normalised sum) of `qs`.
fn mean_rotation(qs: &[DQuat]) -> DQuat {
    let first = DVec4::from(qs[0]);
    let sum: DVec4 = qs
        .iter()
        .map(|q| {
            let v = DVec4::from(*q);
            if v.dot(first) < 0.0 {
                -v
            } else {
                v
            }
        })
        .sum();
    DQuat::from_vec4(sum.normalize())
}

fn geodesic_deg(a: DQuat, b: DQuat) -> f64 {
    angle_deg(a.inverse() * b)
}

/// Frames of the right hand's phases of `kind` in a take.
fn phase_frames(take: &Take, kind: Phase) -> Vec<(usize, usize)> {
    take.labels
        .hands
        .iter()
        .filter(|h| h.hand == HandSide::Right)
        .flat_map(|h| &h.phases)
        .filter(|p| p.phase == kind)
        .map(|p| (p.start, p.end))
        .collect()
}

#[test]
fn hard_sets_are_deterministic_for_a_seed() {
    let config = hard(7, 6, 2, 1);
    let (a, ma) = generate(&config).expect("generate");
    let (b, mb) = generate(&config).expect("generate");
    assert_eq!(texts(&a), texts(&b));
    assert_eq!(ma.to_json(), mb.to_json());
    assert_eq!(ma.generator.preset.as_deref(), Some("hard"));
    assert_eq!(ma.generator.types, Some(6));
    // Another seed: other performances of the same vocabulary.
    let (c, mc) = generate(&hard(8, 6, 2, 1)).expect("generate");
    assert_ne!(texts(&a), texts(&c));
    let labels = |m: &fmgpu::dataset::Manifest| -> Vec<String> {
        m.files.iter().map(|f| f.label.clone()).collect()
    };
    assert_eq!(labels(&ma), labels(&mc));
    // The preset's defaults: 24 types, 4 clips each, 4 long takes, 30 fps.
    let d = DatasetConfig::hard();
    assert_eq!(d.preset, Preset::Hard { types: 24 });
    assert_eq!((d.reps, d.freeform, d.fps), (4, 4, 30.0));
    assert_eq!(take_list(&d).len(), 24 * 4 + 4);
}

#[test]
fn the_vocabulary_has_20_to_40_types_of_1_to_4_sub_gestures() {
    assert!((20..=40).contains(&HARD_DEFAULT_TYPES));
    assert_eq!(HARD_MAX_TYPES, 40);
    let vocabulary = hard_vocabulary(HARD_MAX_TYPES);
    assert_eq!(vocabulary.len(), 40);
    let names: BTreeSet<&str> = vocabulary.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names.len(), 40, "type names are unique");
    let mut counts = [0usize; 5];
    for t in &vocabulary {
        let n = t.sub_gestures.len();
        assert!((1..=4).contains(&n), "{}: {n} sub-gestures", t.name);
        counts[n] += 1;
        let subs: BTreeSet<&String> = t.sub_gestures.iter().collect();
        assert_eq!(subs.len(), n, "{}: sub-gesture names unique", t.name);
        if let Some(p) = &t.sibling_of {
            let parent = vocabulary
                .iter()
                .position(|x| &x.name == p)
                .expect("parent");
            let me = vocabulary
                .iter()
                .position(|x| x.name == t.name)
                .expect("me");
            assert!(parent < me, "{} is a sibling of a later type", t.name);
        }
    }
    // Every count occurs, and several types are several gestures.
    assert!(counts[1..].iter().all(|&c| c > 0), "{counts:?}");
    assert!(counts[2] + counts[3] + counts[4] >= 24, "{counts:?}");
    let siblings = vocabulary.iter().filter(|t| t.sibling_of.is_some()).count();
    assert_eq!(siblings, 8, "every fifth type is a sibling");
    // A set of fewer types is the first ones of the same list.
    assert_eq!(hard_vocabulary(5)[..], vocabulary[..5]);
    // Every type renders: one clip of each of the 40 meets its design.
    let (takes, m) = generate(&hard(3, 40, 1, 0)).expect("every type renders");
    assert_eq!(takes.len(), 40);
    for (f, t) in m.files.iter().zip(&vocabulary) {
        assert_eq!(f.label, t.name);
        let v = f.variant.as_ref().expect("variant");
        assert!(t.sub_gestures.contains(v), "{}: {v}", f.file);
    }
    // Sub-gestures are shared out unevenly, the first the most frequent.
    let list = take_list(&hard(3, 40, 400, 0));
    let mut used: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (_, spec) in &list {
        if let TakeSpec::HardClip {
            type_index, sub, ..
        } = spec
        {
            used.entry(*type_index).or_default().push(*sub);
        }
    }
    for (ti, subs) in &used {
        let n = vocabulary[*ti].sub_gestures.len();
        let first = subs.iter().filter(|&&s| s == 0).count();
        assert!(subs.iter().all(|&s| s < n));
        if n > 1 {
            assert!(
                first * n > subs.len(),
                "type {ti}: the first sub-gesture {first} times of {}",
                subs.len()
            );
        }
    }
}

#[test]
fn labels_are_consistent() {
    let config = hard(11, 8, 3, 2);
    let (takes, m) = generate(&config).expect("generate");
    m.validate().expect("valid manifest");
    let vocabulary = hard_vocabulary(8);
    let csv = fmgpu::dataset::labels::parse_labels_csv(&m.to_csv()).expect("csv");
    assert_eq!(csv.len(), 8 * 3 + 2);
    for ((file, label), t) in csv.iter().zip(&takes) {
        assert_eq!(file, &t.file);
        assert_eq!(label, &t.labels.label);
        let ty = vocabulary
            .iter()
            .find(|v| &v.name == label)
            .unwrap_or_else(|| panic!("{file}: label {label} is no type"));
        let l = &t.labels;
        assert_eq!(l.fps, 30.0);
        assert_eq!(t.bvh.motion.num_frames, l.frames);
        assert!((t.bvh.motion.fps() - 30.0).abs() < 1e-9);
        let gestures: Vec<_> = l.hands.iter().flat_map(|h| &h.gestures).collect();
        for g in &gestures {
            assert_eq!(&g.gesture_type, label, "{file}");
            assert!(
                ty.sub_gestures.contains(&g.variant),
                "{file}: {}",
                g.variant
            );
        }
        let right = l
            .hands
            .iter()
            .find(|h| h.hand == HandSide::Right)
            .expect("right hand");
        match l.kind {
            TakeKind::Gesture => {
                assert!(file.starts_with("gestures/"));
                assert_eq!(right.gestures.len(), 1, "{file}");
                assert_eq!(l.variant.as_ref(), Some(&right.gestures[0].variant));
                let seconds = l.frames as f64 / l.fps;
                assert!((1.5..12.0).contains(&seconds), "{file}: {seconds} s");
            }
            TakeKind::Freeform => {
                assert!(file.starts_with("freeform/"));
                assert!(right.gestures.len() >= 4, "{file}");
                let seconds = l.frames as f64 / l.fps;
                assert!((20.0..46.0).contains(&seconds), "{file}: {seconds} s");
            }
        }
        // Every gesture has its phases in order inside the take, and its designed
        // preparation and retraction peaks.
        for h in &l.hands {
            assert!(h.peaks.len() >= 2 * h.gestures.len(), "{file}");
            for (gi, _) in h.gestures.iter().enumerate() {
                let kinds: Vec<Phase> = h
                    .phases
                    .iter()
                    .filter(|p| p.gesture == Some(gi))
                    .map(|p| p.phase)
                    .collect();
                assert_eq!(kinds.first(), Some(&Phase::Preparation), "{file}");
                assert_eq!(kinds.last(), Some(&Phase::Retraction), "{file}");
            }
        }
    }
}

/// Bound on the mean per-joint angle between the stroke-phase mean finger poses of two
/// sub-gestures of one type (degrees). The generator keeps their anatomical angles ≥ 14°
/// apart on average; per-take variation (±9°) and fidgets average out over takes.
const MIN_SUB_GESTURE_DISTANCE_DEG: f64 = 10.0;

#[test]
fn sub_gestures_really_differ_in_finger_shape() {
    let (takes, _) = generate(&hard(5, 10, 12, 0)).expect("generate");
    // Per clip: the right hand's mean finger rotation per joint over its stroke phase.
    let mut by_sub: BTreeMap<(String, String), Vec<Vec<DQuat>>> = BTreeMap::new();
    for t in &takes {
        let joints = right_finger_joints(t);
        let frames: Vec<usize> = phase_frames(t, Phase::Stroke)
            .into_iter()
            .flat_map(|(a, b)| a..b)
            .collect();
        assert!(!frames.is_empty(), "{}: no stroke", t.file);
        let pose: Vec<DQuat> = joints
            .iter()
            .map(|&j| {
                let q = local_rotations(&t.bvh, j);
                mean_rotation(&frames.iter().map(|&f| q[f]).collect::<Vec<_>>())
            })
            .collect();
        let variant = t.labels.variant.clone().expect("variant");
        by_sub
            .entry((t.labels.label.clone(), variant))
            .or_default()
            .push(pose);
    }
    let means: BTreeMap<&(String, String), Vec<DQuat>> = by_sub
        .iter()
        .map(|(k, poses)| {
            let m = (0..15)
                .map(|j| mean_rotation(&poses.iter().map(|p| p[j]).collect::<Vec<_>>()))
                .collect();
            (k, m)
        })
        .collect();
    let distance = |a: &[DQuat], b: &[DQuat]| -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| geodesic_deg(*x, *y))
            .sum::<f64>()
            / 15.0
    };
    let mut pairs = 0;
    let mut closest = f64::INFINITY;
    for (ka, ma) in &means {
        for (kb, mb) in &means {
            if ka.0 == kb.0 && ka.1 < kb.1 {
                let d = distance(ma, mb);
                eprintln!("{} {} vs {}: {d:.1}°", ka.0, ka.1, kb.1);
                closest = closest.min(d);
                pairs += 1;
            }
        }
    }
    // How far one take's stroke pose lies from its own sub-gesture's mean.
    let within: Vec<f64> = by_sub
        .iter()
        .flat_map(|(k, poses)| poses.iter().map(|p| distance(p, &means[k])))
        .collect();
    let within = within.iter().sum::<f64>() / within.len() as f64;
    eprintln!("{pairs} pairs, closest {closest:.1}°, within a sub-gesture {within:.1}°");
    assert!(pairs >= 8, "only {pairs} pairs of sub-gestures seen");
    assert!(
        closest >= MIN_SUB_GESTURE_DISTANCE_DEG,
        "two sub-gestures of one type only {closest:.1}° apart"
    );
    assert!(
        closest > within,
        "sub-gestures ({closest:.1}°) differ less than takes of one ({within:.1}°)"
    );

    // Siblings perform the wrist motion of their parent's sub-gestures with other hands.
    let vocabulary = hard_vocabulary(10);
    let sibling = vocabulary
        .iter()
        .find(|t| t.sibling_of.is_some())
        .expect("a sibling among the first 10 types");
    let parent = sibling.sibling_of.as_deref().expect("parent");
    let first = |label: &str| {
        let key = (
            label.to_string(),
            by_sub
                .keys()
                .find(|k| k.0 == label)
                .expect("seen")
                .1
                .clone(),
        );
        &means[&key]
    };
    let d = distance(first(&sibling.name), first(parent));
    assert!(
        d >= MIN_SUB_GESTURE_DISTANCE_DEG * 0.5,
        "{} and its parent {parent} have nearly the same fingers ({d:.1}°)",
        sibling.name
    );
}

/// Mean angular speed (degrees per second) of the right hand's finger joints over frames
/// `[a, b)`.
fn finger_speed(take: &Take, rotations: &[Vec<DQuat>], a: usize, b: usize) -> f64 {
    let fps = take.labels.fps;
    let mut sum = 0.0;
    let mut n = 0;
    for q in rotations {
        for f in a + 1..b {
            sum += geodesic_deg(q[f - 1], q[f]) * fps;
            n += 1;
        }
    }
    sum / n.max(1) as f64
}

#[test]
fn fingers_move_on_their_own_in_holds_and_at_rest() {
    // Holds: the wrist all but still; the fingers, in the hard preset, not.
    let hold_speed = |takes: &[Take]| -> (f64, usize) {
        let mut speeds = Vec::new();
        for t in takes {
            let joints = right_finger_joints(t);
            let q: Vec<Vec<DQuat>> = joints.iter().map(|&j| local_rotations(&t.bvh, j)).collect();
            let min = (0.25 * t.labels.fps).round() as usize;
            for kind in [Phase::PreStrokeHold, Phase::PostStrokeHold] {
                for (a, b) in phase_frames(t, kind) {
                    if b - a >= min {
                        speeds.push(finger_speed(t, &q, a, b));
                    }
                }
            }
        }
        (
            speeds.iter().sum::<f64>() / speeds.len().max(1) as f64,
            speeds.len(),
        )
    };
    let (hard_takes, _) = generate(&hard(2, 12, 3, 0)).expect("generate");
    let (easy, easy_holds) = hold_speed(&COMMITTED.0);
    let (hard_speed, hard_holds) = hold_speed(&hard_takes);
    eprintln!("finger speed in holds: easy {easy:.1}°/s ({easy_holds}), hard {hard_speed:.1}°/s ({hard_holds})");
    assert!(hard_holds >= 20 && easy_holds >= 20);
    assert!(hard_speed >= 15.0, "hard holds: {hard_speed:.1}°/s");
    assert!(
        hard_speed >= 2.0 * easy,
        "hard holds {hard_speed:.1}°/s vs easy {easy:.1}°/s"
    );
    // A hand that never gestures fidgets too (the left in one-handed clips).
    let idle = |takes: &[Take]| -> Vec<f64> {
        takes
            .iter()
            .filter(|t| t.labels.gesturing_hands == [HandSide::Right])
            .map(|t| {
                let left: Vec<Vec<DQuat>> = right_finger_joints(t)
                    .iter()
                    .map(|&j| {
                        let name = t.bvh.skeleton.joints[j].name.replace("Right", "Left");
                        local_rotations(&t.bvh, t.bvh.skeleton.find(&name).expect("left"))
                    })
                    .collect();
                finger_speed(t, &left, 0, t.labels.frames)
            })
            .collect()
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let (hard_idle, easy_idle) = (idle(&hard_takes), idle(&COMMITTED.0));
    eprintln!(
        "idle hands' fingers: easy {:.1}°/s, hard {:.1}°/s",
        mean(&easy_idle),
        mean(&hard_idle)
    );
    assert!(hard_idle.len() >= 5 && easy_idle.len() >= 5);
    let still = hard_idle.iter().filter(|&&s| s < 3.0).count();
    assert!(
        still * 10 <= hard_idle.len(),
        "idle hands' finger speeds {hard_idle:?}"
    );
    assert!(mean(&hard_idle) >= 2.0 * mean(&easy_idle));
}

#[test]
fn strokes_are_often_the_fastest_part_and_segmentation_is_messy() {
    let config = hard(4, 24, 2, 0);
    let (takes, _) = generate(&config).expect("generate");
    // By design (the manifest's designed speeds): a stroke outruns the slower boundary peak.
    let hands: Vec<_> = takes
        .iter()
        .flat_map(|t| &t.labels.hands)
        .filter(|h| !h.gestures.is_empty())
        .collect();
    let faster = hands
        .iter()
        .filter(|h| h.design.max_stroke > h.design.min_peak)
        .count();
    eprintln!(
        "{faster} of {} hands have a stroke faster than a boundary peak",
        hands.len()
    );
    assert!(
        faster * 10 >= hands.len() * 3,
        "{faster} of {}",
        hands.len()
    );
    // As fmgpu's own segmentation sees it: more cuts than the three segments of a clean
    // gesture in many clips.
    let options = BuildOptions {
        sides: vec![HandSide::Right],
        ..BuildOptions::default()
    };
    let counts: Vec<usize> = takes
        .iter()
        .map(|t| {
            let h = analyse_bvh(&t.bvh, Path::new(&t.file), &options).expect("analysed");
            h[0].segments.len()
        })
        .collect();
    let messy = counts.iter().filter(|&&c| c > 3).count();
    eprintln!("segments per clip: {counts:?}");
    assert!(
        messy * 10 >= counts.len() * 4,
        "{messy} of {}",
        counts.len()
    );
    // The paper-like set, for contrast: never.
    let clean = COMMITTED
        .1
        .files
        .iter()
        .flat_map(|f| &f.hands)
        .filter(|h| h.design.max_stroke > h.design.min_peak)
        .count();
    assert_eq!(clean, 0);
}

/// Fastest finger joint motion allowed: 720°/s (see `dataset_fingers.rs`).
const MAX_DEG_PER_S: f64 = 720.0;

#[test]
fn finger_motion_stays_continuous() {
    let (takes, _) = generate(&hard(6, 24, 1, 1)).expect("generate");
    let mut fastest: (f64, String) = (0.0, String::new());
    for t in &takes {
        let fps = t.labels.fps;
        for (j, joint) in t.bvh.skeleton.joints.iter().enumerate() {
            if !joint.name.contains("Hand") || joint.name.ends_with("Hand") {
                continue;
            }
            let q = local_rotations(&t.bvh, j);
            for f in 1..q.len() {
                let step = geodesic_deg(q[f - 1], q[f]) * fps;
                if step > fastest.0 {
                    fastest = (step, format!("{} {} frame {f}", t.file, joint.name));
                }
            }
        }
    }
    eprintln!("fastest finger joint: {:.0}°/s at {}", fastest.0, fastest.1);
    assert!(
        fastest.0 <= MAX_DEG_PER_S,
        "{:.0}°/s at {}",
        fastest.0,
        fastest.1
    );
}

/// A frame's wrist window: root-relative position and orientation at seven samples over
/// ±0.5 s (the orientation sign-aligned to the frame's own).
fn window(pos: &[Vec3], rot: &[Quat], fps: f32, t: usize) -> Vec<f32> {
    let n = pos.len();
    let mut f = Vec::new();
    for k in -3i32..=3 {
        let i = ((t as f32 + k as f32 * fps / 6.0).round().max(0.0) as usize).min(n - 1);
        let q = if rot[i].dot(rot[t]) < 0.0 {
            -rot[i]
        } else {
            rot[i]
        };
        f.extend(pos[i].to_array());
        f.extend(q.to_array());
    }
    f
}

/// Share of stroke frames whose nearest wrist window in the other takes belongs to the same
/// type and sub-gesture, and the share a guess by frequency would get.
const MIN_SUB_GESTURE_ACCURACY: f64 = 0.5;

#[test]
fn wrist_windows_tell_sub_gestures_apart() {
    let (takes, _) = generate(&hard(9, 8, 8, 0)).expect("generate");
    let options = BuildOptions {
        sides: vec![HandSide::Right],
        ..BuildOptions::default()
    };
    // (take, class, window) for every fourth stroke frame.
    let mut classes: BTreeMap<(String, String), usize> = BTreeMap::new();
    let mut frames: Vec<(usize, usize, Vec<f32>)> = Vec::new();
    for (ti, t) in takes.iter().enumerate() {
        let h = &analyse_bvh(&t.bvh, Path::new(&t.file), &options).expect("analysed")[0];
        let key = (
            t.labels.label.clone(),
            t.labels.variant.clone().expect("variant"),
        );
        let next = classes.len();
        let class = *classes.entry(key).or_insert(next);
        for (a, b) in phase_frames(t, Phase::Stroke) {
            for f in (a..b).step_by(4) {
                let w = &h.wrist;
                frames.push((ti, class, window(&w.positions, &w.rotations, w.fps, f)));
            }
        }
    }
    let mut right = 0;
    let mut per_class = vec![0usize; classes.len()];
    for (ti, class, w) in &frames {
        per_class[*class] += 1;
        let nearest = frames
            .iter()
            .filter(|(tj, _, _)| tj != ti)
            .min_by(|a, b| {
                let d = |x: &Vec<f32>| x.iter().zip(w).map(|(p, q)| (p - q).powi(2)).sum::<f32>();
                d(&a.2).total_cmp(&d(&b.2))
            })
            .expect("other takes");
        right += usize::from(nearest.1 == *class);
    }
    let accuracy = right as f64 / frames.len() as f64;
    let majority = *per_class.iter().max().expect("classes") as f64 / frames.len() as f64;
    eprintln!(
        "{} classes, {} frames: nearest wrist window right {:.1} %, the largest class {:.1} %",
        classes.len(),
        frames.len(),
        100.0 * accuracy,
        100.0 * majority
    );
    assert!(classes.len() >= 12, "{} classes", classes.len());
    assert!(
        accuracy >= MIN_SUB_GESTURE_ACCURACY && accuracy >= 4.0 * majority,
        "wrist windows identify the sub-gesture in {:.1} % of stroke frames",
        100.0 * accuracy
    );
}
