//! Batch jobs over many input files: finding them (folders walked with symlink-loop
//! detection, the same file given twice kept once), splitting them into shards for several
//! machines, and accounting for every file that could not be used, so nothing is lost
//! silently: a reason per skipped file, a summary, and a machine-readable list.
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

/// Why a file (or folder) was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SkipReason {
    /// The path does not exist (or is a broken link).
    NotFound,
    /// It exists but cannot be read (permissions, an I/O error).
    Unreadable,
    /// Not a valid BVH file (or not a valid file of the kind expected).
    Malformed,
    /// No hands were found (or the `--hand-map` does not fit the skeleton).
    NoHands,
    /// Hands without finger joints, where finger motion is needed.
    NoFingers,
    /// Motion that cannot be analysed: too few frames, or an implausible frame rate.
    BadMotion,
    /// Named by the labels file but not among the inputs.
    MissingInput,
    /// Read and analysed, but its output could not be made (synthesis, retargeting onto
    /// its rig, or writing it).
    OutputFailed,
}

impl SkipReason {
    pub fn name(self) -> &'static str {
        match self {
            SkipReason::NotFound => "not found",
            SkipReason::Unreadable => "unreadable",
            SkipReason::Malformed => "malformed",
            SkipReason::NoHands => "no hands",
            SkipReason::NoFingers => "no finger motion",
            SkipReason::BadMotion => "unusable motion",
            SkipReason::MissingInput => "labelled but missing",
            SkipReason::OutputFailed => "output failed",
        }
    }
}

/// One file or folder that was not used, and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Skip {
    pub path: PathBuf,
    pub reason: SkipReason,
    /// The full message (it names the file, and the line where that applies).
    pub message: String,
}

/// The files a batch job works on.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Inputs {
    /// Every file once, in path order (so runs, resumed runs and shards agree on it).
    pub files: Vec<PathBuf>,
    /// Paths given or found that could not be searched or do not exist.
    pub skipped: Vec<Skip>,
    /// Files reached a second time (the same folder given twice, a link to a file or
    /// folder already searched): `(dropped, kept)`.
    pub duplicates: Vec<(PathBuf, PathBuf)>,
    /// Folder links back into a folder being searched (`loop -> .`): not followed, and no
    /// file is lost by that, since the folder they lead to is searched.
    pub loops: Vec<PathBuf>,
}

/// The files named by `given`: files as given (any extension), folders searched
/// recursively for files ending in `.{extension}` (case-insensitive). Links are followed,
/// but a folder is searched once: a link back into a folder being searched is a loop
/// ([`Inputs::loops`]), a link to one searched already a duplicate. A file reached twice
/// (by any path) is kept once. Nothing here fails: what cannot be read is in
/// [`Inputs::skipped`].
pub fn find_inputs(given: &[PathBuf], extension: &str) -> Inputs {
    let mut walk = Walk {
        extension: extension.to_ascii_lowercase(),
        searched: HashSet::new(),
        stack: Vec::new(),
        found: Vec::new(),
        out: Inputs::default(),
    };
    for p in given {
        match std::fs::metadata(p) {
            Ok(m) if m.is_dir() => walk.folder(p),
            Ok(_) => walk.file(p),
            Err(e) => walk.skip_io(p, &e, "cannot read"),
        }
    }
    let Walk { found, mut out, .. } = walk;
    // Keep the first path to each file, then sort.
    let mut seen: HashMap<PathBuf, PathBuf> = HashMap::new();
    for (path, canonical) in found {
        match seen.get(&canonical) {
            Some(kept) => out.duplicates.push((path, kept.clone())),
            None => {
                seen.insert(canonical, path.clone());
                out.files.push(path);
            }
        }
    }
    out.files.sort();
    out
}

struct Walk {
    extension: String,
    /// Canonical folders searched (or being searched).
    searched: HashSet<PathBuf>,
    /// Canonical folders on the way down to the current one.
    stack: Vec<PathBuf>,
    /// (path as found, canonical path) of every file, in walk order.
    found: Vec<(PathBuf, PathBuf)>,
    out: Inputs,
}

impl Walk {
    fn skip(&mut self, path: &Path, reason: SkipReason, message: String) {
        self.out.skipped.push(Skip {
            path: path.to_path_buf(),
            reason,
            message,
        });
    }

