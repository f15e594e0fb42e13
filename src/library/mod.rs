//! The motion library: every segment of every indexed take (per hand) with its phase,
//! gesture label, features, wrist trajectory and finger motion, and its on-disk form
//! (`.fmlib`, documented in docs/library-format.md).
//!
//! Loading reads everything the estimation needs up front (segment table, wrist
//! trajectories) and leaves the finger motion on disk until a segment is retrieved, so a
//! library of a hundred thousand segments opens in a fraction of a second.
pub mod build;
pub mod merge;
pub mod writer;

use crate::engine::SegmentFeatures;
use crate::fsutil::{AtomicFile, WriteError};
use crate::mocap::hand::HandSide;
use crate::motion::analysis::{AnalysisOptions, HandTake};
use crate::motion::fingers::HandLayout;
use crate::motion::wrist::WristTrajectory;
use crate::motion::{Phase, Role, Segment};
use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// First bytes of every library file.
pub const MAGIC: [u8; 8] = *b"FMGPULIB";
/// Bumped whenever the layout changes; older readers refuse newer files.
pub const VERSION: u32 = 1;

/// One library segment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LibrarySegment {
    /// Index into [`Library::sources`].
    pub source: u32,
    /// Index into [`Library::layouts`]; its side is this segment's hand.
    pub layout: u32,
    pub side: HandSide,
    /// First and last frame (inclusive) in the source take.
    pub start: u32,
    pub end: u32,
    pub fps: f32,
    pub phase: Phase,
    /// Index into [`Library::labels`]; `None` for an unlabelled take.
    pub label: Option<u32>,
    pub features: SegmentFeatures,
    /// First frame of this segment in the packed wrist trajectories.
    pub trajectory_start: u64,
    /// First quaternion of this segment in the packed finger motion.
    pub fingers_start: u64,
    /// FNV-1a of this segment's finger block, checked when it is read.
    pub fingers_hash: u64,
}

impl LibrarySegment {
    pub fn frames(&self) -> usize {
        (self.end - self.start + 1) as usize
    }
}

/// Settings the library was built with; inputs must be analysed the same way.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BuildInfo {
    pub tool_version: String,
    /// How the library's takes were analysed (wrist frame, segmentation): inputs are
    /// analysed the same way.
    pub analysis: AnalysisOptions,
    /// Per hand, the per-frame method's settings tuned on this library (`fmgpu index`).
    #[serde(default)]
    pub frame_tuning: Vec<crate::estimate::tune::FrameTuning>,
}

/// The small, variable-size part of a library, stored as JSON.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Meta {
    sources: Vec<String>,
    labels: Vec<String>,
    layouts: Vec<HandLayout>,
    build: BuildInfo,
}

/// Where the finger motion lives.
#[derive(Debug)]
enum FingerStore {
    Memory(Vec<Quat>),
    /// On disk: the open file and the byte offset of the finger section.
    File {
        file: Mutex<File>,
        path: PathBuf,
        offset: u64,
        quats: u64,
        /// The file's section table (kind, offset, length, checksum).
        sections: Vec<Section>,
    },
}

/// A motion library, in memory or opened from disk.
#[derive(Debug)]
pub struct Library {
    pub sources: Vec<String>,
    pub labels: Vec<String>,
    pub layouts: Vec<HandLayout>,
    pub build: BuildInfo,
    pub segments: Vec<LibrarySegment>,
    orientations: Vec<Quat>,
    positions: Vec<Vec3>,
    fingers: FingerStore,
}

/// One hand of a library take, rebuilt for estimation (see [`Library::hand_take`]).
#[derive(Clone, Debug)]
pub struct LibraryTake {
    /// Frames are counted from the take's first stored frame, `origin`.
    pub take: HandTake,
    pub features: Vec<SegmentFeatures>,
    pub origin: u32,
    /// The library index of each of `take.segments`.
    pub segments: Vec<u32>,
}

