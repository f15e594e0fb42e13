//! Assembly and transitions on a small in-memory library with seeded, smooth finger motion:
//! pieces follow their frame maps and continue along their library takes; the global switch
//! is the frame of least whole-hand distance (brute force), each part's local switch the
//! least of its own inside [t_O, t_O + T], so the local Eq. 12 cost never exceeds the
//! global; costs match a case computed by hand; and no joint turns faster in a transition
//! than its two sources and the blend allow.
mod synth_support;

use fmgpu::dataset::humanoid_skeleton;
use fmgpu::engine::SegmentFeatures;
use fmgpu::estimate::retrieve::AlignedRetrieval;
use fmgpu::estimate::stats::angle_between;
use fmgpu::library::{BuildInfo, Library};
use fmgpu::mocap::{detect_hands, HandPart, HandSide};
use fmgpu::motion::fingers::HandLayout;
use fmgpu::motion::Phase;
use fmgpu::rng::Rng;
use fmgpu::synth::{assemble, Assembly, Piece, SynthOptions, TimeMap, Transitions};
use glam::{Quat, Vec3};

fn layout() -> HandLayout {
    let s = humanoid_skeleton();
    let hands = detect_hands(&s).expect("hands");
    HandLayout::of(&s, hands.get(HandSide::Right).expect("right"))
}

fn features() -> SegmentFeatures {
    SegmentFeatures {
        distance: 0.0,
        mean_orientation: Quat::IDENTITY,
        mean_speed: 0.0,
        mean_angular_speed: 0.0,
        mean_acceleration: 0.0,
        mean_angular_acceleration: 0.0,
    }
}

/// Adds one take of `poses` (`frames × joints`) cut at `cuts` (segments share boundaries).
fn add_take(lib: &mut Library, name: &str, poses: &[Quat], cuts: &[usize], phases: &[Phase]) {
    let layout = lib.intern_layout(&layout());
    let joints = lib.layouts[layout as usize].joints.len();
    let source = lib.intern_source(name);
    for (k, w) in cuts.windows(2).enumerate() {
        let n = w[1] - w[0] + 1;
        lib.push_segment(
            source,
            layout,
            (w[0] as u32, w[1] as u32),
            60.0,
            phases[k % phases.len()],
            None,
            features(),
            &vec![Quat::IDENTITY; n],
            &vec![Vec3::ZERO; n],
            &poses[w[0] * joints..(w[1] + 1) * joints],
        )
        .expect("segment");
    }
}

/// Smooth seeded finger motion: every joint turns about a seeded axis by a sum of slow
/// sinusoids (up to about 60°, at most a few degrees a frame at 60 fps).
fn smooth_poses(rng: &mut Rng, frames: usize, joints: usize) -> Vec<Quat> {
    // Per joint: an axis and two (frequency, phase, amplitude) waves.
    type Waves = (Vec3, [(f32, f32, f32); 2]);
    let waves: Vec<Waves> = (0..joints)
        .map(|_| {
            let axis = Vec3::new(
                rng.normal() as f32,
                rng.normal() as f32,
                rng.normal() as f32,
            )
            .normalize();
            let w = [0, 1].map(|_| {
                (
                    rng.range_f32(0.3, 1.5),
                    rng.range_f32(0.0, std::f32::consts::TAU),
                    rng.range_f32(0.1, 0.5),
                )
            });
            (axis, w)
        })
        .collect();
    (0..frames)
        .flat_map(|f| {
            let t = f as f32 / 60.0;
            waves.iter().map(move |(axis, w)| {
                let a: f32 = w
                    .iter()
                    .map(|&(hz, ph, amp)| amp * (std::f32::consts::TAU * hz * t + ph).sin())
                    .sum();
                Quat::from_axis_angle(*axis, a)
            })
        })
        .collect()
}

/// A library of four seeded takes (three segments each), and `count` input pieces of
/// `len` frames each retrieving random library segments through monotone frame maps.
struct Case {
    lib: Library,
    retrieved: Vec<Vec<AlignedRetrieval>>,
    bounds: Vec<(usize, usize)>,
    frames: usize,
}

