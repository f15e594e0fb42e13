//! Which joints make up each hand: the wrist, the forearm, and the finger joints in six parts
//! (thumb, index, middle, ring, little, palm). Found from the names the common rigs use, with
//! the hierarchy deciding where names are ambiguous, or read from a `--hand-map` file.
use super::skeleton::Skeleton;
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};

/// Left or right, from the character's point of view (as the joint names say).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandSide {
    Left,
    Right,
}

impl HandSide {
    pub const ALL: [HandSide; 2] = [HandSide::Left, HandSide::Right];

    pub fn name(self) -> &'static str {
        match self {
            HandSide::Left => "left",
            HandSide::Right => "right",
        }
    }

    pub fn opposite(self) -> HandSide {
        match self {
            HandSide::Left => HandSide::Right,
            HandSide::Right => HandSide::Left,
        }
    }
}

impl fmt::Display for HandSide {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The six parts of a hand that the method moves separately (paper §5, local transitions).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandPart {
    Thumb,
    Index,
    Middle,
    Ring,
    Little,
    /// Palm and metacarpal joints (where the rig has them).
    Palm,
}

impl HandPart {
    pub const ALL: [HandPart; 6] = [
        HandPart::Thumb,
        HandPart::Index,
        HandPart::Middle,
        HandPart::Ring,
        HandPart::Little,
        HandPart::Palm,
    ];
    /// The five fingers, thumb first.
    pub const FINGERS: [HandPart; 5] = [
        HandPart::Thumb,
        HandPart::Index,
        HandPart::Middle,
        HandPart::Ring,
        HandPart::Little,
    ];

    /// Position in [`HandPart::ALL`], and so in [`HandMap::parts`].
    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            HandPart::Thumb => "thumb",
            HandPart::Index => "index",
            HandPart::Middle => "middle",
            HandPart::Ring => "ring",
            HandPart::Little => "little",
            HandPart::Palm => "palm",
        }
    }
}

impl fmt::Display for HandPart {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The naming convention a hand was recognised by. A label for people reading `inspect`:
/// detection itself works from name tokens and the hierarchy, not from this.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Convention {
    /// MotionBuilder HumanIK (`LeftHand`, `LeftHandIndex1`), also with a `Character1_` prefix.
    HumanIk,
    /// Mixamo (`mixamorig:LeftHand`, `mixamorig:LeftHandIndex1`).
    Mixamo,
    /// OptiTrack Motive (`LeftFinger0`, `LeftFinger01`, …; finger 0 is the thumb).
    Motive,
    /// 3ds Max Biped (`Bip01 L Hand`, `Bip01 L Finger01`).
    Biped,
    /// Vicon / Xsens / speech-gesture datasets (`RightWrist`, `RightHandThumb1`).
    Vicon,
    /// Perception Neuron / Rokoko (`LeftInHandIndex` palm joints).
    PerceptionNeuron,
    /// SMPL-X (`left_wrist`, `left_index1`).
    SmplX,
    /// Unreal mannequin (`hand_l`, `index_01_l`, `index_metacarpal_l`).
    Unreal,
    /// Blender Rigify (`DEF-hand.L`, `DEF-f_index.01.L`, `DEF-palm.01.L`).
    Rigify,
    /// DAZ Genesis (`lHand`, `lIndex1`, `lMid1`, `lCarpal1`).
    Daz,
    /// Names with a side and a hand or finger word, in no convention listed here.
    Generic,
    /// Finger chains told apart by their rest-pose geometry: the names said nothing.
    Geometry,
    /// Given by a hand-map file.
    File,
}

impl Convention {
    pub fn label(self) -> &'static str {
        match self {
            Convention::HumanIk => "HumanIK/MotionBuilder",
            Convention::Mixamo => "Mixamo",
            Convention::Motive => "OptiTrack Motive",
            Convention::Biped => "3ds Max Biped",
            Convention::Vicon => "Vicon/Xsens",
            Convention::PerceptionNeuron => "Perception Neuron/Rokoko",
            Convention::SmplX => "SMPL-X",
            Convention::Unreal => "Unreal",
            Convention::Rigify => "Blender Rigify",
            Convention::Daz => "DAZ Genesis",
            Convention::Generic => "generic names",
            Convention::Geometry => "rest-pose geometry",
            Convention::File => "hand-map file",
        }
    }
}

impl fmt::Display for Convention {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.label())
    }
}

/// One hand of a skeleton, validated against it: every finger joint lies below the wrist,
/// the forearm above it, no joint appears twice, and each part is ordered from the hand
/// outwards. A body-only skeleton gives a map with a wrist and empty parts: the estimation
/// needs the wrist even when there are no fingers to read.
#[derive(Clone, Debug, PartialEq)]
pub struct HandMap {
    side: HandSide,
    wrist: usize,
    forearm: Option<usize>,
    parts: [Vec<usize>; 6],
    convention: Convention,
    unmapped: Vec<usize>,
    names: BTreeMap<usize, String>,
}

impl HandMap {
    /// A map given by joint indices, checked as a hand-map file is (see [`HandMapError`]).
    pub fn new(
        skeleton: &Skeleton,
        side: HandSide,
        wrist: usize,
        forearm: Option<usize>,
        parts: [Vec<usize>; 6],
    ) -> Result<HandMap, HandMapError> {
        let spec = IndexSpec {
            wrist,
            forearm,
            parts,
        };
        build_checked(skeleton, side, spec, Convention::File, "hand map")
    }

    pub fn side(&self) -> HandSide {
        self.side
    }

    /// The same map labelled with another naming convention (a map rebuilt with
    /// [`HandMap::new`] after an edit of its skeleton keeps what detection had found).
    pub fn with_convention(mut self, convention: Convention) -> HandMap {
        self.convention = convention;
        self
    }

    /// The joint whose world transform is the wrist: position at the wrist, rotation of the hand.
    pub fn wrist(&self) -> usize {
        self.wrist
    }

    /// The joint above the wrist that turns the forearm (twist and roll helpers skipped).
    pub fn forearm(&self) -> Option<usize> {
        self.forearm
    }

    /// The joints of `part`, from the hand outwards.
    pub fn part(&self, part: HandPart) -> &[usize] {
        &self.parts[part.index()]
    }

    /// All six parts, in [`HandPart::ALL`] order.
    pub fn parts(&self) -> &[Vec<usize>; 6] {
        &self.parts
    }

    pub fn convention(&self) -> Convention {
        self.convention
    }

    /// Joints below the wrist that belong to no part (props, helpers, unnamed extras).
    pub fn unmapped(&self) -> &[usize] {
        &self.unmapped
    }

    /// Every mapped finger joint, part by part in [`HandPart::ALL`] order (palm last), each
    /// part from the hand outwards. The order is stable: it depends only on the map.
    pub fn finger_joints(&self) -> Vec<usize> {
        self.parts.iter().flatten().copied().collect()
    }

    pub fn has_fingers(&self) -> bool {
        self.parts.iter().any(|p| !p.is_empty())
    }

