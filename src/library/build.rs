//! Building a library from capture files: read each take, find its hands, analyse each
//! hand (wrist trajectory, segments, finger rotations), compute every segment's features
//! in one backend batch, and collect it all. A bad file is reported and skipped; the good
//! ones are kept.
use super::{BuildInfo, Library};
use crate::engine::{Backend, EngineError};
use crate::mocap::hand::{find_hands, HandSide};
use crate::mocap::{read_bvh_with, Bvh, ReadOptions, ReadWarning};
use crate::motion::analysis::{analyze_hand, take_features, AnalysisOptions, HandTake};
use rayon::prelude::*;
use regex::Regex;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Where gesture labels come from.
#[derive(Clone, Debug)]
pub enum LabelSource {
    /// No labels (a library for retrieval only cannot estimate gesture types).
    None,
    /// `file,label` rows; `file` is matched against an input's path as given, its path
    /// relative to the CSV's folder, or its file name.
    Csv {
        path: PathBuf,
        rows: HashMap<String, String>,
    },
    /// The first capture group of a regular expression on the file name.
    Regex(Regex),
}

/// A labels file or expression that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum LabelError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}, line {line}: {detail}", path.display())]
    Csv {
        path: PathBuf,
        line: usize,
        detail: String,
    },
    #[error("--label-regex {pattern:?}: {detail}")]
    Regex { pattern: String, detail: String },
}

impl LabelSource {
    /// Reads a `file,label` CSV (a header line `file,label` is allowed; blank lines and
    /// lines starting with `#` are skipped).
    pub fn from_csv(path: &Path) -> Result<LabelSource, LabelError> {
        let text = std::fs::read_to_string(path).map_err(|source| LabelError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut rows = HashMap::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let err = |detail: String| LabelError::Csv {
                path: path.to_path_buf(),
                line: i + 1,
                detail,
            };
            let mut cols = line.split(',').map(str::trim);
            let (Some(file), Some(label)) = (cols.next(), cols.next()) else {
                return Err(err(format!("expected `file,label`, found {line:?}")));
            };
            if i == 0 && file.eq_ignore_ascii_case("file") && label.eq_ignore_ascii_case("label") {
                continue;
            }
            if file.is_empty() || label.is_empty() {
                return Err(err("empty file or label".into()));
            }
            if let Some(old) = rows.insert(file.to_string(), label.to_string()) {
                if old != label {
                    return Err(err(format!(
                        "{file} is labelled both {old:?} and {label:?}"
                    )));
                }
            }
        }
        Ok(LabelSource::Csv {
            path: path.to_path_buf(),
            rows,
        })
    }

    /// A regular expression whose first capture group is the label.
    pub fn from_regex(pattern: &str) -> Result<LabelSource, LabelError> {
        let re = Regex::new(pattern).map_err(|e| LabelError::Regex {
            pattern: pattern.into(),
            detail: e.to_string(),
        })?;
        if re.captures_len() < 2 {
            return Err(LabelError::Regex {
                pattern: pattern.into(),
                detail: "it needs a capture group, e.g. '^([a-z_]+)_\\d+'".into(),
            });
        }
        Ok(LabelSource::Regex(re))
    }

    /// The label of an input file, if the source gives one.
    pub fn label_for(&self, input: &Path) -> Option<String> {
        let name = input.file_name()?.to_string_lossy().into_owned();
        match self {
            LabelSource::None => None,
            LabelSource::Regex(re) => re
                .captures(&name)
                .and_then(|c| c.get(1))
                .map(|m| m.as_str().to_string()),
            LabelSource::Csv { path, rows } => {
                let given = input.to_string_lossy().replace('\\', "/");
                let relative = path
                    .parent()
                    .and_then(|dir| input.strip_prefix(dir).ok())
                    .map(|p| p.to_string_lossy().replace('\\', "/"));
                rows.get(given.as_str())
                    .or_else(|| relative.and_then(|r| rows.get(r.as_str())))
                    .or_else(|| rows.get(name.as_str()))
                    .cloned()
            }
        }
    }
}