/// What went wrong with a library file.
#[derive(Debug, thiserror::Error)]
pub enum LibraryError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: io::Error },
    #[error("{}: not an fmgpu library (bad magic number)", path.display())]
    NotALibrary { path: PathBuf },
    #[error(
        "{}: library format version {found}, this fmgpu reads version {VERSION}; rebuild it with `fmgpu index`",
        path.display()
    )]
    UnsupportedVersion { path: PathBuf, found: u32 },
    #[error("{}: truncated: {what} needs {needed} bytes, the file has {len}", path.display())]
    Truncated {
        path: PathBuf,
        what: &'static str,
        needed: u64,
        len: u64,
    },
    #[error("{}: corrupt: the checksum of the {section} does not match", path.display())]
    Corrupt { path: PathBuf, section: String },
    #[error("{}: invalid library: {detail}", path.display())]
    Invalid { path: PathBuf, detail: String },
    /// An operation on the library's file, asked of a library that has none.
    #[error("this library was built in memory and has no file: {what} (save it first)")]
    NoFile { what: &'static str },
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// Section kinds, in file order.
const SECTION_META: u32 = 1;
const SECTION_SEGMENTS: u32 = 2;
const SECTION_ORIENTATIONS: u32 = 3;
const SECTION_POSITIONS: u32 = 4;
const SECTION_FINGERS: u32 = 5;
const SECTION_NAMES: [(u32, &str); 5] = [
    (SECTION_META, "metadata"),
    (SECTION_SEGMENTS, "segment table"),
    (SECTION_ORIENTATIONS, "wrist orientations"),
    (SECTION_POSITIONS, "wrist positions"),
    (SECTION_FINGERS, "finger motion"),
];

/// A section table entry: kind, offset, length, checksum.
type Section = (u32, u64, u64, u64);

/// Header: magic, version, section count, total length, header checksum.
const HEADER_LEN: usize = 8 + 4 + 4 + 8 + 8;
/// Section table entry: kind, reserved, offset, length, checksum.
const ENTRY_LEN: usize = 4 + 4 + 8 + 8 + 8;

/// The on-disk segment record (little-endian, 112 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct SegmentRecord {
    source: u32,
    layout: u32,
    side: u32,
    phase: u32,
    label: u32,
    start: u32,
    end: u32,
    fps: f32,
    /// distance, orientation xyzw, speed, angular speed, acceleration, angular acceleration.
    features: [f32; 9],
    _pad: u32,
    trajectory_start: u64,
    fingers_start: u64,
    fingers_hash: u64,
}

const NO_LABEL: u32 = u32::MAX;

/// FNV-1a over little-endian 64-bit words (a trailing partial word zero-padded): a fast
/// check against corruption and truncation, not a cryptographic hash.
pub fn checksum(bytes: &[u8]) -> u64 {
    let mut c = Checksum::new(bytes.len() as u64);
    c.update(bytes);
    c.finish()
}

/// [`checksum`] computed piece by piece, for data too large to hold at once (the finger
/// motion of a streamed library). The total length must be known first (it seeds the
/// hash); every piece but the last must be a whole number of 8-byte words.
pub struct Checksum {
    h: u64,
    tail: Vec<u8>,
}

impl Checksum {
    const PRIME: u64 = 0x0000_0100_0000_01B3;

    pub fn new(total_len: u64) -> Checksum {
        Checksum {
            h: 0xcbf2_9ce4_8422_2325 ^ total_len,
            tail: Vec::new(),
        }
    }

    pub fn update(&mut self, bytes: &[u8]) {
        debug_assert!(self.tail.is_empty(), "only the last piece may be ragged");
        let mut chunks = bytes.chunks_exact(8);
        for c in &mut chunks {
            let w = u64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]);
            self.h = (self.h ^ w).wrapping_mul(Self::PRIME);
        }
        self.tail.extend_from_slice(chunks.remainder());
    }

    pub fn finish(self) -> u64 {
        let mut h = self.h;
        if !self.tail.is_empty() {
            let mut last = [0u8; 8];
            last[..self.tail.len()].copy_from_slice(&self.tail);
            h = (h ^ u64::from_le_bytes(last)).wrapping_mul(Self::PRIME);
        }
        h
    }
}

/// Where the finger motion starts: right after the header and the section table, so a
/// streamed library can write it as segments come and the tables once at the end.
pub const FINGERS_OFFSET: u64 = (HEADER_LEN + ENTRY_LEN * 5).div_ceil(16) as u64 * 16;

/// A segment's own data: its frames in the source take, rate, phase, features and wrist
/// trajectory (one orientation and one position per frame).
#[derive(Clone, Copy, Debug)]
pub struct SegmentData<'a> {
    /// First and last frame (inclusive) in the source take.
    pub frames: (u32, u32),
    pub fps: f32,
    pub phase: Phase,
    pub features: SegmentFeatures,
    pub orientations: &'a [Quat],
    pub positions: &'a [Vec3],
}

/// One segment as a builder adds it: its source file, label and hand layout by value (the
/// library interns them) and its data.
#[derive(Clone, Copy, Debug)]
pub struct NewSegment<'a> {
    pub source: &'a str,
    pub label: Option<&'a str>,
    pub layout: &'a HandLayout,
    pub data: SegmentData<'a>,
}

impl Library {
    /// An empty library.
    pub fn new(build: BuildInfo) -> Library {
        Library {
            sources: Vec::new(),
            labels: Vec::new(),
            layouts: Vec::new(),
            build,
            segments: Vec::new(),
            orientations: Vec::new(),
            positions: Vec::new(),
            fingers: FingerStore::Memory(Vec::new()),
        }
    }

    /// Index of a source file name, added if new.
    pub fn intern_source(&mut self, name: &str) -> u32 {
        intern(&mut self.sources, name)
    }

    /// Index of a gesture label, added if new.
    pub fn intern_label(&mut self, label: &str) -> u32 {
        intern(&mut self.labels, label)
    }