    /// The part `joint` belongs to, if any.
    pub fn part_of(&self, joint: usize) -> Option<HandPart> {
        HandPart::ALL
            .into_iter()
            .find(|p| self.parts[p.index()].contains(&joint))
    }

    /// The name of a joint this map mentions.
    pub fn joint_name(&self, joint: usize) -> Option<&str> {
        self.names.get(&joint).map(String::as_str)
    }

    fn name_or_index(&self, joint: usize) -> String {
        match self.joint_name(joint) {
            Some(n) => n.to_string(),
            None => format!("#{joint}"),
        }
    }

    fn joint_ref(&self, joint: usize) -> JointRef<'_> {
        JointRef {
            index: joint,
            name: self.joint_name(joint).unwrap_or(""),
        }
    }
}

#[derive(Serialize)]
struct JointRef<'a> {
    index: usize,
    name: &'a str,
}

#[derive(Serialize)]
struct PartsView<'a> {
    thumb: Vec<JointRef<'a>>,
    index: Vec<JointRef<'a>>,
    middle: Vec<JointRef<'a>>,
    ring: Vec<JointRef<'a>>,
    little: Vec<JointRef<'a>>,
    palm: Vec<JointRef<'a>>,
}

#[derive(Serialize)]
struct HandMapView<'a> {
    side: HandSide,
    convention: Convention,
    wrist: JointRef<'a>,
    forearm: Option<JointRef<'a>>,
    parts: PartsView<'a>,
    finger_joints: usize,
    unmapped: Vec<JointRef<'a>>,
}

impl Serialize for HandMap {
    /// Joints as `{ "index": 12, "name": "LeftHand" }`, parts by name.
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let refs = |p: HandPart| self.part(p).iter().map(|&j| self.joint_ref(j)).collect();
        HandMapView {
            side: self.side,
            convention: self.convention,
            wrist: self.joint_ref(self.wrist),
            forearm: self.forearm.map(|j| self.joint_ref(j)),
            parts: PartsView {
                thumb: refs(HandPart::Thumb),
                index: refs(HandPart::Index),
                middle: refs(HandPart::Middle),
                ring: refs(HandPart::Ring),
                little: refs(HandPart::Little),
                palm: refs(HandPart::Palm),
            },
            finger_joints: self.parts.iter().map(Vec::len).sum(),
            unmapped: self.unmapped.iter().map(|&j| self.joint_ref(j)).collect(),
        }
        .serialize(serializer)
    }
}

impl fmt::Display for HandMap {
    /// ```text
    /// left hand (HumanIK/MotionBuilder names): wrist LeftHand, forearm LeftForeArm
    ///   thumb   LeftHandThumb1 → LeftHandThumb2 → LeftHandThumb3
    ///   …
    ///   palm    —
    /// ```
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} hand ({} names): wrist {}",
            self.side,
            self.convention,
            self.name_or_index(self.wrist)
        )?;
        match self.forearm {
            Some(j) => write!(f, ", forearm {}", self.name_or_index(j))?,
            None => write!(f, ", no forearm")?,
        }
        if !self.has_fingers() {
            write!(f, "; no finger joints (body only)")?;
        } else {
            for part in HandPart::ALL {
                let joints = self.part(part);
                let list = if joints.is_empty() {
                    "—".to_string()
                } else {
                    let names: Vec<String> =
                        joints.iter().map(|&j| self.name_or_index(j)).collect();
                    names.join(" → ")
                };
                write!(f, "\n  {:<7} {list}", part.name())?;
            }
        }
        if !self.unmapped.is_empty() {
            let names: Vec<String> = self
                .unmapped
                .iter()
                .map(|&j| self.name_or_index(j))
                .collect();
            write!(f, "\n  not mapped below the wrist: {}", names.join(", "))?;
        }
        Ok(())
    }
}

/// The hands of a skeleton. Either may be missing (a one-armed rig); at least one is present
/// whenever [`detect_hands`] succeeds.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Hands {
    pub left: Option<HandMap>,
    pub right: Option<HandMap>,
}

impl Hands {
    pub fn get(&self, side: HandSide) -> Option<&HandMap> {
        match side {
            HandSide::Left => self.left.as_ref(),
            HandSide::Right => self.right.as_ref(),
        }
    }

    /// The hands present, left first.
    pub fn iter(&self) -> impl Iterator<Item = &HandMap> {
        self.left.iter().chain(self.right.iter())
    }

    /// Whether any hand has finger joints (a library needs them; an input need not).
    pub fn has_fingers(&self) -> bool {
        self.iter().any(HandMap::has_fingers)
    }
}

impl fmt::Display for Hands {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (k, side) in HandSide::ALL.into_iter().enumerate() {
            if k > 0 {
                writeln!(f)?;
            }
            match self.get(side) {
                Some(map) => write!(f, "{map}")?,
                None => write!(f, "{side} hand: not found")?,
            }
        }
        Ok(())
    }
}

/// Why no hand map could be made: detection that found too little, or a hand-map file that
/// does not fit the skeleton. Messages name the joints involved and, for detection, show a
/// hand-map file that would settle it.
#[derive(Debug, thiserror::Error)]
pub enum HandMapError {
    #[error("no hand found in the skeleton: {found}\n{hint}")]
    NotFound { found: String, hint: String },
    #[error(
        "{side} hand: found finger joints ({}) but no {side} wrist above them\n{hint}",
        fingers.join(", ")
    )]
    NoWrist {
        side: HandSide,
        fingers: Vec<String>,
        hint: String,
    },
    #[error(
        "{side} hand: several joints could be the wrist ({}) and no finger joints say which\n{hint}",
        candidates.join(", ")
    )]
    AmbiguousWrist {
        side: HandSide,
        candidates: Vec<String>,
        hint: String,
    },
    #[error(
        "{side} hand: finger joints {} are not below the {side} wrist {wrist:?}\n{hint}",
        joints.join(", ")
    )]
    FingersOutsideWrist {
        side: HandSide,
        wrist: String,
        joints: Vec<String>,
        hint: String,
    },
    #[error("cannot read hand map {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "hand map {}: unknown file type; the name must end in .json or .toml",
        path.display()
    )]
    UnknownFormat { path: PathBuf },
    #[error("hand map {file}: {message}")]
    Parse { file: String, message: String },
    #[error("hand map {file}: names neither a [left] nor a [right] hand")]
    Empty { file: String },
    #[error(
        "hand map {file}: {side} {role}: the skeleton has no joint named {name:?}{}",
        suggestion.as_ref().map(|s| format!(" (did you mean {s:?}?)")).unwrap_or_default()
    )]
    MissingJoint {
        file: String,
        side: HandSide,
        role: String,
        name: String,
        suggestion: Option<String>,
    },
    #[error(
        "hand map {file}: {side} {role}: joint index {index} is past the last joint ({joints})"
    )]
    IndexOutOfRange {
        file: String,
        side: HandSide,
        role: String,
        index: usize,
        joints: usize,
    },
    #[error("hand map {file}: {side} {role}: joint {name:?} is not below the wrist {wrist:?}")]
    NotBelowWrist {
        file: String,
        side: HandSide,
        role: String,
        name: String,
        wrist: String,
    },
    #[error("hand map {file}: {side} forearm {name:?} is not above the wrist {wrist:?}")]
    ForearmNotAbove {
        file: String,
        side: HandSide,
        name: String,
        wrist: String,
    },
    #[error("hand map {file}: joint {name:?} is given twice, as {first} and as {second}")]
    Duplicate {
        file: String,
        name: String,
        first: String,
        second: String,
    },
    #[error(
        "hand map {file}: {side} {part}: {later:?} is listed after {earlier:?} but lies above \
         it; list each part's joints from the hand outwards"
    )]
    OutOfOrder {
        file: String,
        side: HandSide,
        part: HandPart,
        earlier: String,
        later: String,
    },
}