fn random_case(seed: u64, count: usize, len: std::ops::Range<usize>) -> Case {
    let mut rng = Rng::new(seed);
    let mut lib = Library::new(BuildInfo::default());
    let joints = layout().joints.len();
    for take in 0..4 {
        let frames = 200 + rng.below(100);
        let poses = smooth_poses(&mut rng, frames, joints);
        let a = 40 + rng.below(40);
        let b = a + 40 + rng.below(60);
        add_take(
            &mut lib,
            &format!("take{take}.bvh"),
            &poses,
            &[0, a, b, frames - 1],
            &[Phase::Passive, Phase::Active, Phase::Passive],
        );
    }
    let mut bounds = Vec::new();
    let mut start = 0;
    for _ in 0..count {
        let n = len.start + rng.below(len.end - len.start);
        bounds.push((start, start + n - 1));
        start += n - 1;
    }
    let frames = start + 1;
    let retrieved = bounds
        .iter()
        .map(|&(s, e)| {
            let n = e - s + 1;
            let seg = rng.below(lib.len()) as u32;
            let l = lib.segments[seg as usize].frames();
            // A warping path's map: monotone, first frame to first, last to last.
            let mut frames: Vec<usize> = (0..n)
                .map(|t| {
                    let x = t as f32 * (l - 1) as f32 / (n - 1) as f32;
                    (x + rng.range_f32(-2.0, 2.0))
                        .round()
                        .clamp(0.0, (l - 1) as f32) as usize
                })
                .collect();
            frames[0] = 0;
            frames[n - 1] = l - 1;
            for t in 1..n {
                frames[t] = frames[t].max(frames[t - 1]);
            }
            vec![AlignedRetrieval {
                segment: seg,
                distance: 1.0,
                weight: 1.0,
                frames,
            }]
        })
        .collect();
    Case {
        lib,
        retrieved,
        bounds,
        frames,
    }
}

impl Case {
    fn pieces(&self) -> Vec<Piece<'_>> {
        self.bounds
            .iter()
            .zip(&self.retrieved)
            .enumerate()
            .map(|(k, (&(start, end), r))| Piece {
                start,
                end,
                phase: if k % 2 == 0 {
                    Phase::Passive
                } else {
                    Phase::Active
                },
                retrieved: r,
            })
            .collect()
    }

    fn run(&self, options: &SynthOptions) -> Assembly {
        assemble(
            &self.lib,
            &self.pieces(),
            self.frames,
            60.0,
            &layout(),
            options,
        )
        .expect("assemble")
    }
}

/// Σ_j angle² between two poses over `joints`.
fn distance(a: &[Quat], b: &[Quat], joints: &[usize]) -> f32 {
    joints
        .iter()
        .map(|&j| angle_between(a[j], b[j]).powi(2))
        .sum()
}

fn part_joints(layout: &HandLayout, part: HandPart) -> Vec<usize> {
    (0..layout.joints.len())
        .filter(|&j| layout.joints[j].part == part)
        .collect()
}

#[test]
fn tracks_follow_the_frame_map_and_continue_along_the_library_take() {
    for seed in 1..=3u64 {
        let case = random_case(seed, 5, 60..100);
        // The warping path's own whole frames (no smoothing of the map).
        let a = case.run(&SynthOptions {
            map_smoothing_s: 0.0,
            ..SynthOptions::default()
        });
        let j = a.layout.joints.len();
        for (k, (&(start, end), r)) in case.bounds.iter().zip(&case.retrieved).enumerate() {
            let seg = case.lib.segments[r[0].segment as usize];
            // The whole library take, by its own frame numbers.
            let take: Vec<Quat> = {
                let mut all = Vec::new();
                for (i, s) in case.lib.segments.iter().enumerate() {
                    if s.source == seg.source {
                        let f = case.lib.fingers(i).unwrap();
                        let skip = if all.is_empty() { 0 } else { j };
                        all.extend_from_slice(&f[skip..]);
                    }
                }
                all
            };
            let take_frames = take.len() / j;
            let track = &a.tracks[k];
            for t in track.first..track.first + track.len() {
                let rel: i64 = if t < start {
                    r[0].frames[0] as i64 - (start - t) as i64
                } else if t > end {
                    r[0].frames[end - start] as i64 + (t - end) as i64
                } else {
                    r[0].frames[t - start] as i64
                };
                let abs = (seg.start as i64 + rel).clamp(0, take_frames as i64 - 1) as usize;
                assert_eq!(
                    track.pose(t),
                    &take[abs * j..(abs + 1) * j],
                    "seed {seed} piece {k} frame {t}"
                );
            }
        }
    }
}

