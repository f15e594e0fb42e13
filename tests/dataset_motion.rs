//! The committed dataset's wrist motion against its manifest: speed maxima where the
//! manifest puts them, still rests, slow holds, phase boundaries where the motion changes,
//! and each gesture type's own orientation and hand-shape profile.
mod dataset_support;

use dataset_support::*;
use fmgpu::dataset::labels::{
    FileLabels, HandLabels, HandSide, PeakKind, Phase, SegmentPhase, TakeKind,
};
use fmgpu::dataset::Take;
use glam::{DQuat, DVec3};

fn hand(f: &FileLabels, side: HandSide) -> &HandLabels {
    f.hands
        .iter()
        .find(|h| h.hand == side)
        .expect("both hands are labelled")
}

fn phase(h: &HandLabels, p: Phase) -> (usize, usize) {
    let i = h
        .phases
        .iter()
        .find(|x| x.phase == p)
        .expect("phase present");
    (i.start, i.end)
}

fn wrist(take: &Take, side: HandSide) -> Vec<DVec3> {
    joint_track(&take.bvh, fmgpu::dataset::labels::wrist_joint(side))
        .into_iter()
        .map(|(p, _)| p)
        .collect()
}

fn gesture_clips() -> impl Iterator<Item = &'static Take> {
    COMMITTED
        .0
        .iter()
        .filter(|t| t.labels.kind == TakeKind::Gesture)
}

#[test]
fn reference_segmentation_finds_the_manifest_peaks() {
    let reference = &COMMITTED.1.segmentation;
    let mut checked = 0;
    for take in &COMMITTED.0 {
        for h in &take.labels.hands {
            let (found, s) = reference_peaks(&wrist(take, h.hand), take.labels.fps, reference);
            let expected: Vec<usize> = h.peaks.iter().map(|p| p.frame).collect();
            let ok = found.len() == expected.len()
                && found
                    .iter()
                    .zip(&expected)
                    .all(|(a, b)| a.abs_diff(*b) <= 3);
            assert!(
                ok,
                "{} {:?}: found {found:?}, manifest {expected:?} (speeds at found: {:?})",
                take.file,
                h.hand,
                found.iter().map(|&f| s[f].round()).collect::<Vec<_>>()
            );
            checked += expected.len();
        }
    }
    // 64 clips × 2 peaks + 5 extra strokes + two-handed clips' second hands + free-form.
    assert!(checked > 200, "only {checked} peaks checked");
}

#[test]
fn segments_follow_the_paper() {
    let mut four = 0;
    for take in gesture_clips() {
        let f = &take.labels;
        for h in f.hands.iter().filter(|h| !h.gestures.is_empty()) {
            let phases: Vec<SegmentPhase> = h.segments.iter().map(|s| s.phase).collect();
            let extra = h.gestures[0].extra_strokes;
            let mut expected = vec![SegmentPhase::Passive];
            expected.extend(std::iter::repeat_n(SegmentPhase::Active, 1 + extra));
            expected.push(SegmentPhase::Passive);
            assert_eq!(phases, expected, "{} {:?}", f.file, h.hand);
            if h.segments.len() == 4 {
                four += 1;
            }
            for s in h
                .segments
                .iter()
                .filter(|s| s.phase == SegmentPhase::Active)
            {
                assert_eq!(
                    s.gesture_type.as_deref(),
                    Some(f.label.as_str()),
                    "{}",
                    f.file
                );
            }
        }
    }
    // As in the paper's data: 5 of the 64 gestures give four segments.
    assert_eq!(four, 5);
}

#[test]
fn rests_are_still_and_holds_slow() {
    let reference = &COMMITTED.1.segmentation;
    for take in &COMMITTED.0 {
        for h in take.labels.hands.iter().filter(|h| !h.gestures.is_empty()) {
            let (_, s) = reference_peaks(&wrist(take, h.hand), take.labels.fps, reference);
            let max = s.iter().copied().fold(0.0, f64::max);
            for p in &h.phases {
                // Smoothing spreads a movement's ends over a few frames: skip those.
                let (a, b) = (p.start + 3, p.end.saturating_sub(3));
                if b <= a {
                    continue;
                }
                let seg = &s[a..b];
                let peak = seg.iter().copied().fold(0.0, f64::max);
                match p.phase {
                    Phase::Rest => assert!(
                        peak < 8.0,
                        "{} {:?} rest at {} reaches {peak:.1} cm/s",
                        take.file,
                        h.hand,
                        p.start
                    ),
                    Phase::PreStrokeHold | Phase::PostStrokeHold => {
                        let mean = seg.iter().sum::<f64>() / seg.len() as f64;
                        assert!(
                            mean < 0.12 * max,
                            "{} {:?} hold at {}: mean {mean:.1} of {max:.1}",
                            take.file,
                            h.hand,
                            p.start
                        );
                    }
                    _ => {}
                }
            }
        }
    }
}

