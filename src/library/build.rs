//! Building a library from capture files: read each take, find its hands, analyse each
//! hand (wrist trajectory, segments, finger rotations), compute every segment's features
//! in one backend batch, and collect it all. A bad file is reported and skipped; the good
//! ones are kept.
use super::writer::{FileOutcome, FileRecord, LibraryWriter};
use super::{BuildInfo, Library, LibraryError, NewSegment, SegmentData};
use crate::batch::{BatchSummary, Skip, SkipReason};
use crate::engine::{Backend, EngineError, SegmentFeatures};
use crate::mocap::hand::{find_hands, HandSide};
use crate::mocap::{read_bvh_with, Bvh, BvhReadError, ReadOptions, ReadWarning};
use crate::motion::analysis::{
    analyze_hand, take_features, AnalysisError, AnalysisOptions, HandTake,
};
use rayon::prelude::*;
use regex::Regex;
use std::collections::{HashMap, HashSet};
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
        rows: HashMap<String, CsvRow>,
    },
    /// The first capture group of a regular expression on the file name.
    Regex(Regex),
}

/// One row of a labels CSV.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CsvRow {
    pub label: String,
    /// Its line in the file (1-based).
    pub line: usize,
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
    #[error("{source_name} labels none of the {inputs} input file(s) ({detail}); nothing would carry a gesture label")]
    NoneMatch {
        source_name: String,
        inputs: usize,
        detail: String,
    },
}

/// How labels and inputs meet (see [`LabelSource::check`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LabelCoverage {
    /// Inputs the source gives no label.
    pub unlabelled: Vec<PathBuf>,
    /// CSV rows that name no input and no existing file: files the user expected to be
    /// indexed.
    pub missing: Vec<Skip>,
}

/// The fields of one CSV line: comma-separated, each trimmed, a field in double quotes may
/// hold commas and `""` for a quote.
fn csv_fields(line: &str) -> Result<Vec<String>, String> {
    let mut fields = Vec::new();
    let mut chars = line.chars().peekable();
    loop {
        while chars.peek().is_some_and(|c| c.is_whitespace()) {
            chars.next();
        }
        let mut field = String::new();
        if chars.peek() == Some(&'"') {
            chars.next();
            loop {
                match chars.next() {
                    Some('"') if chars.peek() == Some(&'"') => {
                        chars.next();
                        field.push('"');
                    }
                    Some('"') => break,
                    Some(c) => field.push(c),
                    None => return Err("a quoted field is not closed".into()),
                }
            }
            while chars.peek().is_some_and(|c| c.is_whitespace()) {
                chars.next();
            }
            if chars.peek().is_some_and(|&c| c != ',') {
                return Err("text after a closing quote".into());
            }
        } else {
            while let Some(&c) = chars.peek() {
                if c == ',' {
                    break;
                }
                field.push(c);
                chars.next();
            }
            field = field.trim().to_string();
        }
        fields.push(field);
        match chars.next() {
            Some(',') => continue,
            _ => return Ok(fields),
        }
    }
}

