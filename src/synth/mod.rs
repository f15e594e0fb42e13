//! Synthesis (paper §5, §6.3): the estimated segments' finger motion assembled over the
//! whole input with global or per-part (local) transitions and their Eq. 12 costs, then
//! retargeted onto the input's own hand rig (or onto hands added to a hand-less rig) and
//! written into a copy of the input whose body channels are untouched.
//!
//! ```
//! use fmgpu::synth::{assemble, write_fingers, HandFingers, Piece, SynthOptions};
//! # use fmgpu::{dataset::*, mocap::*, library::*, motion::*, estimate::retrieve::AlignedRetrieval};
//! # fn demo(library: &Library, input: &Bvh, side: HandSide, pieces: &[Piece]) -> Result<Bvh, Box<dyn std::error::Error>> {
//! // `pieces`: per estimated segment its frames, phase and retrievals (from the Estimator).
//! let layout = library.working_layout(side).ok_or("no such hand in the library")?;
//! let fps = input.motion.fps() as f32;
//! let hand = assemble(library, pieces, input.motion.num_frames, fps, layout, &SynthOptions::default())?;
//! for t in &hand.transitions {
//!     println!("{} at frame {}: cost {:.4} global, {:.4} local", t.phase_pair(), t.boundary, t.global_cost, t.local_cost);
//! }
//! let hands = detect_hands(&input.skeleton)?;
//! let fingers = [HandFingers { side, layout: hand.layout, rotations: hand.rotations }];
//! let out = write_fingers(input, &hands, &fingers)?;
//! Ok(out.bvh) // write it with fmgpu::mocap::write_bvh
//! # }
//! ```
pub mod assemble;
pub mod batch;
pub mod hands;
pub mod transition;
pub mod write;

pub use crate::motion::retarget::Retarget;
pub use assemble::{Piece, TimeMap, Track};
pub use hands::{add_hand, finger_joint_name};
pub use transition::{assemble, Assembly, SynthOptions, Transition, Transitions};
pub use write::write_rotations;

use crate::library::LibraryError;
use crate::mocap::edit::EditError;
use crate::mocap::hand::{HandMapError, HandSide, Hands};
use crate::mocap::Bvh;
use crate::motion::fingers::HandLayout;
use glam::Quat;