    fn skip_io(&mut self, path: &Path, e: &std::io::Error, doing: &str) {
        let reason = match e.kind() {
            std::io::ErrorKind::NotFound => SkipReason::NotFound,
            _ => SkipReason::Unreadable,
        };
        let message = match reason {
            SkipReason::NotFound => format!("{}: no such file or folder", path.display()),
            _ => format!("{}: {doing}: {e}", path.display()),
        };
        self.skip(path, reason, message);
    }

    fn file(&mut self, path: &Path) {
        match std::fs::canonicalize(path) {
            Ok(c) => self.found.push((path.to_path_buf(), c)),
            Err(e) => self.skip_io(path, &e, "cannot resolve"),
        }
    }

    fn folder(&mut self, path: &Path) {
        let canonical = match std::fs::canonicalize(path) {
            Ok(c) => c,
            Err(e) => return self.skip_io(path, &e, "cannot resolve"),
        };
        if self.stack.contains(&canonical) {
            self.out.loops.push(path.to_path_buf());
            return;
        }
        if !self.searched.insert(canonical.clone()) {
            self.out.duplicates.push((path.to_path_buf(), canonical));
            return;
        }
        let entries = match std::fs::read_dir(path) {
            Ok(d) => d,
            Err(e) => return self.skip_io(path, &e, "cannot read folder"),
        };
        let mut paths = Vec::new();
        for entry in entries {
            match entry {
                Ok(e) => paths.push(e.path()),
                Err(e) => self.skip_io(path, &e, "cannot list folder"),
            }
        }
        paths.sort();
        self.stack.push(canonical);
        for p in paths {
            match std::fs::metadata(&p) {
                Ok(m) if m.is_dir() => self.folder(&p),
                Ok(_) if self.wanted(&p) => self.file(&p),
                Ok(_) => {}
                // A link whose target is gone: only worth a word if it looks like an input.
                Err(e) if self.wanted(&p) => self.skip_io(&p, &e, "cannot read"),
                Err(_) => {}
            }
        }
        self.stack.pop();
    }

    fn wanted(&self, p: &Path) -> bool {
        p.extension()
            .is_some_and(|e| e.to_string_lossy().to_ascii_lowercase() == self.extension)
    }
}

/// Shard `index` (1-based) of `count`: the files whose path hash falls to it. Every file
/// belongs to exactly one shard, whatever machine computes the split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl Shard {
    /// Parses `K/N` with 1 ≤ K ≤ N.
    pub fn parse(s: &str) -> Result<Shard, String> {
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| format!("{s:?}: expected K/N, e.g. 3/8"))?;
        let parse = |x: &str| x.trim().parse::<u32>().ok();
        match (parse(k), parse(n)) {
            (Some(index), Some(count)) if count >= 1 && (1..=count).contains(&index) => {
                Ok(Shard { index, count })
            }
            _ => Err(format!("{s:?}: expected K/N with 1 ≤ K ≤ N, e.g. 3/8")),
        }
    }

    /// Whether `path` (as it is named on the command line or found in a folder, so the
    /// same on every machine that is given the same paths) belongs to this shard.
    pub fn contains(&self, path: &Path) -> bool {
        let name = path.to_string_lossy().replace('\\', "/");
        let h = crate::library::checksum(name.as_bytes());
        // Fold the high bits in: FNV's low bits mix least.
        ((h ^ (h >> 32)) % self.count as u64) as u32 == self.index - 1
    }

    /// The files of `files` in this shard, order kept.
    pub fn select(&self, files: &[PathBuf]) -> Vec<PathBuf> {
        files.iter().filter(|p| self.contains(p)).cloned().collect()
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// What a batch job did with its inputs: how many it used and every one it skipped.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct BatchSummary {
    pub used: usize,
    pub skipped: Vec<Skip>,
}

impl BatchSummary {
    /// Skipped files per reason, in a fixed order.
    pub fn by_reason(&self) -> BTreeMap<SkipReason, usize> {
        let mut m = BTreeMap::new();
        for s in &self.skipped {
            *m.entry(s.reason).or_insert(0) += 1;
        }
        m
    }

    /// One line: `used 3398 files; skipped 2 (1 malformed, 1 no hands)`.
    pub fn line(&self, what: &str) -> String {
        let mut line = format!("used {} {what}", self.used);
        if !self.skipped.is_empty() {
            let parts: Vec<String> = self
                .by_reason()
                .iter()
                .map(|(r, n)| format!("{n} {}", r.name()))
                .collect();
            line.push_str(&format!(
                "; skipped {} ({})",
                self.skipped.len(),
                parts.join(", ")
            ));
        }
        line
    }