// =============================================================================================
// Hand-map files.

/// The joints of one hand by name, as a hand-map file gives them.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandSpec {
    pub wrist: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub forearm: Option<String>,
    #[serde(default)]
    pub thumb: Vec<String>,
    #[serde(default)]
    pub index: Vec<String>,
    #[serde(default)]
    pub middle: Vec<String>,
    #[serde(default)]
    pub ring: Vec<String>,
    #[serde(default, alias = "pinky")]
    pub little: Vec<String>,
    #[serde(default, alias = "metacarpals")]
    pub palm: Vec<String>,
}

impl HandSpec {
    fn part(&self, part: HandPart) -> &[String] {
        match part {
            HandPart::Thumb => &self.thumb,
            HandPart::Index => &self.index,
            HandPart::Middle => &self.middle,
            HandPart::Ring => &self.ring,
            HandPart::Little => &self.little,
            HandPart::Palm => &self.palm,
        }
    }

    fn part_mut(&mut self, part: HandPart) -> &mut Vec<String> {
        match part {
            HandPart::Thumb => &mut self.thumb,
            HandPart::Index => &mut self.index,
            HandPart::Middle => &mut self.middle,
            HandPart::Ring => &mut self.ring,
            HandPart::Little => &mut self.little,
            HandPart::Palm => &mut self.palm,
        }
    }
}

/// A hand-map file (`--hand-map FILE`): for each side, the wrist, optionally the forearm, and
/// the joints of each part from the hand outwards. Parts may be left out (a body-only rig
/// names just the wrist). `pinky` and `metacarpals` are accepted for `little` and `palm`.
///
/// ```toml
/// [left]
/// wrist = "LeftHand"
/// forearm = "LeftForeArm"
/// thumb = ["LeftHandThumb1", "LeftHandThumb2", "LeftHandThumb3"]
/// index = ["LeftHandIndex1", "LeftHandIndex2", "LeftHandIndex3"]
///
/// [right]
/// wrist = "RightHand"
/// ```
/// or the same in JSON: `{"left": {"wrist": "LeftHand", "thumb": ["LeftHandThumb1"]}}`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandMapFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub left: Option<HandSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right: Option<HandSpec>,
}

impl HandMapFile {
    /// Reads a `.json` or `.toml` file (chosen by the extension, case ignored).
    pub fn load(path: &Path) -> Result<HandMapFile, HandMapError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let json = match ext.as_deref() {
            Some("json") => true,
            Some("toml") => false,
            _ => {
                return Err(HandMapError::UnknownFormat {
                    path: path.to_path_buf(),
                })
            }
        };
        let bytes = std::fs::read(path).map_err(|source| HandMapError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let file = path.display().to_string();
        let text = String::from_utf8(bytes).map_err(|e| HandMapError::Parse {
            file: file.clone(),
            message: format!(
                "not UTF-8 text (bad byte at offset {})",
                e.utf8_error().valid_up_to()
            ),
        })?;
        let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
        if json {
            HandMapFile::from_json_str(text, &file)
        } else {
            HandMapFile::from_toml_str(text, &file)
        }
    }

    /// Parses JSON; `file` names the source in errors.
    pub fn from_json_str(text: &str, file: &str) -> Result<HandMapFile, HandMapError> {
        serde_json::from_str(text).map_err(|e| HandMapError::Parse {
            file: file.to_string(),
            message: e.to_string(),
        })
    }

    /// Parses TOML; `file` names the source in errors.
    pub fn from_toml_str(text: &str, file: &str) -> Result<HandMapFile, HandMapError> {
        toml::from_str(text).map_err(|e| HandMapError::Parse {
            file: file.to_string(),
            message: e.to_string().trim_end().to_string(),
        })
    }

    /// The file that describes `hands` (for instance to save a detected map for editing).
    pub fn from_hands(hands: &Hands) -> HandMapFile {
        let spec = |map: &HandMap| {
            let mut spec = HandSpec {
                wrist: map.name_or_index(map.wrist),
                forearm: map.forearm.map(|j| map.name_or_index(j)),
                ..HandSpec::default()
            };
            for part in HandPart::ALL {
                *spec.part_mut(part) = map
                    .part(part)
                    .iter()
                    .map(|&j| map.name_or_index(j))
                    .collect();
            }
            spec
        };
        HandMapFile {
            left: hands.left.as_ref().map(spec),
            right: hands.right.as_ref().map(spec),
        }
    }

    /// The file as TOML.
    pub fn to_toml(&self) -> String {
        let mut out = String::new();
        for (side, spec) in [(HandSide::Left, &self.left), (HandSide::Right, &self.right)] {
            let Some(spec) = spec else { continue };
            if !out.is_empty() {
                out.push('\n');
            }
            let _ = writeln!(out, "[{side}]");
            let _ = writeln!(out, "wrist = {}", toml_string(&spec.wrist));
            if let Some(forearm) = &spec.forearm {
                let _ = writeln!(out, "forearm = {}", toml_string(forearm));
            }
            for part in HandPart::ALL {
                let names: Vec<String> = spec.part(part).iter().map(|n| toml_string(n)).collect();
                let _ = writeln!(out, "{} = [{}]", part.name(), names.join(", "));
            }
        }
        out
    }