    /// Index of a hand layout, added if no equal one exists.
    pub fn intern_layout(&mut self, layout: &HandLayout) -> u32 {
        match self.layouts.iter().position(|l| l == layout) {
            Some(i) => i as u32,
            None => {
                self.layouts.push(layout.clone());
                (self.layouts.len() - 1) as u32
            }
        }
    }

    /// Appends a segment with its wrist trajectory and finger motion (`frames × joints`
    /// quaternions of its layout). Only for in-memory libraries.
    #[allow(clippy::too_many_arguments)]
    pub fn push_segment(
        &mut self,
        source: u32,
        layout: u32,
        frames: (u32, u32),
        fps: f32,
        phase: Phase,
        label: Option<u32>,
        features: SegmentFeatures,
        orientations: &[Quat],
        positions: &[Vec3],
        fingers: &[Quat],
    ) -> Result<(), String> {
        let FingerStore::Memory(store) = &self.fingers else {
            return Err("segments can only be added to a library built in memory".into());
        };
        let start = store.len() as u64;
        let seg = SegmentData {
            frames,
            fps,
            phase,
            features,
            orientations,
            positions,
        };
        let hash = checksum(bytemuck::cast_slice(fingers));
        self.append_record((source, layout, label), &seg, (start, fingers.len(), hash))?;
        if let FingerStore::Memory(store) = &mut self.fingers {
            store.extend_from_slice(fingers);
        }
        Ok(())
    }

    /// Checks a segment's sizes and appends its record and wrist trajectory; its finger
    /// motion (`fingers` = (first quaternion, count, checksum)) is the caller's to store.
    fn append_record(
        &mut self,
        ids: (u32, u32, Option<u32>),
        seg: &SegmentData<'_>,
        fingers: (u64, usize, u64),
    ) -> Result<(), String> {
        let (source, layout, label) = ids;
        let layout_ref = self
            .layouts
            .get(layout as usize)
            .ok_or("unknown hand layout")?;
        let side = layout_ref.side;
        check_segment(seg, layout_ref.joints.len(), fingers.1)?;
        self.segments.push(LibrarySegment {
            source,
            layout,
            side,
            start: seg.frames.0,
            end: seg.frames.1,
            fps: seg.fps,
            phase: seg.phase,
            label,
            features: seg.features,
            trajectory_start: self.orientations.len() as u64,
            fingers_start: fingers.0,
            fingers_hash: fingers.2,
        });
        self.orientations.extend_from_slice(seg.orientations);
        self.positions.extend_from_slice(seg.positions);
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.segments.len()
    }

    pub fn is_empty(&self) -> bool {
        self.segments.is_empty()
    }

    /// Where a segment sits in its take: found from the segments of the same take and hand
    /// stored next to it, sharing its boundary frames (the builder stores a take's
    /// segments in order).
    pub fn role(&self, segment: usize) -> Role {
        let before = self.adjacent(segment, false).is_some();
        let after = self.adjacent(segment, true).is_some();
        match (before, after) {
            (false, false) => Role::Only,
            (false, true) => Role::First,
            (true, true) => Role::Middle,
            (true, false) => Role::Last,
        }
    }

    /// The segment of the same take and hand right after (`after`) or before this one.
    pub fn adjacent(&self, segment: usize, after: bool) -> Option<usize> {
        let joins = |a: &LibrarySegment, b: &LibrarySegment| {
            a.source == b.source && a.side == b.side && a.end == b.start
        };
        let s = self.segments.get(segment)?;
        if after {
            let n = self.segments.get(segment + 1)?;
            joins(s, n).then_some(segment + 1)
        } else {
            let p = segment.checked_sub(1)?;
            joins(&self.segments[p], s).then_some(p)
        }
    }

    /// The segments of one take and hand (library indices, in take order).
    pub fn take_segments(&self, source: u32, side: HandSide) -> Vec<u32> {
        let mut segs: Vec<u32> = (0..self.segments.len() as u32)
            .filter(|&i| {
                let s = &self.segments[i as usize];
                s.source == source && s.side == side
            })
            .collect();
        segs.sort_by_key(|&i| self.segments[i as usize].start);
        segs
    }

    /// One hand of a library take as the analysis of its file gave it: the wrist trajectory
    /// rebuilt from its segments (which share their boundary frames), the segments and
    /// their stored features — what estimating the original file would see, without
    /// reading it again. `None` when the take has no segment of that hand. Cross-validation
    /// estimates held-out takes this way.
    pub fn hand_take(&self, source: u32, side: HandSide) -> Option<LibraryTake> {
        self.segments_take(&self.take_segments(source, side))
    }