#[test]
fn phase_boundaries_agree_with_the_motion() {
    for take in gesture_clips() {
        let f = &take.labels;
        for h in f.hands.iter().filter(|h| !h.gestures.is_empty()) {
            let p = wrist(take, h.hand);
            let raw = speed(&p, f.fps);
            let s = smooth(&raw, 2.0);
            let ctx = format!("{} {:?}", f.file, h.hand);
            let (p0, p1) = phase(h, Phase::Preparation);
            let (r0, r1) = phase(h, Phase::Retraction);
            let prep_peak = h
                .peaks
                .iter()
                .find(|k| k.kind == PeakKind::Preparation)
                .expect("prep peak")
                .frame;
            let retr_peak = h
                .peaks
                .iter()
                .find(|k| k.kind == PeakKind::Retraction)
                .expect("retraction peak")
                .frame;
            assert!(
                (p0..p1).contains(&prep_peak),
                "{ctx}: preparation peak outside [{p0}, {p1})"
            );
            assert!(
                (r0..r1).contains(&retr_peak),
                "{ctx}: retraction peak outside [{r0}, {r1})"
            );
            // The arm leaves rest at the preparation's first frame and arrives at its last.
            assert!(
                (p[p0] - p[0]).length() < 1.0,
                "{ctx}: moved before the preparation"
            );
            assert!(
                (p[p1] - p[0]).length() > 12.0,
                "{ctx}: preparation ends near rest"
            );
            // At each boundary the movement is just starting or just over (a minimum-jerk
            // move is below 10 % of its peak speed in its first and last twelfth).
            for (edge, frame, peak) in [
                ("preparation start", p0, prep_peak),
                ("preparation end", p1, prep_peak),
                ("retraction start", r0, retr_peak),
                ("retraction end", r1.min(f.frames - 1), retr_peak),
            ] {
                assert!(
                    raw[frame] < 0.15 * s[peak],
                    "{ctx}: {:.1} cm/s at the {edge}",
                    raw[frame]
                );
            }
            let mid = (p0 + p1) / 2;
            assert!(s[mid] > 0.4 * s[prep_peak], "{ctx}: slow mid-preparation");
            // ...and comes back to (nearly) where it started.
            assert!(
                (p[r1.min(f.frames - 1)] - p[0]).length() < 3.5,
                "{ctx}: retraction does not return to rest"
            );
        }
    }
}

/// Rotation of the chest (Spine1) at a frame: the frame the design is written in.
fn chest(take: &Take) -> Vec<(DVec3, DQuat)> {
    joint_track(&take.bvh, "Spine1")
}

/// The palm normal (rest −Y of the hand) in the chest frame.
fn palm(take: &Take, side: HandSide, frame: usize) -> DVec3 {
    let q = joint_track(&take.bvh, fmgpu::dataset::labels::wrist_joint(side))[frame].1;
    chest(take)[frame].1.inverse() * (q * DVec3::NEG_Y)
}

fn tip(take: &Take, joint: &str, frame: usize) -> DVec3 {
    tip_track(&take.bvh, joint)[frame]
}