    /// The file as pretty-printed JSON.
    pub fn to_json(&self) -> String {
        // A struct of strings always serialises.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Resolves the names against `skeleton` and checks the result (see [`HandMapError`]);
    /// `file` names the source in errors.
    pub fn resolve(&self, skeleton: &Skeleton, file: &str) -> Result<Hands, HandMapError> {
        if self.left.is_none() && self.right.is_none() {
            return Err(HandMapError::Empty {
                file: file.to_string(),
            });
        }
        let mut hands = Hands::default();
        for side in HandSide::ALL {
            let spec = match side {
                HandSide::Left => &self.left,
                HandSide::Right => &self.right,
            };
            let Some(spec) = spec else { continue };
            let find = |role: &str, name: &str| {
                skeleton
                    .find(name)
                    .ok_or_else(|| HandMapError::MissingJoint {
                        file: file.to_string(),
                        side,
                        role: role.to_string(),
                        name: name.to_string(),
                        suggestion: similar_name(skeleton, name),
                    })
            };
            let wrist = find("wrist", &spec.wrist)?;
            let forearm = match &spec.forearm {
                Some(n) => Some(find("forearm", n)?),
                None => None,
            };
            let mut parts: [Vec<usize>; 6] = Default::default();
            for part in HandPart::ALL {
                for name in spec.part(part) {
                    parts[part.index()].push(find(part.name(), name)?);
                }
            }
            let map = build_checked(
                skeleton,
                side,
                IndexSpec {
                    wrist,
                    forearm,
                    parts,
                },
                Convention::File,
                file,
            )?;
            match side {
                HandSide::Left => hands.left = Some(map),
                HandSide::Right => hands.right = Some(map),
            }
        }
        check_hands_disjoint(&hands, file)?;
        Ok(hands)
    }
}

/// Loads a hand-map file and resolves it against `skeleton`; errors name the file.
pub fn load_hand_map(path: &Path, skeleton: &Skeleton) -> Result<Hands, HandMapError> {
    HandMapFile::load(path)?.resolve(skeleton, &path.display().to_string())
}

/// A TOML basic string: JSON's escapes are all valid TOML escapes.
fn toml_string(s: &str) -> String {
    serde_json::to_string(s).unwrap_or_else(|_| format!("\"{}\"", s.escape_default()))
}

/// A joint name close to `name`: same name in another case, the same name under a namespace
/// or prefix (`mixamorig:LeftHand` for `LeftHand`), or at most two edits away.
fn similar_name(skeleton: &Skeleton, name: &str) -> Option<String> {
    let lower = name.to_lowercase();
    let names = skeleton.joints.iter().map(|j| j.name.as_str());
    if let Some(n) = names.clone().find(|n| n.to_lowercase() == lower) {
        return Some(n.to_string());
    }
    if let Some(n) = names.clone().find(|n| {
        let l = n.to_lowercase();
        (l.ends_with(&lower) || lower.ends_with(&l)) && l.len().abs_diff(lower.len()) <= 12
    }) {
        return Some(n.to_string());
    }
    names
        .map(|n| (edit_distance(&n.to_lowercase(), &lower), n))
        .filter(|&(d, _)| d <= 2)
        .min_by_key(|&(d, _)| d)
        .map(|(_, n)| n.to_string())
}

/// Levenshtein distance (names are short; the quadratic table is nothing).
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diagonal = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let above = row[j + 1];
            row[j + 1] = (above + 1)
                .min(row[j] + 1)
                .min(diagonal + usize::from(ca != cb));
            diagonal = above;
        }
    }
    row[b.len()]
}

// =============================================================================================
// Building and checking a map from joint indices.

struct IndexSpec {
    wrist: usize,
    forearm: Option<usize>,
    parts: [Vec<usize>; 6],
}

/// The hierarchy as detection and checking need it: parents (only ones that precede their
/// child, so a malformed skeleton cannot make a cycle), children, depths.
struct Tree {
    parent: Vec<Option<usize>>,
    children: Vec<Vec<usize>>,
    depth: Vec<usize>,
}

impl Tree {
    fn new(skeleton: &Skeleton) -> Tree {
        let n = skeleton.joints.len();
        let parent: Vec<Option<usize>> = skeleton
            .joints
            .iter()
            .enumerate()
            .map(|(i, j)| j.parent.filter(|&p| p < i))
            .collect();
        let mut children = vec![Vec::new(); n];
        let mut depth = vec![0; n];
        for i in 0..n {
            if let Some(p) = parent[i] {
                children[p].push(i);
                depth[i] = depth[p] + 1;
            }
        }
        Tree {
            parent,
            children,
            depth,
        }
    }

    /// Whether `a` is a proper ancestor of `d`.
    fn is_ancestor(&self, a: usize, d: usize) -> bool {
        let mut j = self.parent.get(d).copied().flatten();
        while let Some(p) = j {
            if p == a {
                return true;
            }
            j = self.parent[p];
        }
        false
    }

    /// The proper descendants of `j`, parents before children.
    fn descendants(&self, j: usize) -> Vec<usize> {
        let mut out = Vec::new();
        let mut stack: Vec<usize> = self.children[j].iter().rev().copied().collect();
        while let Some(d) = stack.pop() {
            out.push(d);
            stack.extend(self.children[d].iter().rev());
        }
        out
    }

    /// Rest-pose position of `d` relative to its ancestor `a` (offsets summed, no rotation).
    fn rest_position(&self, skeleton: &Skeleton, a: usize, d: usize) -> Vec3 {
        let mut p = Vec3::ZERO;
        let mut j = d;
        while j != a {
            p += skeleton.joints[j].offset;
            match self.parent[j] {
                Some(up) => j = up,
                None => break,
            }
        }
        p
    }
}

fn build_checked(
    skeleton: &Skeleton,
    side: HandSide,
    spec: IndexSpec,
    convention: Convention,
    file: &str,
) -> Result<HandMap, HandMapError> {
    let n = skeleton.joints.len();
    let tree = Tree::new(skeleton);
    let name = |j: usize| skeleton.joints[j].name.clone();
    let in_range = |role: &str, j: usize| {
        if j < n {
            Ok(())
        } else {
            Err(HandMapError::IndexOutOfRange {
                file: file.to_string(),
                side,
                role: role.to_string(),
                index: j,
                joints: n,
            })
        }
    };
    in_range("wrist", spec.wrist)?;
    let mut roles: BTreeMap<usize, String> = BTreeMap::new();
    roles.insert(spec.wrist, format!("{side} wrist"));
    if let Some(f) = spec.forearm {
        in_range("forearm", f)?;
        if !tree.is_ancestor(f, spec.wrist) {
            return Err(HandMapError::ForearmNotAbove {
                file: file.to_string(),
                side,
                name: name(f),
                wrist: name(spec.wrist),
            });
        }
        roles.insert(f, format!("{side} forearm"));
    }
    for part in HandPart::ALL {
        let joints = &spec.parts[part.index()];
        for (k, &j) in joints.iter().enumerate() {
            in_range(part.name(), j)?;
            let role = format!("{side} {part}");
            if let Some(first) = roles.get(&j) {
                return Err(HandMapError::Duplicate {
                    file: file.to_string(),
                    name: name(j),
                    first: first.clone(),
                    second: role,
                });
            }
            if !tree.is_ancestor(spec.wrist, j) {
                return Err(HandMapError::NotBelowWrist {
                    file: file.to_string(),
                    side,
                    role: part.name().to_string(),
                    name: name(j),
                    wrist: name(spec.wrist),
                });
            }
            if let Some(&earlier) = joints[..k].iter().find(|&&e| tree.is_ancestor(j, e)) {
                return Err(HandMapError::OutOfOrder {
                    file: file.to_string(),
                    side,
                    part,
                    earlier: name(earlier),
                    later: name(j),
                });
            }
            roles.insert(j, role);
        }
    }
    Ok(make_map(skeleton, side, spec, convention, Vec::new()))
}

