//! The committed `datasets_mini/` (and its small hard set, `datasets_mini/hard/`) is exactly
//! what the generator writes for its recorded configuration: regenerated into a temporary
//! folder and compared byte for byte, so the generator and the data cannot drift apart.
mod dataset_support;

use dataset_support::{committed_config, committed_dir, committed_hard_dir, recorded_config};
use fmgpu::dataset::{write_dataset, DatasetConfig, Preset};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fmgpu-dataset-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Every file below `dir` (recursively): its path relative to `dir` with `/` separators,
/// and its size.
fn files_below(dir: &Path) -> Vec<(String, u64)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).expect("read folder") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let rel = path.strip_prefix(dir).expect("below dir");
                let name = rel.to_string_lossy().replace('\\', "/");
                out.push((name, std::fs::metadata(&path).expect("metadata").len()));
            }
        }
    }
    out
}

/// Regenerates `config` into a temporary folder and compares it with `committed` byte for
/// byte; BVH files below `committed` other than those it writes (outside `skip`) are stale.
fn regenerates_exactly(config: &DatasetConfig, committed: &Path, skip: Option<&str>, how: &str) {
    let tag = committed
        .file_name()
        .map_or("x".into(), |n| n.to_string_lossy().into_owned());
    let out = temp_dir(&format!("regen-{tag}"));
    let manifest = write_dataset(&out, config, &|_| {}).expect("generate");

    let mut generated: BTreeSet<String> = manifest.files.iter().map(|f| f.file.clone()).collect();
    generated.insert("labels.json".into());
    generated.insert("labels.csv".into());
    for name in &generated {
        let a = std::fs::read(out.join(name)).expect("generated file");
        let b =
            std::fs::read(committed.join(name)).unwrap_or_else(|e| panic!("committed {name}: {e}"));
        if a != b {
            let at = a
                .iter()
                .zip(&b)
                .position(|(x, y)| x != y)
                .unwrap_or(a.len().min(b.len()));
            panic!("{name} differs from its regeneration at byte {at} (regenerate with `{how}`)");
        }
    }
    // Nothing stale: every committed BVH is one the generator writes.
    for (name, _) in files_below(committed) {
        if name.ends_with(".bvh") && !skip.is_some_and(|s| name.starts_with(s)) {
            assert!(
                generated.contains(&name),
                "stale {name} in {}",
                committed.display()
            );
        }
    }
    std::fs::remove_dir_all(&out).expect("clean up");
}

#[test]
fn committed_dataset_regenerates_byte_for_byte() {
    let config = committed_config();
    // The committed data is the documented default (`fmgpu gen-dataset --out datasets_mini`).
    assert_eq!(config, DatasetConfig::default());
    regenerates_exactly(
        &config,
        &committed_dir(),
        Some("hard/"),
        "fmgpu gen-dataset --out datasets_mini",
    );
}

#[test]
fn committed_hard_set_regenerates_byte_for_byte() {
    let config = recorded_config(&committed_hard_dir());
    // As `datasets_mini/README.md` documents it.
    let documented = DatasetConfig {
        reps: 1,
        freeform: 0,
        preset: Preset::Hard { types: 3 },
        ..DatasetConfig::hard()
    };
    assert_eq!(config, documented);
    regenerates_exactly(
        &config,
        &committed_hard_dir(),
        None,
        "fmgpu gen-dataset --preset hard --types 3 --reps 1 --freeform 0 --out datasets_mini/hard",
    );
}

#[test]
fn committed_dataset_fits_the_size_budget() {
    let files = files_below(&committed_dir());
    let total: u64 = files.iter().map(|f| f.1).sum();
    let bvh = |hard: bool| {
        files
            .iter()
            .filter(|f| f.0.ends_with(".bvh") && f.0.starts_with("hard/") == hard)
            .count()
    };
    assert_eq!(bvh(false), 64 + 3, "64 gesture clips and 3 free-form takes");
    assert_eq!(bvh(true), 3, "the small hard set's 3 clips");
    assert!(
        total <= 10 * 1000 * 1000,
        "datasets_mini holds {total} bytes"
    );
}

#[test]
fn committed_clips_load_with_fmgpus_reader_and_hand_detection() {
    let dir = committed_dir();
    let manifest = fmgpu::dataset::Manifest::load(&dir.join("labels.json")).expect("manifest");
    for f in &manifest.files {
        let bvh = fmgpu::mocap::read_bvh(&dir.join(&f.file)).expect("read");
        assert_eq!(bvh.skeleton.joints.len(), 51, "{}", f.file);
        assert_eq!(bvh.motion.num_frames, f.frames, "{}", f.file);
        assert!((bvh.motion.fps() - f.fps).abs() < 1e-6, "{}", f.file);
        let hands = fmgpu::mocap::detect_hands(&bvh.skeleton).expect("hands");
        for side in fmgpu::mocap::HandSide::ALL {
            let map = hands.get(side).expect("both hands");
            assert_eq!(map.finger_joints().len(), 15, "{} {side}", f.file);
        }
    }
}
