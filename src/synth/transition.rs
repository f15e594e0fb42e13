//! The whole input's finger motion from its pieces, with a transition at every boundary:
//! global (Kovar, Gleicher, Pighin 2002: the whole hand switches at the frame t_O of least
//! pose distance near the boundary, blended by slerp over T) or local (paper §5, Eq. 11:
//! each hand part switches at its own frame of least distance inside [t_O, t_O + T]), and
//! the Eq. 12 cost of every transition.
//!
//! Distances and costs use one measure: per joint the rotation vector of A_j⁻¹ B_j (three
//! degrees of freedom whose squared length is the squared geodesic angle in radians), so a
//! part's distance is Σ_j angle_j², and Eq. 12's c_T = (1/D) Σ_d (A_d − B_d)² is the sum over
//! the hand divided by D = 3 × joints. A local switch can only lower it: each part's frame
//! minimises that part's term over a window that contains t_O.
use super::assemble::{Piece, Source, TimeMap, Track};
use super::SynthError;
use crate::estimate::stats::angle_between;
use crate::library::Library;
use crate::mocap::hand::HandPart;
use crate::motion::fingers::HandLayout;
use crate::motion::Phase;
use glam::Quat;
use serde::Serialize;

/// Which transitions join consecutive pieces.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transitions {
    /// A cut at the boundary frame (for comparison).
    None,
    /// One switch frame for the whole hand.
    Global,
    /// One switch frame per hand part inside the global window (the paper's method).
    #[default]
    Local,
}

impl Transitions {
    pub const ALL: [Transitions; 3] = [Transitions::None, Transitions::Global, Transitions::Local];

    pub fn name(self) -> &'static str {
        match self {
            Transitions::None => "none",
            Transitions::Global => "global",
            Transitions::Local => "local",
        }
    }
}

/// Settings of assembly. Times are in seconds, since inputs differ in frame rate.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct SynthOptions {
    pub time_map: TimeMap,
    pub transitions: Transitions,
    /// Half-width of the window around a boundary searched for the global switch frame
    /// t_O (never past half-way to the neighbouring boundaries).
    pub search_s: f32,
    /// Length T of each blend, and of the window [t_O, t_O + T] the local switches search.
    pub blend_s: f32,
    /// σ of the Gaussian that smooths a DTW frame map (0: the warping path's whole frames,
    /// which repeat and skip library frames where the path runs flat or steep).
    pub map_smoothing_s: f32,
}

impl Default for SynthOptions {
    /// Chosen by measurement on datasets_mini (examples/synth_mini.rs; see README).
    fn default() -> Self {
        SynthOptions {
            time_map: TimeMap::Dtw,
            transitions: Transitions::Local,
            search_s: 0.5,
            blend_s: 0.3,
            map_smoothing_s: 0.05,
        }
    }
}

/// One transition, between the piece ending at `boundary` and the one starting there.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Transition {
    /// The input frame where the incoming piece starts.
    pub boundary: usize,
    pub from: Phase,
    pub to: Phase,
    /// The frames searched for the global switch, inclusive.
    pub window: (usize, usize),
    /// t_O: the frame of least whole-hand distance in `window`.
    pub global_frame: usize,
    /// Each part's own switch frame in [t_O, t_O + T] (`None` for parts the layout lacks),
    /// in [`HandPart::ALL`] order; serialised as an object keyed by part name.
    #[serde(serialize_with = "by_part_name")]
    pub part_frames: [Option<usize>; 6],
    /// Eq. 12 at t_O for the whole hand.
    pub global_cost: f32,
    /// Eq. 12 with every part at its own switch frame.
    pub local_cost: f32,
}

/// `{"thumb": 40, "index": 50, …}`, parts the layout lacks left out.
fn by_part_name<S: serde::Serializer>(
    frames: &[Option<usize>; 6],
    s: S,
) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeMap;
    let mut map = s.serialize_map(None)?;
    for part in HandPart::ALL {
        if let Some(f) = frames[part.index()] {
            map.serialize_entry(part.name(), &f)?;
        }
    }
    map.end()
}

impl Transition {
    /// "passive→active" and the like.
    pub fn phase_pair(&self) -> String {
        format!("{}→{}", self.from.name(), self.to.name())
    }
}

/// A hand's finger motion over the whole input.
#[derive(Clone, Debug)]
pub struct Assembly {
    /// The layout of `rotations` (the working layout assembly was given).
    pub layout: HandLayout,
    pub frames: usize,
    /// `frames × joints` local rotations.
    pub rotations: Vec<Quat>,
    /// Each piece's own motion on the input's timeline, past its ends as far as the
    /// transitions needed.
    pub tracks: Vec<Track>,
    /// One per boundary, in order.
    pub transitions: Vec<Transition>,
    /// The blend length T in frames.
    pub blend_frames: f32,
}