fn make_map(
    skeleton: &Skeleton,
    side: HandSide,
    spec: IndexSpec,
    convention: Convention,
    unmapped: Vec<usize>,
) -> HandMap {
    let mut names = BTreeMap::new();
    let mentioned = std::iter::once(spec.wrist)
        .chain(spec.forearm)
        .chain(spec.parts.iter().flatten().copied())
        .chain(unmapped.iter().copied());
    for j in mentioned {
        if let Some(joint) = skeleton.joints.get(j) {
            names.insert(j, joint.name.clone());
        }
    }
    HandMap {
        side,
        wrist: spec.wrist,
        forearm: spec.forearm,
        parts: spec.parts,
        convention,
        unmapped,
        names,
    }
}

/// The two hands may not share a joint (a file naming the same joint for both is a typo).
fn check_hands_disjoint(hands: &Hands, file: &str) -> Result<(), HandMapError> {
    let (Some(left), Some(right)) = (&hands.left, &hands.right) else {
        return Ok(());
    };
    let roles = |m: &HandMap| {
        let mut r: Vec<(usize, String)> = vec![(m.wrist, format!("{} wrist", m.side))];
        r.extend(m.forearm.map(|f| (f, format!("{} forearm", m.side))));
        for part in HandPart::ALL {
            r.extend(
                m.part(part)
                    .iter()
                    .map(|&j| (j, format!("{} {part}", m.side))),
            );
        }
        r
    };
    let left_roles = roles(left);
    for (j, second) in roles(right) {
        if let Some((_, first)) = left_roles.iter().find(|(k, _)| *k == j) {
            return Err(HandMapError::Duplicate {
                file: file.to_string(),
                name: left.name_or_index(j),
                first: first.clone(),
                second,
            });
        }
    }
    Ok(())
}

// =============================================================================================
// Detection.

/// What a joint's name says, read from its tokens (see [`tokens`]).
#[derive(Clone, Debug, Default, PartialEq)]
struct NameInfo {
    side: Option<HandSide>,
    /// A finger named by a word (thumb, index, …).
    finger: Option<HandPart>,
    /// `Finger<d><rest>` (Biped, Motive): the finger's number and the segment digits.
    numbered: Option<(u32, Option<u32>)>,
    /// A palm or metacarpal joint (`metacarpal`, `carpal`, `palm`, `InHand`, `FingerBase`).
    palm: bool,
    /// The digits after the finger word: the segment, for ordering.
    segment: Option<u32>,
    /// Could be the wrist: `hand` or `wrist`, with no finger word and no helper word.
    wrist: bool,
    /// Looks like the forearm: `ForeArm`, `lowerarm`, `elbow`.
    forearm: bool,
    /// Has `arm` as a word (`LeftArm`, `L_Arm2`): an arm joint of some kind.
    arm: bool,
    /// A twist or roll helper: skipped when looking for the forearm.
    helper: bool,
    /// Mentions a hand, wrist or finger at all (for error messages).
    handish: bool,
}

impl NameInfo {
    fn is_finger(&self) -> bool {
        self.finger.is_some() || self.numbered.is_some() || self.palm
    }
}

/// Words the splitter may find inside run-together lowercase names (`lefthandindex1`).
const VOCABULARY: &[&str] = &[
    "left",
    "right",
    "hand",
    "wrist",
    "arm",
    "fore",
    "forearm",
    "lower",
    "lowerarm",
    "upper",
    "upperarm",
    "elbow",
    "thumb",
    "index",
    "middle",
    "mid",
    "ring",
    "pinky",
    "pinkie",
    "little",
    "finger",
    "palm",
    "metacarpal",
    "carpal",
    "meta",
    "in",
    "twist",
    "roll",
    "end",
    "nub",
    "tip",
    "site",
    "base",
    "proximal",
    "medial",
    "intermediate",
    "distal",
    "bend",
    "shoulder",
    "clavicle",
];

/// Words of the legs and feet, whose joints are never part of a hand even when named like
/// fingers (toes in HumanIK are `LeftFootThumb1` … `LeftFootPinky4`).
const FOOT_WORDS: &[&str] = &[
    "foot", "feet", "toe", "toes", "toebase", "heel", "ankle", "leg", "upleg", "knee",
];

/// Words that make a `hand` or `wrist` joint a helper rather than the wrist itself.
const NOT_A_WRIST: &[&str] = &[
    "twist",
    "roll",
    "end",
    "nub",
    "tip",
    "site",
    "ik",
    "fk",
    "dummy",
    "null",
    "helper",
    "target",
    "pole",
    "ctrl",
    "control",
    "prop",
    "attach",
    "socket",
    "weapon",
    "slot",
    "bend",
    "pivot",
    "effector",
    "goal",
    "offset",
    "aux",
    "ref",
    "inner",
    "outer",
    "corrective",
];

/// Splits a joint name into lowercase tokens: at separators, lower→upper case changes,
/// letter↔digit changes and the end of an upper-case run (`LHand` → `l`, `hand`); a
/// namespace before `:` or `|` is dropped. Run-together words are split where the whole
/// token is made of known words.
fn tokens(name: &str) -> Vec<String> {
    let base = name.rsplit([':', '|']).next().unwrap_or(name);
    let chars: Vec<char> = base.chars().collect();
    let mut out: Vec<String> = Vec::new();
    let mut cur = String::new();
    for (i, &c) in chars.iter().enumerate() {
        if !c.is_alphanumeric() {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            continue;
        }
        if let Some(&prev) = i.checked_sub(1).and_then(|p| chars.get(p)) {
            let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
            let boundary = prev.is_alphanumeric()
                && ((prev.is_lowercase() && c.is_uppercase())
                    || (prev.is_alphabetic() && c.is_numeric())
                    || (prev.is_numeric() && c.is_alphabetic())
                    || (prev.is_uppercase() && c.is_uppercase() && next_lower));
            if boundary && !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
        }
        cur.extend(c.to_lowercase());
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out.into_iter().flat_map(split_known_words).collect()
}

/// `lefthand` → `left`, `hand`; `lhand` → `l`, `hand`; anything not fully covered by
/// [`VOCABULARY`] (after an optional leading `l`/`r`) stays whole.
fn split_known_words(token: String) -> Vec<String> {
    if token.len() < 4 || VOCABULARY.contains(&token.as_str()) || !token.is_ascii() {
        return vec![token];
    }
    let (lead, rest) = match token.as_bytes()[0] {
        b'l' | b'r' if cover(&token[1..]).is_some() && cover(&token).is_none() => {
            (Some(&token[..1]), &token[1..])
        }
        _ => (None, token.as_str()),
    };
    match cover(rest) {
        Some(words) => lead
            .into_iter()
            .map(str::to_string)
            .chain(words.into_iter().map(str::to_string))
            .collect(),
        None => vec![token],
    }
}

/// The split of `s` into vocabulary words, if there is one (fewest words).
fn cover(s: &str) -> Option<Vec<&'static str>> {
    let n = s.len();
    let mut best: Vec<Option<Vec<&'static str>>> = vec![None; n + 1];
    best[0] = Some(Vec::new());
    for end in 1..=n {
        for &w in VOCABULARY {
            if w.len() <= end && s.is_char_boundary(end - w.len()) && &s[end - w.len()..end] == w {
                if let Some(prefix) = &best[end - w.len()] {
                    let better = best[end]
                        .as_ref()
                        .is_none_or(|b| prefix.len() + 1 < b.len());
                    if better {
                        let mut words = prefix.clone();
                        words.push(w);
                        best[end] = Some(words);
                    }
                }
            }
        }
    }
    best.pop().flatten().filter(|w| !w.is_empty())
}

