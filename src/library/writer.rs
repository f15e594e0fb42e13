//! Writing a library while it is built, in memory bounded by the batch, not the archive:
//! finger motion goes straight into the library file as segments come (at
//! [`FINGERS_OFFSET`]), each input file's segments and wrist
//! trajectories into a journal beside it, and the tables at the end, from the journal.
//! The journal also makes the build resumable: after a crash, a `kill -9` or Ctrl-C,
//! [`LibraryWriter::open`] with `resume` replays it and carries on, and the result is the
//! library an uninterrupted run writes, byte for byte.
//!
//! Work files, next to the output `NAME`: `.NAME.fmgpu-partial` (the library being
//! written) and `.NAME.fmgpu-journal` (locked while a process writes it, so two runs
//! cannot share them). A fresh start removes an earlier run's.
use super::{
    check_segment, checksum, intern, write_tail, BuildInfo, Checksum, LibraryError, LibrarySegment,
    Meta, NewSegment, WristSource, FINGERS_OFFSET,
};
use crate::batch::Skip;
use crate::fsutil::{self, WriteError};
use crate::mocap::hand::HandSide;
use crate::motion::fingers::HandLayout;
use crate::motion::Phase;
use glam::Quat;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::{self, BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// What became of one input file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum FileOutcome {
    /// Its segments are in the library; `label` is what the labels gave it, and
    /// `hands_without_fingers` the hands it has that carry no finger motion.
    Used {
        label: Option<String>,
        hands_without_fingers: Vec<HandSide>,
    },
    Skipped(Skip),
}

/// One input file's outcome, as the journal keeps it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FileRecord {
    pub path: PathBuf,
    pub outcome: FileOutcome,
}

/// Journal record kinds.
const REC_HEADER: u32 = 1;
const REC_FILE: u32 = 2;
const REC_MAGIC: u32 = u32::from_le_bytes(*b"FMJR");
/// magic, kind, JSON bytes, binary bytes, finger bytes after the record.
const REC_HEAD: usize = 4 + 4 + 8 + 8 + 8;

/// A journal record's JSON part for one input file: its outcome and its segments (in the
/// order they were added; their numbers are in the binary part).
#[derive(Serialize, Deserialize)]
struct FileEntry {
    record: FileRecord,
    layouts: Vec<HandLayout>,
    segments: Vec<EntrySegment>,
}

#[derive(Serialize, Deserialize)]
struct EntrySegment {
    /// Index into the entry's `layouts`.
    layout: usize,
    label: Option<String>,
    start: u32,
    end: u32,
    active: bool,
}

/// Per segment in a record's binary part: fps, nine features, the finger checksum, then
/// the orientations and positions.
const SEG_FIXED: usize = 4 + 9 * 4 + 8;

fn encode(kind: u32, json: &[u8], bin: &[u8], fingers_end: u64) -> Vec<u8> {
    let mut r = Vec::with_capacity(REC_HEAD + json.len() + bin.len() + 8);
    r.extend_from_slice(&REC_MAGIC.to_le_bytes());
    r.extend_from_slice(&kind.to_le_bytes());
    r.extend_from_slice(&(json.len() as u64).to_le_bytes());
    r.extend_from_slice(&(bin.len() as u64).to_le_bytes());
    r.extend_from_slice(&fingers_end.to_le_bytes());
    r.extend_from_slice(json);
    r.extend_from_slice(bin);
    let h = checksum(&r);
    r.extend_from_slice(&h.to_le_bytes());
    r
}

/// One journal record as read back.
struct Record {
    kind: u32,
    json: Vec<u8>,
    bin: Vec<u8>,
    fingers_end: u64,
}