#[test]
fn each_type_has_its_orientation_and_shape_profile() {
    for take in gesture_clips() {
        let f = &take.labels;
        let r = hand(f, HandSide::Right);
        let (s0, s1) = phase(r, Phase::Stroke);
        let end = s1 - 1;
        let v = f.variant.as_deref().unwrap_or("");
        let ctx = format!("{} ({v})", f.file);
        let right = wrist(take, HandSide::Right);
        let left = wrist(take, HandSide::Left);
        match f.label.as_str() {
            "palm_presentation" => {
                // The open hand rotates to face up.
                assert!(
                    palm(take, HandSide::Right, s0).y < 0.45,
                    "{ctx}: palm already up"
                );
                assert!(
                    palm(take, HandSide::Right, end).y > 0.6,
                    "{ctx}: palm not up"
                );
            }
            "doubt_shrug" => {
                for side in [HandSide::Left, HandSide::Right] {
                    assert!(palm(take, side, end).y > 0.7, "{ctx}: {side:?} palm not up");
                }
                assert!(
                    hand(f, HandSide::Left).gestures.len() == 1,
                    "{ctx}: shrug with one hand"
                );
            }
            "wipe" => {
                if v == "forehead" {
                    let head = joint_track(&take.bvh, "Head")[end].0;
                    assert!(right[end].y > head.y, "{ctx}: wrist below the face");
                    // The palm faces the head's centre (behind and below the forehead).
                    let centre =
                        (right[end] + joint_track(&take.bvh, "RightHandMiddle1")[end].0) * 0.5;
                    let q = joint_track(&take.bvh, "RightHand")[end].1;
                    let facing = (q * DVec3::NEG_Y).dot((head - centre).normalize());
                    assert!(
                        facing > 0.5,
                        "{ctx}: palm not towards the face ({facing:.2})"
                    );
                } else {
                    assert!(
                        palm(take, HandSide::Right, end).y < -0.8,
                        "{ctx}: palm not down"
                    );
                }
                if v == "along_palm" {
                    assert!(
                        palm(take, HandSide::Left, end).y > 0.7,
                        "{ctx}: supporting palm not up"
                    );
                }
                // A sweep: the wrist travels at least 8 cm during the stroke.
                assert!((right[end] - right[s0]).length() > 8.0, "{ctx}: no sweep");
            }
            "attention" => {
                if v == "raised_index" {
                    let base = joint_track(&take.bvh, "RightHandIndex1")[end].0;
                    let dir = (tip(take, "RightHandIndex3", end) - base).normalize();
                    let up = chest(take)[end].1.inverse() * dir;
                    assert!(up.y > 0.8, "{ctx}: index not raised ({up})");
                } else {
                    // The waving hand is raised too, palm forward, and swings from the wrist.
                    let q = joint_track(&take.bvh, "RightHand");
                    let swing = (s0..s1)
                        .map(|i| angle_deg(q[s0].1.inverse() * q[i].1))
                        .fold(0.0, f64::max);
                    assert!(
                        palm(take, HandSide::Right, s0).z > 0.5,
                        "{ctx}: palm not forward"
                    );
                    assert!(swing > 12.0, "{ctx}: the hand waves only {swing:.0}°");
                }
            }
            "turn" => {
                // Forearm roll: the hand turns about the forearm by at least 50° in the stroke.
                let fore = joint_track(&take.bvh, "RightForeArm");
                let most = (s0..s1)
                    .flat_map(|i| (s0..s1).map(move |j| (i, j)))
                    .map(|(i, j)| angle_deg(fore[i].1.inverse() * fore[j].1))
                    .fold(0.0, f64::max);
                assert!(most > 50.0, "{ctx}: forearm rolls only {most:.0}°");
            }
            "big" => {
                if v == "two_hand_spread" {
                    let gap0 = (right[s0] - left[s0]).length();
                    let gap1 = (right[end] - left[end]).length();
                    assert!(
                        gap1 > gap0 + 20.0,
                        "{ctx}: hands {gap0:.0} -> {gap1:.0} cm apart"
                    );
                } else {
                    assert!(right[s0].distance(right[end]) > 12.0, "{ctx}: no arc");
                }
                let spread =
                    tip(take, "RightHandIndex3", end).distance(tip(take, "RightHandPinky3", end));
                assert!(spread > 9.0, "{ctx}: fingers not spread ({spread:.1} cm)");
            }
            "small" => {
                if v == "pinch" {
                    let gap = (s0..s1)
                        .map(|i| {
                            tip(take, "RightHandThumb3", i).distance(tip(
                                take,
                                "RightHandIndex3",
                                i,
                            ))
                        })
                        .fold(0.0, f64::max);
                    assert!(gap < 3.5, "{ctx}: pinch opens to {gap:.1} cm");
                } else {
                    let gap0 = (right[s0] - left[s0]).length();
                    let gap1 = (right[end] - left[end]).length();
                    assert!(
                        gap1 < gap0 - 3.0 && gap1 < 16.0,
                        "{ctx}: hands {gap0:.0} -> {gap1:.0} cm"
                    );
                }
            }
            "ok" => {
                for i in s0..s1 {
                    let thumb = tip(take, "RightHandThumb3", i);
                    let ring = thumb.distance(tip(take, "RightHandIndex3", i));
                    assert!(ring < 2.5, "{ctx}: ring open by {ring:.1} cm at {i}");
                    let middle = thumb.distance(tip(take, "RightHandMiddle3", i));
                    assert!(middle > 5.0, "{ctx}: middle finger curled into the ring");
                }
            }
            other => panic!("unknown label {other}"),
        }
    }
}

