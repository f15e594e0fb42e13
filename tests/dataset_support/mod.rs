//! Shared by the dataset tests: the committed dataset (regenerated in memory, which the
//! regeneration test proves identical to the files), world-space wrist kinematics by forward
//! kinematics, and a reference speed-maxima segmentation written from its description in the
//! manifest, independently of the generator.
#![allow(dead_code)]
use fmgpu::dataset::labels::SegmentationReference;
use fmgpu::dataset::{generate, DatasetConfig, Manifest, Take};
use fmgpu::mocap::{global_poses, local_transform, Bvh, Channel};
use glam::{DQuat, DVec3};
use std::path::PathBuf;
use std::sync::LazyLock;

pub fn committed_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("datasets_mini")
}

/// The committed small hard set (`datasets_mini/hard/`).
pub fn committed_hard_dir() -> PathBuf {
    committed_dir().join("hard")
}

/// A committed dataset's configuration, as its manifest (`dir/labels.json`) records it.
pub fn recorded_config(dir: &std::path::Path) -> DatasetConfig {
    let m = Manifest::load(&dir.join("labels.json")).expect("committed labels.json");
    let preset = match (m.generator.preset.as_deref(), m.generator.types) {
        (None, None) => fmgpu::dataset::Preset::Easy,
        (Some("hard"), Some(types)) => fmgpu::dataset::Preset::Hard { types },
        other => panic!("unknown preset {other:?}"),
    };
    DatasetConfig {
        seed: m.generator.seed,
        reps: m.generator.reps,
        freeform: m.generator.freeform,
        fps: m.generator.fps,
        preset,
    }
}

/// The committed dataset's configuration, as its manifest records it.
pub fn committed_config() -> DatasetConfig {
    recorded_config(&committed_dir())
}

pub static COMMITTED: LazyLock<(Vec<Take>, Manifest)> =
    LazyLock::new(|| generate(&committed_config()).expect("generate the committed dataset"));

/// World transforms of one joint over the take.
pub fn joint_track(bvh: &Bvh, name: &str) -> Vec<(DVec3, DQuat)> {
    let j = bvh
        .skeleton
        .find(name)
        .unwrap_or_else(|| panic!("joint {name}"));
    let n = bvh.skeleton.joints.len();
    global_poses(&bvh.skeleton, &bvh.motion)
        .chunks_exact(n)
        .map(|pose| {
            let t = pose[j];
            (t.translation.as_dvec3(), t.rotation.as_dquat().normalize())
        })
        .collect()
}

/// World position of a chain's End Site (the finger tip) over the take.
pub fn tip_track(bvh: &Bvh, last_joint: &str) -> Vec<DVec3> {
    let j = bvh.skeleton.find(last_joint).expect("joint");
    let end = bvh.skeleton.joints[j]
        .end_site
        .expect("end site")
        .as_dvec3();
    joint_track(bvh, last_joint)
        .into_iter()
        .map(|(p, q)| p + q * end)
        .collect()
}

/// Speed (units/s) by central differences, one-sided at the ends.
pub fn speed(pos: &[DVec3], fps: f64) -> Vec<f64> {
    let n = pos.len();
    (0..n)
        .map(|i| {
            let a = i.saturating_sub(1);
            let b = (i + 1).min(n - 1);
            if a == b {
                0.0
            } else {
                (pos[b] - pos[a]).length() * fps / (b - a) as f64
            }
        })
        .collect()
}

/// Gaussian smoothing with the kernel renormalised at the edges.
pub fn smooth(x: &[f64], sigma: f64) -> Vec<f64> {
    if sigma <= 0.0 {
        return x.to_vec();
    }
    let r = (3.0 * sigma).ceil() as isize;
    let w: Vec<f64> = (-r..=r)
        .map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    (0..x.len() as isize)
        .map(|i| {
            let (mut s, mut ws) = (0.0, 0.0);
            for k in -r..=r {
                let j = i + k;
                if j >= 0 && (j as usize) < x.len() {
                    s += w[(k + r) as usize] * x[j as usize];
                    ws += w[(k + r) as usize];
                }
            }
            s / ws
        })
        .collect()
}

/// Topographic prominence of the local maximum at `i` (as scipy.signal.peak_prominences).
pub fn prominence(s: &[f64], i: usize) -> f64 {
    let h = s[i];
    let mut left_min = h;
    for j in (0..i).rev() {
        if s[j] > h {
            break;
        }
        left_min = left_min.min(s[j]);
    }
    let mut right_min = h;
    for &v in &s[i + 1..] {
        if v > h {
            break;
        }
        right_min = right_min.min(v);
    }
    h - left_min.max(right_min)
}

/// Local maxima of `s` with prominence ≥ `min_prom`, no two closer than `spacing` frames
/// (the higher kept), in frame order.
pub fn find_peaks(s: &[f64], min_prom: f64, spacing: usize) -> Vec<usize> {
    let mut cands: Vec<usize> = (1..s.len().saturating_sub(1))
        .filter(|&i| s[i] > s[i - 1] && s[i] >= s[i + 1])
        .filter(|&i| prominence(s, i) >= min_prom)
        .collect();
    cands.sort_by(|&a, &b| s[b].total_cmp(&s[a]));
    let mut kept: Vec<usize> = Vec::new();
    for c in cands {
        if kept.iter().all(|&k| k.abs_diff(c) >= spacing) {
            kept.push(c);
        }
    }
    kept.sort_unstable();
    kept
}

/// The segmentation the manifest describes, applied to one wrist's world positions.
/// Returns the peak frames and the smoothed speed.
pub fn reference_peaks(
    pos: &[DVec3],
    fps: f64,
    r: &SegmentationReference,
) -> (Vec<usize>, Vec<f64>) {
    let s = smooth(&speed(pos, fps), r.smoothing_sigma_frames);
    let max = s.iter().copied().fold(0.0, f64::max);
    let min_prom = (r.min_prominence_ratio * max).max(r.min_prominence_cm_s);
    let spacing = (r.min_spacing_s * fps).round() as usize;
    (find_peaks(&s, min_prom, spacing), s)
}

/// Angle of a rotation, degrees.
pub fn angle_deg(q: DQuat) -> f64 {
    2.0 * q.w.abs().min(1.0).acos().to_degrees()
}

/// One channel of one joint over the take.
pub fn channel(bvh: &Bvh, joint: usize, c: Channel) -> Vec<f64> {
    let j = &bvh.skeleton.joints[joint];
    let k = j.channels.iter().position(|x| *x == c).expect("channel");
    (0..bvh.motion.num_frames)
        .map(|f| bvh.motion.frame(f)[j.first_channel + k] as f64)
        .collect()
}

/// The joint's local rotation per frame, composed by the crate's forward kinematics (not by
/// the generator's own conversion).
pub fn local_rotations(bvh: &Bvh, joint: usize) -> Vec<DQuat> {
    let j = &bvh.skeleton.joints[joint];
    (0..bvh.motion.num_frames)
        .map(|f| {
            local_transform(j, bvh.motion.frame(f))
                .rotation
                .as_dquat()
                .normalize()
        })
        .collect()
}