/// The next whole, intact record, or `None` at the end or at a torn or damaged one (what
/// a crash mid-write leaves).
fn read_record(r: &mut impl Read) -> Option<Record> {
    let mut head = [0u8; REC_HEAD];
    r.read_exact(&mut head).ok()?;
    let u32_at = |i: usize| u32::from_le_bytes([head[i], head[i + 1], head[i + 2], head[i + 3]]);
    let u64_at = |i: usize| {
        let mut a = [0u8; 8];
        a.copy_from_slice(&head[i..i + 8]);
        u64::from_le_bytes(a)
    };
    if u32_at(0) != REC_MAGIC {
        return None;
    }
    let (json_len, bin_len) = (u64_at(8), u64_at(16));
    // A damaged length must not ask for a huge allocation: read what is there, bounded.
    let mut body = Vec::new();
    let want = json_len.checked_add(bin_len)?.checked_add(8)?;
    r.take(want).read_to_end(&mut body).ok()?;
    if body.len() as u64 != want {
        return None;
    }
    let (data, hash) = body.split_at(body.len() - 8);
    let mut all = head.to_vec();
    all.extend_from_slice(data);
    let mut h = [0u8; 8];
    h.copy_from_slice(hash);
    if checksum(&all) != u64::from_le_bytes(h) {
        return None;
    }
    let json = data[..json_len as usize].to_vec();
    let bin = data[json_len as usize..].to_vec();
    Some(Record {
        kind: u32_at(4),
        json,
        bin,
        fingers_end: u64_at(24),
    })
}

fn write_err(path: &Path) -> impl Fn(io::Error) -> LibraryError + '_ {
    move |source| {
        LibraryError::Write(WriteError {
            path: path.to_path_buf(),
            source,
        })
    }
}

fn invalid(path: &Path, detail: String) -> LibraryError {
    LibraryError::Invalid {
        path: path.to_path_buf(),
        detail,
    }
}

/// The work files of a library being written to `out`.
pub fn work_files(out: &Path) -> io::Result<(PathBuf, PathBuf)> {
    Ok((
        fsutil::sibling(out, "fmgpu-partial")?,
        fsutil::sibling(out, "fmgpu-journal")?,
    ))
}

/// How [`LibraryWriter::open`] started.
#[derive(Debug, Default)]
pub struct Start {
    /// The files an interrupted run had finished (replayed from its journal).
    pub resumed: Vec<FileRecord>,
    /// An earlier run's work files were found and removed (a fresh start without
    /// `resume`, or work files that did not belong together).
    pub removed_stale: bool,
}

/// A library being written to disk (see the module docs).
pub struct LibraryWriter {
    out: PathBuf,
    data_path: PathBuf,
    journal_path: PathBuf,
    data: BufWriter<File>,
    journal: BufWriter<File>,
    fingers_bytes: u64,
    meta: Meta,
    segments: Vec<LibrarySegment>,
    sources: HashMap<String, u32>,
    trajectory_frames: u64,
    /// The current file's journal entry and its binary part, until [`Self::end_file`].
    entry: Option<(FileEntry, Vec<u8>)>,
    /// Whole records since the last commit.
    pending: Vec<u8>,
    /// A temporary writer's work files go when it is dropped unfinished or interrupted.
    temporary: bool,
    finished: bool,
}