/// The smooth step 3u² − 2u³ on [0, 1], 0 before and 1 after: zero slope at both ends
/// (the blend eases in and out); its steepest slope is 1.5 at u = ½.
pub fn ease(u: f32) -> f32 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// Spherical interpolation along the shorter arc (q and −q are one rotation).
pub fn slerp(a: Quat, b: Quat, t: f32) -> Quat {
    let b = if a.dot(b) < 0.0 { -b } else { b };
    let dot = a.dot(b).min(1.0);
    if dot > 0.9995 {
        return a.lerp(b, t).normalize();
    }
    let theta = dot.acos();
    let s = theta.sin();
    let (wa, wb) = (((1.0 - t) * theta).sin() / s, (t * theta).sin() / s);
    Quat::from_vec4(glam::Vec4::from(a) * wa + glam::Vec4::from(b) * wb).normalize()
}

/// Joint indices of each part in a layout, in [`HandPart::ALL`] order.
fn parts_of(layout: &HandLayout) -> [Vec<usize>; 6] {
    let mut parts: [Vec<usize>; 6] = Default::default();
    for (j, joint) in layout.joints.iter().enumerate() {
        parts[joint.part.index()].push(j);
    }
    parts
}

/// Σ_j angle(a_j, b_j)² over `joints`, radians².
pub fn pose_distance(a: &[Quat], b: &[Quat], joints: &[usize]) -> f32 {
    joints
        .iter()
        .map(|&j| angle_between(a[j], b[j]).powi(2))
        .sum()
}

/// The first frame of least `cost` in `lo..=hi`.
fn argmin(lo: usize, hi: usize, cost: impl Fn(usize) -> f32) -> usize {
    let mut best = (lo, f32::INFINITY);
    for t in lo..=hi {
        let c = cost(t);
        if c < best.1 {
            best = (t, c);
        }
    }
    best.0
}

/// Checks the pieces against each other, the input's length and the library.
fn check(library: &Library, pieces: &[Piece], frames: usize) -> Result<(), SynthError> {
    if pieces.is_empty() {
        return Err(SynthError::NoPieces);
    }
    for (i, p) in pieces.iter().enumerate() {
        if p.start > p.end || p.end >= frames {
            return Err(SynthError::PieceOutOfRange {
                piece: i,
                start: p.start,
                end: p.end,
                frames,
            });
        }
        if p.retrieved.is_empty() {
            return Err(SynthError::NothingRetrieved { piece: i });
        }
        for a in p.retrieved {
            if a.segment as usize >= library.len() {
                return Err(SynthError::UnknownSegment {
                    piece: i,
                    segment: a.segment,
                    segments: library.len(),
                });
            }
            if a.frames.len() != p.end - p.start + 1 {
                return Err(SynthError::FrameMap {
                    piece: i,
                    expected: p.end - p.start + 1,
                    found: a.frames.len(),
                });
            }
        }
        if let Some(next) = pieces.get(i + 1) {
            if next.start != p.end && next.start != p.end + 1 {
                return Err(SynthError::NotContiguous {
                    piece: i,
                    end: p.end,
                    next_start: next.start,
                });
            }
        }
    }
    Ok(())
}

