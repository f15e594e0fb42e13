//! Turns a planned take into BVH frames (IK per frame, Euler channels, fixed precision) and
//! its frame-accurate labels, and checks the plan against the speed design the expected
//! segmentation relies on.
use super::fingers::hand_channels;
use super::ik::{mirror_angles, quat_to_angles, solve_arm, ArmGeometry, ArmTarget};
use super::labels::{
    CheckPoint, DesignSpeeds, FileLabels, GestureLabel, HandLabels, HandSide, Peak, PeakKind,
    Phase, PhaseInterval, SegmentLabel, SegmentPhase, TakeKind,
};
use super::plan::{design_speed, HandPlan, MoveKind, TakePlan};
use super::skeleton::{Side, DIGITS, ZYX};
use super::DatasetError;
use crate::mocap::{global_pose, Bvh, Motion, Skeleton};

/// Decimals kept per channel: joints that move the wrists keep `fine` (2: 0.01° at 60 cm is
/// 0.01 cm, far below the smallest designed motion), head and fingers 0.1°.
const COARSE: u32 = 1;

/// Where each animated joint's channels live in a frame.
struct Layout {
    hips: usize,
    spine: usize,
    chest: usize,
    neck: usize,
    head: usize,
    /// `[left, right]`: Shoulder, Arm, ForeArm, Hand.
    arm: [[usize; 4]; 2],
    /// `[left, right]`: 15 digit joints in the generator's order.
    digits: [[usize; 15]; 2],
    /// Joints whose channels are written at 0.1 precision.
    coarse: Vec<usize>,
}

fn find(skeleton: &Skeleton, name: &str) -> Result<usize, DatasetError> {
    skeleton
        .find(name)
        .ok_or_else(|| DatasetError::Skeleton(format!("joint {name} missing")))
}

impl Layout {
    fn new(skeleton: &Skeleton) -> Result<Layout, DatasetError> {
        let mut arm = [[0; 4]; 2];
        let mut digits = [[0; 15]; 2];
        let mut coarse = Vec::new();
        for (s, side) in Side::BOTH.iter().enumerate() {
            let p = side.prefix();
            for (k, part) in ["Shoulder", "Arm", "ForeArm", "Hand"].iter().enumerate() {
                arm[s][k] = find(skeleton, &format!("{p}{part}"))?;
            }
            for (d, digit) in DIGITS.iter().enumerate() {
                for seg in 0..3 {
                    let j = find(skeleton, &format!("{p}Hand{digit}{}", seg + 1))?;
                    digits[s][d * 3 + seg] = j;
                    coarse.push(j);
                }
            }
        }
        let neck = find(skeleton, "Neck")?;
        let head = find(skeleton, "Head")?;
        coarse.extend([neck, head]);
        Ok(Layout {
            hips: find(skeleton, "Hips")?,
            spine: find(skeleton, "Spine")?,
            chest: find(skeleton, "Spine1")?,
            neck,
            head,
            arm,
            digits,
            coarse,
        })
    }
}

/// Rounds to `decimals` places, as the writer prints it and any reader reads it back
/// (the `quantised_values_survive_text` test checks this over the whole range used).
#[inline]
pub(crate) fn quantise(v: f64, decimals: u32) -> f32 {
    let scale = 10f64.powi(decimals as i32);
    let q = ((v * scale).round() / scale) as f32;
    if q == 0.0 {
        0.0
    } else {
        q
    }
}

fn put(values: &mut [f32], skeleton: &Skeleton, joint: usize, angles: [f64; 3]) {
    let first = skeleton.joints[joint].first_channel;
    for (k, a) in angles.iter().enumerate() {
        values[first + k] = *a as f32;
    }
}

/// The rendered take.
pub(crate) struct Rendered {
    pub bvh: Bvh,
    pub labels: FileLabels,
}

