//! A procedural, labelled gesture dataset: a humanoid with fingers, arm IK, the paper's eight
//! gesture types with phases and finger motion, free-form takes, and the labels manifest.
//! Generation is deterministic for a seed (SplitMix64 only) and independent of thread count.
//!
//! ```no_run
//! use fmgpu::dataset::{write_dataset, DatasetConfig};
//! let config = DatasetConfig { seed: 7, reps: 20, ..DatasetConfig::default() };
//! let manifest = write_dataset(std::path::Path::new("out/gestures"), &config, &|_| {})?;
//! println!("{} files", manifest.files.len());
//! # Ok::<(), fmgpu::dataset::DatasetError>(())
//! ```
mod curves;
mod design;
pub mod fingers;
mod gestures;
mod hard;
pub mod ik;
pub mod labels;
mod plan;
mod render;
pub mod skeleton;
mod takes;

pub use gestures::GestureType;
pub use hard::{DEFAULT_TYPES as HARD_DEFAULT_TYPES, MAX_TYPES as HARD_MAX_TYPES};
pub use labels::{LabelsError, Manifest};
pub use skeleton::humanoid_skeleton;
pub use takes::FreeformStyle;

use crate::fsutil::WriteError;
use crate::mocap::{write_bvh, Bvh, WriteOptions};
use crate::rng::Rng;
use labels::{FileLabels, GeneratorInfo, SegmentationReference, TakeKind};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("invalid dataset configuration: {0}")]
    Config(String),
    #[error("skeleton: {0}")]
    Skeleton(String),
    #[error("{file}: no plan met the speed design in {attempts} attempts (last: {reason})")]
    Design {
        file: String,
        attempts: usize,
        reason: String,
    },
    #[error("cannot create {}: {source}", path.display())]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error(transparent)]
    Labels(#[from] LabelsError),
}

/// Which data the generator makes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Preset {
    /// The paper's eight gesture types, finger shape nearly a function of the type, and
    /// wrist speeds designed for a clean segmentation (`datasets_mini/`).
    #[default]
    Easy,
    /// As hard as real captures: `types` procedurally made gesture types (at most
    /// [`HARD_MAX_TYPES`]) of 1–4 sub-gestures each, fingers only partly tied to the wrist,
    /// strokes often the fastest part, long takes (see `datasets_mini/README.md`).
    Hard { types: usize },
}

impl Preset {
    /// `easy` or `hard`.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Easy => "easy",
            Preset::Hard { .. } => "hard",
        }
    }
}

/// What to generate. The committed `datasets_mini/` is `DatasetConfig::default()`.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetConfig {
    pub seed: u64,
    /// Repetitions of each gesture type.
    pub reps: usize,
    /// Free-form takes: cycling through the three styles (easy), or long takes of one type
    /// each, cycling through the types (hard).
    pub freeform: usize,
    /// Frames per second of every file.
    pub fps: f64,
    pub preset: Preset,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            seed: 2015,
            reps: 8,
            freeform: 3,
            fps: 60.0,
            preset: Preset::Easy,
        }
    }
}

impl DatasetConfig {
    /// The hard preset's defaults: [`HARD_DEFAULT_TYPES`] types, 4 clips of each and 4 long
    /// takes (about 500 right-hand segments), at 30 fps.
    pub fn hard() -> DatasetConfig {
        DatasetConfig {
            reps: 4,
            freeform: 4,
            fps: 30.0,
            preset: Preset::Hard {
                types: hard::DEFAULT_TYPES,
            },
            ..DatasetConfig::default()
        }
    }
}

impl DatasetConfig {
    pub fn validate(&self) -> Result<(), DatasetError> {
        if self.reps == 0 && self.freeform == 0 {
            return Err(DatasetError::Config(
                "nothing to generate: reps and freeform are both 0".into(),
            ));
        }
        if self.reps > 100_000 || self.freeform > 10_000 {
            return Err(DatasetError::Config(format!(
                "{} reps / {} free-form takes is beyond what the generator is meant for",
                self.reps, self.freeform
            )));
        }
        if let Preset::Hard { types } = self.preset {
            if !(1..=hard::MAX_TYPES).contains(&types) {
                return Err(DatasetError::Config(format!(
                    "{types} gesture types: the hard preset has 1 to {}",
                    hard::MAX_TYPES
                )));
            }
        }
        if !(self.fps >= 10.0 && self.fps <= 1000.0) {
            return Err(DatasetError::Config(format!(
                "fps {} is outside 10..=1000",
                self.fps
            )));
        }
        Ok(())
    }
}

/// How the numbers of the committed files are printed: two decimals at most (the generator
/// rounds each channel to 0.01 or 0.1 before writing; see `render`).
pub const WRITE_OPTIONS: WriteOptions = WriteOptions { decimals: Some(2) };