    /// As [`Library::hand_take`], for consecutive segments of one take and hand (a part of
    /// a take, estimated as a take of its own).
    pub fn segments_take(&self, segments: &[u32]) -> Option<LibraryTake> {
        let segments = segments.to_vec();
        let side = self.segments.get(*segments.first()? as usize)?.side;
        let first = *segments.first()? as usize;
        let last = *segments.last()? as usize;
        let (origin, end) = (self.segments[first].start, self.segments[last].end);
        let frames = (end - origin + 1) as usize;
        let mut positions = vec![Vec3::ZERO; frames];
        let mut rotations = vec![Quat::IDENTITY; frames];
        let mut cuts = Vec::with_capacity(segments.len());
        for &i in &segments {
            let s = &self.segments[i as usize];
            let at = (s.start - origin) as usize;
            positions[at..at + s.frames()].copy_from_slice(self.positions(i as usize));
            rotations[at..at + s.frames()].copy_from_slice(self.orientations(i as usize));
            cuts.push(Segment {
                start: at,
                end: at + s.frames() - 1,
                phase: s.phase,
            });
        }
        Some(LibraryTake {
            take: HandTake {
                side,
                wrist: WristTrajectory {
                    positions,
                    rotations,
                    fps: self.segments[first].fps,
                    scale: 1.0,
                },
                segments: cuts,
                fingers: None,
            },
            features: segments
                .iter()
                .map(|&i| self.segments[i as usize].features)
                .collect(),
            origin,
            segments,
        })
    }

    /// The layout a hand is worked in (synthesis, per-frame estimation): the one most of
    /// that side's segments use; other rigs' finger motion is retargeted to it.
    pub fn working_layout(&self, side: HandSide) -> Option<&HandLayout> {
        let mut counts = vec![0usize; self.layouts.len()];
        for s in self.segments.iter().filter(|s| s.side == side) {
            counts[s.layout as usize] += 1;
        }
        let (best, &n) = counts
            .iter()
            .enumerate()
            .max_by_key(|&(i, &c)| (c, usize::MAX - i))?;
        (n > 0).then(|| &self.layouts[best])
    }

    /// The label name of a segment, if it has one.
    pub fn label_of(&self, segment: usize) -> Option<&str> {
        let l = self.segments.get(segment)?.label?;
        self.labels.get(l as usize).map(String::as_str)
    }

    /// Wrist orientations of a segment (one per frame).
    pub fn orientations(&self, segment: usize) -> &[Quat] {
        let s = &self.segments[segment];
        let a = s.trajectory_start as usize;
        &self.orientations[a..a + s.frames()]
    }

    /// Wrist positions of a segment (one per frame).
    pub fn positions(&self, segment: usize) -> &[Vec3] {
        let s = &self.segments[segment];
        let a = s.trajectory_start as usize;
        &self.positions[a..a + s.frames()]
    }