#[test]
fn the_global_switch_is_the_frame_of_least_whole_hand_distance() {
    for seed in 1..=5u64 {
        let case = random_case(seed, 6, 30..90);
        let options = SynthOptions::default();
        let a = case.run(&options);
        let all: Vec<usize> = (0..a.layout.joints.len()).collect();
        let search = (options.search_s * 60.0).round() as usize;
        assert_eq!(a.transitions.len(), 5);
        for (k, t) in a.transitions.iter().enumerate() {
            let (lo, hi) = t.window;
            assert!(lo >= t.boundary.saturating_sub(search) && hi <= t.boundary + search);
            assert!(lo <= t.boundary && t.boundary <= hi);
            let d = |f: usize| distance(a.tracks[k].pose(f), a.tracks[k + 1].pose(f), &all);
            let mut best = lo;
            for f in lo..=hi {
                if d(f) < d(best) {
                    best = f;
                }
            }
            assert_eq!(t.global_frame, best, "seed {seed} transition {k}");
            let dof = 3.0 * all.len() as f32;
            assert!((t.global_cost - d(best) / dof).abs() <= 1e-6 * t.global_cost.max(1e-3));
        }
    }
}

#[test]
fn local_switches_minimise_each_part_and_never_cost_more_than_the_global() {
    for seed in 1..=5u64 {
        let case = random_case(seed, 6, 60..120);
        let options = SynthOptions::default();
        let a = case.run(&options);
        let span = a.blend_frames.round() as usize;
        for (k, t) in a.transitions.iter().enumerate() {
            assert!(
                t.local_cost <= t.global_cost,
                "seed {seed} transition {k}: local {} > global {}",
                t.local_cost,
                t.global_cost
            );
            for part in HandPart::ALL {
                let joints = part_joints(&a.layout, part);
                let Some(l) = t.part_frames[part.index()] else {
                    assert!(joints.is_empty(), "{part} has joints but no switch");
                    continue;
                };
                let next = a
                    .transitions
                    .get(k + 1)
                    .map_or(usize::MAX, |n| n.global_frame);
                let hi = (t.global_frame + span).min(next);
                assert!(
                    t.global_frame <= l && l <= hi,
                    "{part}: {l} outside the window"
                );
                let d = |f: usize| distance(a.tracks[k].pose(f), a.tracks[k + 1].pose(f), &joints);
                for f in t.global_frame..=hi {
                    assert!(
                        d(l) <= d(f),
                        "seed {seed} {part}: frame {f} is nearer than {l}"
                    );
                }
            }
        }
    }
}

#[test]
fn costs_and_switch_frames_match_a_case_computed_by_hand() {
    // Outgoing: every joint at rest. Incoming (31 frames, frame map 1:1): the thumb's three
    // joints turned by β(u) = 0.02u about z, the index's by γ(u) = |0.4 − 0.02u|, the rest
    // at rest; before its first frame it holds that frame. Whole-hand distance at
    // incoming frame u: 3(β² + γ²) = 3(0.0008u² − 0.016u + 0.16), least at u = 10 (0.24).
    let layout = layout();
    let j = layout.joints.len();
    let thumb = part_joints(&layout, HandPart::Thumb);
    let index = part_joints(&layout, HandPart::Index);
    let mut lib = Library::new(BuildInfo::default());
    add_take(
        &mut lib,
        "rest.bvh",
        &vec![Quat::IDENTITY; 31 * j],
        &[0, 30],
        &[Phase::Passive],
    );
    let mut b = vec![Quat::IDENTITY; 31 * j];
    for u in 0..31 {
        for &k in &thumb {
            b[u * j + k] = Quat::from_rotation_z(0.02 * u as f32);
        }
        for &k in &index {
            b[u * j + k] = Quat::from_rotation_z((0.4 - 0.02 * u as f32).abs());
        }
    }
    add_take(&mut lib, "move.bvh", &b, &[0, 30], &[Phase::Active]);
    let map = |n: usize| (0..n).collect::<Vec<usize>>();
    let ra = [AlignedRetrieval {
        segment: 0,
        distance: 1.0,
        weight: 1.0,
        frames: map(31),
    }];
    let rb = [AlignedRetrieval {
        segment: 1,
        distance: 1.0,
        weight: 1.0,
        frames: map(31),
    }];
    let pieces = [
        Piece {
            start: 0,
            end: 30,
            phase: Phase::Passive,
            retrieved: &ra,
        },
        Piece {
            start: 30,
            end: 60,
            phase: Phase::Active,
            retrieved: &rb,
        },
    ];
    // 60 fps: search ±15 frames, blend T = 18 frames.
    let options = SynthOptions {
        search_s: 0.25,
        blend_s: 0.3,
        ..SynthOptions::default()
    };
    let a = assemble(&lib, &pieces, 61, 60.0, &layout, &options).expect("assemble");
    let t = &a.transitions[0];
    assert_eq!(t.phase_pair(), "passive→active");
    assert_eq!(t.window, (15, 45));
    assert_eq!(t.global_frame, 40);
    // D = 3 × 15 joints = 45.
    let dof = 45.0;
    assert!(
        (t.global_cost - 0.24 / dof).abs() < 1e-6,
        "{}",
        t.global_cost
    );
    // In [40, 58] the thumb is nearest at 40 (3 × 0.2²), the index at 50 (0); the parts
    // that never move switch at the window's first frame.
    assert_eq!(t.part_frames[HandPart::Thumb.index()], Some(40));
    assert_eq!(t.part_frames[HandPart::Index.index()], Some(50));
    assert_eq!(t.part_frames[HandPart::Middle.index()], Some(40));
    assert_eq!(t.part_frames[HandPart::Palm.index()], None);
    assert!((t.local_cost - 0.12 / dof).abs() < 1e-6, "{}", t.local_cost);
    // As a report would print it.
    let json = serde_json::to_value(t).expect("json");
    assert_eq!(json["from"], "passive");
    assert_eq!(json["global_frame"], 40);
    assert_eq!(
        json["part_frames"],
        serde_json::json!({"thumb": 40, "index": 50, "middle": 40, "ring": 40, "little": 40})
    );
    // The blend: the index starts at 50 and is done at 68 (past the take: held), halfway
    // (weight ½) at 59.
    let at = |f: usize, k: usize| a.rotations[f * j + k];
    let i0 = index[0];
    assert!(angle_between(at(50, i0), Quat::IDENTITY) < 1e-6);
    let half = angle_between(at(59, i0), Quat::IDENTITY);
    // Incoming at u = 29: γ = 0.18; slerp by ½ from rest gives 0.09.
    assert!((half - 0.09).abs() < 1e-4, "{half}");
}