/// The segmentation the manifests' expected segments are designed for and tested against.
pub fn segmentation_reference() -> SegmentationReference {
    SegmentationReference {
        smoothing_sigma_frames: 2.0,
        min_prominence_ratio: 0.3,
        min_prominence_cm_s: 20.0,
        min_spacing_s: design::MIN_PEAK_SPACING_S,
    }
}

/// One take of a dataset.
#[derive(Clone, Debug, PartialEq)]
pub enum TakeSpec {
    Gesture {
        gesture: GestureType,
        /// 0-based repetition.
        rep: usize,
        /// Index into `gesture.variants()`.
        variant: usize,
        extra_stroke: bool,
    },
    Freeform {
        style: FreeformStyle,
        /// 0-based index among the takes of this style.
        index: usize,
    },
    /// A hard-preset clip: one gesture of the vocabulary's type `type_index`, performed as
    /// its sub-gesture `sub`.
    HardClip {
        type_index: usize,
        rep: usize,
        sub: usize,
        extra_stroke: bool,
    },
    /// A hard-preset long take chaining gestures of type `type_index`.
    HardTake { type_index: usize, index: usize },
}

/// A generated take: the file name, the capture and its labels.
#[derive(Clone, Debug)]
pub struct Take {
    pub file: String,
    pub bvh: Bvh,
    pub labels: FileLabels,
}

fn mix(seed: u64, a: u64, b: u64) -> u64 {
    let mut r = Rng::new(
        seed ^ a.wrapping_mul(0xA24B_AED4_963E_E407) ^ b.wrapping_mul(0x9FB2_1C65_1E98_DF25),
    );
    r.next_u64();
    r.next_u64()
}

/// One gesture type of the hard preset's vocabulary, as its labels name it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HardTypeInfo {
    /// The label, `<motion>_<nn>`.
    pub name: String,
    /// Its sub-gestures' names (`variant` in the labels), the most frequent first.
    pub sub_gestures: Vec<String>,
    /// The earlier type whose sub-gestures this one performs with the wrist nearly as it
    /// does, but with other hand shapes.
    pub sibling_of: Option<String>,
}

/// The first `types` gesture types of the hard preset (at most [`HARD_MAX_TYPES`]): the same
/// for every seed.
pub fn hard_vocabulary(types: usize) -> Vec<HardTypeInfo> {
    let all = hard::vocabulary();
    all.iter()
        .take(types)
        .map(|t| HardTypeInfo {
            name: t.name.clone(),
            sub_gestures: t.subs.iter().map(|s| s.name.clone()).collect(),
            sibling_of: t
                .sibling_of
                .and_then(|p| all.get(p))
                .map(|p| p.name.clone()),
        })
        .collect()
}

/// Which of `n_clips` clips get an extra stroke: as in the paper's data (5 of 64), about
/// one in thirteen, drawn with the stream `salt` of `seed`.
fn extra_strokes(seed: u64, salt: u64, n_clips: usize) -> Vec<bool> {
    let n_extra = (n_clips as f64 * 5.0 / 64.0).round() as usize;
    let mut order: Vec<usize> = (0..n_clips).collect();
    let mut rng = Rng::new(mix(seed, 0xE, salt));
    for i in 0..n_extra.min(n_clips) {
        let j = i + rng.below(n_clips - i);
        order.swap(i, j);
    }
    let mut extra = vec![false; n_clips];
    for &i in order.iter().take(n_extra) {
        extra[i] = true;
    }
    extra
}

/// `0..n` in a seeded order (stream `a`, `b` of `seed`), so repetitions share variants out
/// evenly.
fn shuffled(seed: u64, a: u64, b: u64, n: usize) -> Vec<usize> {
    let mut perm: Vec<usize> = (0..n).collect();
    let mut rng = Rng::new(mix(seed, a, b));
    for i in (1..n).rev() {
        perm.swap(i, rng.below(i + 1));
    }
    perm
}

/// The takes of `config`, with their file names, in manifest order: the gesture clips type
/// by type, then the free-form takes.
pub fn take_list(config: &DatasetConfig) -> Vec<(String, TakeSpec)> {
    if let Preset::Hard { types } = config.preset {
        return hard_take_list(config, types);
    }
    let width = config.reps.to_string().len().max(2);
    let n_clips = GestureType::ALL.len() * config.reps;
    let extra = extra_strokes(config.seed, 0, n_clips);

    let mut out = Vec::with_capacity(n_clips + config.freeform);
    for (gi, &g) in GestureType::ALL.iter().enumerate() {
        // Each type's variants in a seeded order, so repetitions share them out evenly.
        let nv = g.variants().len();
        let perm = shuffled(config.seed, 0xA, gi as u64, nv);
        for rep in 0..config.reps {
            let file = format!("gestures/{}_{:0width$}.bvh", g.name(), rep + 1);
            out.push((
                file,
                TakeSpec::Gesture {
                    gesture: g,
                    rep,
                    variant: perm[rep % nv],
                    extra_stroke: extra[gi * config.reps + rep],
                },
            ));
        }
    }
    for k in 0..config.freeform {
        let style = FreeformStyle::ALL[k % 3];
        let index = k / 3;
        out.push((
            format!("freeform/{}_{:02}.bvh", style.name(), index + 1),
            TakeSpec::Freeform { style, index },
        ));
    }
    out
}