    /// The finger motion of a segment: `frames × joints` local rotations in its layout's
    /// joint order. Read from disk (and checked) for an opened library.
    pub fn fingers(&self, segment: usize) -> Result<Cow<'_, [Quat]>, LibraryError> {
        let s = &self.segments[segment];
        let joints = self.layouts[s.layout as usize].joints.len();
        let count = s.frames() * joints;
        match &self.fingers {
            FingerStore::Memory(v) => {
                let a = s.fingers_start as usize;
                Ok(Cow::Borrowed(&v[a..a + count]))
            }
            FingerStore::File {
                file,
                path,
                offset,
                quats,
                ..
            } => {
                if s.fingers_start + count as u64 > *quats {
                    return Err(LibraryError::Invalid {
                        path: path.clone(),
                        detail: format!("segment {segment} points past the finger motion"),
                    });
                }
                let mut out = vec![Quat::IDENTITY; count];
                {
                    let io_err = |source| LibraryError::Io {
                        path: path.clone(),
                        source,
                    };
                    let mut f = file.lock().unwrap_or_else(|p| p.into_inner());
                    f.seek(SeekFrom::Start(offset + s.fingers_start * 16))
                        .map_err(io_err)?;
                    f.read_exact(bytemuck::cast_slice_mut(&mut out))
                        .map_err(io_err)?;
                }
                if checksum(bytemuck::cast_slice(&out)) != s.fingers_hash {
                    return Err(LibraryError::Corrupt {
                        path: path.clone(),
                        section: format!("finger motion of segment {segment}"),
                    });
                }
                Ok(Cow::Owned(out))
            }
        }
    }

    fn meta(&self) -> Meta {
        Meta {
            sources: self.sources.clone(),
            labels: self.labels.clone(),
            layouts: self.layouts.clone(),
            build: self.build.clone(),
        }
    }

    /// Writes the library atomically, in the layout [`writer::LibraryWriter`] streams. A
    /// library opened from a file copies its finger section from there (so a library can
    /// be saved over the file it was opened from, e.g. with new build settings).
    pub fn save(&self, path: &Path) -> Result<(), LibraryError> {
        let mut out = AtomicFile::create(path)?;
        let written = (|| {
            let mut w = io::BufWriter::new(out.file().try_clone()?);
            w.write_all(&[0u8; FINGERS_OFFSET as usize])?;
            let fingers = match &self.fingers {
                FingerStore::Memory(fingers) => {
                    let bytes: &[u8] = bytemuck::cast_slice(fingers);
                    w.write_all(bytes)?;
                    (bytes.len() as u64, checksum(bytes))
                }
                FingerStore::File {
                    file,
                    offset,
                    quats,
                    ..
                } => {
                    let mut file = file.lock().unwrap_or_else(|p| p.into_inner());
                    file.seek(io::SeekFrom::Start(*offset))?;
                    let len = quats * std::mem::size_of::<Quat>() as u64;
                    let mut sum = Checksum::new(len);
                    let mut left = len;
                    let mut buf = vec![0u8; 1 << 20];
                    while left > 0 {
                        let n = left.min(buf.len() as u64) as usize;
                        file.read_exact(&mut buf[..n])?;
                        sum.update(&buf[..n]);
                        w.write_all(&buf[..n])?;
                        left -= n as u64;
                    }
                    (len, sum.finish())
                }
            };
            w.flush()?;
            let meta = self.meta();
            let mut wrist = MemoryWrist(self);
            write_tail(out.file(), &meta, &self.segments, &mut wrist, fingers)
        })();
        written.map_err(|source| {
            LibraryError::Write(WriteError {
                path: path.to_path_buf(),
                source,
            })
        })?;
        out.commit()?;
        Ok(())
    }

    /// Rewrites the metadata (sources, labels, layouts, build settings such as the
    /// tuning) of the file this library was opened from, in place: the section after the
    /// others, so nothing else is copied or rewritten (a file of an older layout gets all
    /// its tables rewritten). Not atomic, so only for a file that is not in place yet (a
    /// [`writer::LibraryWriter`]'s work file before its rename).
    pub fn store_meta_in_place(&self) -> Result<(), LibraryError> {
        let FingerStore::File {
            path,
            quats,
            sections,
            ..
        } = &self.fingers
        else {
            return Err(LibraryError::NoFile {
                what: "its metadata cannot be stored in place",
            });
        };
        let write_err = |source| {
            LibraryError::Write(WriteError {
                path: path.clone(),
                source,
            })
        };
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(write_err)?;
        let meta_at = sections.iter().position(|e| e.0 == SECTION_META);
        let end = sections.iter().map(|e| e.1 + e.2).max().unwrap_or(0);
        let written = match meta_at {
            Some(m) if sections[m].1 + sections[m].2 == end => (|| {
                let meta = serde_json::to_vec(&self.meta()).map_err(io::Error::other)?;
                let start = sections[m].1;
                file.seek(SeekFrom::Start(start))?;
                file.write_all(&meta)?;
                let total = start + meta.len() as u64;
                file.set_len(total)?;
                let mut entries = sections.clone();
                entries[m] = (SECTION_META, start, meta.len() as u64, checksum(&meta));
                write_header(&mut file, entries, total)
            })(),
            _ => {
                let fingers = sections
                    .iter()
                    .find(|e| e.0 == SECTION_FINGERS)
                    .map_or((quats * 16, 0), |e| (e.2, e.3));
                write_tail(
                    &mut file,
                    &self.meta(),
                    &self.segments,
                    &mut MemoryWrist(self),
                    fingers,
                )
            }
        };
        written.and_then(|()| file.sync_all()).map_err(write_err)
    }

    /// Opens a library file: checks magic, version, length and checksums, and reads all
    /// but the finger motion.
    pub fn load(path: &Path) -> Result<Library, LibraryError> {
        let p = || path.to_path_buf();
        let io_err = |source| LibraryError::Io { path: p(), source };
        if cfg!(target_endian = "big") {
            return Err(LibraryError::Invalid {
                path: p(),
                detail: "library files are little-endian; this machine is not".into(),
            });
        }
        let mut file = File::open(path).map_err(io_err)?;
        let len = file.metadata().map_err(io_err)?.len();
        // The magic number first: a file that is not a library at all should say so, not
        // that it is a truncated one.
        let mut header = [0u8; HEADER_LEN];
        let mut magic = [0u8; 8];
        if len < 8 || file.read_exact(&mut magic).is_err() || magic != MAGIC {
            return Err(LibraryError::NotALibrary { path: p() });
        }
        header[..8].copy_from_slice(&magic);
        if len < HEADER_LEN as u64 {
            return Err(LibraryError::Truncated {
                path: p(),
                what: "the header",
                needed: HEADER_LEN as u64,
                len,
            });
        }
        read_fully(&mut file, &mut header[8..], len, "the header", path)?;
        let u32_at = |b: &[u8], i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let u64_at = |b: &[u8], i: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[i..i + 8]);
            u64::from_le_bytes(a)
        };
        let version = u32_at(&header, 8);
        if version != VERSION {
            return Err(LibraryError::UnsupportedVersion {
                path: p(),
                found: version,
            });
        }
        let n_sections = u32_at(&header, 12) as usize;
        let total = u64_at(&header, 16);
        if n_sections != SECTION_NAMES.len() {
            return Err(LibraryError::Invalid {
                path: p(),
                detail: format!("{n_sections} sections, expected {}", SECTION_NAMES.len()),
            });
        }
        if len < total {
            return Err(LibraryError::Truncated {
                path: p(),
                what: "the whole library",
                needed: total,
                len,
            });
        }
        let mut table = vec![0u8; n_sections * ENTRY_LEN];
        read_fully(&mut file, &mut table, len, "the section table", path)?;
        let mut header_and_table = header[..24].to_vec();
        header_and_table.extend_from_slice(&table);
        if checksum(&header_and_table) != u64_at(&header, 24) {
            return Err(LibraryError::Corrupt {
                path: p(),
                section: "header".into(),
            });
        }
        let mut entries = Vec::with_capacity(n_sections);
        for (k, &(kind, name)) in SECTION_NAMES.iter().enumerate() {
            let e = &table[k * ENTRY_LEN..(k + 1) * ENTRY_LEN];
            let (offset, length, hash) = (u64_at(e, 8), u64_at(e, 16), u64_at(e, 24));
            if u32_at(e, 0) != kind || offset.checked_add(length).is_none_or(|end| end > total) {
                return Err(LibraryError::Invalid {
                    path: p(),
                    detail: format!("bad section table entry for the {name}"),
                });
            }
            entries.push((offset, length, hash, name, kind));
        }
        let read_section = |file: &mut File, k: usize| -> Result<Vec<u8>, LibraryError> {
            let (offset, length, hash, name, _) = entries[k];
            file.seek(SeekFrom::Start(offset)).map_err(io_err)?;
            let mut buf = vec![0u8; length as usize];
            read_fully(file, &mut buf, len, name, path)?;
            if checksum(&buf) != hash {
                return Err(LibraryError::Corrupt {
                    path: p(),
                    section: name.into(),
                });
            }
            Ok(buf)
        };
        let meta: Meta = serde_json::from_slice(&read_section(&mut file, 0)?).map_err(|e| {
            LibraryError::Invalid {
                path: p(),
                detail: format!("metadata: {e}"),
            }
        })?;
        let records: Vec<SegmentRecord> =
            pod_vec(&read_section(&mut file, 1)?, path, "segment table")?;
        let orientations: Vec<Quat> =
            pod_vec(&read_section(&mut file, 2)?, path, "wrist orientations")?;
        let positions: Vec<Vec3> = pod_vec(&read_section(&mut file, 3)?, path, "wrist positions")?;
        let (f_offset, f_length, _, _, _) = entries[4];
        if !f_length.is_multiple_of(16) {
            return Err(LibraryError::Invalid {
                path: p(),
                detail: "finger motion is not a whole number of quaternions".into(),
            });
        }
        let mut segments = Vec::with_capacity(records.len());
        for (i, r) in records.iter().enumerate() {
            let s = from_record(r, &meta, i)
                .map_err(|detail| LibraryError::Invalid { path: p(), detail })?;
            if s.trajectory_start + s.frames() as u64
                > orientations.len().min(positions.len()) as u64
            {
                return Err(LibraryError::Invalid {
                    path: p(),
                    detail: format!("segment {i} points past the wrist trajectories"),
                });
            }
            segments.push(s);
        }
        Ok(Library {
            sources: meta.sources,
            labels: meta.labels,
            layouts: meta.layouts,
            build: meta.build,
            segments,
            orientations,
            positions,
            fingers: FingerStore::File {
                file: Mutex::new(file),
                path: p(),
                offset: f_offset,
                quats: f_length / 16,
                sections: entries.iter().map(|e| (e.4, e.0, e.1, e.2)).collect(),
            },
        })
    }
}

