//! Evaluation: leave-one-out cross-validation of the method and its baselines on a
//! labelled library.
pub mod cross_set;
pub mod cv;
pub mod report;
pub mod segmentation;

pub use cv::{
    cross_validate, cross_validate_with_progress, CvMode, EvalOptions, EvalReport, MethodReport,
};