/// The hard preset's takes: `reps` clips of each of the first `types` vocabulary types,
/// then `freeform` long takes, one type each, cycling through the types.
fn hard_take_list(config: &DatasetConfig, types: usize) -> Vec<(String, TakeSpec)> {
    let vocabulary = hard::vocabulary();
    let types = types.min(vocabulary.len());
    let width = config.reps.to_string().len().max(2);
    let extra = extra_strokes(config.seed, 1, types * config.reps);
    let mut out = Vec::with_capacity(types * config.reps + config.freeform);
    for (ti, ty) in vocabulary.iter().take(types).enumerate() {
        // Sub-gestures are not shared out evenly: the first is the type's usual form, the
        // others rarer (weights 1, 1/2, 1/3, 1/4), as in real repertoires.
        let weights: Vec<f64> = (0..ty.subs.len()).map(|s| 1.0 / (s + 1) as f64).collect();
        let mut rng = Rng::new(mix(config.seed, 0xB, ti as u64));
        for rep in 0..config.reps {
            out.push((
                format!("gestures/{}_{:0width$}.bvh", ty.name, rep + 1),
                TakeSpec::HardClip {
                    type_index: ti,
                    rep,
                    sub: takes::pick(&mut rng, &weights),
                    extra_stroke: extra[ti * config.reps + rep],
                },
            ));
        }
    }
    for k in 0..config.freeform {
        let (type_index, index) = (k % types, k / types);
        out.push((
            format!(
                "freeform/{}_{:02}.bvh",
                vocabulary[type_index].name,
                index + 1
            ),
            TakeSpec::HardTake { type_index, index },
        ));
    }
    out
}

/// Plans tried per take before giving up; a plan is retried when it misses the speed
/// design (a stroke too fast, a peak too weak, a target out of reach).
const ATTEMPTS: usize = 40;

/// Generates one take. The plan depends on `config.seed` and `spec` only (the design is
/// checked at a fixed rate); `config.fps` only sets how densely it is sampled.
pub fn generate_take(
    config: &DatasetConfig,
    file: &str,
    spec: &TakeSpec,
) -> Result<Take, DatasetError> {
    if let TakeSpec::Gesture {
        gesture, variant, ..
    } = spec
    {
        if *variant >= gesture.variants().len() {
            return Err(DatasetError::Config(format!(
                "{} has {} variants, not {}",
                gesture.name(),
                gesture.variants().len(),
                variant + 1
            )));
        }
    }
    config.validate()?;
    let vocabulary = hard::vocabulary();
    let hard_type = |type_index: usize| {
        vocabulary
            .get(type_index)
            .filter(|t| !t.subs.is_empty())
            .ok_or_else(|| {
                DatasetError::Config(format!("the hard preset has no gesture type {type_index}"))
            })
    };
    if let TakeSpec::HardClip {
        type_index, sub, ..
    } = spec
    {
        let n = hard_type(*type_index)?.subs.len();
        if *sub >= n {
            return Err(DatasetError::Config(format!(
                "hard type {type_index} has {n} sub-gestures, not {}",
                sub + 1
            )));
        }
    }
    let skeleton = humanoid_skeleton();
    let seed = match spec {
        TakeSpec::Gesture { gesture, rep, .. } => {
            mix(config.seed, 1 + *gesture as u64, *rep as u64)
        }
        TakeSpec::Freeform { style, index } => mix(config.seed, 100 + *style as u64, *index as u64),
        TakeSpec::HardClip {
            type_index, rep, ..
        } => mix(config.seed, 1000 + *type_index as u64, *rep as u64),
        TakeSpec::HardTake { type_index, index } => {
            mix(config.seed, 2000 + *type_index as u64, *index as u64)
        }
    };
    let (design, fine) = match config.preset {
        Preset::Easy => (design::SpeedDesign::Clean, 2),
        // 0.1° everywhere keeps hard sets small; at 30 fps it is still 0.1 cm at the wrist.
        Preset::Hard { .. } => (design::SpeedDesign::Loose, 1),
    };
    let geom = ik::ArmGeometry::from_skeleton(&skeleton)
        .ok_or_else(|| DatasetError::Skeleton("right arm is not laid along -X".into()))?;
    let mut rng = Rng::new(seed);
    let mut reason = String::new();
    for _ in 0..ATTEMPTS {
        let plan = match spec {
            TakeSpec::Gesture {
                gesture,
                variant,
                extra_stroke,
                ..
            } => takes::plan_clip(&mut rng, *gesture, *variant, *extra_stroke),
            TakeSpec::Freeform { style, .. } => takes::plan_freeform(&mut rng, *style),
            TakeSpec::HardClip {
                type_index,
                sub,
                extra_stroke,
                ..
            } => hard::plan_clip(&mut rng, hard_type(*type_index)?, *sub, *extra_stroke),
            TakeSpec::HardTake { type_index, .. } => {
                hard::plan_long_take(&mut rng, hard_type(*type_index)?)
            }
        };
        if let Some(why) = design::problem(&plan, &geom, design) {
            reason = why;
            continue;
        }
        let (kind, label, variant) = match spec {
            TakeSpec::Gesture {
                gesture, variant, ..
            } => (
                TakeKind::Gesture,
                gesture.name(),
                gesture.variants().get(*variant).copied(),
            ),
            TakeSpec::Freeform { style, .. } => (TakeKind::Freeform, style.name(), None),
            TakeSpec::HardClip {
                type_index, sub, ..
            } => {
                let t = hard_type(*type_index)?;
                (
                    TakeKind::Gesture,
                    t.name.as_str(),
                    t.subs.get(*sub).map(|s| s.name.as_str()),
                )
            }
            TakeSpec::HardTake { type_index, .. } => (
                TakeKind::Freeform,
                hard_type(*type_index)?.name.as_str(),
                None,
            ),
        };
        let r = render::render(
            &plan, &skeleton, config.fps, fine, file, kind, label, variant,
        )?;
        return Ok(Take {
            file: file.to_string(),
            bvh: r.bvh,
            labels: r.labels,
        });
    }
    Err(DatasetError::Design {
        file: file.to_string(),
        attempts: ATTEMPTS,
        reason,
    })
}