/// Renders `plan` at `fps` on `skeleton` (the generator's humanoid), the wrists' joints
/// rounded to `fine` decimals and the rest to one.
#[allow(clippy::too_many_arguments)]
pub(crate) fn render(
    plan: &TakePlan,
    skeleton: &Skeleton,
    fps: f64,
    fine: u32,
    file: &str,
    kind: TakeKind,
    label: &str,
    variant: Option<&str>,
) -> Result<Rendered, DatasetError> {
    let layout = Layout::new(skeleton)?;
    let geom = ArmGeometry::from_skeleton(skeleton)
        .ok_or_else(|| DatasetError::Skeleton("right arm is not laid along -X".into()))?;
    let frames = ((plan.duration * fps).ceil() as usize).max(2);
    let n = skeleton.num_channels();
    let mut values = vec![0f32; frames * n];
    let mut prev_arm: [Option<[f64; 3]>; 2] = [None, None];
    let mut prev_thumb: [Option<[[f64; 3]; 3]>; 2] = [None, None];
    let body = &plan.body;

    for (i, row) in values.chunks_exact_mut(n).enumerate() {
        let t = i as f64 / fps;
        let root = skeleton.joints[layout.hips].first_channel;
        row[root] = body.root.x as f32;
        row[root + 1] = body.root.y as f32;
        row[root + 2] = body.root.z as f32;
        // ZXY rotation channels after the three positions: heading only.
        row[root + 3] = 0.0;
        row[root + 4] = 0.0;
        row[root + 5] = body.yaw as f32;

        let breath = body.breath_deg
            * (std::f64::consts::TAU * body.breath_hz * t + body.breath_phase).sin();
        let lean = body.lean.at(t);
        let sway = body.spine_sway.each_ref().map(|s| s.at(t));
        // ZXY channels: [Z bend, X lean, Y turn]; Spine takes 60 %, Spine1 40 %.
        let spine = |w: f64, b: f64| {
            [
                w * (sway[0] + lean[0]),
                b * breath + w * (sway[1] + lean[1]),
                w * (sway[2] + lean[2]),
            ]
        };
        put(row, skeleton, layout.spine, spine(0.6, 0.3));
        put(row, skeleton, layout.chest, spine(0.4, -0.6));
        let head = body.head.at(t);
        let hs = body.head_sway.each_ref().map(|s| s.at(t));
        let hv = |w: f64| {
            [
                w * (hs[0] + head[0]),
                w * (hs[1] + head[1]),
                w * (hs[2] + head[2]),
            ]
        };
        put(row, skeleton, layout.neck, hv(0.4));
        put(row, skeleton, layout.head, hv(0.6));

        for s in 0..2 {
            let left = s == 0;
            let hand = &plan.hands[s];
            let key = hand.noise.arm_at(&hand.arm.at(t), t).limited();
            let pose = hand.finger_pose(t);
            let sol = solve_arm(
                &geom,
                &ArmTarget {
                    wrist: key.pos,
                    swivel: key.swivel,
                    clavicle_elevation: key.elev,
                    clavicle_protraction: key.prot,
                },
            );
            let arm = quat_to_angles(sol.arm, &ZYX, prev_arm[s]).unwrap_or([0.0; 3]);
            prev_arm[s] = Some(arm);
            let chain = [
                [-key.elev, key.prot, 0.0],
                arm,
                [0.0, sol.elbow, -key.twist],
                [key.flex, key.dev, 0.0],
            ];
            for (k, a) in chain.iter().enumerate() {
                let a = if left { mirror_angles(*a, &ZYX) } else { *a };
                put(row, skeleton, layout.arm[s][k], a);
            }
            let digits = hand_channels(&pose, left, &mut prev_thumb[s]);
            for (k, a) in digits.iter().enumerate() {
                put(row, skeleton, layout.digits[s][k], *a);
            }
        }
    }

    let mut coarse = vec![false; skeleton.joints.len()];
    for &j in &layout.coarse {
        coarse[j] = true;
    }
    let mut decimals = vec![fine; n];
    for (j, joint) in skeleton.joints.iter().enumerate() {
        if coarse[j] {
            for k in 0..joint.channels.len() {
                decimals[joint.first_channel + k] = COARSE;
            }
        }
    }
    for row in values.chunks_exact_mut(n) {
        for (v, d) in row.iter_mut().zip(&decimals) {
            *v = quantise(*v as f64, *d);
        }
    }

    let bvh = Bvh {
        skeleton: skeleton.clone(),
        motion: Motion {
            frame_time: 1.0 / fps,
            num_frames: frames,
            channels_per_frame: n,
            values,
        },
    };
    let hands: Vec<HandLabels> = [HandSide::Left, HandSide::Right]
        .iter()
        .zip(&plan.hands)
        .map(|(&side, h)| hand_labels(side, h, fps, frames))
        .collect();
    let gesturing_hands = hands
        .iter()
        .filter(|h| !h.gestures.is_empty())
        .map(|h| h.hand)
        .collect();
    let first_peak = hands
        .iter()
        .find(|h| h.hand == HandSide::Right)
        .and_then(|h| h.peaks.first())
        .map(|p| p.frame);
    let check = check_points(&bvh, frames, first_peak);
    Ok(Rendered {
        labels: FileLabels {
            file: file.to_string(),
            kind,
            label: label.to_string(),
            variant: variant.map(str::to_string),
            fps,
            frames,
            gesturing_hands,
            hands,
            check,
        },
        bvh,
    })
}

