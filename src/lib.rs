//! fmgpu: finger motion for gesturing characters, estimated from wrist motion.
pub mod mocap;
pub mod rng;
