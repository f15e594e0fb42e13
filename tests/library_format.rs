//! The `.fmlib` format: a round trip keeps every field, and a damaged file (truncated,
//! corrupted, wrong magic or version) gives a clear error naming the file, never a panic.
use fmgpu::engine::SegmentFeatures;
use fmgpu::library::{BuildInfo, Library, LibraryError};
use fmgpu::mocap::{HandPart, HandSide};
use fmgpu::motion::fingers::{FingerJoint, HandLayout};
use fmgpu::motion::Phase;
use fmgpu::rng::Rng;
use glam::{Quat, Vec3};
use std::path::PathBuf;

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fmgpu-lib-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn layout(side: HandSide) -> HandLayout {
    HandLayout {
        side,
        wrist: format!("{side}Hand"),
        joints: [HandPart::Thumb, HandPart::Index, HandPart::Index]
            .iter()
            .enumerate()
            .map(|(i, &part)| FingerJoint {
                name: format!("{side}Finger{i}"),
                part,
                rank: if i == 2 { 1 } else { 0 },
                offset: [i as f32, 1.0, 0.5],
                parent: None,
                bone: None,
            })
            .collect(),
        forearm: None,
    }
}

fn random_quat(rng: &mut Rng) -> Quat {
    Quat::from_euler(
        glam::EulerRot::ZXY,
        rng.range_f32(-3.0, 3.0),
        rng.range_f32(-1.5, 1.5),
        rng.range_f32(-3.0, 3.0),
    )
}

/// A library of `n` random segments over two sources and both hands.
fn sample_library(n: usize, seed: u64) -> Library {
    let mut rng = Rng::new(seed);
    let mut lib = Library::new(BuildInfo {
        tool_version: "test".into(),
        // Not the defaults, so a round trip that lost them would show.
        analysis: fmgpu::motion::analysis::AnalysisOptions {
            segment: fmgpu::motion::SegmentOptions {
                smoothing_s: 0.08,
                ..Default::default()
            },
            ..Default::default()
        },
        frame_tuning: vec![fmgpu::estimate::tune::FrameTuning {
            side: HandSide::Right,
            chosen: fmgpu::estimate::frames::FrameOptions {
                k: 4,
                smoothing_s: 0.1,
                pull: 0.75,
                ..Default::default()
            },
            held_out: fmgpu::estimate::tune::HeldOut::Block,
            units: 3,
            frames: 900,
            library_frames: 4000,
            mean_pose_deg: 12.5,
            trials: Vec::new(),
        }],
    });
    let sources = [lib.intern_source("a.bvh"), lib.intern_source("dir/b.bvh")];
    let labels = [lib.intern_label("ok"), lib.intern_label("wipe")];
    let layouts = [
        lib.intern_layout(&layout(HandSide::Left)),
        lib.intern_layout(&layout(HandSide::Right)),
    ];
    for i in 0..n {
        let frames = 1 + rng.below(40);
        let start = rng.below(500) as u32;
        let o: Vec<Quat> = (0..frames).map(|_| random_quat(&mut rng)).collect();
        let p: Vec<Vec3> = (0..frames)
            .map(|_| Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()))
            .collect();
        let f: Vec<Quat> = (0..frames * 3).map(|_| random_quat(&mut rng)).collect();
        let features = SegmentFeatures {
            distance: rng.next_f32(),
            mean_orientation: random_quat(&mut rng),
            mean_speed: rng.next_f32(),
            mean_angular_speed: rng.next_f32(),
            mean_acceleration: rng.next_f32(),
            mean_angular_acceleration: rng.next_f32(),
        };
        let phase = if i % 3 == 1 {
            Phase::Active
        } else {
            Phase::Passive
        };
        let label = (i % 5 != 0).then_some(labels[i % 2]);
        lib.push_segment(
            sources[i % 2],
            layouts[(i / 2) % 2],
            (start, start + frames as u32 - 1),
            60.0,
            phase,
            label,
            features,
            &o,
            &p,
            &f,
        )
        .unwrap();
    }
    lib
}

fn assert_same(a: &Library, b: &Library) {
    assert_eq!(a.sources, b.sources);
    assert_eq!(a.labels, b.labels);
    assert_eq!(a.layouts, b.layouts);
    assert_eq!(a.build, b.build);
    assert_eq!(a.segments, b.segments);
    for i in 0..a.len() {
        assert_eq!(a.orientations(i), b.orientations(i), "segment {i}");
        assert_eq!(a.positions(i), b.positions(i), "segment {i}");
        assert_eq!(a.fingers(i).unwrap(), b.fingers(i).unwrap(), "segment {i}");
    }
}