impl LabelSource {
    /// Reads a `file,label` CSV (a header line `file,label` is allowed; blank lines and
    /// lines starting with `#` are skipped; fields may be quoted).
    pub fn from_csv(path: &Path) -> Result<LabelSource, LabelError> {
        let text = std::fs::read_to_string(path).map_err(|source| LabelError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut rows: HashMap<String, CsvRow> = HashMap::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim().trim_start_matches('\u{feff}');
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let err = |detail: String| LabelError::Csv {
                path: path.to_path_buf(),
                line: i + 1,
                detail,
            };
            let cols = csv_fields(line).map_err(|e| err(format!("{e}: {line:?}")))?;
            let (Some(file), Some(label)) = (cols.first(), cols.get(1)) else {
                return Err(err(format!("expected `file,label`, found {line:?}")));
            };
            if rows.is_empty()
                && file.eq_ignore_ascii_case("file")
                && label.eq_ignore_ascii_case("label")
            {
                continue;
            }
            if file.is_empty() || label.is_empty() {
                return Err(err("empty file or label".into()));
            }
            if let Some(old) = rows.get(file.as_str()) {
                if old.label != *label {
                    return Err(err(format!(
                        "{file} is labelled both {:?} (line {}) and {label:?}",
                        old.label, old.line
                    )));
                }
                continue;
            }
            rows.insert(
                file.clone(),
                CsvRow {
                    label: label.clone(),
                    line: i + 1,
                },
            );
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

    /// The CSV row key an input matches, with its row.
    fn csv_row<'a>(
        path: &Path,
        rows: &'a HashMap<String, CsvRow>,
        input: &Path,
    ) -> Option<(&'a String, &'a CsvRow)> {
        let name = input.file_name()?.to_string_lossy().into_owned();
        let given = input.to_string_lossy().replace('\\', "/");
        let relative = path
            .parent()
            .and_then(|dir| input.strip_prefix(dir).ok())
            .map(|p| p.to_string_lossy().replace('\\', "/"));
        [Some(given), relative, Some(name)]
            .into_iter()
            .flatten()
            .find_map(|k| rows.get_key_value(k.as_str()))
    }

    /// The label of an input file, if the source gives one.
    pub fn label_for(&self, input: &Path) -> Option<String> {
        match self {
            LabelSource::None => None,
            LabelSource::Regex(re) => {
                let name = input.file_name()?.to_string_lossy().into_owned();
                re.captures(&name)
                    .and_then(|c| c.get(1))
                    .map(|m| m.as_str().to_string())
            }
            LabelSource::Csv { path, rows } => {
                Self::csv_row(path, rows, input).map(|(_, r)| r.label.clone())
            }
        }
    }

    /// Checks the source against all the inputs of a run: an error if it labels none of
    /// them (a CSV for another folder, a regex that matches no name); otherwise the
    /// inputs it leaves unlabelled and the CSV rows that name a file that does not exist
    /// (relative to the CSV's folder or as given).
    pub fn check(&self, inputs: &[PathBuf]) -> Result<LabelCoverage, LabelError> {
        let mut cov = LabelCoverage::default();
        let mut used: HashSet<&String> = HashSet::new();
        for input in inputs {
            let found = match self {
                LabelSource::None => return Ok(cov),
                LabelSource::Regex(_) => self.label_for(input).is_some(),
                LabelSource::Csv { path, rows } => match Self::csv_row(path, rows, input) {
                    Some((key, _)) => {
                        used.insert(key);
                        true
                    }
                    None => false,
                },
            };
            if !found {
                cov.unlabelled.push(input.clone());
            }
        }
        if !inputs.is_empty() && cov.unlabelled.len() == inputs.len() {
            let (source_name, detail) = match self {
                LabelSource::Csv { path, rows } => {
                    let mut first: Vec<(&String, &CsvRow)> = rows.iter().collect();
                    first.sort_by_key(|(_, r)| r.line);
                    let detail = match first.first() {
                        Some((k, r)) => format!(
                            "its first row, line {}, names {k:?}; the first input is {}",
                            r.line,
                            inputs[0].display()
                        ),
                        None => "it has no rows".into(),
                    };
                    (path.display().to_string(), detail)
                }
                LabelSource::Regex(re) => (
                    format!("--label-regex {:?}", re.as_str()),
                    format!(
                        "it matches no file name, e.g. not {:?}",
                        inputs[0].file_name().unwrap_or_default()
                    ),
                ),
                LabelSource::None => unreachable!("returned above"),
            };
            return Err(LabelError::NoneMatch {
                source_name,
                inputs: inputs.len(),
                detail,
            });
        }
        if let LabelSource::Csv { path, rows } = self {
            // A row for a file outside this run's inputs is fine if the file exists (the
            // CSV covers more than one folder); one for a file that is nowhere is data the
            // user expected and did not get.
            let dir = path.parent().unwrap_or(Path::new(""));
            let exists = |k: &str| dir.join(k).exists() || Path::new(k).exists();
            let mut missing: Vec<(&String, &CsvRow)> = rows
                .iter()
                .filter(|(k, _)| !used.contains(k) && !exists(k))
                .collect();
            missing.sort_by_key(|(_, r)| r.line);
            cov.missing = missing
                .into_iter()
                .map(|(k, r)| Skip {
                    path: PathBuf::from(k),
                    reason: SkipReason::MissingInput,
                    message: format!(
                        "{}, line {}: {k} (labelled {:?}) does not exist",
                        path.display(),
                        r.line,
                        r.label
                    ),
                })
                .collect();
        }
        Ok(cov)
    }

    /// What the source is, for telling runs apart (a resumed run must use the same).
    pub fn describe(&self) -> String {
        match self {
            LabelSource::None => "none".into(),
            LabelSource::Regex(re) => format!("regex {}", re.as_str()),
            LabelSource::Csv { path, rows } => {
                let mut r: Vec<String> = rows
                    .iter()
                    .map(|(k, v)| format!("{k},{}", v.label))
                    .collect();
                r.sort();
                format!(
                    "csv {} {:016x}",
                    path.display(),
                    super::checksum(r.join("\n").as_bytes())
                )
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
    pub failed: Vec<Skip>,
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

/// Why one input file cannot be used; the message names the file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct FileError {
    pub reason: SkipReason,
    pub message: String,
}

impl FileError {
    pub fn skip(&self, path: &Path) -> Skip {
        Skip {
            path: path.to_path_buf(),
            reason: self.reason,
            message: self.message.clone(),
        }
    }
}

impl From<BvhReadError> for FileError {
    fn from(e: BvhReadError) -> FileError {
        let reason = match &e {
            BvhReadError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
                SkipReason::NotFound
            }
            BvhReadError::Io { .. } => SkipReason::Unreadable,
            BvhReadError::Parse { .. } => SkipReason::Malformed,
        };
        FileError {
            reason,
            message: e.to_string(),
        }
    }
}

/// Reads a BVH file for a batch command: the capture and what `read` let through, or a
/// [`Skip`] with its reason (a frame-count error names the option that accepts it).
pub fn read_or_skip(path: &Path, read: &ReadOptions) -> Result<(Bvh, Vec<ReadWarning>), Skip> {
    read_bvh_with(path, read).map_err(|e| {
        let count = e
            .parse_error()
            .is_some_and(|p| p.kind == crate::mocap::BvhErrorKind::FrameCountMismatch);
        let mut skip = FileError::from(e).skip(path);
        if count && !read.accept_frame_count {
            skip.message
                .push_str("\n  (--accept-frame-count reads the whole frames the file holds)");
        }
        skip
    })
}

/// Reads and analyses one input file (warnings from `options.read` dropped).
pub fn analyse_file(path: &Path, options: &BuildOptions) -> Result<Vec<HandTake>, FileError> {
    analyse_file_with_warnings(path, options).map(|(hands, _)| hands)
}

/// [`analyse_file`], with what `options.read` let through.
pub fn analyse_file_with_warnings(
    path: &Path,
    options: &BuildOptions,
) -> Result<(Vec<HandTake>, Vec<ReadWarning>), FileError> {
    let (bvh, warnings) = read_bvh_with(path, &options.read)?;
    Ok((analyse_bvh(&bvh, path, options)?, warnings))
}

/// Analyses the hands of a take already in memory (a generated one, say); `name` only
/// labels the error messages.
pub fn analyse_bvh(
    bvh: &Bvh,
    name: &Path,
    options: &BuildOptions,
) -> Result<Vec<HandTake>, FileError> {
    let hands = find_hands(&bvh.skeleton, options.hand_map.as_deref()).map_err(|e| FileError {
        reason: SkipReason::NoHands,
        message: format!("{}: {e}", name.display()),
    })?;
    let wanted: Vec<_> = hands
        .iter()
        .filter(|m| options.sides.is_empty() || options.sides.contains(&m.side()))
        .collect();
    if wanted.is_empty() {
        let sides: Vec<&str> = options.sides.iter().map(|s| s.name()).collect();
        return Err(FileError {
            reason: SkipReason::NoHands,
            message: format!("{}: no {} hand", name.display(), sides.join(" or ")),
        });
    }
    wanted
        .into_iter()
        .map(|m| {
            analyze_hand(bvh, m, &options.analysis).map_err(|e| FileError {
                reason: match e {
                    AnalysisError::Invalid(_) => SkipReason::Malformed,
                    _ => SkipReason::BadMotion,
                },
                message: format!("{}: {e}", name.display()),
            })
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
    type Analysed = Result<(AnalysedTake, Vec<ReadWarning>), Skip>;
    let analysed: Vec<Analysed> = inputs
        .par_iter()
        .map(|path| {
            let r = analyse_file_with_warnings(path, options)
                .map(|(hands, warnings)| {
                    let label = labels.label_for(path);
                    let path = path.clone();
                    (AnalysedTake { path, label, hands }, warnings)
                })
                .map_err(|e| e.skip(path));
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

/// What one `fmgpu index` run (or one shard of it) works on: the files of its shard, and
/// the inputs that are skipped before any is read (paths that could not be searched, CSV
/// rows naming files that do not exist). Labels are checked against every input, not one
/// shard's: rows for other shards' files are not missing.
#[derive(Clone, Debug)]
pub struct IndexPlan {
    pub found: crate::batch::Inputs,
    pub coverage: LabelCoverage,
    pub shard: Option<crate::batch::Shard>,
    /// The files to index, in path order.
    pub files: Vec<PathBuf>,
}

impl IndexPlan {
    pub fn new(
        found: crate::batch::Inputs,
        labels: &LabelSource,
        shard: Option<crate::batch::Shard>,
    ) -> Result<IndexPlan, LabelError> {
        let coverage = labels.check(&found.files)?;
        let files = match shard {
            Some(s) => s.select(&found.files),
            None => found.files.clone(),
        };
        Ok(IndexPlan {
            found,
            coverage,
            shard,
            files,
        })
    }

    /// The skips known before reading: paths not searched, then labelled files missing.
    pub fn skipped_up_front(&self) -> impl Iterator<Item = &Skip> {
        self.found.skipped.iter().chain(&self.coverage.missing)
    }

    /// Whether to tune: a shard is a part of a library, and `fmgpu merge` tunes the whole.
    pub fn tune(&self, wanted: bool) -> bool {
        wanted && self.shard.is_none()
    }

    /// Every input used and skipped with its reason: the up-front skips, then the run's.
    pub fn summary(&self, report: &IndexReport) -> BatchSummary {
        let mut summary = report.summary();
        let mut skipped: Vec<Skip> = self.skipped_up_front().cloned().collect();
        skipped.append(&mut summary.skipped);
        summary.skipped = skipped;
        summary
    }
}

/// How a streamed index run goes (see [`index_files`]).
#[derive(Clone, Debug)]
pub struct IndexOptions {
    pub build: BuildOptions,
    /// Input bytes read and analysed per batch: with two batches in flight (one analysed
    /// while the backend measures and writes the other), this bounds the memory.
    pub batch_bytes: u64,
    /// Continue an interrupted run of the same inputs and settings.
    pub resume: bool,
    /// Stop at the first file that cannot be used, and write nothing.
    pub strict: bool,
    /// Tune the per-frame method on the library before it is put in place (see
    /// [`crate::estimate::tune::tune_library_file`]).
    pub tune: bool,
}

impl Default for IndexOptions {
    fn default() -> Self {
        IndexOptions {
            build: BuildOptions::default(),
            batch_bytes: 32 << 20,
            resume: false,
            strict: false,
            tune: false,
        }
    }
}

/// Where a streamed index run stands.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct IndexProgress {
    pub files_done: usize,
    pub files_total: usize,
    pub bytes_done: u64,
    pub bytes_total: u64,
    /// Every file is stored; the per-frame method is being tuned on the library.
    pub tuning: bool,
}

/// What a streamed index run did.
#[derive(Clone, Debug, Default)]
pub struct IndexReport {
    /// Every input's outcome, in input order (those of a resumed run's first part too).
    pub files: Vec<FileRecord>,
    /// How many of them an interrupted run had finished.
    pub resumed: usize,
    /// An earlier run's work files were removed (a fresh start).
    pub removed_stale: bool,
    pub segments: usize,
    pub active: usize,
    pub labels: usize,
    /// Input bytes read in this run.
    pub bytes: u64,
    /// Set when a signal stopped the run between batches: the library is not written, its
    /// work files are kept for `resume`.
    pub interrupted: Option<i32>,
    /// The work files (while interrupted).
    pub work_files: Option<(PathBuf, PathBuf)>,
    /// The library was written (not when interrupted, or when no file gave a segment).
    pub written: bool,
    /// What `BuildOptions::read` let through, for the files read in this run.
    pub read_warnings: Vec<ReadWarning>,
    /// The per-frame tuning stored in the library, per hand (with `IndexOptions::tune`).
    pub tunings: Vec<crate::estimate::tune::FrameTuning>,
}

impl IndexReport {
    /// Files used and skipped (with reasons).
    pub fn summary(&self) -> BatchSummary {
        let mut s = BatchSummary::default();
        for f in &self.files {
            match &f.outcome {
                FileOutcome::Used { .. } => s.used += 1,
                FileOutcome::Skipped(k) => s.skipped.push(k.clone()),
            }
        }
        s
    }

    /// Used files without a label.
    pub fn unlabelled(&self) -> Vec<&Path> {
        self.files
            .iter()
            .filter(|f| matches!(&f.outcome, FileOutcome::Used { label: None, .. }))
            .map(|f| f.path.as_path())
            .collect()
    }

    /// Hands of used files that had no finger joints.
    pub fn hands_without_fingers(&self) -> usize {
        self.files
            .iter()
            .map(|f| match &f.outcome {
                FileOutcome::Used {
                    hands_without_fingers,
                    ..
                } => hands_without_fingers.len(),
                _ => 0,
            })
            .sum()
    }
}

/// Why a streamed index run stopped without a library.
#[derive(Debug, thiserror::Error)]
pub enum IndexError {
    #[error(transparent)]
    Library(#[from] LibraryError),
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error("{} (--strict: nothing written)", .0.message)]
    Strict(Skip),
    #[error("tuning the per-frame method: {0}")]
    Tune(#[from] crate::estimate::pipeline::EstimateError),
}

/// What identifies a run, so that `resume` only continues the same one.
fn fingerprint(files: &[PathBuf], labels: &LabelSource, options: &BuildOptions) -> String {
    let names: Vec<String> = files
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    serde_json::json!({
        "tool": env!("CARGO_PKG_VERSION"),
        "analysis": options.analysis,
        "sides": options.sides,
        "hand_map": options.hand_map,
        "read": format!("{:?}", options.read),
        "labels": labels.describe(),
        "inputs": format!("{} files {:016x}", files.len(), super::checksum(names.join("\n").as_bytes())),
    })
    .to_string()
}

/// Files grouped into batches of about `bytes` input bytes (at most 512 files each).
fn batches(files: &[PathBuf], bytes: u64) -> Vec<(Vec<PathBuf>, u64)> {
    let mut out: Vec<(Vec<PathBuf>, u64)> = Vec::new();
    let mut cur: (Vec<PathBuf>, u64) = (Vec::new(), 0);
    for f in files {
        let size = std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
        if !cur.0.is_empty() && (cur.1 + size > bytes || cur.0.len() >= 512) {
            out.push(std::mem::take(&mut cur));
        }
        cur.0.push(f.clone());
        cur.1 += size;
    }
    if !cur.0.is_empty() {
        out.push(cur);
    }
    out
}

/// Indexes `files` into the library file `out`, streaming: batches of files are read and
/// analysed in parallel while the backend computes the features of the batch before and
/// the writer stores it, so memory is bounded by the batch size, not the archive (see
/// [`LibraryWriter`]). A file that cannot be used is skipped and recorded with its
/// reason. Between batches the run stops if [`crate::fsutil::interrupt::interrupted`]
/// says so, keeping its work files for `resume`. Files are stored in the order given.
pub fn index_files<B: Backend>(
    backend: &B,
    files: &[PathBuf],
    labels: &LabelSource,
    out: &Path,
    options: &IndexOptions,
    progress: &(dyn Fn(IndexProgress) + Sync),
) -> Result<IndexReport, IndexError> {
    let build = BuildInfo {
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        analysis: options.build.analysis,
        frame_tuning: Vec::new(),
    };
    let print = fingerprint(files, labels, &options.build);
    let (mut writer, start) = LibraryWriter::open(out, build, &print, options.resume)?;
    let mut report = IndexReport {
        resumed: start.resumed.len(),
        removed_stale: start.removed_stale,
        ..IndexReport::default()
    };
    let done: HashSet<PathBuf> = start.resumed.iter().map(|r| r.path.clone()).collect();
    report.files = start.resumed;
    let todo: Vec<PathBuf> = files
        .iter()
        .filter(|f| !done.contains(*f))
        .cloned()
        .collect();
    let batches = batches(&todo, options.batch_bytes.max(1));
    let mut state = IndexProgress {
        files_done: report.files.len(),
        files_total: files.len(),
        bytes_done: 0,
        bytes_total: batches.iter().map(|b| b.1).sum(),
        tuning: false,
    };
    progress(state);
    type Analysed = Vec<(PathBuf, AnalysedFile)>;
    let build_options = &options.build;
    let outcome: Result<(), IndexError> = std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::sync_channel::<(Analysed, u64)>(0);
        let batch_list = &batches;
        scope.spawn(move || {
            for (batch, bytes) in batch_list {
                if crate::fsutil::interrupt::interrupted().is_some() {
                    break;
                }
                let analysed: Analysed = batch
                    .par_iter()
                    .map(|p| (p.clone(), analyse_file_with_warnings(p, build_options)))
                    .collect();
                if tx.send((analysed, *bytes)).is_err() {
                    break;
                }
            }
        });
        for (batch, bytes) in rx {
            store_batch(
                backend,
                &mut writer,
                batch,
                labels,
                options.strict,
                &mut report,
            )?;
            writer.commit()?;
            report.bytes += bytes;
            state.files_done = report.files.len();
            state.bytes_done += bytes;
            progress(state);
            if let Some(sig) = crate::fsutil::interrupt::interrupted() {
                report.interrupted = Some(sig);
                break;
            }
        }
        Ok(())
    });
    if let Err(e) = outcome {
        if matches!(e, IndexError::Strict(_)) {
            writer.abandon();
        }
        return Err(e);
    }
    report.segments = writer.segments().len();
    report.active = writer
        .segments()
        .iter()
        .filter(|s| s.phase == crate::motion::Phase::Active)
        .count();
    report.labels = writer.labels().len();
    if report.interrupted.is_some() {
        let (d, j) = writer.work_paths();
        report.work_files = Some((d.to_path_buf(), j.to_path_buf()));
        return Ok(report);
    }
    if report.segments == 0 {
        // Nothing to retrieve from: no library rather than an empty one.
        writer.abandon();
        return Ok(report);
    }
    if options.tune {
        state.tuning = true;
        progress(state);
        writer.finish_with(|partial| -> Result<(), IndexError> {
            report.tunings = crate::estimate::tune::tune_library_file(backend, partial)?;
            Ok(())
        })?;
    } else {
        writer.finish()?;
    }
    report.written = true;
    Ok(report)
}

/// One input file read and analysed, with what `BuildOptions::read` let through.
type AnalysedFile = Result<(Vec<HandTake>, Vec<ReadWarning>), FileError>;

/// Measures one analysed batch on the backend and adds it to the writer, file by file.
fn store_batch<B: Backend>(
    backend: &B,
    writer: &mut LibraryWriter,
    batch: Vec<(PathBuf, AnalysedFile)>,
    labels: &LabelSource,
    strict: bool,
    report: &mut IndexReport,
) -> Result<(), IndexError> {
    let batch: Vec<(PathBuf, Result<Vec<HandTake>, FileError>)> = batch
        .into_iter()
        .map(|(path, r)| {
            let r = r.map(|(hands, warnings)| {
                report.read_warnings.extend(warnings);
                hands
            });
            (path, r)
        })
        .collect();
    let with_fingers = |h: &HandTake| h.fingers.as_ref().is_some_and(|f| !f.0.joints.is_empty());
    let hands: Vec<&HandTake> = batch
        .iter()
        .filter_map(|(_, r)| r.as_ref().ok())
        .flatten()
        .filter(|h| with_fingers(h))
        .collect();
    let mut features = take_features(backend, &hands)?.into_iter();
    for (path, analysed) in &batch {
        let outcome = match analysed {
            Err(e) => FileOutcome::Skipped(e.skip(path)),
            Ok(hands) if !hands.iter().any(with_fingers) => FileOutcome::Skipped(Skip {
                path: path.clone(),
                reason: SkipReason::NoFingers,
                message: format!("{}: no finger joints in its hands", path.display()),
            }),
            Ok(hands) => {
                let label = labels.label_for(path);
                let source = path.to_string_lossy();
                for hand in hands.iter().filter(|h| with_fingers(h)) {
                    let feats: Vec<SegmentFeatures> = features.next().unwrap_or_default();
                    add_hand(writer, &source, label.as_deref(), hand, &feats)?;
                }
                FileOutcome::Used {
                    label,
                    hands_without_fingers: hands
                        .iter()
                        .filter(|h| !with_fingers(h))
                        .map(|h| h.side)
                        .collect(),
                }
            }
        };
        if let (true, FileOutcome::Skipped(skip)) = (strict, &outcome) {
            return Err(IndexError::Strict(skip.clone()));
        }
        let record = FileRecord {
            path: path.clone(),
            outcome,
        };
        writer.end_file(record.clone())?;
        report.files.push(record);
    }
    Ok(())
}

/// The segments of one analysed hand, in take order, as a builder adds them.
fn hand_segments<'a>(
    source: &'a str,
    label: Option<&'a str>,
    hand: &'a HandTake,
    features: &'a [SegmentFeatures],
) -> impl Iterator<Item = (NewSegment<'a>, &'a [glam::Quat])> + 'a {
    let layout = hand.fingers.as_ref().map(|f| &f.0);
    hand.segments
        .iter()
        .zip(features)
        .filter_map(move |(s, f)| {
            let layout = layout?;
            let seg = NewSegment {
                source,
                label,
                layout,
                data: SegmentData {
                    frames: (s.start as u32, s.end as u32),
                    fps: hand.wrist.fps,
                    phase: s.phase,
                    features: *f,
                    orientations: hand.orientations(s),
                    positions: hand.positions(s),
                },
            };
            Some((seg, hand.finger_frames(s).unwrap_or(&[])))
        })
}

fn add_hand(
    writer: &mut LibraryWriter,
    source: &str,
    label: Option<&str>,
    hand: &HandTake,
    features: &[SegmentFeatures],
) -> Result<(), LibraryError> {
    for (seg, fingers) in hand_segments(source, label, hand, features) {
        writer.add_segment(&seg, fingers)?;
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