fn is_digits(t: &str) -> bool {
    !t.is_empty() && t.chars().all(|c| c.is_ascii_digit())
}

fn analyse(name: &str) -> NameInfo {
    let t = tokens(name);
    let has = |w: &str| t.iter().any(|x| x == w);
    let mut info = NameInfo::default();
    let left = t
        .iter()
        .any(|x| matches!(x.as_str(), "left" | "l" | "lf" | "lft"));
    let right = t
        .iter()
        .any(|x| matches!(x.as_str(), "right" | "r" | "rt" | "rgt"));
    info.side = match (left, right) {
        (true, false) => Some(HandSide::Left),
        (false, true) => Some(HandSide::Right),
        _ => None,
    };
    let finger_word = |w: &str| match w {
        "thumb" | "pollex" => Some(HandPart::Thumb),
        "index" => Some(HandPart::Index),
        "middle" | "mid" => Some(HandPart::Middle),
        "ring" => Some(HandPart::Ring),
        "pinky" | "pinkie" | "little" => Some(HandPart::Little),
        _ => None,
    };
    let digits_after = |k: usize| t[k + 1..].iter().find(|x| is_digits(x));
    if let Some(k) = t.iter().position(|w| finger_word(w).is_some()) {
        info.finger = finger_word(&t[k]);
        info.segment = digits_after(k).and_then(|d| d.parse().ok());
    } else {
        // `palm.01.L`, `lCarpal2`: with no finger word, the name's last number orders it.
        info.segment = t
            .iter()
            .rev()
            .find(|x| is_digits(x))
            .and_then(|d| d.parse().ok());
    }
    if let Some(k) = t.iter().position(|w| w == "finger") {
        match t.get(k + 1).filter(|d| is_digits(d)) {
            Some(d) if info.finger.is_none() => {
                let (first, rest) = d.split_at(1);
                let id = first.parse().unwrap_or(0);
                info.numbered = Some((id, rest.parse().ok()));
            }
            _ => {}
        }
        if t.get(k + 1).is_some_and(|w| w == "base") {
            info.palm = true;
        }
    }
    let in_hand = t.windows(2).any(|w| w[0] == "in" && w[1] == "hand");
    if has("metacarpal") || has("carpal") || has("palm") || has("meta") || in_hand {
        info.palm = true;
    }
    let fore_arm = t
        .windows(2)
        .any(|w| (w[0] == "fore" || w[0] == "lower") && w[1] == "arm");
    info.forearm = fore_arm || has("forearm") || has("lowerarm") || has("elbow");
    info.arm = info.forearm || has("arm");
    info.helper = t.iter().any(|x| matches!(x.as_str(), "twist" | "roll"));
    let hand_word = has("wrist") || (has("hand") && !in_hand);
    info.wrist = hand_word
        && !info.is_finger()
        && !has("finger")
        && !t.iter().any(|x| NOT_A_WRIST.contains(&x.as_str()));
    info.handish = hand_word || info.is_finger() || has("finger");
    if t.iter().any(|x| FOOT_WORDS.contains(&x.as_str())) {
        // HumanIK's `LeftFootIndex1`, `LeftInFootThumb`: toes, named like fingers.
        return NameInfo {
            side: info.side,
            ..NameInfo::default()
        };
    }
    info
}

/// Finds the hands of `skeleton` from its joint names and hierarchy.
///
/// For each side: the wrist is the deepest joint named like a hand or wrist (`LeftHand`,
/// `hand_l`, `left_wrist`, `Bip01 L Hand`, `lHand`, …) above that side's finger joints; if
/// no joint has such a name but finger joints do, their common ancestor. Fingers are the
/// wrist's descendants, put into parts by their finger word (`Thumb`, `Index`, `Mid`, …) or
/// by number (`Finger0`…`Finger4`, thumb first, or `Finger1`…`Finger5` when a 5 appears),
/// palm joints by `metacarpal`/`carpal`/`palm`/`InHand`/`FingerBase` (a thumb's metacarpal
/// goes with the thumb: it moves with it). Unnamed joints below a finger joint continue that
/// finger. Each part is ordered from the hand outwards: by depth below the wrist, then by the
/// name's digits, then by rest-pose distance from the wrist. When no name below the wrist
/// says anything but the wrist has five child chains, the thumb and fingers are told apart by
/// rest-pose geometry. A side with no hand-like joint at all is `None`; a skeleton with
/// neither hand is an error that lists what was found.
pub fn detect_hands(skeleton: &Skeleton) -> Result<Hands, HandMapError> {
    let infos: Vec<NameInfo> = skeleton.joints.iter().map(|j| analyse(&j.name)).collect();
    let tree = Tree::new(skeleton);
    let mut hands = Hands::default();
    for side in HandSide::ALL {
        let map = detect_side(skeleton, &infos, &tree, side)?;
        match side {
            HandSide::Left => hands.left = map,
            HandSide::Right => hands.right = map,
        }
    }
    if hands.left.is_none() && hands.right.is_none() {
        let found: Vec<&str> = skeleton
            .joints
            .iter()
            .zip(&infos)
            .filter(|(_, i)| i.handish || i.forearm)
            .map(|(j, _)| j.name.as_str())
            .collect();
        let found = if found.is_empty() {
            format!(
                "none of its {} joints is named like a wrist, hand or finger",
                skeleton.joints.len()
            )
        } else {
            format!(
                "no joint with a side (Left/L/left_/_l) is named like a wrist or hand; joints \
                 that mention hands or fingers: {}",
                shortlist(&found)
            )
        };
        return Err(HandMapError::NotFound {
            found,
            hint: hint(skeleton, &infos, &tree),
        });
    }
    Ok(hands)
}

/// Up to 16 names, then how many more.
fn shortlist(names: &[&str]) -> String {
    let mut s = names
        .iter()
        .take(16)
        .copied()
        .collect::<Vec<_>>()
        .join(", ");
    if names.len() > 16 {
        let _ = write!(s, " and {} more", names.len() - 16);
    }
    s
}

