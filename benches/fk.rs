//! Forward-kinematics throughput in joint-frames per second on a 51-joint body with fingers
//! (156 channels, 2,000 frames), against the per-frame channel matching FK started from.
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fmgpu::mocap::{
    global_poses, Channel, FkOptions, FkPlan, Joint, LengthUnit, Motion, Skeleton, Transform,
};
use fmgpu::rng::Rng;
use glam::{Quat, Vec3};
use std::hint::black_box;

const FRAMES: usize = 2000;

/// A HumanIK-named body: hips (6 channels), spine, neck, head, two arms with five 3-joint
/// fingers, two legs; every other joint has 3 rotation channels in ZXY order.
fn body_51() -> Skeleton {
    let mut joints: Vec<Joint> = Vec::new();
    let mut add = |name: String, parent: Option<usize>, offset: Vec3| -> usize {
        let channels = if parent.is_none() {
            vec![
                Channel::Xposition,
                Channel::Yposition,
                Channel::Zposition,
                Channel::Zrotation,
                Channel::Xrotation,
                Channel::Yrotation,
            ]
        } else {
            vec![Channel::Zrotation, Channel::Xrotation, Channel::Yrotation]
        };
        let first_channel = joints.iter().map(|j| j.channels.len()).sum();
        joints.push(Joint {
            name,
            parent,
            offset,
            channels,
            first_channel,
            end_site: None,
        });
        joints.len() - 1
    };
    let hips = add("Hips".into(), None, Vec3::new(0.0, 100.0, 0.0));
    let spine = add("Spine".into(), Some(hips), Vec3::new(0.0, 10.0, 0.0));
    let spine1 = add("Spine1".into(), Some(spine), Vec3::new(0.0, 10.0, 0.0));
    let neck = add("Neck".into(), Some(spine1), Vec3::new(0.0, 20.0, 0.0));
    add("Head".into(), Some(neck), Vec3::new(0.0, 10.0, 0.0));
    for (side, sx) in [("Left", 1.0f32), ("Right", -1.0)] {
        let sh = add(
            format!("{side}Shoulder"),
            Some(spine1),
            Vec3::new(sx * 5.0, 18.0, 0.0),
        );
        let arm = add(
            format!("{side}Arm"),
            Some(sh),
            Vec3::new(sx * 12.0, 0.0, 0.0),
        );
        let fore = add(
            format!("{side}ForeArm"),
            Some(arm),
            Vec3::new(sx * 28.0, 0.0, 0.0),
        );
        let hand = add(
            format!("{side}Hand"),
            Some(fore),
            Vec3::new(sx * 25.0, 0.0, 0.0),
        );
        for (k, finger) in ["Thumb", "Index", "Middle", "Ring", "Pinky"]
            .iter()
            .enumerate()
        {
            let mut parent = hand;
            for seg in 1..=3 {
                let offset = if seg == 1 {
                    Vec3::new(sx * 3.0, 0.0, 2.0 - k as f32)
                } else {
                    Vec3::new(sx * 2.5, 0.0, 0.0)
                };
                parent = add(format!("{side}Hand{finger}{seg}"), Some(parent), offset);
            }
        }
    }
    for (side, sx) in [("Left", 1.0f32), ("Right", -1.0)] {
        let up = add(
            format!("{side}UpLeg"),
            Some(hips),
            Vec3::new(sx * 9.0, -5.0, 0.0),
        );
        let leg = add(format!("{side}Leg"), Some(up), Vec3::new(0.0, -42.0, 0.0));
        let foot = add(format!("{side}Foot"), Some(leg), Vec3::new(0.0, -40.0, 0.0));
        add(
            format!("{side}ToeBase"),
            Some(foot),
            Vec3::new(0.0, -5.0, 12.0),
        );
    }
    Skeleton { joints }
}

fn random_motion(skeleton: &Skeleton, frames: usize, seed: u64) -> Motion {
    let mut rng = Rng::new(seed);
    let n = skeleton.num_channels();
    Motion {
        frame_time: 1.0 / 120.0,
        num_frames: frames,
        channels_per_frame: n,
        values: (0..n * frames)
            .map(|_| rng.range_f32(-90.0, 90.0))
            .collect(),
    }
}

/// FK as it was before the plan: match every channel of every joint on every frame.
fn baseline_global_poses(skeleton: &Skeleton, motion: &Motion) -> Vec<Transform> {
    let n = skeleton.joints.len();
    let mut all = Vec::with_capacity(n * motion.num_frames);
    let mut pose: Vec<Transform> = Vec::with_capacity(n);
    for f in 0..motion.num_frames {
        let frame = motion.frame(f);
        pose.clear();
        for joint in &skeleton.joints {
            let mut translation = joint.offset;
            let mut rotation = Quat::IDENTITY;
            let values = &frame[joint.first_channel..joint.first_channel + joint.channels.len()];
            for (&c, &v) in joint.channels.iter().zip(values) {
                match c {
                    Channel::Xposition | Channel::Yposition | Channel::Zposition => {
                        translation[c.axis()] = v;
                    }
                    Channel::Xrotation => rotation *= Quat::from_rotation_x(v.to_radians()),
                    Channel::Yrotation => rotation *= Quat::from_rotation_y(v.to_radians()),
                    Channel::Zrotation => rotation *= Quat::from_rotation_z(v.to_radians()),
                }
            }
            let local = Transform {
                rotation,
                translation,
            };
            let global = match joint.parent {
                Some(p) => pose[p].then(&local),
                None => local,
            };
            pose.push(global);
        }
        all.extend_from_slice(&pose);
    }
    all
}

fn fk(c: &mut Criterion) {
    let skeleton = body_51();
    assert_eq!(skeleton.joints.len(), 51);
    assert_eq!(skeleton.num_channels(), 156);
    let motion = random_motion(&skeleton, FRAMES, 51);
    let mut group = c.benchmark_group("fk_51_joints_2000_frames");
    group.throughput(Throughput::Elements(
        (skeleton.joints.len() * FRAMES) as u64,
    ));
    group.bench_function("baseline_match_per_frame", |b| {
        b.iter(|| baseline_global_poses(black_box(&skeleton), black_box(&motion)))
    });
    group.bench_function("global_poses", |b| {
        b.iter(|| global_poses(black_box(&skeleton), black_box(&motion)))
    });
    let mut out = Vec::new();
    for (label, options) in [
        ("plan_into_file_units", FkOptions::file_units()),
        (
            "plan_into_cm_to_m",
            FkOptions::convert(LengthUnit::Centimetre, LengthUnit::Metre),
        ),
    ] {
        let plan = match FkPlan::new(&skeleton, &options) {
            Ok(p) => p,
            Err(e) => panic!("{e}"),
        };
        group.bench_function(label, |b| {
            b.iter(|| {
                if let Err(e) = plan.global_poses_into(black_box(&motion), &mut out) {
                    panic!("{e}");
                }
                black_box(out.len())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, fk);
criterion_main!(benches);
