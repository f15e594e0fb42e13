//! Estimation (paper §4): the phase of each segment, the gesture type of the active ones,
//! and the library segment whose finger motion fits it best.
pub mod candidates;
pub mod frames;
pub mod gesture_type;
pub mod joerg;
pub mod model;
pub mod phase;
pub mod pipeline;
pub mod report;
pub mod retrieve;
pub mod stats;
pub mod tune;

pub use gesture_type::{Scorer, TypeDecision, TypeModel};
pub use phase::{PhaseDecision, PhaseModel, PhaseRule};
pub use stats::FeatureRow;