fn detect_side(
    skeleton: &Skeleton,
    infos: &[NameInfo],
    tree: &Tree,
    side: HandSide,
) -> Result<Option<HandMap>, HandMapError> {
    let on_side = |j: &usize| infos[*j].side == Some(side);
    let all = 0..skeleton.joints.len();
    let candidates: Vec<usize> = all
        .clone()
        .filter(on_side)
        .filter(|&j| infos[j].wrist)
        .collect();
    let fingers: Vec<usize> = all
        .filter(on_side)
        .filter(|&j| infos[j].is_finger())
        .collect();
    let names = |js: &[usize]| -> Vec<String> {
        js.iter()
            .map(|&j| skeleton.joints[j].name.clone())
            .collect()
    };

    let wrist = if fingers.is_empty() {
        // Body only: the deepest candidate (a `LeftWrist` above a `LeftHand` gives the hand).
        let leaves: Vec<usize> = candidates
            .iter()
            .copied()
            .filter(|&c| !candidates.iter().any(|&d| tree.is_ancestor(c, d)))
            .collect();
        match leaves.as_slice() {
            [] => return Ok(None),
            [w] => *w,
            _ => {
                return Err(HandMapError::AmbiguousWrist {
                    side,
                    candidates: names(&leaves),
                    hint: hint(skeleton, infos, tree),
                })
            }
        }
    } else {
        // The candidate above the most finger joints; the deepest such if several tie.
        let score = |c: usize| fingers.iter().filter(|&&f| tree.is_ancestor(c, f)).count();
        let best = candidates
            .iter()
            .copied()
            .filter(|&c| score(c) > 0)
            .max_by_key(|&c| (score(c), tree.depth[c]));
        match best.or_else(|| common_ancestor(tree, infos, &fingers)) {
            Some(w) => w,
            None => {
                return Err(HandMapError::NoWrist {
                    side,
                    fingers: names(&fingers),
                    hint: hint(skeleton, infos, tree),
                })
            }
        }
    };

    // Finger-named joints elsewhere: one stray (an `EarRing`, a prop) is ignored, but two
    // different fingers outside the wrist look like a hand the wrist choice missed.
    let outside: Vec<usize> = fingers
        .iter()
        .copied()
        .filter(|&f| !tree.is_ancestor(wrist, f))
        .collect();
    let identity = |j: usize| {
        let i = &infos[j];
        (
            i.finger,
            i.numbered.map(|n| n.0),
            i.palm && i.finger.is_none(),
        )
    };
    let mut kinds: Vec<_> = outside.iter().map(|&j| identity(j)).collect();
    kinds.sort();
    kinds.dedup();
    if kinds.len() >= 2 {
        return Err(HandMapError::FingersOutsideWrist {
            side,
            wrist: skeleton.joints[wrist].name.clone(),
            joints: names(&outside),
            hint: hint(skeleton, infos, tree),
        });
    }

    let (parts, unmapped, by_geometry) = assign_parts(skeleton, infos, tree, side, wrist);
    let forearm = find_forearm(infos, tree, wrist);
    let convention = if by_geometry {
        Convention::Geometry
    } else {
        guess_convention(skeleton, infos, wrist, &parts)
    };
    let spec = IndexSpec {
        wrist,
        forearm,
        parts,
    };
    Ok(Some(make_map(skeleton, side, spec, convention, unmapped)))
}

/// The joint every finger chain hangs from, when they all hang from the same one: for each
/// finger joint, the first ancestor that is not a finger joint. Fingers spread over the body
/// have no such joint.
fn common_ancestor(tree: &Tree, infos: &[NameInfo], fingers: &[usize]) -> Option<usize> {
    let base = |f: usize| {
        let mut a = tree.parent[f];
        while let Some(c) = a {
            if !infos[c].is_finger() {
                return Some(c);
            }
            a = tree.parent[c];
        }
        None
    };
    let first = base(*fingers.first()?)?;
    fingers
        .iter()
        .all(|&f| base(f) == Some(first))
        .then_some(first)
}

/// The nearest ancestor of the wrist named like a forearm (`ForeArm`, `lowerarm`, `elbow`)
/// within three steps, twist/roll helpers and other wrist-like joints skipped; failing that,
/// the nearest such ancestor with `arm` in its name (a rig without a separate forearm).
/// `None` rather than a guess when the names say neither.
fn find_forearm(infos: &[NameInfo], tree: &Tree, wrist: usize) -> Option<usize> {
    let mut chain = Vec::new();
    let mut a = tree.parent[wrist];
    while let Some(j) = a {
        if chain.len() == 3 {
            break;
        }
        if !infos[j].helper && !infos[j].wrist {
            chain.push(j);
        }
        a = tree.parent[j];
    }
    chain
        .iter()
        .copied()
        .find(|&j| infos[j].forearm)
        .or_else(|| chain.first().copied().filter(|&j| infos[j].arm))
}

/// Sorting key of a joint within its part: from the hand outwards.
fn order_key(
    skeleton: &Skeleton,
    infos: &[NameInfo],
    tree: &Tree,
    wrist: usize,
    j: usize,
) -> (usize, usize, u32, u32, usize) {
    let info = &infos[j];
    let finger_rank = info
        .finger
        .map(HandPart::index)
        .or(info.numbered.map(|n| n.0 as usize))
        .unwrap_or(HandPart::ALL.len());
    let segment = info
        .segment
        .or(info.numbered.and_then(|(_, s)| s))
        .unwrap_or(0);
    // Distance in hundredths of a unit: a total order that float keys lack.
    let distance = (tree.rest_position(skeleton, wrist, j).length() * 100.0) as u32;
    (tree.depth[j], finger_rank, segment, distance, j)
}

type Assignment = ([Vec<usize>; 6], Vec<usize>, bool);

fn assign_parts(
    skeleton: &Skeleton,
    infos: &[NameInfo],
    tree: &Tree,
    side: HandSide,
    wrist: usize,
) -> Assignment {
    let below = tree.descendants(wrist);
    // Numbered fingers count from 0 (Biped, Motive) unless a 5 shows they count from 1.
    let ids: Vec<u32> = below
        .iter()
        .filter_map(|&j| infos[j].numbered)
        .map(|n| n.0)
        .collect();
    let base = if !ids.contains(&0) && ids.contains(&5) {
        1
    } else {
        0
    };
    let mut part_of: BTreeMap<usize, HandPart> = BTreeMap::new();
    let mut unmapped = Vec::new();
    for &j in &below {
        let info = &infos[j];
        let part = if info.side == Some(side.opposite()) {
            None
        } else if info.palm {
            Some(
                if info.finger == Some(HandPart::Thumb)
                    || info.numbered.is_some_and(|(id, _)| id == base)
                {
                    HandPart::Thumb
                } else {
                    HandPart::Palm
                },
            )
        } else if let Some(f) = info.finger {
            Some(f)
        } else if let Some((id, _)) = info.numbered {
            id.checked_sub(base)
                .and_then(|k| HandPart::FINGERS.get(k as usize).copied())
        } else {
            // An unnamed joint below a finger joint continues that finger.
            tree.parent[j]
                .and_then(|p| part_of.get(&p).copied())
                .filter(|&p| p != HandPart::Palm)
        };
        match part {
            Some(p) => {
                part_of.insert(j, p);
            }
            None => unmapped.push(j),
        }
    }
    if part_of.is_empty() {
        if let Some(parts) = parts_by_geometry(skeleton, tree, wrist) {
            return (parts, Vec::new(), true);
        }
    }
    let mut parts: [Vec<usize>; 6] = Default::default();
    for (&j, &p) in &part_of {
        parts[p.index()].push(j);
    }
    for part in &mut parts {
        part.sort_by_key(|&j| order_key(skeleton, infos, tree, wrist, j));
    }
    (parts, unmapped, false)
}