impl LibraryWriter {
    /// Starts writing `out` (resumably). `fingerprint` says what is being built (inputs and
    /// settings); with `resume`, an interrupted run's work files with the same fingerprint
    /// are continued, and ones with another are an error (nothing is removed). Without
    /// `resume`, earlier work files are removed. Either way another process writing the
    /// same output is an error.
    pub fn open(
        out: &Path,
        build: BuildInfo,
        fingerprint: &str,
        resume: bool,
    ) -> Result<(LibraryWriter, Start), LibraryError> {
        let (data_path, journal_path) = work_files(out).map_err(write_err(out))?;
        let mut start = Start::default();
        if resume && journal_path.exists() && data_path.exists() {
            if let Some(w) = Self::resume(
                out,
                &data_path,
                &journal_path,
                &build,
                fingerprint,
                &mut start,
            )? {
                return Ok((w, start));
            }
        }
        // A fresh start: whatever an earlier run left goes, unless a live run holds it.
        if journal_path.exists() {
            let f = OpenOptions::new()
                .read(true)
                .write(true)
                .open(&journal_path)
                .map_err(write_err(&journal_path))?;
            if !fsutil::try_lock(&f).map_err(write_err(&journal_path))? {
                return Err(busy(out, &journal_path));
            }
            start.removed_stale = true;
            let _ = std::fs::remove_file(&data_path);
            std::fs::remove_file(&journal_path).map_err(write_err(&journal_path))?;
        } else if data_path.exists() {
            start.removed_stale = true;
            std::fs::remove_file(&data_path).map_err(write_err(&data_path))?;
        }
        let journal = File::create(&journal_path).map_err(write_err(&journal_path))?;
        if !fsutil::try_lock(&journal).map_err(write_err(&journal_path))? {
            return Err(busy(out, &journal_path));
        }
        // Read back at the end for the finger checksum: open for both.
        let mut data = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&data_path)
            .map_err(write_err(&data_path))?;
        data.write_all(&[0u8; FINGERS_OFFSET as usize])
            .map_err(write_err(&data_path))?;
        let mut w = LibraryWriter::new(out, data_path, journal_path, data, journal, build);
        let header = serde_json::to_vec(&fingerprint).map_err(io::Error::other);
        let header = header.map_err(write_err(out))?;
        w.pending = encode(REC_HEADER, &header, &[], 0);
        w.commit()?;
        Ok((w, start))
    }

    /// A writer whose work files are removed if it is dropped unfinished or the process is
    /// interrupted (for outputs that are quick to redo, such as `merge`).
    pub fn temporary(out: &Path, build: BuildInfo) -> Result<LibraryWriter, LibraryError> {
        let (mut w, _) = Self::open(out, build, "temporary", false)?;
        fsutil::register_temp(&w.data_path);
        fsutil::register_temp(&w.journal_path);
        w.temporary = true;
        Ok(w)
    }

    fn new(
        out: &Path,
        data_path: PathBuf,
        journal_path: PathBuf,
        data: File,
        journal: File,
        build: BuildInfo,
    ) -> LibraryWriter {
        LibraryWriter {
            out: out.to_path_buf(),
            data_path,
            journal_path,
            data: BufWriter::with_capacity(1 << 20, data),
            journal: BufWriter::with_capacity(1 << 20, journal),
            fingers_bytes: 0,
            meta: Meta {
                build,
                ..Meta::default()
            },
            segments: Vec::new(),
            sources: HashMap::new(),
            trajectory_frames: 0,
            entry: None,
            pending: Vec::new(),
            temporary: false,
            finished: false,
        }
    }

    /// Continues an interrupted run, or `None` when its work files do not belong together
    /// (the caller starts afresh).
    fn resume(
        out: &Path,
        data_path: &Path,
        journal_path: &Path,
        build: &BuildInfo,
        fingerprint: &str,
        start: &mut Start,
    ) -> Result<Option<LibraryWriter>, LibraryError> {
        let journal = OpenOptions::new()
            .read(true)
            .write(true)
            .open(journal_path)
            .map_err(write_err(journal_path))?;
        if !fsutil::try_lock(&journal).map_err(write_err(journal_path))? {
            return Err(busy(out, journal_path));
        }
        let mut reader = BufReader::with_capacity(1 << 20, &journal);
        let Some(head) = read_record(&mut reader).filter(|r| r.kind == REC_HEADER) else {
            return Ok(None);
        };
        let theirs: String = serde_json::from_slice(&head.json).unwrap_or_default();
        if theirs != fingerprint {
            return Err(invalid(
                out,
                format!(
                    "--resume: the interrupted run in {} was started with other inputs or \
                     settings; run without --resume to start over",
                    journal_path.display()
                ),
            ));
        }
        let data = OpenOptions::new()
            .read(true)
            .write(true)
            .open(data_path)
            .map_err(write_err(data_path))?;
        let data_len = data.metadata().map_err(write_err(data_path))?.len();
        let mut w = LibraryWriter::new(
            out,
            data_path.to_path_buf(),
            journal_path.to_path_buf(),
            data.try_clone().map_err(write_err(data_path))?,
            journal.try_clone().map_err(write_err(journal_path))?,
            build.clone(),
        );
        let mut valid = (REC_HEAD + head.json.len() + head.bin.len() + 8) as u64;
        while let Some(rec) = read_record(&mut reader) {
            // Finger motion the journal speaks for but the file lacks (a crash between the
            // two writes): that record and the rest are redone.
            if rec.kind != REC_FILE || FINGERS_OFFSET + rec.fingers_end > data_len {
                break;
            }
            let size = (REC_HEAD + rec.json.len() + rec.bin.len() + 8) as u64;
            let entry: FileEntry = match serde_json::from_slice(&rec.json) {
                Ok(e) => e,
                Err(_) => break,
            };
            if w.replay(&entry, &rec.bin).is_err() || w.fingers_bytes != rec.fingers_end {
                break;
            }
            valid += size;
            start.resumed.push(entry.record);
        }
        drop(reader);
        // Cut what a crash left half-written, then append after it.
        let io_j = write_err(journal_path);
        journal.set_len(valid).map_err(&io_j)?;
        let io_d = write_err(data_path);
        data.set_len(FINGERS_OFFSET + w.fingers_bytes)
            .map_err(&io_d)?;
        w.journal
            .get_mut()
            .seek(SeekFrom::Start(valid))
            .map_err(&io_j)?;
        w.data
            .get_mut()
            .seek(SeekFrom::Start(FINGERS_OFFSET + w.fingers_bytes))
            .map_err(&io_d)?;
        Ok(Some(w))
    }

    /// Rebuilds the state one journal entry describes (its finger motion is on disk).
    fn replay(&mut self, entry: &FileEntry, bin: &[u8]) -> Result<(), String> {
        let mut at = 0usize;
        for s in &entry.segments {
            let layout = entry.layouts.get(s.layout).ok_or("bad layout index")?;
            let n = (s.end.checked_sub(s.start).ok_or("bad frames")? + 1) as usize;
            let fixed = bin.get(at..at + SEG_FIXED).ok_or("short record")?;
            let f32_at =
                |i: usize| f32::from_le_bytes([fixed[i], fixed[i + 1], fixed[i + 2], fixed[i + 3]]);
            let mut hash = [0u8; 8];
            hash.copy_from_slice(&fixed[40..48]);
            let feats: Vec<f32> = (0..9).map(|k| f32_at(4 + 4 * k)).collect();
            at += SEG_FIXED + n * 28;
            if bin.len() < at {
                return Err("short record".into());
            }
            let source = self.intern_source(entry.record.path.to_string_lossy().as_ref());
            let ids = (
                source,
                self.intern_layout(layout),
                s.label.as_deref().map(|l| intern(&mut self.meta.labels, l)),
            );
            let count = n * layout.joints.len();
            self.push_record(
                ids,
                (s.start, s.end),
                f32_at(0),
                if s.active {
                    Phase::Active
                } else {
                    Phase::Passive
                },
                super::features_from(&feats),
                n,
                (count, u64::from_le_bytes(hash)),
            );
        }
        Ok(())
    }

    fn intern_source(&mut self, name: &str) -> u32 {
        if let Some(&i) = self.sources.get(name) {
            return i;
        }
        let i = self.meta.sources.len() as u32;
        self.meta.sources.push(name.to_string());
        self.sources.insert(name.to_string(), i);
        i
    }

    fn intern_layout(&mut self, layout: &HandLayout) -> u32 {
        match self.meta.layouts.iter().position(|l| l == layout) {
            Some(i) => i as u32,
            None => {
                self.meta.layouts.push(layout.clone());
                (self.meta.layouts.len() - 1) as u32
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn push_record(
        &mut self,
        ids: (u32, u32, Option<u32>),
        frames: (u32, u32),
        fps: f32,
        phase: Phase,
        features: crate::engine::SegmentFeatures,
        n: usize,
        fingers: (usize, u64),
    ) {
        let (source, layout, label) = ids;
        self.segments.push(LibrarySegment {
            source,
            layout,
            side: self.meta.layouts[layout as usize].side,
            start: frames.0,
            end: frames.1,
            fps,
            phase,
            label,
            features,
            trajectory_start: self.trajectory_frames,
            fingers_start: self.fingers_bytes / 16,
            fingers_hash: fingers.1,
        });
        self.trajectory_frames += n as u64;
        self.fingers_bytes += fingers.0 as u64 * 16;
    }

    /// Adds one segment of the current input file with its finger motion (`frames ×
    /// joints` rotations of its layout).
    pub fn add_segment(
        &mut self,
        seg: &NewSegment<'_>,
        fingers: &[Quat],
    ) -> Result<(), LibraryError> {
        let d = &seg.data;
        check_segment(d, seg.layout.joints.len(), fingers.len())
            .map_err(|e| invalid(&self.out, format!("segment of {}: {e}", seg.source)))?;
        let source = self.intern_source(seg.source);
        let layout = self.intern_layout(seg.layout);
        let label = seg.label.map(|l| intern(&mut self.meta.labels, l));
        let bytes: &[u8] = bytemuck::cast_slice(fingers);
        let hash = checksum(bytes);
        self.data
            .write_all(bytes)
            .map_err(write_err(&self.data_path))?;
        let n = d.orientations.len();
        self.push_record(
            (source, layout, label),
            d.frames,
            d.fps,
            d.phase,
            d.features,
            n,
            (fingers.len(), hash),
        );
        // The journal entry of the current file.
        let (entry, bin) = self.entry.get_or_insert_with(|| {
            (
                FileEntry {
                    record: FileRecord {
                        path: PathBuf::new(),
                        outcome: FileOutcome::Used {
                            label: None,
                            hands_without_fingers: Vec::new(),
                        },
                    },
                    layouts: Vec::new(),
                    segments: Vec::new(),
                },
                Vec::new(),
            )
        });
        let li = match entry.layouts.iter().position(|l| l == seg.layout) {
            Some(i) => i,
            None => {
                entry.layouts.push(seg.layout.clone());
                entry.layouts.len() - 1
            }
        };
        entry.segments.push(EntrySegment {
            layout: li,
            label: seg.label.map(str::to_string),
            start: d.frames.0,
            end: d.frames.1,
            active: d.phase == Phase::Active,
        });
        bin.extend_from_slice(&d.fps.to_le_bytes());
        for v in super::features_array(&d.features) {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        bin.extend_from_slice(&hash.to_le_bytes());
        bin.extend_from_slice(bytemuck::cast_slice(d.orientations));
        bin.extend_from_slice(bytemuck::cast_slice(d.positions));
        Ok(())
    }

    /// Ends the current input file (whose segments, if any, were just added) with its
    /// outcome; it is journaled at the next [`Self::commit`].
    pub fn end_file(&mut self, record: FileRecord) -> Result<(), LibraryError> {
        let (mut entry, bin) = self.entry.take().unwrap_or_else(|| {
            (
                FileEntry {
                    record: record.clone(),
                    layouts: Vec::new(),
                    segments: Vec::new(),
                },
                Vec::new(),
            )
        });
        entry.record = record;
        let json = serde_json::to_vec(&entry).map_err(|e| invalid(&self.out, e.to_string()))?;
        self.pending
            .extend_from_slice(&encode(REC_FILE, &json, &bin, self.fingers_bytes));
        Ok(())
    }

    /// Makes the files ended so far durable: finger motion first, then their journal
    /// records, so a journaled file's finger motion is always on disk.
    pub fn commit(&mut self) -> Result<(), LibraryError> {
        let io_d = write_err(&self.data_path);
        self.data.flush().map_err(&io_d)?;
        self.data.get_ref().sync_data().map_err(&io_d)?;
        let io_j = write_err(&self.journal_path);
        self.journal.write_all(&self.pending).map_err(&io_j)?;
        self.journal.flush().map_err(&io_j)?;
        self.journal.get_ref().sync_data().map_err(&io_j)?;
        self.pending.clear();
        Ok(())
    }

    /// Segments so far.
    pub fn segments(&self) -> &[LibrarySegment] {
        &self.segments
    }

    /// Labels so far.
    pub fn labels(&self) -> &[String] {
        &self.meta.labels
    }

    /// Writes the tables, renames the library into place and removes the journal.
    pub fn finish(self) -> Result<(), LibraryError> {
        self.finish_with(|_| Ok(()))
    }

    /// As [`LibraryWriter::finish`], running `before_rename` on the complete library while
    /// it is still the work file (to change it without copying it, e.g. to store the
    /// tuning, see [`super::Library::store_meta_in_place`]). When it fails nothing is
    /// renamed (and the work files of a resumable writer stay for `resume`).
    pub fn finish_with<E: From<LibraryError>>(
        mut self,
        before_rename: impl FnOnce(&Path) -> Result<(), E>,
    ) -> Result<(), E> {
        self.commit()?;
        let io_d = write_err(&self.data_path);
        let mut data = self.data.get_ref().try_clone().map_err(&io_d)?;
        // The finger section's checksum needs its length first: read it back.
        let mut hash = Checksum::new(self.fingers_bytes);
        data.seek(SeekFrom::Start(FINGERS_OFFSET)).map_err(&io_d)?;
        let mut left = self.fingers_bytes;
        let mut buf = vec![0u8; 1 << 22];
        while left > 0 {
            let n = left.min(buf.len() as u64) as usize;
            data.read_exact(&mut buf[..n]).map_err(&io_d)?;
            hash.update(&buf[..n]);
            left -= n as u64;
        }
        drop(buf);
        let mut wrist = JournalWrist {
            path: self.journal_path.clone(),
        };
        write_tail(
            &mut data,
            &self.meta,
            &self.segments,
            &mut wrist,
            (self.fingers_bytes, hash.finish()),
        )
        .map_err(&io_d)?;
        data.sync_all().map_err(&io_d)?;
        drop(data);
        before_rename(&self.data_path)?;
        std::fs::rename(&self.data_path, &self.out).map_err(write_err(&self.out))?;
        let _ = std::fs::remove_file(&self.journal_path);
        fsutil::unregister_temp(&self.data_path);
        fsutil::unregister_temp(&self.journal_path);
        self.finished = true;
        Ok(())
    }

    /// Gives up: removes the work files (nothing is written).
    pub fn abandon(mut self) {
        let _ = std::fs::remove_file(&self.data_path);
        let _ = std::fs::remove_file(&self.journal_path);
        self.finished = true;
    }

    /// The work files (the library being written, and its journal).
    pub fn work_paths(&self) -> (&Path, &Path) {
        (&self.data_path, &self.journal_path)
    }
}

impl Drop for LibraryWriter {
    fn drop(&mut self) {
        if self.temporary && !self.finished {
            let _ = std::fs::remove_file(&self.data_path);
            let _ = std::fs::remove_file(&self.journal_path);
            fsutil::unregister_temp(&self.data_path);
            fsutil::unregister_temp(&self.journal_path);
        }
    }
}

fn busy(out: &Path, journal: &Path) -> LibraryError {
    invalid(
        out,
        format!(
            "another fmgpu process is writing it (it holds the lock on {})",
            journal.display()
        ),
    )
}

/// The wrist trajectories, read back from the journal in segment order.
struct JournalWrist {
    path: PathBuf,
}

impl JournalWrist {
    /// Streams one of the two arrays of every segment (`positions`: the second) into `w`.
    fn each(&self, positions: bool, w: &mut dyn Write) -> io::Result<()> {
        let mut r = BufReader::with_capacity(1 << 20, File::open(&self.path)?);
        let torn = || io::Error::other("the journal changed while the library was written");
        read_record(&mut r).ok_or_else(torn)?;
        while let Some(rec) = read_record(&mut r) {
            let entry: FileEntry = serde_json::from_slice(&rec.json).map_err(io::Error::other)?;
            let mut at = 0usize;
            for s in &entry.segments {
                let n = (s.end - s.start + 1) as usize;
                let o = at + SEG_FIXED;
                let p = o + n * 16;
                let range = if positions { p..p + n * 12 } else { o..p };
                w.write_all(rec.bin.get(range).ok_or_else(torn)?)?;
                at = p + n * 12;
            }
        }
        Ok(())
    }
}

impl WristSource for JournalWrist {
    fn write_orientations(&mut self, w: &mut dyn Write) -> io::Result<()> {
        self.each(false, w)
    }
    fn write_positions(&mut self, w: &mut dyn Write) -> io::Result<()> {
        self.each(true, w)
    }
}
