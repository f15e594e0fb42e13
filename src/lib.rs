//! fmgpu: finger motion for gesturing characters, estimated from wrist motion.
pub mod dataset;
pub mod fsutil;
pub mod mocap;
pub mod rng;