#[test]
fn round_trip_keeps_every_field_bit_for_bit() {
    let dir = temp_dir("rt");
    let lib = sample_library(57, 11);
    let path = dir.join("lib.fmlib");
    lib.save(&path).unwrap();
    let back = Library::load(&path).unwrap();
    assert_eq!(back.len(), 57);
    assert_same(&lib, &back);
    // Finger blocks come from disk; reading them in any order gives the same data.
    for i in (0..back.len()).rev() {
        assert_eq!(back.fingers(i).unwrap(), lib.fingers(i).unwrap());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn empty_library_round_trips() {
    let dir = temp_dir("empty");
    let lib = sample_library(0, 1);
    let path = dir.join("empty.fmlib");
    lib.save(&path).unwrap();
    let back = Library::load(&path).unwrap();
    assert!(back.is_empty());
    assert_eq!(back.labels, lib.labels);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn damaged_files_give_clear_errors() {
    let dir = temp_dir("bad");
    let lib = sample_library(20, 5);
    let path = dir.join("good.fmlib");
    lib.save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let write = |name: &str, data: &[u8]| {
        let p = dir.join(name);
        std::fs::write(&p, data).unwrap();
        p
    };

    // Truncated anywhere: a Truncated error (or, inside the header, not a library).
    let mut rng = Rng::new(99);
    for _ in 0..200 {
        let cut = rng.below(bytes.len());
        let p = write("cut.fmlib", &bytes[..cut]);
        match Library::load(&p) {
            Err(LibraryError::Truncated { .. }) => {}
            Err(LibraryError::NotALibrary { .. }) if cut < 8 => {}
            other => panic!("cut at {cut}: {other:?}"),
        }
    }

    // One flipped bit anywhere: an error at load, or (finger motion is checked when it is
    // read, and padding is not checked) a load after which at most one segment's fingers fail.
    for _ in 0..300 {
        let at = rng.below(bytes.len());
        let mut b = bytes.clone();
        b[at] ^= 1 << rng.below(8);
        let p = write("flip.fmlib", &b);
        match Library::load(&p) {
            Err(LibraryError::Corrupt { .. })
            | Err(LibraryError::NotALibrary { .. })
            | Err(LibraryError::UnsupportedVersion { .. })
            | Err(LibraryError::Invalid { .. })
            | Err(LibraryError::Truncated { .. }) => {}
            Ok(l) => {
                let bad = (0..l.len()).filter(|&i| l.fingers(i).is_err()).count();
                assert!(bad <= 1, "flip at {at}: {bad} segments failed");
            }
            Err(e) => panic!("flip at {at}: unexpected {e:?}"),
        }
    }
    // The finger motion comes first (right after the header and the section table, so it
    // can be streamed); its last bytes are the last segment's: it alone fails, when read.
    let entry = 32 + 4 * 32; // the section table's fifth entry: finger motion
    let u64_at = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().unwrap());
    assert_eq!(
        u32::from_le_bytes(bytes[entry..entry + 4].try_into().unwrap()),
        5
    );
    let (offset, len) = (u64_at(entry + 8), u64_at(entry + 16));
    assert_eq!(offset, fmgpu::library::FINGERS_OFFSET);
    assert!(len > 0 && offset + len < bytes.len() as u64);
    let mut tail = bytes.clone();
    let last = (offset + len - 1) as usize;
    tail[last] ^= 0x40;
    let l = Library::load(&write("tail.fmlib", &tail)).unwrap();
    let e = l.fingers(l.len() - 1).unwrap_err();
    assert!(matches!(e, LibraryError::Corrupt { .. }), "{e}");
    assert!(e.to_string().contains("segment 19"), "{e}");
    assert!((0..l.len() - 1).all(|i| l.fingers(i).is_ok()));

    let mut wrong_magic = bytes.clone();
    wrong_magic[0] = b'X';
    let e = Library::load(&write("magic.fmlib", &wrong_magic)).unwrap_err();
    assert!(matches!(e, LibraryError::NotALibrary { .. }), "{e}");
    assert!(e.to_string().contains("magic.fmlib"), "{e}");

    let mut future = bytes.clone();
    future[8] = 9;
    let e = Library::load(&write("v9.fmlib", &future)).unwrap_err();
    assert!(
        matches!(e, LibraryError::UnsupportedVersion { found: 9, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("fmgpu index"), "{e}");

    let e = Library::load(&dir.join("missing.fmlib")).unwrap_err();
    assert!(matches!(e, LibraryError::Io { .. }) && e.to_string().contains("missing.fmlib"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn save_is_atomic_and_refuses_inconsistent_segments() {
    let dir = temp_dir("atomic");
    let mut lib = sample_library(3, 2);
    let l = lib.intern_layout(&layout(HandSide::Left));
    // Finger rotations for the wrong number of joints are refused.
    let q = [Quat::IDENTITY; 2];
    let p = [Vec3::ZERO; 2];
    let err = lib
        .push_segment(
            0,
            l,
            (0, 1),
            60.0,
            Phase::Active,
            None,
            sample_library(1, 3).segments[0].features,
            &q,
            &p,
            &q,
        )
        .unwrap_err();
    assert!(err.contains("finger rotations"), "{err}");
    // Saving into a folder that does not exist fails and leaves nothing behind.
    let e = lib.save(&dir.join("nope/lib.fmlib")).unwrap_err();
    assert!(e.to_string().contains("lib.fmlib"), "{e}");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn metadata_stored_in_place_gives_the_file_a_fresh_save_writes() {
    let dir = temp_dir("in-place");
    let lib = sample_library(12, 5);
    let (a, b) = (dir.join("a.fmlib"), dir.join("b.fmlib"));
    lib.save(&a).unwrap();
    // New build settings, longer and shorter than the stored ones.
    for sources in [
        vec!["a much longer source name than before.bvh".to_string(); 2],
        vec!["x".to_string(); 2],
    ] {
        let mut opened = Library::load(&a).unwrap();
        opened.sources = sources;
        opened.build.tool_version = "in-place".into();
        opened.store_meta_in_place().unwrap();
        drop(opened);
        let reread = Library::load(&a).unwrap();
        assert_eq!(reread.build.tool_version, "in-place");
        // The same bytes as saving the changed library afresh.
        reread.save(&b).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_same(&reread, &Library::load(&b).unwrap());
    }
    // A library built in memory has no file to store into, and says so (not ": …").
    let message = lib.store_meta_in_place().unwrap_err().to_string();
    assert!(
        message.starts_with("this library was built in memory"),
        "{message}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
