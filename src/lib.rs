//! fmgpu: finger motion for gesturing characters, estimated from wrist motion.
pub mod bench_data;
pub mod estimate;
pub mod fsutil;
pub mod mocap;
pub mod motion;
pub mod rng;