/// Per-frame turn of joint `j` between frames `t` and `t + 1` of `poses`.
fn step(pose: impl Fn(usize) -> Quat, t: usize) -> f32 {
    angle_between(pose(t), pose(t + 1))
}

/// For every transition and joint, the largest ratio of the output's per-frame turn to the
/// bound max(step_A, step_B) / cos(θ/4) + 1.5 θ / T (see below).
fn worst_step_ratio(a: &Assembly) -> f32 {
    let j = a.layout.joints.len();
    let t_len = a.blend_frames.max(1.0);
    let mut worst = 0.0f32;
    for (k, tr) in a.transitions.iter().enumerate() {
        let (from, to) = (&a.tracks[k], &a.tracks[k + 1]);
        let end = (tr.global_frame + 2 * t_len.ceil() as usize + 1).min(a.frames - 2);
        for t in tr.window.0.saturating_sub(1)..=end {
            for jj in 0..j {
                let out = step(|f| a.rotations[f * j + jj], t);
                let sa = step(|f| from.pose(f)[jj], t);
                let sb = step(|f| to.pose(f)[jj], t);
                let theta = angle_between(from.pose(t)[jj], to.pose(t)[jj])
                    .max(angle_between(from.pose(t + 1)[jj], to.pose(t + 1)[jj]));
                let bound = sa.max(sb) / (theta / 4.0).cos() + 1.5 * theta / t_len;
                worst = worst.max(out / (bound * 1.01 + 1e-4));
            }
        }
    }
    worst
}

#[test]
fn no_joint_turns_faster_in_a_transition_than_its_sources_and_the_blend_allow() {
    // The bound, per joint and frame: slerp(A, B, w) moves by at most
    // max(step_A, step_B) / cos(θ/4) when both ends move with w fixed (on the unit-
    // quaternion sphere the geodesic between the ends, of length θ/2, spreads their motion
    // by at most 1/cos(θ/4) at its middle), plus |Δw| θ when w changes with the ends
    // fixed; the smooth step's weight changes by at most 1.5/T a frame. θ is the gap
    // between the sources at t or t + 1; 1 % and 1e-4 rad cover second-order terms and f32.
    // Pieces of 100+ frames keep consecutive transitions apart.
    for seed in 1..=5u64 {
        let case = random_case(seed, 5, 100..140);
        for transitions in [Transitions::Global, Transitions::Local] {
            let options = SynthOptions {
                transitions,
                ..SynthOptions::default()
            };
            let r = worst_step_ratio(&case.run(&options));
            eprintln!(
                "seed {seed} {}: worst step / bound {r:.3}",
                transitions.name()
            );
            assert!(
                r <= 1.0,
                "seed {seed}, {}: a joint turns {r}× the bound",
                transitions.name()
            );
        }
        // A cut at the boundary breaks it: the check can fail.
        let cut = SynthOptions {
            transitions: Transitions::None,
            ..SynthOptions::default()
        };
        let r = worst_step_ratio(&case.run(&cut));
        assert!(r > 1.5, "seed {seed}: a cut stays within {r}× the bound");
    }
}