/// Joints whose world positions the manifest records for a second reader to compare:
/// both wrists, and a finger tip joint and the thumb's last joint (which pins down the
/// finger and thumb channel conventions).
const CHECK_JOINTS: [&str; 4] = [
    "RightHand",
    "LeftHand",
    "RightHandIndex3",
    "RightHandThumb3",
];

fn check_points(bvh: &Bvh, frames: usize, extra: Option<usize>) -> Vec<CheckPoint> {
    let mut at: Vec<usize> = (0..5).map(|k| k * (frames - 1) / 4).collect();
    at.extend(extra);
    at.sort_unstable();
    at.dedup();
    let joints: Vec<(usize, &str)> = CHECK_JOINTS
        .iter()
        .filter_map(|name| bvh.skeleton.find(name).map(|j| (j, *name)))
        .collect();
    let mut pose = Vec::new();
    let mut out = Vec::new();
    for &f in &at {
        global_pose(&bvh.skeleton, bvh.motion.frame(f), &mut pose);
        for &(j, name) in &joints {
            let p = pose[j].translation.as_dvec3();
            out.push(CheckPoint {
                joint: name.to_string(),
                frame: f,
                position: [round4(p.x), round4(p.y), round4(p.z)],
            });
        }
    }
    out
}

fn round4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

fn round2(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}

