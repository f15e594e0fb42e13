//! fmgpu: finger motion for gesturing characters, estimated from wrist motion (Mousas,
//! Anagnostopoulos, Newbury, SCCG 2015), with the bulk numeric work — segment features and
//! batched dynamic time warping over a whole motion library — in WGSL compute shaders on
//! wgpu, and a CPU mirror of every kernel.
//!
//! The data flows one way: files ([`mocap`]) → wrist trajectories, segments and features
//! ([`motion`], computed on an [`engine::Backend`]) → a motion [`library`] → phase, gesture
//! type and retrieval ([`estimate`]) → finger motion assembled, retargeted and written back
//! ([`synth`]); cross-validation ([`eval`]) runs the same estimation. [`dataset`] generates
//! labelled gesture captures to test and benchmark with.
//!
//! ```
//! use fmgpu::cpu::CpuBackend;
//! use fmgpu::mocap::{detect_hands, parse_bvh};
//! use fmgpu::motion::analysis::{analyze_hand, take_features, AnalysisOptions};
//! use fmgpu::dataset::{generate_take, DatasetConfig, GestureType, TakeSpec};
//! use fmgpu::mocap::{bvh_to_string, HandSide, WriteOptions};
//!
//! // A generated "ok" gesture, written as BVH text and read back as a user's file would be.
//! let spec = TakeSpec::Gesture { gesture: GestureType::Ok, rep: 0, variant: 0, extra_stroke: false };
//! let take = generate_take(&DatasetConfig::default(), "ok.bvh", &spec).unwrap();
//! let text = bvh_to_string(&take.bvh, &WriteOptions::default()).unwrap();
//! let bvh = parse_bvh(text.as_bytes()).unwrap();
//!
//! // Find the right hand, cut its wrist motion at speed maxima, and measure each segment.
//! let hands = detect_hands(&bvh.skeleton).unwrap();
//! let right = hands.get(HandSide::Right).unwrap();
//! let hand = analyze_hand(&bvh, right, &AnalysisOptions::default()).unwrap();
//! let features = take_features(&CpuBackend::new(), &[&hand]).unwrap().remove(0);
//! assert_eq!(hand.segments.len(), 3); // preparation, stroke, retraction
//! assert!(features[1].distance > 0.0);
//! ```
pub mod backend;
pub mod batch;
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
pub mod synth;