/// Five unnamed chains below the wrist: the thumb is the chain pointing furthest from the
/// mean finger direction, and the others are index to little by how close their bases lie
/// to the thumb's side. `None` unless there are exactly five simple chains with a clear shape.
fn parts_by_geometry(skeleton: &Skeleton, tree: &Tree, wrist: usize) -> Option<[Vec<usize>; 6]> {
    let roots = &tree.children[wrist];
    if roots.len() != 5 {
        return None;
    }
    let mut chains: Vec<Vec<usize>> = Vec::new();
    for &r in roots {
        let mut chain = vec![r];
        let mut j = r;
        loop {
            match tree.children[j].as_slice() {
                [] => break,
                [c] => {
                    chain.push(*c);
                    j = *c;
                }
                _ => return None,
            }
        }
        chains.push(chain);
    }
    let base = |c: &Vec<usize>| tree.rest_position(skeleton, wrist, c[0]);
    let tip = |c: &Vec<usize>| {
        let last = *c.last().unwrap_or(&c[0]);
        tree.rest_position(skeleton, wrist, last)
            + skeleton.joints[last].end_site.unwrap_or(Vec3::ZERO)
    };
    let dirs: Vec<Vec3> = chains.iter().map(|c| tip(c).normalize_or_zero()).collect();
    if dirs.contains(&Vec3::ZERO) {
        return None;
    }
    let forward = dirs.iter().copied().sum::<Vec3>().normalize_or_zero();
    if forward == Vec3::ZERO {
        return None;
    }
    let angle = |d: Vec3| d.dot(forward).clamp(-1.0, 1.0).acos();
    let mut by_angle: Vec<usize> = (0..5).collect();
    by_angle.sort_by(|&a, &b| angle(dirs[b]).total_cmp(&angle(dirs[a])));
    let thumb = by_angle[0];
    // The thumb must stand out: clearly more splayed than the next chain.
    if angle(dirs[thumb]) < angle(dirs[by_angle[1]]) + 0.1 {
        return None;
    }
    let lateral = {
        let t = tip(&chains[thumb]);
        (t - forward * t.dot(forward)).normalize_or_zero()
    };
    if lateral == Vec3::ZERO {
        return None;
    }
    let mut others: Vec<usize> = (0..5).filter(|&k| k != thumb).collect();
    others.sort_by(|&a, &b| {
        base(&chains[b])
            .dot(lateral)
            .total_cmp(&base(&chains[a]).dot(lateral))
    });
    let mut parts: [Vec<usize>; 6] = Default::default();
    parts[HandPart::Thumb.index()] = chains[thumb].clone();
    for (part, &k) in HandPart::FINGERS[1..].iter().zip(&others) {
        parts[part.index()] = chains[k].clone();
    }
    Some(parts)
}

/// A label for the naming the hand uses (see [`Convention`]).
fn guess_convention(
    skeleton: &Skeleton,
    infos: &[NameInfo],
    wrist: usize,
    parts: &[Vec<usize>; 6],
) -> Convention {
    let wrist_name = skeleton.joints[wrist].name.as_str();
    let lower = wrist_name.to_ascii_lowercase();
    let finger_names: Vec<&str> = parts
        .iter()
        .flatten()
        .map(|&j| skeleton.joints[j].name.as_str())
        .collect();
    let any_finger = |f: &dyn Fn(&str) -> bool| finger_names.iter().any(|n| f(n));
    // Motive and Biped count fingers from 0; other numbered rigs are not one convention.
    let numbered_from_zero = parts
        .iter()
        .flatten()
        .any(|&j| infos[j].numbered.is_some_and(|n| n.0 == 0));
    let biped = lower.starts_with("bip")
        && lower[3..]
            .chars()
            .next()
            .is_some_and(|c| c.is_ascii_digit());
    if lower.starts_with("mixamorig") {
        Convention::Mixamo
    } else if biped {
        Convention::Biped
    } else if numbered_from_zero {
        Convention::Motive
    } else if any_finger(&|n| n.contains("InHand")) {
        Convention::PerceptionNeuron
    } else if wrist_name.ends_with(".L")
        || wrist_name.ends_with(".R")
        || wrist_name.starts_with("DEF-")
    {
        Convention::Rigify
    } else if lower == "left_wrist" || lower == "right_wrist" {
        Convention::SmplX
    } else if lower.ends_with("_l") || lower.ends_with("_r") {
        Convention::Unreal
    } else if (wrist_name.starts_with("lHand") || wrist_name.starts_with("rHand"))
        || any_finger(&|n| n.starts_with("lMid") || n.starts_with("rMid") || n.contains("Carpal"))
    {
        Convention::Daz
    } else if lower.ends_with("wrist") {
        Convention::Vicon
    } else if lower.ends_with("hand")
        && (finger_names.is_empty() || any_finger(&|n| n.contains("Hand")))
    {
        Convention::HumanIk
    } else {
        Convention::Generic
    }
}

/// What to do when detection fails: a hand-map file, with the skeleton's own likely joints
/// filled in where detection saw them.
fn hint(skeleton: &Skeleton, infos: &[NameInfo], tree: &Tree) -> String {
    let mut file = HandMapFile::default();
    for side in HandSide::ALL {
        let on_side: Vec<usize> = (0..skeleton.joints.len())
            .filter(|&j| infos[j].side == Some(side))
            .collect();
        let name = |j: usize| skeleton.joints[j].name.clone();
        let wrist = on_side.iter().copied().find(|&j| infos[j].wrist);
        let mut spec = HandSpec {
            wrist: wrist.map_or_else(|| format!("<{side} wrist joint>"), name),
            forearm: wrist
                .and_then(|w| find_forearm(infos, tree, w))
                .map(name)
                .or_else(|| Some(format!("<{side} forearm joint>"))),
            ..HandSpec::default()
        };
        for part in HandPart::FINGERS {
            let named: Vec<String> = on_side
                .iter()
                .copied()
                .filter(|&j| infos[j].finger == Some(part) && !infos[j].palm)
                .map(name)
                .collect();
            *spec.part_mut(part) = if named.is_empty() {
                vec![format!("<{side} {part} 1>"), format!("<{side} {part} 2>")]
            } else {
                named
            };
        }
        match side {
            HandSide::Left => file.left = Some(spec),
            HandSide::Right => file.right = Some(spec),
        }
    }
    let example: String = file
        .to_toml()
        .lines()
        .map(|l| {
            if l.is_empty() {
                "\n".to_string()
            } else {
                format!("    {l}\n")
            }
        })
        .collect();
    format!(
        "Name the hand joints in a file and pass it with --hand-map FILE (.toml or .json); \
         each part lists its joints from the hand outwards, parts may be left out, and a \
         body-only skeleton needs only the wrists. For example, hands.toml:\n{}",
        example.trim_end()
    )
}

/// The hands of a skeleton: from the `--hand-map` file when one is given, else detected.
pub fn find_hands(skeleton: &Skeleton, hand_map: Option<&Path>) -> Result<Hands, HandMapError> {
    match hand_map {
        Some(p) => load_hand_map(p, skeleton),
        None => detect_hands(skeleton),
    }
}