/// One hand's finger motion over an input of `frames` frames at `fps`, in `layout` (the
/// library's layout for that hand; segments of other rigs are retargeted to it), from its
/// pieces in order. Frames before the first piece or after the last continue those.
pub fn assemble(
    library: &Library,
    pieces: &[Piece],
    frames: usize,
    fps: f32,
    layout: &HandLayout,
    options: &SynthOptions,
) -> Result<Assembly, SynthError> {
    check(library, pieces, frames)?;
    if !(fps.is_finite() && fps > 0.0) {
        return Err(SynthError::NoFrameRate(fps));
    }
    let blend = (options.blend_s.max(0.0) * fps).max(0.0);
    let search = (options.search_s.max(0.0) * fps).round() as usize;
    let smoothing = options.map_smoothing_s.max(0.0) * fps;
    // Tracks reach far enough for a window, a global and a local blend after it.
    let margin = search + 2 * blend.ceil() as usize + 2;
    let mut source = Source::new(library, layout);
    let last = pieces.len() - 1;
    let tracks = pieces
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let first = if i == 0 {
                0
            } else {
                p.start.saturating_sub(margin)
            };
            let end = if i == last {
                frames - 1
            } else {
                (p.end + margin).min(frames - 1)
            };
            source.track(p, first, end, options.time_map, smoothing)
        })
        .collect::<Result<Vec<Track>, SynthError>>()?;

    let parts = parts_of(layout);
    let all: Vec<usize> = (0..layout.joints.len()).collect();
    let dof = (3 * layout.joints.len()).max(1) as f32;
    let boundaries: Vec<usize> = pieces[1..].iter().map(|p| p.start).collect();
    // Global switch frames first: each local window ends at the next one.
    let mut transitions: Vec<Transition> = Vec::with_capacity(boundaries.len());
    for (k, &b) in boundaries.iter().enumerate() {
        let (a_track, b_track) = (&tracks[k], &tracks[k + 1]);
        let prev = if k == 0 {
            pieces[0].start
        } else {
            boundaries[k - 1]
        };
        let next = boundaries.get(k + 1).copied().unwrap_or(pieces[last].end);
        // Never past half-way to the neighbouring boundaries, so switch frames keep their order.
        let lo = b
            .saturating_sub(search)
            .max(prev + (b - prev).div_ceil(2))
            .min(b);
        let hi = (b + search).min(b + (next - b) / 2).max(b);
        let d = |t: usize| pose_distance(a_track.pose(t), b_track.pose(t), &all);
        let t_o = argmin(lo, hi, d);
        transitions.push(Transition {
            boundary: b,
            from: pieces[k].phase,
            to: pieces[k + 1].phase,
            window: (lo, hi),
            global_frame: t_o,
            part_frames: [None; 6],
            global_cost: d(t_o) / dof,
            local_cost: 0.0,
        });
    }
    let span = blend.round() as usize;
    for k in 0..transitions.len() {
        let t_o = transitions[k].global_frame;
        let cap = transitions
            .get(k + 1)
            .map_or(frames - 1, |n| n.global_frame)
            .max(t_o);
        let hi = (t_o + span).min(cap);
        let (a_track, b_track) = (&tracks[k], &tracks[k + 1]);
        let mut local = 0.0;
        for part in HandPart::ALL {
            let joints = &parts[part.index()];
            if joints.is_empty() {
                continue;
            }
            let d = |t: usize| pose_distance(a_track.pose(t), b_track.pose(t), joints);
            let l = argmin(t_o, hi, d);
            transitions[k].part_frames[part.index()] = Some(l);
            local += d(l);
        }
        transitions[k].local_cost = local / dof;
    }

    // Per part and boundary, when the switch starts and how long it takes.
    let (switch, length): (Vec<[usize; 6]>, f32) = match options.transitions {
        Transitions::None => (boundaries.iter().map(|&b| [b; 6]).collect(), 0.0),
        Transitions::Global => (
            transitions.iter().map(|t| [t.global_frame; 6]).collect(),
            blend,
        ),
        Transitions::Local => (
            transitions
                .iter()
                .map(|t| t.part_frames.map(|f| f.unwrap_or(t.global_frame)))
                .collect(),
            blend,
        ),
    };
    let joints = layout.joints.len();
    let mut rotations = Vec::with_capacity(frames * joints);
    // Per part, how many switches have finished by frame t (frames rise, so it only grows).
    let mut finished = [0usize; 6];
    for t in 0..frames {
        for (p, done) in finished.iter_mut().enumerate() {
            while *done < switch.len() && switch[*done][p] as f32 + length <= t as f32 {
                *done += 1;
            }
        }
        for (j, joint) in layout.joints.iter().enumerate() {
            let p = joint.part.index();
            rotations.push(blended(&tracks, &switch, finished[p], p, j, t, length));
        }
    }
    Ok(Assembly {
        layout: layout.clone(),
        frames,
        rotations,
        tracks,
        transitions,
        blend_frames: blend,
    })
}

/// Joint `j` (of part `p`) at frame `t`: the piece after the `done` finished switches,
/// then each later switch under way blended in by its ease weight (switch frames rise with
/// the boundary, so the first one not yet started ends the list).
fn blended(
    tracks: &[Track],
    switch: &[[usize; 6]],
    done: usize,
    p: usize,
    j: usize,
    t: usize,
    length: f32,
) -> Quat {
    let mut q = tracks[done].pose(t)[j];
    for (k, s) in switch.iter().enumerate().skip(done) {
        if s[p] >= t {
            break;
        }
        let w = ease((t - s[p]) as f32 / length);
        q = slerp(q, tracks[k + 1].pose(t)[j], w);
    }
    q
}