#[test]
fn uniform_time_maps_stretch_the_segment_evenly() {
    // Input frame t of a piece of n frames shows library frame u = t (L − 1) / (n − 1),
    // slerped between the whole frames around it.
    let case = random_case(9, 3, 40..80);
    let a = case.run(&SynthOptions {
        time_map: TimeMap::Uniform,
        ..SynthOptions::default()
    });
    let j = a.layout.joints.len();
    for (k, (&(start, end), r)) in case.bounds.iter().zip(&case.retrieved).enumerate() {
        let seg = r[0].segment as usize;
        let l = case.lib.segments[seg].frames();
        let f = case.lib.fingers(seg).unwrap();
        let n = end - start + 1;
        for t in start..=end {
            let u = (t - start) as f64 * (l - 1) as f64 / (n - 1) as f64;
            let (lo, w) = (u.floor() as usize, (u - u.floor()) as f32);
            let hi = (lo + 1).min(l - 1);
            for jj in 0..j {
                let want = f[lo * j + jj].slerp(f[hi * j + jj], w);
                let got = a.tracks[k].pose(t)[jj];
                assert!(
                    angle_between(want, got) < 1e-4,
                    "piece {k} frame {t} joint {jj}"
                );
            }
        }
    }
}

#[test]
fn a_smoothed_frame_map_keeps_a_steady_rate_and_softens_the_steps_of_a_path() {
    // A path that holds every other library frame twice (0, 0, 1, 1, 2, 2, ...) with a
    // steady mean rate of ½: smoothed, the shown frames rise evenly in between.
    let case = random_case(4, 1, 80..81);
    let seg = case.retrieved[0][0].segment as usize;
    let l = case.lib.segments[seg].frames();
    let n = case.bounds[0].1 - case.bounds[0].0 + 1;
    let frames: Vec<usize> = (0..n).map(|t| (t / 2).min(l - 1)).collect();
    let retrieved = vec![AlignedRetrieval {
        segment: seg as u32,
        distance: 1.0,
        weight: 1.0,
        frames,
    }];
    let pieces = [Piece {
        start: 0,
        end: n - 1,
        phase: Phase::Active,
        retrieved: &retrieved,
    }];
    let smooth = SynthOptions {
        map_smoothing_s: 2.0 / 60.0,
        ..SynthOptions::default()
    };
    let a = assemble(&case.lib, &pieces, n, 60.0, &layout(), &smooth).expect("assemble");
    let f = case.lib.fingers(seg).unwrap();
    let j = a.layout.joints.len();
    // Away from the ends (3σ), frame t shows library frame t/2 − ¼ (the mean of the steps).
    for t in 8..n - 8 {
        let u = t as f32 / 2.0 - 0.25;
        let lo = u.floor() as usize;
        let want = f[lo * j].slerp(f[(lo + 1) * j], u - u.floor());
        let got = a.rotations[t * j];
        assert!(
            angle_between(want, got) < 2e-3,
            "frame {t}: {}",
            angle_between(want, got)
        );
    }
}

#[test]
fn bad_pieces_are_refused_with_a_clear_error() {
    let case = random_case(2, 3, 40..60);
    let mut pieces = case.pieces();
    pieces[1].start += 3;
    let err = assemble(
        &case.lib,
        &pieces,
        case.frames,
        60.0,
        &layout(),
        &SynthOptions::default(),
    )
    .expect_err("a gap");
    assert!(err.to_string().contains("must follow each other"), "{err}");
    let pieces = case.pieces();
    let err = assemble(
        &case.lib,
        &pieces,
        10,
        60.0,
        &layout(),
        &SynthOptions::default(),
    )
    .expect_err("too short");
    assert!(err.to_string().contains("do not lie within"), "{err}");
    let err = assemble(
        &case.lib,
        &pieces,
        case.frames,
        0.0,
        &layout(),
        &SynthOptions::default(),
    )
    .expect_err("no fps");
    assert!(err.to_string().contains("frame rate"), "{err}");
}