/// Checks that a segment's trajectory and finger motion fit its frames (and a layout of
/// `joints` finger joints).
fn check_segment(seg: &SegmentData<'_>, joints: usize, finger_count: usize) -> Result<(), String> {
    let (start, end) = seg.frames;
    let n = (end
        .checked_sub(start)
        .ok_or("segment ends before it starts")?
        + 1) as usize;
    if seg.orientations.len() != n || seg.positions.len() != n {
        return Err(format!(
            "{n} frames but {} orientations and {} positions",
            seg.orientations.len(),
            seg.positions.len()
        ));
    }
    if finger_count != n * joints {
        return Err(format!(
            "{finger_count} finger rotations for {n} frames of {joints} joints"
        ));
    }
    Ok(())
}

fn intern(names: &mut Vec<String>, name: &str) -> u32 {
    match names.iter().position(|n| n == name) {
        Some(i) => i as u32,
        None => {
            names.push(name.to_string());
            (names.len() - 1) as u32
        }
    }
}

/// The nine stored feature values: distance, mean orientation x, y, z, w, mean speed,
/// angular speed, acceleration and angular acceleration.
fn features_array(f: &SegmentFeatures) -> [f32; 9] {
    let o = f.mean_orientation;
    [
        f.distance,
        o.x,
        o.y,
        o.z,
        o.w,
        f.mean_speed,
        f.mean_angular_speed,
        f.mean_acceleration,
        f.mean_angular_acceleration,
    ]
}