/// How a library is built.
#[derive(Clone, Debug, Default)]
pub struct BuildOptions {
    pub analysis: AnalysisOptions,
    /// A `--hand-map` file, used instead of detection for every input.
    pub hand_map: Option<PathBuf>,
    /// Hands to index (both when empty).
    pub sides: Vec<HandSide>,
    /// How the input files are read.
    pub read: ReadOptions,
}

/// What happened to each input.
#[derive(Debug, Default)]
pub struct BuildReport {
    pub files_indexed: usize,
    /// Inputs that could not be used, with the reason (the rest are indexed regardless).
    pub failed: Vec<(PathBuf, String)>,
    /// Inputs (and hands) indexed without finger joints: their segments are skipped.
    pub hands_without_fingers: Vec<(PathBuf, HandSide)>,
    pub unlabelled: Vec<PathBuf>,
    /// What `BuildOptions::read` let through, per input.
    pub read_warnings: Vec<ReadWarning>,
}

/// One input file's hands, analysed.
pub struct AnalysedTake {
    pub path: PathBuf,
    pub label: Option<String>,
    pub hands: Vec<HandTake>,
}

/// Reads and analyses one input file (warnings from `options.read` dropped).
pub fn analyse_file(path: &Path, options: &BuildOptions) -> Result<Vec<HandTake>, String> {
    analyse_file_with_warnings(path, options).map(|(hands, _)| hands)
}

/// [`analyse_file`], with what `options.read` let through.
pub fn analyse_file_with_warnings(
    path: &Path,
    options: &BuildOptions,
) -> Result<(Vec<HandTake>, Vec<ReadWarning>), String> {
    let (bvh, warnings) = read_bvh_with(path, &options.read).map_err(|e| e.to_string())?;
    Ok((analyse_bvh(&bvh, path, options)?, warnings))
}

/// Analyses the hands of a take already in memory (a generated one, say); `name` only
/// labels the error messages.
pub fn analyse_bvh(
    bvh: &Bvh,
    name: &Path,
    options: &BuildOptions,
) -> Result<Vec<HandTake>, String> {
    let hands = find_hands(&bvh.skeleton, options.hand_map.as_deref())
        .map_err(|e| format!("{}: {e}", name.display()))?;
    hands
        .iter()
        .filter(|m| options.sides.is_empty() || options.sides.contains(&m.side()))
        .map(|m| {
            analyze_hand(bvh, m, &options.analysis).map_err(|e| format!("{}: {e}", name.display()))
        })
        .collect()
}

/// Builds a library from input files. `progress(done, total)` is called as files finish.
pub fn build_library<B: Backend>(
    backend: &B,
    inputs: &[PathBuf],
    labels: &LabelSource,
    options: &BuildOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<(Library, BuildReport), EngineError> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    type Analysed = Result<(AnalysedTake, Vec<ReadWarning>), (PathBuf, String)>;
    let analysed: Vec<Analysed> = inputs
        .par_iter()
        .map(|path| {
            let r = analyse_file_with_warnings(path, options)
                .map(|(hands, warnings)| {
                    let label = labels.label_for(path);
                    let path = path.clone();
                    (AnalysedTake { path, label, hands }, warnings)
                })
                .map_err(|e| (path.clone(), e));
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(n, inputs.len());
            r
        })
        .collect();
    let mut report = BuildReport::default();
    let mut takes = Vec::new();
    for a in analysed {
        match a {
            Ok((t, warnings)) => {
                takes.push(t);
                report.read_warnings.extend(warnings);
            }
            Err(f) => report.failed.push(f),
        }
    }
    let library = assemble(backend, &takes, options, &mut report)?;
    Ok((library, report))
}

/// Computes the features of every analysed take and collects the library.
pub fn assemble<B: Backend>(
    backend: &B,
    takes: &[AnalysedTake],
    options: &BuildOptions,
    report: &mut BuildReport,
) -> Result<Library, EngineError> {
    let mut library = empty_library(options);
    assemble_into(backend, &mut library, takes, report)?;
    Ok(library)
}

