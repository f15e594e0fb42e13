//! Read → write → read: the writer's text must give back the same hierarchy, channel order,
//! offsets, frame time and values — bit for bit when lossless, within the rounding the
//! decimals imply otherwise.
use fmgpu::bench_data::{random_motion, skeleton_51};
use fmgpu::mocap::{
    bvh_to_string, parse_bvh, read_bvh, write_bvh, Bvh, Channel, Joint, Motion, Skeleton,
    WriteOptions, MAX_DEPTH,
};
use fmgpu::rng::Rng;
use glam::Vec3;

use Channel::{Xposition, Xrotation, Yposition, Yrotation, Zposition, Zrotation};

const SEED: u64 = 0xB0B_2015;

const ORDERS: [(&str, [Channel; 3]); 6] = [
    ("XYZ", [Xrotation, Yrotation, Zrotation]),
    ("XZY", [Xrotation, Zrotation, Yrotation]),
    ("YXZ", [Yrotation, Xrotation, Zrotation]),
    ("YZX", [Yrotation, Zrotation, Xrotation]),
    ("ZXY", [Zrotation, Xrotation, Yrotation]),
    ("ZYX", [Zrotation, Yrotation, Xrotation]),
];

fn joint(name: &str, parent: Option<usize>, offset: [f32; 3], channels: &[Channel]) -> Joint {
    Joint {
        name: name.to_string(),
        parent,
        offset: Vec3::from_array(offset),
        channels: channels.to_vec(),
        first_channel: 0,
        end_site: None,
    }
}

/// Fills `first_channel` in file order, as a reader would.
fn numbered(mut joints: Vec<Joint>) -> Skeleton {
    let mut next = 0;
    for j in &mut joints {
        j.first_channel = next;
        next += j.channels.len();
    }
    Skeleton { joints }
}

/// A Mixamo-named rig: a 6-channel root, a chain with each of the six rotation orders, a
/// 6-channel non-root joint with position and rotation channels interleaved, a joint with
/// no channels, End Sites, and a second root.
fn mixed_skeleton() -> Skeleton {
    let mut root_channels = vec![Xposition, Yposition, Zposition];
    root_channels.extend_from_slice(&ORDERS[4].1);
    let mut j = vec![joint(
        "mixamorig:Hips",
        None,
        [0.0, 98.5, -1.25],
        &root_channels,
    )];
    for (k, (order, channels)) in ORDERS.iter().enumerate() {
        let parent = Some(j.len() - 1);
        let name = format!("mixamorig:Spine{order}");
        j.push(joint(&name, parent, [0.1 * k as f32, 9.75, 0.0], channels));
    }
    let chain_end = j.len() - 1;
    j[chain_end].end_site = Some(Vec3::new(0.0, 12.5, 0.333));
    let interleaved = [
        Yrotation, Xposition, Zrotation, Yposition, Xrotation, Zposition,
    ];
    j.push(joint(
        "mixamorig:LeftHand",
        Some(3),
        [27.0, 0.0, 0.0],
        &interleaved,
    ));
    let hand = j.len() - 1;
    j.push(joint(
        "mixamorig:LeftHandIndex1",
        Some(hand),
        [9.1, 0.2, 2.4],
        &ORDERS[1].1,
    ));
    j.push(joint(
        "mixamorig:LeftHandIndex2",
        Some(hand + 1),
        [4.0, 0.0, 0.0],
        &[],
    ));
    j[hand + 2].end_site = Some(Vec3::new(2.0, 0.0, 0.0));
    j.push(joint("Prop Sword", None, [40.0, 100.0, 0.0], &[Zrotation]));
    numbered(j)
}