/// The inverse of [`features_array`] (`f` holds at least nine values).
fn features_from(f: &[f32]) -> SegmentFeatures {
    SegmentFeatures {
        distance: f[0],
        mean_orientation: Quat::from_xyzw(f[1], f[2], f[3], f[4]),
        mean_speed: f[5],
        mean_angular_speed: f[6],
        mean_acceleration: f[7],
        mean_angular_acceleration: f[8],
    }
}

fn to_record(s: &LibrarySegment) -> SegmentRecord {
    let f = &s.features;
    SegmentRecord {
        source: s.source,
        layout: s.layout,
        side: match s.side {
            HandSide::Left => 0,
            HandSide::Right => 1,
        },
        phase: match s.phase {
            Phase::Passive => 0,
            Phase::Active => 1,
        },
        label: s.label.unwrap_or(NO_LABEL),
        start: s.start,
        end: s.end,
        fps: s.fps,
        features: features_array(f),
        _pad: 0,
        trajectory_start: s.trajectory_start,
        fingers_start: s.fingers_start,
        fingers_hash: s.fingers_hash,
    }
}

fn from_record(r: &SegmentRecord, meta: &Meta, i: usize) -> Result<LibrarySegment, String> {
    let side = match r.side {
        0 => HandSide::Left,
        1 => HandSide::Right,
        x => return Err(format!("segment {i} has hand side code {x}")),
    };
    let phase = match r.phase {
        0 => Phase::Passive,
        1 => Phase::Active,
        x => return Err(format!("segment {i} has phase code {x}")),
    };
    let layout = meta
        .layouts
        .get(r.layout as usize)
        .ok_or_else(|| format!("segment {i} names hand layout {}", r.layout))?;
    if layout.side != side {
        return Err(format!(
            "segment {i} is a {side} hand with a {} layout",
            layout.side
        ));
    }
    if r.source as usize >= meta.sources.len() {
        return Err(format!("segment {i} names source {}", r.source));
    }
    let label = match r.label {
        NO_LABEL => None,
        l if (l as usize) < meta.labels.len() => Some(l),
        l => return Err(format!("segment {i} names label {l}")),
    };
    if r.end < r.start || !(r.fps.is_finite() && r.fps > 0.0) {
        return Err(format!(
            "segment {i} has frames {}..={} at {} fps",
            r.start, r.end, r.fps
        ));
    }
    let f = r.features;
    if f.iter().any(|v| !v.is_finite()) {
        return Err(format!("segment {i} has non-finite features"));
    }
    Ok(LibrarySegment {
        source: r.source,
        layout: r.layout,
        side,
        start: r.start,
        end: r.end,
        fps: r.fps,
        phase,
        label,
        features: features_from(&f),
        trajectory_start: r.trajectory_start,
        fingers_start: r.fingers_start,
        fingers_hash: r.fingers_hash,
    })
}

/// Where [`write_tail`] gets the wrist trajectories: every segment's orientations (then,
/// in a second call, positions) in segment order, as little-endian bytes.
trait WristSource {
    fn write_orientations(&mut self, w: &mut dyn Write) -> io::Result<()>;
    fn write_positions(&mut self, w: &mut dyn Write) -> io::Result<()>;
}

struct MemoryWrist<'a>(&'a Library);

impl WristSource for MemoryWrist<'_> {
    fn write_orientations(&mut self, w: &mut dyn Write) -> io::Result<()> {
        w.write_all(bytemuck::cast_slice(&self.0.orientations))
    }
    fn write_positions(&mut self, w: &mut dyn Write) -> io::Result<()> {
        w.write_all(bytemuck::cast_slice(&self.0.positions))
    }
}

/// A writer that hashes what passes through it ([`Checksum`] of a known total length).
struct Hashing<'a> {
    inner: &'a mut dyn Write,
    hash: Checksum,
    buf: Vec<u8>,
    written: u64,
}

