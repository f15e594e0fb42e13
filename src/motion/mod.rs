//! Wrist motion, pure host logic: the wrist trajectory of a hand, its segmentation at speed
//! maxima, and the per-segment features (computed by an engine backend).
pub mod analysis;
pub mod fingers;
pub mod retarget;
pub mod segment;
pub mod wrist;

pub use segment::{Phase, Role, Segment, SegmentOptions};
