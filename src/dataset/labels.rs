//! The labels manifest of a gesture dataset (`labels.json`): per file its type or style, the
//! ground-truth gesture phases of each hand, the designed wrist-speed maxima and the
//! segmentation they imply; plus the two-column `labels.csv` that indexing reads.
//!
//! Frame ranges are half-open, `[start, end)`, at the file's own frame rate.
use crate::fsutil::{atomic_write, WriteError};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The manifest's `format` field.
pub const FORMAT: &str = "fmgpu-labels";
/// The manifest version this code reads and writes.
pub const VERSION: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum LabelsError {
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: not a labels manifest: {source}", path.display())]
    Parse {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{context}: {message}")]
    Invalid { context: String, message: String },
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error("labels.csv line {line}: {message}")]
    Csv { line: usize, message: String },
}

/// A gesture phase (McNeill 1992, Kendon 2004).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Not gesturing: at full rest, or at a partial rest ("home") between gestures.
    Rest,
    Preparation,
    PreStrokeHold,
    Stroke,
    PostStrokeHold,
    Retraction,
}

/// What a designed wrist-speed maximum is the peak of.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PeakKind {
    Preparation,
    ExtraStroke,
    Retraction,
}

/// The paper's segment phase: between two maxima of one gesture it is active.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SegmentPhase {
    Active,
    Passive,
}

/// The hands are the crate's own (serialised `left` / `right`).
pub use crate::mocap::hand::HandSide;

/// The wrist joint's name in the HumanIK naming the generator uses.
pub fn wrist_joint(side: HandSide) -> &'static str {
    match side {
        HandSide::Left => "LeftHand",
        HandSide::Right => "RightHand",
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TakeKind {
    /// One gesture: rest, the gesture's phases, rest.
    Gesture,
    /// A long take chaining gestures in a style.
    Freeform,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    pub generator: GeneratorInfo,
    /// Units and conventions, spelled out for a reader of the JSON.
    pub conventions: String,
    /// The speed-maxima segmentation the expected segments were checked against.
    pub segmentation: SegmentationReference,
    pub files: Vec<FileLabels>,
}

/// How the dataset was made: `fmgpu gen-dataset --seed S --reps R --freeform N --fps F`
/// (and `--preset hard --types T`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeneratorInfo {
    pub seed: u64,
    pub reps: usize,
    pub freeform: usize,
    pub fps: f64,
    /// `hard`, or absent for the paper-like preset (whose manifests predate the field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// The hard preset's number of gesture types.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub types: Option<usize>,
}