impl Write for Hashing<'_> {
    fn write(&mut self, bytes: &[u8]) -> io::Result<usize> {
        // Whole words go to the hash at once; a ragged end waits for the next write.
        self.buf.extend_from_slice(bytes);
        let whole = self.buf.len() / 8 * 8;
        self.hash.update(&self.buf[..whole]);
        self.buf.drain(..whole);
        self.inner.write_all(bytes)?;
        self.written += bytes.len() as u64;
        Ok(bytes.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

/// Writes everything but the finger motion into `file`, whose finger motion
/// (`fingers` = (bytes, checksum)) is already in place at [`FINGERS_OFFSET`]: the other
/// sections after it, then the header and the section table at the start. Every library
/// file, saved from memory or streamed, is laid out this way.
fn write_tail(
    file: &mut File,
    meta: &Meta,
    segments: &[LibrarySegment],
    wrist: &mut dyn WristSource,
    fingers: (u64, u64),
) -> io::Result<()> {
    let (fingers_len, fingers_hash) = fingers;
    let meta = serde_json::to_vec(meta).map_err(io::Error::other)?;
    let records: Vec<SegmentRecord> = segments.iter().map(to_record).collect();
    let frames: u64 = segments.iter().map(|s| s.frames() as u64).sum();
    let align = |x: u64| x.div_ceil(16) * 16;
    let mut entries = Vec::with_capacity(5);
    let mut at = FINGERS_OFFSET + fingers_len;
    file.seek(SeekFrom::Start(at))?;
    let mut w = io::BufWriter::with_capacity(1 << 20, &mut *file);
    // The metadata last, so that it can be rewritten alone (`store_meta_in_place`).
    let sections: [(u32, u64); 4] = [
        (
            SECTION_SEGMENTS,
            (records.len() * std::mem::size_of::<SegmentRecord>()) as u64,
        ),
        (SECTION_ORIENTATIONS, frames * 16),
        (SECTION_POSITIONS, frames * 12),
        (SECTION_META, meta.len() as u64),
    ];
    for (kind, len) in sections {
        let start = align(at);
        w.write_all(&vec![0u8; (start - at) as usize])?;
        let mut h = Hashing {
            inner: &mut w,
            hash: Checksum::new(len),
            buf: Vec::new(),
            written: 0,
        };
        match kind {
            SECTION_META => h.write_all(&meta)?,
            SECTION_SEGMENTS => h.write_all(bytemuck::cast_slice(&records))?,
            SECTION_ORIENTATIONS => wrist.write_orientations(&mut h)?,
            _ => wrist.write_positions(&mut h)?,
        }
        if h.written != len {
            return Err(io::Error::other(format!(
                "section {kind}: {} bytes written, {len} expected",
                h.written
            )));
        }
        let mut hash = h.hash;
        hash.update(&h.buf);
        entries.push((kind, start, len, hash.finish()));
        at = start + len;
    }
    w.flush()?;
    drop(w);
    entries.push((SECTION_FINGERS, FINGERS_OFFSET, fingers_len, fingers_hash));
    file.set_len(at)?;
    write_header(file, entries, at)
}

/// Writes the header and the section table for `entries` (kind, offset, length, checksum)
/// of a library `total` bytes long.
fn write_header(file: &mut File, mut entries: Vec<Section>, total: u64) -> io::Result<()> {
    // The table lists the sections in kind order, wherever they lie.
    entries.sort_by_key(|e| e.0);
    let mut table = Vec::with_capacity(ENTRY_LEN * entries.len());
    for (kind, offset, len, hash) in &entries {
        table.extend_from_slice(&kind.to_le_bytes());
        table.extend_from_slice(&0u32.to_le_bytes());
        table.extend_from_slice(&offset.to_le_bytes());
        table.extend_from_slice(&len.to_le_bytes());
        table.extend_from_slice(&hash.to_le_bytes());
    }
    let mut header = Vec::with_capacity(HEADER_LEN);
    header.extend_from_slice(&MAGIC);
    header.extend_from_slice(&VERSION.to_le_bytes());
    header.extend_from_slice(&(entries.len() as u32).to_le_bytes());
    header.extend_from_slice(&total.to_le_bytes());
    let mut hashed = header.clone();
    hashed.extend_from_slice(&table);
    header.extend_from_slice(&checksum(&hashed).to_le_bytes());
    file.seek(SeekFrom::Start(0))?;
    file.write_all(&header)?;
    file.write_all(&table)?;
    Ok(())
}

fn read_fully(
    file: &mut File,
    buf: &mut [u8],
    len: u64,
    what: &'static str,
    path: &Path,
) -> Result<(), LibraryError> {
    file.read_exact(buf).map_err(|e| match e.kind() {
        io::ErrorKind::UnexpectedEof => LibraryError::Truncated {
            path: path.to_path_buf(),
            what,
            needed: buf.len() as u64,
            len,
        },
        _ => LibraryError::Io {
            path: path.to_path_buf(),
            source: e,
        },
    })
}

/// Copies bytes into a vector of `T` (the buffer may not be aligned for `T`).
fn pod_vec<T: bytemuck::Pod>(
    bytes: &[u8],
    path: &Path,
    what: &str,
) -> Result<Vec<T>, LibraryError> {
    let size = std::mem::size_of::<T>();
    if !bytes.len().is_multiple_of(size) {
        return Err(LibraryError::Invalid {
            path: path.to_path_buf(),
            detail: format!("the {what} is not a whole number of records"),
        });
    }
    let mut out = vec![T::zeroed(); bytes.len() / size];
    bytemuck::cast_slice_mut::<T, u8>(&mut out).copy_from_slice(bytes);
    Ok(out)
}