    /// The machine-readable form `--errors FILE` writes: `{"used": N, "skipped": [{"path",
    /// "reason", "message"}, ...]}`.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|_| "{}".into())
    }

    /// Writes [`BatchSummary::to_json`] to `path` atomically.
    pub fn write_json(&self, path: &Path) -> Result<(), crate::fsutil::WriteError> {
        use std::io::Write;
        let text = self.to_json();
        crate::fsutil::atomic_write(path, |w| w.write_all(text.as_bytes()))
    }
}

/// Which inputs of a batch already have their output, so that an interrupted run can
/// continue without redoing them (`--resume`). A JSON-lines file beside the outputs: the
/// run's fingerprint first (a resumed run must be the same run), then one line per finished
/// input, appended only after its output was committed, so a line is never ahead of its
/// file. A line cut short by a kill is ignored.
#[derive(Debug)]
pub struct DoneJournal {
    path: PathBuf,
    file: std::fs::File,
    done: HashMap<PathBuf, DoneEntry>,
}

/// One finished input: what it was when it was done, where its output went, and the
/// record the job keeps of it (a report entry, say).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DoneEntry {
    pub input: PathBuf,
    /// The input's length and modification time (nanoseconds since the epoch): an input
    /// changed since is done again.
    pub stamp: (u64, u128),
    pub output: PathBuf,
    pub record: serde_json::Value,
}

/// How [`DoneJournal::open`] found the output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JournalStart {
    /// No earlier run's journal.
    Fresh,
    /// An earlier unfinished run's journal was there and removed (no `resume`).
    Replaced,
    /// An earlier run of the same fingerprint continues, with this many inputs done.
    Resumed(usize),
}

/// Errors of [`DoneJournal`].
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "--resume: the interrupted run recorded in {0} was started with other inputs, library or \
         settings; run without --resume to start over"
    )]
    OtherRun(PathBuf),
}

/// An input's length and modification time, if it can be read.
pub fn file_stamp(path: &Path) -> Option<(u64, u128)> {
    let meta = std::fs::metadata(path).ok()?;
    let mtime = meta.modified().ok()?;
    let ns = mtime.duration_since(std::time::UNIX_EPOCH).ok()?.as_nanos();
    Some((meta.len(), ns))
}

#[derive(Serialize, Deserialize)]
struct JournalHead {
    fingerprint: String,
}

