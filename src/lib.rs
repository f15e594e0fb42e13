//! fmgpu: finger motion for gesturing characters, estimated from wrist motion.
pub mod cpu;
pub mod engine;
pub mod gpu;
pub mod mocap;
pub mod rng;
