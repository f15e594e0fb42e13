//! Merging libraries built from disjoint parts of one archive (`fmgpu index --shard K/N`)
//! into the library one run over the whole archive writes: the sources of all parts in
//! path order (the order `index` takes its inputs in), each with its segments in the order
//! its part stored them.
use super::writer::{FileOutcome, FileRecord, LibraryWriter};
use super::{Library, LibraryError, NewSegment, SegmentData};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Why libraries cannot be merged.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error(transparent)]
    Library(#[from] LibraryError),
    #[error("{} was built with other settings than {} ({detail}); shards must be indexed alike", other.display(), first.display())]
    Settings {
        first: PathBuf,
        other: PathBuf,
        detail: String,
    },
    #[error("{source_name} is in both {} and {}: the shards overlap", a.display(), b.display())]
    Overlap {
        source_name: String,
        a: PathBuf,
        b: PathBuf,
    },
    #[error("no libraries to merge")]
    Empty,
    #[error("tuning the per-frame method: {0}")]
    Tune(#[from] crate::estimate::pipeline::EstimateError),
}

/// What [`merge_libraries`] wrote.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MergeReport {
    pub sources: usize,
    pub segments: usize,
    /// The per-frame tuning stored in the merged library, per hand (when it was tuned).
    pub tunings: Vec<crate::estimate::tune::FrameTuning>,
}

/// Merges the libraries `parts` (built alike from disjoint inputs) into `out`: sources in
/// path order, each with its segments in stored order, finger motion copied (and checked)
/// segment by segment, so memory holds one part's wrist data at a time plus the tables.
/// With `tune`, the per-frame method is tuned on the merged library on that backend
/// before it is put in place (as `index` does).
pub fn merge_libraries<B: crate::engine::Backend>(
    parts: &[PathBuf],
    out: &Path,
    tune: Option<&B>,
) -> Result<MergeReport, MergeError> {
    let libs: Vec<Library> = parts
        .iter()
        .map(|p| Library::load(p))
        .collect::<Result<_, _>>()?;
    let first = libs.first().ok_or(MergeError::Empty)?;
    for (lib, path) in libs.iter().zip(parts).skip(1) {
        // The per-frame tuning is the one setting that may differ: it belongs to a whole
        // library, so the merged one has none until it is tuned again.
        if (&lib.build.tool_version, &lib.build.analysis)
            != (&first.build.tool_version, &first.build.analysis)
        {
            return Err(MergeError::Settings {
                first: parts[0].clone(),
                other: path.clone(),
                detail: format!(
                    "fmgpu {} vs {}, analysis {}",
                    first.build.tool_version,
                    lib.build.tool_version,
                    if lib.build.analysis == first.build.analysis {
                        "equal"
                    } else {
                        "different"
                    }
                ),
            });
        }
    }
    // Every source once, in path order, with its library and segments.
    let mut owner: HashMap<&str, usize> = HashMap::new();
    let mut order: Vec<(&str, usize, u32)> = Vec::new();
    for (k, lib) in libs.iter().enumerate() {
        for (i, name) in lib.sources.iter().enumerate() {
            if let Some(&other) = owner.get(name.as_str()) {
                return Err(MergeError::Overlap {
                    source_name: name.clone(),
                    a: parts[other].clone(),
                    b: parts[k].clone(),
                });
            }
            owner.insert(name, k);
            order.push((name, k, i as u32));
        }
    }
    order.sort_by(|a, b| Path::new(a.0).cmp(Path::new(b.0)));
    let mut by_source: Vec<HashMap<u32, Vec<usize>>> = vec![HashMap::new(); libs.len()];
    for (k, lib) in libs.iter().enumerate() {
        for (i, s) in lib.segments.iter().enumerate() {
            by_source[k].entry(s.source).or_default().push(i);
        }
    }
    let build = crate::library::BuildInfo {
        frame_tuning: Vec::new(),
        ..first.build.clone()
    };
    let mut writer = LibraryWriter::temporary(out, build)?;
    let mut report = MergeReport::default();
    for (n, &(name, k, source)) in order.iter().enumerate() {
        let lib = &libs[k];
        let segments = by_source[k].get(&source).map(Vec::as_slice).unwrap_or(&[]);
        for &i in segments {
            let s = &lib.segments[i];
            let fingers = lib.fingers(i)?;
            let seg = NewSegment {
                source: name,
                label: lib.label_of(i),
                layout: &lib.layouts[s.layout as usize],
                data: SegmentData {
                    frames: (s.start, s.end),
                    fps: s.fps,
                    phase: s.phase,
                    features: s.features,
                    orientations: lib.orientations(i),
                    positions: lib.positions(i),
                },
            };
            writer.add_segment(&seg, &fingers)?;
        }
        report.segments += segments.len();
        writer.end_file(FileRecord {
            path: PathBuf::from(name),
            outcome: FileOutcome::Used {
                label: segments
                    .first()
                    .and_then(|&i| lib.label_of(i))
                    .map(str::to_string),
                hands_without_fingers: Vec::new(),
            },
        })?;
        if n % 256 == 255 {
            writer.commit()?;
        }
    }
    report.sources = order.len();
    drop(libs);
    match tune {
        Some(backend) => writer.finish_with(|partial| -> Result<(), MergeError> {
            report.tunings = crate::estimate::tune::tune_library_file(backend, partial)?;
            Ok(())
        })?,
        None => writer.finish()?,
    }
    Ok(report)
}