/// Why synthesis cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("nothing to assemble: no segments")]
    NoPieces,
    #[error(
        "segment {piece}: frames {start}..={end} do not lie within the input's {frames} frames"
    )]
    PieceOutOfRange {
        piece: usize,
        start: usize,
        end: usize,
        frames: usize,
    },
    #[error("segment {piece}: nothing was retrieved for it")]
    NothingRetrieved { piece: usize },
    #[error(
        "segment {piece}: retrieved library segment {segment}, but the library has {segments}"
    )]
    UnknownSegment {
        piece: usize,
        segment: u32,
        segments: usize,
    },
    #[error("segment {piece}: a frame map of {found} frames for a segment of {expected}")]
    FrameMap {
        piece: usize,
        expected: usize,
        found: usize,
    },
    #[error("segment {piece} ends at frame {end} but the next starts at {next_start}: segments must follow each other")]
    NotContiguous {
        piece: usize,
        end: usize,
        next_start: usize,
    },
    #[error("frame rate {0}: synthesis needs a positive frame rate")]
    NoFrameRate(f32),
    #[error("the input has no {0} hand (no wrist found for it)")]
    NoHand(HandSide),
    #[error("the library has no {0}-hand segments")]
    NoLibraryHand(HandSide),
    #[error(
        "{side} hand: the finger motion given is of a {layout} hand (fingers are not mirrored)"
    )]
    SideMismatch { side: HandSide, layout: HandSide },
    #[error(
        "{side} hand: {found} finger rotations given, {expected} needed (frames × finger joints)"
    )]
    RotationCount {
        side: HandSide,
        expected: usize,
        found: usize,
    },
    #[error("joint {joint:?} has {count} rotation channels about repeated axes; synthesis writes one, two or three distinct axes")]
    RotationChannels { joint: String, count: usize },
    #[error(transparent)]
    Library(#[from] LibraryError),
    #[error("adding finger joints: {0}")]
    Edit(#[from] EditError),
    #[error("the hands of the synthesised skeleton: {0}")]
    HandMap(#[from] HandMapError),
}

/// One hand's finger motion over a take of `frames` frames at `fps` from its estimate, in
/// the library's working layout for that hand: the per-frame method's motion as it is,
/// else the segments' retrievals assembled with the transitions `options` ask for. `synth`
/// and `eval` both take a take's motion from here.
pub fn take_motion(
    library: &crate::library::Library,
    side: HandSide,
    estimate: &crate::estimate::pipeline::TakeEstimate,
    frames: usize,
    fps: f32,
    options: &SynthOptions,
) -> Result<Assembly, SynthError> {
    let layout = library
        .working_layout(side)
        .ok_or(SynthError::NoLibraryHand(side))?;
    if let Some(rotations) = &estimate.fingers {
        if rotations.len() != frames * layout.joints.len() {
            return Err(SynthError::RotationCount {
                side,
                expected: frames * layout.joints.len(),
                found: rotations.len(),
            });
        }
        return Ok(Assembly {
            layout: layout.clone(),
            frames,
            rotations: rotations.clone(),
            tracks: Vec::new(),
            transitions: Vec::new(),
            blend_frames: 0.0,
        });
    }
    let pieces: Vec<Piece> = estimate
        .segments
        .iter()
        .map(|e| Piece {
            start: e.start,
            end: e.end,
            phase: e.phase,
            retrieved: &e.retrieved,
        })
        .collect();
    assemble(library, &pieces, frames, fps, layout, options)
}

/// One input's synthesis: each hand's assembled motion (in the library's working layout)
/// and the input with those fingers.
#[derive(Clone, Debug)]
pub struct Synthesis {
    pub assemblies: Vec<(HandSide, Assembly)>,
    pub output: Synthesized,
}

/// Gives `input` the finger motion of its hands' estimates: each hand's [`take_motion`],
/// written into a copy of the input by [`write_fingers`]. `fmgpu synth` and the Python
/// package both synthesise through here.
pub fn synthesize(
    library: &crate::library::Library,
    input: &Bvh,
    hands: &Hands,
    estimates: &[(HandSide, &crate::estimate::pipeline::TakeEstimate)],
    options: &SynthOptions,
) -> Result<Synthesis, SynthError> {
    let frames = input.motion.num_frames;
    let fps = input.motion.fps() as f32;
    let mut assemblies = Vec::with_capacity(estimates.len());
    for &(side, estimate) in estimates {
        assemblies.push((
            side,
            take_motion(library, side, estimate, frames, fps, options)?,
        ));
    }
    let fingers: Vec<HandFingers> = assemblies
        .iter()
        .map(|(side, a)| HandFingers {
            side: *side,
            layout: a.layout.clone(),
            rotations: a.rotations.clone(),
        })
        .collect();
    let output = write_fingers(input, hands, &fingers)?;
    Ok(Synthesis { assemblies, output })
}

/// Finger motion for one hand of an input: `frames × joints` local rotations in `layout`
/// (an [`Assembly`]'s, i.e. a library hand's).
#[derive(Clone, Debug)]
pub struct HandFingers {
    pub side: HandSide,
    pub layout: HandLayout,
    pub rotations: Vec<Quat>,
}

/// The input with fingers.
#[derive(Clone, Debug)]
pub struct Synthesized {
    pub bvh: Bvh,
    /// The hands of `bvh` (finger joints renumbered or added).
    pub hands: Hands,
    /// The hands whose finger joints were added (the input had none).
    pub added: Vec<HandSide>,
}

/// A copy of `input` whose finger joints of each given hand carry `fingers`, retargeted
/// from the library's rig to the input's; a hand without finger joints gets them first
/// ([`add_hand`]). Channels other than those finger joints' rotations keep the input's
/// values exactly, and hands not given keep their input fingers.
pub fn write_fingers(
    input: &Bvh,
    hands: &Hands,
    fingers: &[HandFingers],
) -> Result<Synthesized, SynthError> {
    let mut bvh = input.clone();
    let mut maps = hands.clone();
    let mut added = Vec::new();
    for f in fingers {
        if f.layout.side != f.side {
            return Err(SynthError::SideMismatch {
                side: f.side,
                layout: f.layout.side,
            });
        }
        let map = maps.get(f.side).ok_or(SynthError::NoHand(f.side))?;
        if !map.has_fingers() && !f.layout.joints.is_empty() {
            let (b, m) = add_hand(&bvh, &maps, f.side, &f.layout)?;
            bvh = b;
            maps = m;
            added.push(f.side);
        }
    }
    for f in fingers {
        let map = maps.get(f.side).ok_or(SynthError::NoHand(f.side))?;
        let frames = input.motion.num_frames;
        if f.rotations.len() != frames * f.layout.joints.len() {
            return Err(SynthError::RotationCount {
                side: f.side,
                expected: frames * f.layout.joints.len(),
                found: f.rotations.len(),
            });
        }
        let target = HandLayout::of(&bvh.skeleton, map);
        let rotations = Retarget::new(&f.layout, &target).apply_frames(&f.rotations);
        write_rotations(&mut bvh, map, &target, &rotations)?;
    }
    Ok(Synthesized {
        bvh,
        hands: maps,
        added,
    })
}
