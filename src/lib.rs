//! fmgpu: finger motion for gesturing characters, estimated from wrist motion.
pub mod bench_data;
pub mod cpu;
pub mod dataset;
pub mod engine;
pub mod estimate;
pub mod eval;
pub mod fsutil;
pub mod gpu;
pub mod library;
pub mod mocap;
pub mod motion;
pub mod rng;