/// A speed-maxima segmentation that finds exactly each hand's `peaks`: wrist speed from
/// finite differences of the wrist's world position, Gaussian-smoothed, local maxima kept
/// when their prominence reaches `max(min_prominence_ratio × the hand's peak speed,
/// min_prominence_cm_s)`, and maxima closer than `min_spacing_s` merged (the higher wins).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SegmentationReference {
    pub smoothing_sigma_frames: f64,
    pub min_prominence_ratio: f64,
    pub min_prominence_cm_s: f64,
    pub min_spacing_s: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FileLabels {
    /// File name relative to the manifest.
    pub file: String,
    pub kind: TakeKind,
    /// The gesture type (gesture clips) or the style (free-form takes); what labels.csv says.
    pub label: String,
    /// The performed variant of a gesture clip.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variant: Option<String>,
    pub fps: f64,
    pub frames: usize,
    /// The hands that gesture at least once.
    pub gesturing_hands: Vec<HandSide>,
    pub hands: Vec<HandLabels>,
    /// World positions (cm) of a few joints at a few frames, for checking a reader.
    pub check: Vec<CheckPoint>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandLabels {
    pub hand: HandSide,
    /// Phases covering `[0, frames)` without gaps.
    pub phases: Vec<PhaseInterval>,
    pub gestures: Vec<GestureLabel>,
    /// Designed wrist-speed maxima, in frame order.
    pub peaks: Vec<Peak>,
    /// `[0, frames)` cut at `peaks`; empty for a hand that never gestures.
    pub segments: Vec<SegmentLabel>,
    /// Designed speeds (cm/s, wrist target in the chest frame, noise included).
    pub design: DesignSpeeds,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhaseInterval {
    pub phase: Phase,
    pub start: usize,
    pub end: usize,
    /// Index into the hand's `gestures` (none for rest).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gesture: Option<usize>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GestureLabel {
    #[serde(rename = "type")]
    pub gesture_type: String,
    pub variant: String,
    /// First frame of the preparation … end of the retraction.
    pub start: usize,
    pub end: usize,
    pub extra_strokes: usize,
    /// The retraction stops at a partial rest in front of the body, not at full rest.
    pub partial_retraction: bool,
    pub two_handed: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Peak {
    pub frame: usize,
    pub kind: PeakKind,
    pub gesture: usize,
    /// Designed speed at the peak, cm/s.
    pub speed: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SegmentLabel {
    pub start: usize,
    pub end: usize,
    pub phase: SegmentPhase,
    /// For active segments: the gesture and its type.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gesture: Option<usize>,
    #[serde(default, rename = "type", skip_serializing_if = "Option::is_none")]
    pub gesture_type: Option<String>,
}

/// The design margins behind the expected segmentation, per hand, in cm/s.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DesignSpeeds {
    /// The hand's fastest designed speed.
    pub max: f64,
    /// The slowest designed boundary peak (0 when the hand never gestures).
    pub min_peak: f64,
    /// The fastest designed speed inside strokes and holds, extra strokes excepted.
    pub max_stroke: f64,
    /// The fastest designed speed while at rest.
    pub max_rest: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckPoint {
    pub joint: String,
    pub frame: usize,
    pub position: [f64; 3],
}

impl Manifest {
    /// Reads and validates a manifest.
    pub fn load(path: &Path) -> Result<Manifest, LabelsError> {
        let text = std::fs::read_to_string(path).map_err(|source| LabelsError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let m: Manifest = serde_json::from_str(&text).map_err(|source| LabelsError::Parse {
            path: path.to_path_buf(),
            source,
        })?;
        m.validate()?;
        Ok(m)
    }

    /// The JSON text, as [`Manifest::save`] writes it: indented down to each hand's lists,
    /// whose entries (a phase, a peak, a segment, a check point) sit one per line. That
    /// keeps the file readable at a third of the fully expanded size; fields keep their
    /// declared order.
    pub fn to_json(&self) -> String {
        let mut o = JsonObject::new(0);
        o.field("format", &self.format);
        o.field("version", &self.version);
        o.field("generator", &self.generator);
        o.field("conventions", &self.conventions);
        o.field("segmentation", &self.segmentation);
        o.raw(
            "files",
            &list(1, self.files.iter().map(|f| file_json(f, 2))),
        );
        let mut s = o.finish();
        s.push('\n');
        s
    }

    /// Writes the manifest atomically.
    pub fn save(&self, path: &Path) -> Result<(), LabelsError> {
        let text = self.to_json();
        atomic_write(path, |w| w.write_all(text.as_bytes()))?;
        Ok(())
    }

    /// `file,label` lines with a header, one per file.
    pub fn to_csv(&self) -> String {
        let mut s = String::from("file,label\n");
        for f in &self.files {
            s.push_str(&f.file);
            s.push(',');
            s.push_str(&f.label);
            s.push('\n');
        }
        s
    }

    pub fn save_csv(&self, path: &Path) -> Result<(), LabelsError> {
        let text = self.to_csv();
        atomic_write(path, |w| w.write_all(text.as_bytes()))?;
        Ok(())
    }

    pub fn file(&self, name: &str) -> Option<&FileLabels> {
        self.files.iter().find(|f| f.file == name)
    }

    /// Checks the invariants the format promises: known format and version; per hand,
    /// phases that tile `[0, frames)`, peaks inside the take and in order, segments that
    /// tile it cut exactly at the peaks, gesture indices in range.
    pub fn validate(&self) -> Result<(), LabelsError> {
        let bad = |context: &str, message: String| LabelsError::Invalid {
            context: context.to_string(),
            message,
        };
        if self.format != FORMAT {
            return Err(bad(
                "manifest",
                format!("format is {:?}, expected {FORMAT:?}", self.format),
            ));
        }
        if self.version != VERSION {
            return Err(bad(
                "manifest",
                format!("version {} is not {VERSION}", self.version),
            ));
        }
        for f in &self.files {
            if f.fps.is_nan() || f.fps <= 0.0 {
                return Err(bad(&f.file, format!("fps {} is not positive", f.fps)));
            }
            for h in &f.hands {
                let ctx = format!("{} ({:?} hand)", f.file, h.hand);
                validate_hand(h, f.frames).map_err(|m| bad(&ctx, m))?;
            }
        }
        Ok(())
    }
}

/// One-line JSON of a value. Serialising these plain structs cannot fail; `null` stands in
/// should it ever, and the round-trip test would catch it.
fn one_line<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_else(|_| "null".into())
}

/// An object written one field per line at `depth`.
struct JsonObject {
    depth: usize,
    fields: Vec<String>,
}

impl JsonObject {
    fn new(depth: usize) -> JsonObject {
        JsonObject {
            depth,
            fields: Vec::new(),
        }
    }

    fn field<T: Serialize + ?Sized>(&mut self, key: &str, v: &T) {
        self.raw(key, &one_line(v));
    }

    fn raw(&mut self, key: &str, json: &str) {
        self.fields.push(format!("{}: {json}", one_line(key)));
    }

    fn finish(self) -> String {
        let pad = "  ".repeat(self.depth + 1);
        let body: Vec<String> = self.fields.iter().map(|f| format!("{pad}{f}")).collect();
        format!("{{\n{}\n{}}}", body.join(",\n"), "  ".repeat(self.depth))
    }
}

/// A list written one entry per line at `depth` (`[]` when empty).
fn list(depth: usize, items: impl Iterator<Item = String>) -> String {
    let items: Vec<String> = items.collect();
    if items.is_empty() {
        return "[]".into();
    }
    let pad = "  ".repeat(depth + 1);
    let body: Vec<String> = items.iter().map(|i| format!("{pad}{i}")).collect();
    format!("[\n{}\n{}]", body.join(",\n"), "  ".repeat(depth))
}

fn file_json(f: &FileLabels, depth: usize) -> String {
    let mut o = JsonObject::new(depth);
    o.field("file", &f.file);
    o.field("kind", &f.kind);
    o.field("label", &f.label);
    if let Some(v) = &f.variant {
        o.field("variant", v);
    }
    o.field("fps", &f.fps);
    o.field("frames", &f.frames);
    o.field("gesturing_hands", &f.gesturing_hands);
    o.raw(
        "hands",
        &list(depth + 1, f.hands.iter().map(|h| hand_json(h, depth + 2))),
    );
    o.raw("check", &list(depth + 1, f.check.iter().map(one_line)));
    o.finish()
}

fn hand_json(h: &HandLabels, depth: usize) -> String {
    let mut o = JsonObject::new(depth);
    o.field("hand", &h.hand);
    o.raw("phases", &list(depth + 1, h.phases.iter().map(one_line)));
    o.raw(
        "gestures",
        &list(depth + 1, h.gestures.iter().map(one_line)),
    );
    o.raw("peaks", &list(depth + 1, h.peaks.iter().map(one_line)));
    o.raw(
        "segments",
        &list(depth + 1, h.segments.iter().map(one_line)),
    );
    o.field("design", &h.design);
    o.finish()
}

fn validate_hand(h: &HandLabels, frames: usize) -> Result<(), String> {
    let mut at = 0;
    for p in &h.phases {
        if p.start != at || p.end <= p.start {
            return Err(format!(
                "phase {:?} [{}, {}) does not continue at frame {at}",
                p.phase, p.start, p.end
            ));
        }
        if let Some(g) = p.gesture {
            if g >= h.gestures.len() {
                return Err(format!(
                    "phase refers to gesture {g} of {}",
                    h.gestures.len()
                ));
            }
        }
        at = p.end;
    }
    if at != frames {
        return Err(format!("phases end at {at}, the take has {frames} frames"));
    }
    for w in h.peaks.windows(2) {
        if w[1].frame <= w[0].frame {
            return Err(format!(
                "peaks at {} and {} out of order",
                w[0].frame, w[1].frame
            ));
        }
    }
    if let Some(p) = h
        .peaks
        .iter()
        .find(|p| p.frame >= frames || p.gesture >= h.gestures.len())
    {
        return Err(format!(
            "peak at frame {} (gesture {}) out of range",
            p.frame, p.gesture
        ));
    }
    if h.peaks.is_empty() {
        return if h.segments.is_empty() {
            Ok(())
        } else {
            Err("segments without peaks".into())
        };
    }
    let mut cuts = vec![0];
    cuts.extend(h.peaks.iter().map(|p| p.frame));
    cuts.push(frames);
    if h.segments.len() + 1 != cuts.len()
        || h.segments
            .iter()
            .zip(cuts.windows(2))
            .any(|(s, c)| s.start != c[0] || s.end != c[1])
    {
        return Err("segments are not the take cut at its peaks".into());
    }
    Ok(())
}

/// Parses `labels.csv` text (`file,label` with a header) into pairs. Neither field may be
/// empty or contain a comma; blank lines are skipped.
pub fn parse_labels_csv(text: &str) -> Result<Vec<(String, String)>, LabelsError> {
    let mut out = Vec::new();
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, header)) if header.trim() == "file,label" => {}
        _ => {
            return Err(LabelsError::Csv {
                line: 1,
                message: "expected the header `file,label`".into(),
            })
        }
    }
    for (i, line) in lines {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        match fields.as_slice() {
            [file, label] if !file.trim().is_empty() && !label.trim().is_empty() => {
                out.push((file.trim().to_string(), label.trim().to_string()));
            }
            _ => {
                return Err(LabelsError::Csv {
                    line: i + 1,
                    message: format!("expected `file,label`, found {line:?}"),
                })
            }
        }
    }
    Ok(out)
}