fn hand_labels(side: HandSide, hand: &HandPlan, fps: f64, frames: usize) -> HandLabels {
    let frame_of = |t: f64| ((t * fps).round().max(0.0) as usize).min(frames);
    let speed = design_speed(hand, fps, frames);

    let mut phases: Vec<PhaseInterval> = Vec::new();
    let mut push = |phase: Phase, start: usize, end: usize, gesture: Option<usize>| {
        if end > start {
            phases.push(PhaseInterval {
                phase,
                start,
                end,
                gesture,
            });
        }
    };
    let mut at = 0;
    let mut gestures = Vec::new();
    let mut peaks = Vec::new();
    for (gi, g) in hand.gestures.iter().enumerate() {
        let mut g_start = None;
        for &(phase, t0, t1) in &g.phases {
            let (a, b) = (frame_of(t0).max(at), frame_of(t1).max(at));
            push(Phase::Rest, at, a, None);
            push(phase, a, b, Some(gi));
            g_start.get_or_insert(a);
            at = b;
        }
        for &(kind, m) in &g.peaks {
            let mv = &hand.arm.moves[m];
            let lo = (mv.t0 * fps).ceil() as usize;
            let hi = ((mv.t1 * fps).floor() as usize).min(frames.saturating_sub(1));
            let mut best = lo.min(hi);
            for f in lo..=hi {
                if speed[f] > speed[best] {
                    best = f;
                }
            }
            peaks.push(Peak {
                frame: best,
                kind,
                gesture: gi,
                speed: round2(speed.get(best).copied().unwrap_or(0.0)),
            });
        }
        gestures.push(GestureLabel {
            gesture_type: g.label.clone(),
            variant: g.variant.clone(),
            start: g_start.unwrap_or(at),
            end: at,
            extra_strokes: g.extra_strokes,
            partial_retraction: g.partial_retraction,
            two_handed: g.two_handed,
        });
    }
    push(Phase::Rest, at, frames, None);
    peaks.sort_by_key(|p| p.frame);

    let mut segments = Vec::new();
    if !peaks.is_empty() {
        let mut cuts = vec![0];
        cuts.extend(peaks.iter().map(|p| p.frame));
        cuts.push(frames);
        for (k, c) in cuts.windows(2).enumerate() {
            // Between two maxima of one gesture the segment is active (paper §3.1).
            let active = k >= 1
                && k < peaks.len()
                && peaks[k - 1].gesture == peaks[k].gesture
                && peaks[k].kind != PeakKind::Preparation;
            let g = peaks[k.min(peaks.len() - 1)].gesture;
            segments.push(SegmentLabel {
                start: c[0],
                end: c[1],
                phase: if active {
                    SegmentPhase::Active
                } else {
                    SegmentPhase::Passive
                },
                gesture: active.then_some(g),
                gesture_type: active.then(|| hand.gestures[g].label.clone()),
            });
        }
    }

    let mut design = DesignSpeeds {
        max: 0.0,
        min_peak: 0.0,
        max_stroke: 0.0,
        max_rest: 0.0,
    };
    let extra_windows: Vec<(usize, usize)> = hand
        .arm
        .moves
        .iter()
        .filter(|m| m.kind == MoveKind::ExtraStroke)
        .map(|m| (frame_of(m.t0), frame_of(m.t1)))
        .collect();
    let in_extra = |f: usize| extra_windows.iter().any(|&(a, b)| f >= a && f <= b);
    for p in &phases {
        for (f, &v) in speed.iter().enumerate().take(p.end).skip(p.start) {
            design.max = design.max.max(v);
            match p.phase {
                Phase::Rest => design.max_rest = design.max_rest.max(v),
                Phase::PreStrokeHold | Phase::Stroke | Phase::PostStrokeHold if !in_extra(f) => {
                    design.max_stroke = design.max_stroke.max(v);
                }
                _ => {}
            }
        }
    }
    design.min_peak = peaks.iter().map(|p| p.speed).fold(f64::INFINITY, f64::min);
    if peaks.is_empty() {
        design.min_peak = 0.0;
    }
    design.max = round2(design.max);
    design.max_stroke = round2(design.max_stroke);
    design.max_rest = round2(design.max_rest);
    HandLabels {
        hand: side,
        phases,
        gestures,
        peaks,
        segments,
        design,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantised_values_survive_text() {
        // Every value the generator can write: angles within ±400°, positions within
        // ±200 cm, at both precisions; printed as the BVH writer prints and parsed back.
        for d in [1u32, 2] {
            let scale = 10i64.pow(d);
            for k in (-400 * scale)..=(400 * scale) {
                let v = k as f64 / scale as f64;
                let q = quantise(v, d);
                let text = format!("{q:.prec$}", prec = d as usize);
                let back: f32 = text.parse().expect("number");
                assert_eq!(back.to_bits(), q.to_bits(), "{v} -> {q} -> {text}");
            }
        }
    }
}