/// An empty in-memory library recording `options` as its build settings, to fill with
/// [`assemble_into`].
pub fn empty_library(options: &BuildOptions) -> Library {
    Library::new(BuildInfo {
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        analysis: options.analysis,
        frame_tuning: Vec::new(),
    })
}

/// Appends analysed takes to an in-memory library (features in one backend batch per
/// call). Building in chunks this way keeps only one chunk's whole-take analyses alive
/// next to the library, instead of every take's.
pub fn assemble_into<B: Backend>(
    backend: &B,
    library: &mut Library,
    takes: &[AnalysedTake],
    report: &mut BuildReport,
) -> Result<(), EngineError> {
    let with_fingers: Vec<(&AnalysedTake, &HandTake)> = takes
        .iter()
        .flat_map(|t| t.hands.iter().map(move |h| (t, h)))
        .filter(|(t, h)| {
            let ok = h.fingers.as_ref().is_some_and(|f| !f.0.joints.is_empty());
            if !ok {
                report.hands_without_fingers.push((t.path.clone(), h.side));
            }
            ok
        })
        .collect();
    let hand_refs: Vec<&HandTake> = with_fingers.iter().map(|(_, h)| *h).collect();
    let features = take_features(backend, &hand_refs)?;
    for t in takes {
        if t.label.is_none() {
            report.unlabelled.push(t.path.clone());
        }
    }
    report.files_indexed += takes.len();
    // `Library::intern_source` searches linearly, which is quadratic over the tens of
    // thousands of takes of a large library; look names up in a map instead.
    let mut sources: HashMap<String, u32> = library
        .sources
        .iter()
        .enumerate()
        .map(|(i, s)| (s.clone(), i as u32))
        .collect();
    for ((take, hand), feats) in with_fingers.iter().zip(features) {
        let name = take.path.to_string_lossy();
        let source = match sources.get(name.as_ref()) {
            Some(&i) => i,
            None => {
                let i = library.sources.len() as u32;
                library.sources.push(name.clone().into_owned());
                sources.insert(name.into_owned(), i);
                i
            }
        };
        let label = take.label.as_deref().map(|l| library.intern_label(l));
        let Some((layout, _)) = &hand.fingers else {
            continue;
        };
        let layout = library.intern_layout(layout);
        for (s, f) in hand.segments.iter().zip(feats) {
            let fingers = hand.finger_frames(s).unwrap_or(&[]);
            library
                .push_segment(
                    source,
                    layout,
                    (s.start as u32, s.end as u32),
                    hand.wrist.fps,
                    s.phase,
                    label,
                    f,
                    hand.orientations(s),
                    hand.positions(s),
                    fingers,
                )
                .map_err(|detail| {
                    EngineError::Input(crate::engine::InputError::Invalid {
                        what: "library segment",
                        detail,
                    })
                })?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::CpuBackend;
    use crate::dataset::{generate_take, take_list, DatasetConfig};

    fn analysed_clips(n: usize) -> Vec<AnalysedTake> {
        let config = DatasetConfig {
            seed: 11,
            reps: 1,
            freeform: 0,
            ..DatasetConfig::default()
        };
        take_list(&config)
            .iter()
            .take(n)
            .map(|(file, spec)| {
                let take = generate_take(&config, file, spec).expect("generated clip");
                let path = PathBuf::from(file);
                let hands =
                    analyse_bvh(&take.bvh, &path, &BuildOptions::default()).expect("analysed");
                AnalysedTake {
                    path,
                    label: Some(take.labels.label),
                    hands,
                }
            })
            .collect()
    }

    #[test]
    fn assembling_in_chunks_gives_the_library_assembled_at_once() {
        let takes = analysed_clips(5);
        let cpu = CpuBackend::new();
        let options = BuildOptions::default();
        let mut report = BuildReport::default();
        let whole = assemble(&cpu, &takes, &options, &mut report).expect("assembled");
        assert_eq!(report.files_indexed, 5);

        let mut chunked = empty_library(&options);
        let mut chunked_report = BuildReport::default();
        for part in [&takes[..2], &takes[2..3], &takes[3..]] {
            assemble_into(&cpu, &mut chunked, part, &mut chunked_report).expect("assembled");
        }
        assert_eq!(chunked_report.files_indexed, 5);
        let expected_segments: usize = takes
            .iter()
            .flat_map(|t| &t.hands)
            .map(|h| h.segments.len())
            .sum();
        assert_eq!(whole.len(), expected_segments);
        assert_eq!(chunked.segments, whole.segments);
        assert_eq!(chunked.sources, whole.sources);
        assert_eq!(chunked.sources.len(), 5);
        assert_eq!(chunked.labels, whole.labels);
        assert_eq!(chunked.layouts, whole.layouts);
        assert_eq!(chunked.build, whole.build);
        for i in 0..whole.len() {
            assert_eq!(
                chunked.orientations(i),
                whole.orientations(i),
                "segment {i}"
            );
            assert_eq!(chunked.positions(i), whole.positions(i), "segment {i}");
            assert_eq!(
                chunked.fingers(i).expect("in memory"),
                whole.fingers(i).expect("in memory"),
                "segment {i}"
            );
        }
    }

    #[test]
    fn a_repeated_source_name_is_interned_once() {
        let takes = analysed_clips(2);
        let cpu = CpuBackend::new();
        let mut library = empty_library(&BuildOptions::default());
        let mut report = BuildReport::default();
        assemble_into(&cpu, &mut library, &takes[..1], &mut report).expect("assembled");
        let first = library.len();
        assemble_into(&cpu, &mut library, &takes, &mut report).expect("assembled");
        assert_eq!(library.sources.len(), 2);
        // The first take's segments, added twice, point at one source; the second's at
        // the next.
        assert!(first > 0 && library.len() > 2 * first);
        assert!(library.segments[..2 * first].iter().all(|s| s.source == 0));
        assert!(library.segments[2 * first..].iter().all(|s| s.source == 1));
        assert_eq!(library.sources[0], "gestures/attention_01.bvh");
        assert_eq!(report.files_indexed, 3);
    }

    fn temp_file(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("fmgpu-labels-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn csv_labels_match_by_path_relative_path_or_name() {
        let csv = temp_file(
            "labels.csv",
            "file,label\n# a comment\n\ngestures/ok_01.bvh,ok\nwipe_02.bvh , wipe\n",
        );
        let src = LabelSource::from_csv(&csv).unwrap();
        let dir = csv.parent().unwrap();
        assert_eq!(
            src.label_for(&dir.join("gestures/ok_01.bvh")).as_deref(),
            Some("ok")
        );
        assert_eq!(
            src.label_for(Path::new("elsewhere/wipe_02.bvh")).as_deref(),
            Some("wipe")
        );
        assert_eq!(src.label_for(Path::new("ok_01.bvh")), None);
    }

    #[test]
    fn bad_csv_lines_are_reported_with_their_number() {
        let csv = temp_file("bad.csv", "file,label\na.bvh,ok\njust-one-column\n");
        let e = LabelSource::from_csv(&csv).unwrap_err().to_string();
        assert!(e.contains("bad.csv") && e.contains("line 3"), "{e}");
        let csv = temp_file("twice.csv", "a.bvh,ok\na.bvh,wipe\n");
        let e = LabelSource::from_csv(&csv).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("both"), "{e}");
    }

    #[test]
    fn regex_labels_take_the_first_group() {
        let src = LabelSource::from_regex(r"^([a-z_]+)_\d+\.bvh$").unwrap();
        assert_eq!(
            src.label_for(Path::new("x/doubt_shrug_07.bvh")).as_deref(),
            Some("doubt_shrug")
        );
        assert_eq!(src.label_for(Path::new("Take 3.bvh")), None);
        assert!(LabelSource::from_regex("no_group").is_err());
        assert!(LabelSource::from_regex("(").is_err());
    }
}