/// The manifest for `files` generated with `config`.
pub fn manifest(config: &DatasetConfig, files: Vec<FileLabels>) -> Manifest {
    Manifest {
        format: labels::FORMAT.to_string(),
        version: labels::VERSION,
        generator: GeneratorInfo {
            seed: config.seed,
            reps: config.reps,
            freeform: config.freeform,
            fps: config.fps,
            preset: match config.preset {
                Preset::Easy => None,
                Preset::Hard { .. } => Some(config.preset.name().to_string()),
            },
            types: match config.preset {
                Preset::Easy => None,
                Preset::Hard { types } => Some(types),
            },
        },
        conventions: "positions in cm, angles in degrees, speeds in cm/s; frame ranges are \
                      half-open [start, end) at the file's fps; Y up, the character faces +Z \
                      at zero root yaw"
            .to_string(),
        segmentation: segmentation_reference(),
        files,
    }
}

/// Generates every take of `config` in memory (in parallel), with the manifest.
pub fn generate(config: &DatasetConfig) -> Result<(Vec<Take>, Manifest), DatasetError> {
    config.validate()?;
    let list = take_list(config);
    let takes: Vec<Take> = list
        .par_iter()
        .map(|(file, spec)| generate_take(config, file, spec))
        .collect::<Result<_, _>>()?;
    let m = manifest(config, takes.iter().map(|t| t.labels.clone()).collect());
    Ok((takes, m))
}

/// Generates `config` into `dir`: one BVH per take, `labels.json` and `labels.csv`. Takes are
/// generated and written in parallel and dropped once written, so memory stays flat for
/// large archives; `progress` is called with each file name once it is written.
pub fn write_dataset(
    dir: &Path,
    config: &DatasetConfig,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<Manifest, DatasetError> {
    config.validate()?;
    std::fs::create_dir_all(dir).map_err(|source| DatasetError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })?;
    let list = take_list(config);
    let files: Vec<FileLabels> = list
        .par_iter()
        .map(|(file, spec)| {
            let take = generate_take(config, file, spec)?;
            let path = dir.join(file);
            if let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent).map_err(|source| DatasetError::CreateDir {
                    path: parent.to_path_buf(),
                    source,
                })?;
            }
            write_bvh(&path, &take.bvh, &WRITE_OPTIONS)?;
            progress(file);
            Ok(take.labels)
        })
        .collect::<Result<_, DatasetError>>()?;
    let m = manifest(config, files);
    m.save(&dir.join("labels.json"))?;
    m.save_csv(&dir.join("labels.csv"))?;
    Ok(m)
}