impl DoneJournal {
    /// Opens the journal at `path` for a run identified by `fingerprint`. With `resume`, an
    /// earlier journal of the same fingerprint is continued (one of another is refused and
    /// left alone); without it, an earlier journal is removed and a new one started.
    pub fn open(
        path: &Path,
        fingerprint: &str,
        resume: bool,
    ) -> Result<(DoneJournal, JournalStart), JournalError> {
        use std::io::{BufRead, Write};
        let io = |source| JournalError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut done = HashMap::new();
        let mut start = JournalStart::Fresh;
        if path.exists() {
            if resume {
                let text = std::io::BufReader::new(std::fs::File::open(path).map_err(io)?);
                let mut lines = text.lines();
                let head: Option<JournalHead> = lines
                    .next()
                    .transpose()
                    .map_err(io)?
                    .and_then(|l| serde_json::from_str(&l).ok());
                if head.is_none_or(|h| h.fingerprint != fingerprint) {
                    return Err(JournalError::OtherRun(path.to_path_buf()));
                }
                for line in lines {
                    let Ok(entry) = serde_json::from_str::<DoneEntry>(&line.map_err(io)?) else {
                        continue;
                    };
                    done.insert(entry.input.clone(), entry);
                }
                start = JournalStart::Resumed(done.len());
            } else {
                std::fs::remove_file(path).map_err(io)?;
                start = JournalStart::Replaced;
            }
        }
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io)?;
        if !matches!(start, JournalStart::Resumed(_)) {
            let head = JournalHead {
                fingerprint: fingerprint.to_string(),
            };
            let line = serde_json::to_string(&head).expect("a string serialises");
            writeln!(file, "{line}").map_err(io)?;
            file.sync_data().map_err(io)?;
        }
        let journal = DoneJournal {
            path: path.to_path_buf(),
            file,
            done,
        };
        Ok((journal, start))
    }

    /// The record of `input` when an earlier run finished it into `output`, the input is
    /// unchanged since, and the output is still there.
    pub fn done(&self, input: &Path, output: &Path) -> Option<&serde_json::Value> {
        let entry = self.done.get(input)?;
        let same =
            entry.output == output && output.is_file() && file_stamp(input) == Some(entry.stamp);
        same.then_some(&entry.record)
    }

    /// Records that `input`'s output `output` is committed.
    pub fn record(
        &mut self,
        input: &Path,
        output: &Path,
        record: serde_json::Value,
    ) -> Result<(), JournalError> {
        use std::io::Write;
        let entry = DoneEntry {
            input: input.to_path_buf(),
            stamp: file_stamp(input).unwrap_or((0, 0)),
            output: output.to_path_buf(),
            record,
        };
        let line = serde_json::to_string(&entry).expect("JSON values serialise");
        let io = |source| JournalError::Io {
            path: self.path.clone(),
            source,
        };
        writeln!(self.file, "{line}").map_err(io)?;
        self.file.sync_data().map_err(io)?;
        self.done.insert(entry.input.clone(), entry);
        Ok(())
    }

    /// The run is over: the journal is no longer needed.
    pub fn finish(self) -> Result<(), JournalError> {
        std::fs::remove_file(&self.path).map_err(|source| JournalError::Io {
            path: self.path.clone(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_files() {
        let files: Vec<PathBuf> = (0..500)
            .map(|i| PathBuf::from(format!("takes/t{i:03}.bvh")))
            .collect();
        let shards: Vec<Shard> = (1..=4).map(|k| Shard { index: k, count: 4 }).collect();
        let parts: Vec<Vec<PathBuf>> = shards.iter().map(|s| s.select(&files)).collect();
        let total: usize = parts.iter().map(Vec::len).sum();
        assert_eq!(total, files.len(), "every file in exactly one shard");
        for p in &parts {
            // 125 expected each; a hash this poor would give far fewer somewhere.
            assert!(p.len() > 80 && p.len() < 170, "{}", p.len());
        }
        assert_eq!(Shard::parse("2/4"), Ok(shards[1]));
        for bad in ["0/4", "5/4", "x/4", "3", "1/0"] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(Shard::parse(" 1 / 1 ").unwrap().select(&files).len(), 500);
    }

    #[test]
    fn summary_counts_by_reason() {
        let skip = |r| Skip {
            path: "x".into(),
            reason: r,
            message: "x: why".into(),
        };
        let s = BatchSummary {
            used: 3,
            skipped: vec![
                skip(SkipReason::Malformed),
                skip(SkipReason::NoHands),
                skip(SkipReason::Malformed),
            ],
        };
        assert_eq!(
            s.line("files"),
            "used 3 files; skipped 3 (2 malformed, 1 no hands)"
        );
        let v: serde_json::Value = serde_json::from_str(&s.to_json()).unwrap();
        assert_eq!(v["used"], 3);
        assert_eq!(v["skipped"][1]["reason"], "no-hands");
    }

    #[test]
    fn a_journal_resumes_only_its_own_run_and_only_unchanged_inputs() {
        let dir = std::env::temp_dir().join(format!("fmgpu-journal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (input, output, path) = (dir.join("in.bvh"), dir.join("out.bvh"), dir.join("j"));
        std::fs::write(&input, "x").unwrap();
        std::fs::write(&output, "y").unwrap();
        let (mut j, start) = DoneJournal::open(&path, "run A", false).unwrap();
        assert_eq!(start, JournalStart::Fresh);
        assert!(j.done(&input, &output).is_none());
        // A figure the parser without float_roundtrip reads back one ulp off.
        let record = serde_json::json!({"n": 1, "deg": 1.3699134588241577f64});
        j.record(&input, &output, record.clone()).unwrap();
        drop(j);
        // A line cut short by a kill is ignored.
        std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .and_then(|mut f| std::io::Write::write_all(&mut f, b"{\"input\":"))
            .unwrap();
        assert!(matches!(
            DoneJournal::open(&path, "run B", true),
            Err(JournalError::OtherRun(_))
        ));
        let (j, start) = DoneJournal::open(&path, "run A", true).unwrap();
        assert_eq!(start, JournalStart::Resumed(1));
        assert_eq!(j.done(&input, &output), Some(&record));
        assert!(j.done(&input, &dir.join("elsewhere.bvh")).is_none());
        // An input changed since is done again; so is one whose output went missing.
        std::fs::write(&input, "xx").unwrap();
        assert!(j.done(&input, &output).is_none());
        drop(j);
        let (j, start) = DoneJournal::open(&path, "run A", false).unwrap();
        assert_eq!(start, JournalStart::Replaced);
        j.finish().unwrap();
        assert!(!path.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