#[test]
fn idle_hand_is_not_frozen() {
    for take in gesture_clips() {
        let f = &take.labels;
        let l = hand(f, HandSide::Left);
        if !l.gestures.is_empty() {
            continue;
        }
        let p = wrist(take, HandSide::Left);
        let s = smooth(&speed(&p, f.fps), 2.0);
        let max = s.iter().copied().fold(0.0, f64::max);
        assert!(max < 10.0, "{}: idle hand at {max:.1} cm/s", f.file);
        let (lo, hi) = p
            .iter()
            .fold((p[0], p[0]), |(lo, hi), x| (lo.min(*x), hi.max(*x)));
        assert!(
            (hi - lo).max_element() > 0.2,
            "{}: idle wrist frozen",
            f.file
        );
        // The finger tip in the hand's own frame, so that arm motion does not count.
        let tips = tip_track(&take.bvh, "LeftHandIndex3");
        let hand_rot = joint_track(&take.bvh, "LeftHand");
        let local: Vec<DVec3> = tips
            .iter()
            .zip(&hand_rot)
            .map(|(t, (w, q))| q.inverse() * (*t - *w))
            .collect();
        let moved = local
            .iter()
            .map(|x| x.distance(local[0]))
            .fold(0.0, f64::max);
        assert!(moved > 0.05, "{}: idle fingers frozen", f.file);
    }
}

#[test]
fn freeform_takes_chain_gestures_with_partial_rests() {
    let takes: Vec<&Take> = COMMITTED
        .0
        .iter()
        .filter(|t| t.labels.kind == TakeKind::Freeform)
        .collect();
    assert_eq!(takes.len(), 3);
    let mut partial = 0;
    let mut types = std::collections::BTreeSet::new();
    for t in takes {
        let f = &t.labels;
        let secs = f.frames as f64 / f.fps;
        assert!((20.0..=40.0).contains(&secs), "{}: {secs:.1} s", f.file);
        let r = hand(f, HandSide::Right);
        assert!(
            r.gestures.len() >= 5,
            "{}: {} gestures",
            f.file,
            r.gestures.len()
        );
        partial += r.gestures.iter().filter(|g| g.partial_retraction).count();
        types.extend(r.gestures.iter().map(|g| g.gesture_type.clone()));
        // Every embedded gesture's phases lie inside it and in order.
        for (gi, g) in r.gestures.iter().enumerate() {
            let ph: Vec<_> = r.phases.iter().filter(|p| p.gesture == Some(gi)).collect();
            assert_eq!(
                ph.first().map(|p| p.start),
                Some(g.start),
                "{} gesture {gi}",
                f.file
            );
            assert_eq!(
                ph.last().map(|p| p.end),
                Some(g.end),
                "{} gesture {gi}",
                f.file
            );
            assert_eq!(ph.first().map(|p| p.phase), Some(Phase::Preparation));
            assert_eq!(ph.last().map(|p| p.phase), Some(Phase::Retraction));
        }
    }
    assert!(partial >= 3, "only {partial} partial retractions");
    assert!(types.len() >= 6, "only {types:?}");
}

#[test]
fn reference_peak_finder_on_a_known_signal() {
    // Two bumps of height 10 and 6 on a floor of 1, with a ripple of 0.5 on the first.
    let s: Vec<f64> = (0..100)
        .map(|i| {
            let x = i as f64;
            1.0 + 10.0 * (-(x - 30.0).powi(2) / 20.0).exp()
                + 6.0 * (-(x - 70.0).powi(2) / 20.0).exp()
                + 0.5 * (-(x - 42.0).powi(2) / 2.0).exp()
        })
        .collect();
    assert_eq!(find_peaks(&s, 2.0, 5), vec![30, 70]);
    assert!((prominence(&s, 70) - 6.0).abs() < 0.01);
    // Spacing merges the two when they are closer than 45 frames, keeping the higher.
    assert_eq!(find_peaks(&s, 2.0, 45), vec![30]);
    // A low threshold lets the ripple through.
    assert_eq!(find_peaks(&s, 0.1, 5), vec![30, 42, 70]);
}