/// Values of every magnitude the format must carry, plus smooth-ish random ones.
fn motion_for(skeleton: &Skeleton, frames: usize, rng: &mut Rng) -> Motion {
    const SPECIAL: [f32; 10] = [
        0.0,
        -0.0,
        1e-30,
        f32::MIN_POSITIVE,
        1e-45,
        f32::MAX,
        -f32::MAX,
        1.0 / 3.0,
        16777217.0,
        -123456.79,
    ];
    let n = skeleton.num_channels();
    let values = (0..frames * n)
        .map(|i| match rng.below(8) {
            0 => SPECIAL[i % SPECIAL.len()],
            1..=3 => rng.range_f32(-180.0, 180.0),
            4 => rng.range_f32(-1000.0, 1000.0),
            _ => rng.range_f32(-1.0, 1.0) * 10f32.powi(rng.below(9) as i32 - 4),
        })
        .collect();
    Motion {
        frame_time: 1.0 / 120.0,
        num_frames: frames,
        channels_per_frame: n,
        values,
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[track_caller]
fn reparse(text: &str) -> Bvh {
    match parse_bvh(text.as_bytes()) {
        Ok(b) => b,
        Err(e) => panic!("seed {SEED:#x}: written text does not parse: {e}"),
    }
}

/// Exact equality, -0.0 and subnormals included (PartialEq alone would let -0 pass as 0).
#[track_caller]
fn assert_identical(a: &Bvh, b: &Bvh) {
    assert_eq!(a, b, "seed {SEED:#x}");
    assert_eq!(
        bits(&a.motion.values),
        bits(&b.motion.values),
        "seed {SEED:#x}"
    );
    for (x, y) in a.skeleton.joints.iter().zip(&b.skeleton.joints) {
        assert_eq!(
            bits(&x.offset.to_array()),
            bits(&y.offset.to_array()),
            "{}",
            x.name
        );
        let end = |j: &Joint| j.end_site.map(|e| bits(&e.to_array()));
        assert_eq!(end(x), end(y), "{}", x.name);
    }
    assert_eq!(a.motion.frame_time.to_bits(), b.motion.frame_time.to_bits());
}

#[test]
fn lossless_round_trip_is_exact_for_all_six_rotation_orders_and_mixed_channels() {
    let mut rng = Rng::new(SEED);
    let skeleton = mixed_skeleton();
    let original = Bvh {
        motion: motion_for(&skeleton, 40, &mut rng),
        skeleton,
    };
    let text = bvh_to_string(&original, &WriteOptions::default()).unwrap();
    let back = reparse(&text);
    assert_identical(&back, &original);
    // The structure the test means to cover is really there after the trip.
    let joints = &back.skeleton.joints;
    for (order, channels) in ORDERS {
        let j = &joints[back
            .skeleton
            .find(&format!("mixamorig:Spine{order}"))
            .unwrap()];
        assert_eq!(j.channels, channels, "{order}");
    }
    let hand = &joints[back.skeleton.find("mixamorig:LeftHand").unwrap()];
    assert_eq!((hand.channels.len(), hand.parent.is_some()), (6, true));
    assert_eq!(joints.iter().filter(|j| j.end_site.is_some()).count(), 2);
    assert_eq!(joints.iter().filter(|j| j.parent.is_none()).count(), 2);
    // Writing what was read gives the same text again.
    assert_eq!(
        bvh_to_string(&back, &WriteOptions::default()).unwrap(),
        text
    );
}

#[test]
fn fixed_decimals_round_trip_within_the_rounding_they_imply() {
    let mut rng = Rng::new(SEED ^ 1);
    let skeleton = mixed_skeleton();
    let original = Bvh {
        motion: motion_for(&skeleton, 40, &mut rng),
        skeleton,
    };
    for decimals in [0usize, 1, 3, 6, 9] {
        let options = WriteOptions {
            decimals: Some(decimals),
        };
        let text = bvh_to_string(&original, &options).unwrap();
        let back = reparse(&text);
        // Printing to d decimals moves a value by at most half a unit in the last place
        // (Rust formats exactly); reading back moves it by at most half an f32 ulp, 2^-24
        // relative.
        let half_unit = 0.5 * 10f64.powi(-(decimals as i32));
        let close = |got: f32, want: f32| {
            let (got, want) = (f64::from(got), f64::from(want));
            let tol = half_unit * (1.0 + 1e-9) + (want.abs() + half_unit) * 2f64.powi(-24);
            (got - want).abs() <= tol
        };
        for (i, (&got, &want)) in back
            .motion
            .values
            .iter()
            .zip(&original.motion.values)
            .enumerate()
        {
            assert!(
                close(got, want),
                "seed {SEED:#x}, {decimals} decimals, value {i}: {got} vs {want}"
            );
        }
        assert_eq!(back.motion.values.len(), original.motion.values.len());
        for (a, b) in back.skeleton.joints.iter().zip(&original.skeleton.joints) {
            assert_eq!(
                (&a.name, a.parent, &a.channels),
                (&b.name, b.parent, &b.channels)
            );
            assert_eq!(a.first_channel, b.first_channel);
            for (x, y) in a.offset.to_array().into_iter().zip(b.offset.to_array()) {
                assert!(
                    close(x, y),
                    "{} offset, {decimals} decimals: {x} vs {y}",
                    a.name
                );
            }
            assert_eq!(a.end_site.is_some(), b.end_site.is_some());
        }
        assert_eq!(back.skeleton.joints.len(), original.skeleton.joints.len());
        // The frame time is always written exactly.
        assert_eq!(back.motion.frame_time, original.motion.frame_time);
        // Rounded text reads back to values that print to the same text.
        assert_eq!(
            bvh_to_string(&back, &options).unwrap(),
            text,
            "{decimals} decimals"
        );
    }
}

#[test]
fn six_decimals_keep_motion_values_to_1e5_relative() {
    let skeleton = skeleton_51();
    let original = Bvh {
        motion: random_motion(&skeleton, 100, 3),
        skeleton,
    };
    let text = bvh_to_string(&original, &WriteOptions { decimals: Some(6) }).unwrap();
    let back = reparse(&text);
    for (&got, &want) in back.motion.values.iter().zip(&original.motion.values) {
        let err = (got - want).abs();
        // Relative where the value is not tiny; 6 decimals bound the absolute error anyway.
        assert!(err <= 1e-5 * want.abs() || err <= 5e-7, "{got} vs {want}");
    }
}

#[test]
fn the_51_joint_workload_round_trips_through_a_file() {
    let skeleton = skeleton_51();
    let original = Bvh {
        motion: random_motion(&skeleton, 240, 7),
        skeleton,
    };
    let dir = std::env::temp_dir().join(format!("fmgpu-bvh-roundtrip-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("take.bvh");
    write_bvh(&path, &original, &WriteOptions::default()).unwrap();
    let back = read_bvh(&path).unwrap();
    assert_identical(&back, &original);
    assert_eq!(back.skeleton.joints.len(), 51);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_chain_at_the_depth_limit_round_trips() {
    let joints = (0..MAX_DEPTH)
        .map(|k| {
            let parent = k.checked_sub(1);
            joint(&format!("j{k}"), parent, [0.0, 1.0, 0.0], &[Zrotation])
        })
        .collect();
    let skeleton = numbered(joints);
    let mut rng = Rng::new(SEED ^ 2);
    let original = Bvh {
        motion: motion_for(&skeleton, 2, &mut rng),
        skeleton,
    };
    let back = reparse(&bvh_to_string(&original, &WriteOptions::default()).unwrap());
    assert_identical(&back, &original);
}

#[test]
fn zero_frames_round_trip() {
    let skeleton = mixed_skeleton();
    let original = Bvh {
        motion: Motion {
            frame_time: 0.04,
            num_frames: 0,
            channels_per_frame: skeleton.num_channels(),
            values: vec![],
        },
        skeleton,
    };
    assert_identical(
        &reparse(&bvh_to_string(&original, &WriteOptions::default()).unwrap()),
        &original,
    );
}
