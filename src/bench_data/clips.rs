//! Generated gesture clips for the estimation benchmark: an endless seeded stream of clips
//! whose every prefix holds all gesture types about equally, and a library grown from it in
//! chunks (only one chunk of whole takes alive at a time).
use crate::dataset::{generate_take, take_list, DatasetConfig, GestureType, TakeSpec};
use crate::engine::{Backend, EngineError};
use crate::library::build::{
    analyse_bvh, assemble_into, empty_library, AnalysedTake, BuildOptions, BuildReport,
};
use crate::library::Library;
use crate::rng::Rng;
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Instant;

/// Why a generated library could not be grown.
#[derive(Debug, thiserror::Error)]
pub enum GrowError {
    #[error("computing segment features: {0}")]
    Engine(#[from] EngineError),
    #[error("{0}")]
    Analysis(String),
    #[error("{0} generated clips gave no segments")]
    NoSegments(usize),
    #[error("generated clips without finger joints: has the generator's skeleton changed?")]
    NoFingers,
}

/// Build times of a generated library (seconds).
#[derive(Clone, Debug, Default)]
pub struct Timings {
    pub generate: f64,
    pub analyse: f64,
    pub features: f64,
    /// Clips the generator gave up on (skipped).
    pub failed: usize,
}

/// A clip list in which the eight types take turns (repetition-major), so that any prefix
/// holds them all about equally.
pub fn interleaved_clips(config: &DatasetConfig) -> Vec<(String, TakeSpec)> {
    let list = take_list(config);
    let types = GestureType::ALL.len();
    let reps = config.reps;
    (0..reps * types)
        .filter_map(|k| list.get((k % types) * reps + k / types).cloned())
        .collect()
}

/// Repetitions of each gesture type in one block of a [`ClipStream`].
pub const BLOCK_REPS: usize = 32;

/// An endless seeded sequence of gesture clips: blocks of [`BLOCK_REPS`] repetitions of
/// each type (types taking turns), each block a dataset of its own seed, so what the first
/// N clips are does not depend on how many are drawn in all or in what chunks.
pub struct ClipStream {
    seed: u64,
    block: u64,
    config: DatasetConfig,
    clips: Vec<(String, TakeSpec)>,
    at: usize,
}

impl ClipStream {
    pub fn new(seed: u64) -> ClipStream {
        let mut s = ClipStream {
            seed,
            block: 0,
            config: DatasetConfig::default(),
            clips: Vec::new(),
            at: 0,
        };
        s.load_block();
        s
    }

    fn load_block(&mut self) {
        let block_seed =
            Rng::new(self.seed ^ self.block.wrapping_mul(0x9E37_79B9_7F4A_7C15)).next_u64();
        self.config = DatasetConfig {
            seed: block_seed,
            reps: BLOCK_REPS,
            freeform: 0,
            ..DatasetConfig::default()
        };
        // Names stay unique across blocks: the library tells takes apart by source name.
        self.clips = interleaved_clips(&self.config)
            .into_iter()
            .map(|(file, spec)| (format!("block{:04}/{file}", self.block), spec))
            .collect();
        self.at = 0;
    }

    /// The next clips (at most `n`, fewer at the end of a block) and the configuration that
    /// generates them.
    pub fn next_chunk(&mut self, n: usize) -> (DatasetConfig, &[(String, TakeSpec)]) {
        if self.at >= self.clips.len() {
            self.block += 1;
            self.load_block();
        }
        let start = self.at;
        self.at = (start + n.max(1)).min(self.clips.len());
        (self.config.clone(), &self.clips[start..self.at])
    }
}

/// Generates and analyses `clips` in parallel; clips the generator gives up on are counted
/// in `timings.failed` and skipped.
pub fn generate_and_analyse(
    config: &DatasetConfig,
    clips: &[(String, TakeSpec)],
    options: &BuildOptions,
    timings: &mut Timings,
) -> Result<Vec<AnalysedTake>, GrowError> {
    let t = Instant::now();
    let takes: Vec<_> = clips
        .par_iter()
        .map(|(file, spec)| generate_take(config, file, spec))
        .collect();
    timings.generate += t.elapsed().as_secs_f64();
    let t = Instant::now();
    let analysed: Vec<AnalysedTake> = takes
        .into_par_iter()
        .filter_map(|take| take.ok())
        .map(|take| {
            let path = PathBuf::from(&take.file);
            analyse_bvh(&take.bvh, &path, options).map(|hands| AnalysedTake {
                path,
                label: Some(take.labels.label.clone()),
                hands,
            })
        })
        .collect::<Result<_, _>>()
        .map_err(|e: crate::library::build::FileError| GrowError::Analysis(e.to_string()))?;
    timings.analyse += t.elapsed().as_secs_f64();
    timings.failed += clips.len() - analysed.len();
    Ok(analysed)
}

/// A library grown from a [`ClipStream`] in chunks: only one chunk of whole takes is alive
/// at a time, and a bigger library later continues the same stream.
pub struct LibraryGrower {
    clips: ClipStream,
    options: BuildOptions,
    pub library: Library,
    pub timings: Timings,
    pub report: BuildReport,
}

impl LibraryGrower {
    pub fn new(seed: u64, options: &BuildOptions) -> LibraryGrower {
        LibraryGrower {
            clips: ClipStream::new(seed),
            options: options.clone(),
            library: empty_library(options),
            timings: Timings::default(),
            report: BuildReport::default(),
        }
    }

    /// Adds clips until the library holds at least `target` segments.
    pub fn grow_to<B: Backend>(
        &mut self,
        backend: &B,
        target: usize,
        progress: &dyn Fn(usize, usize),
    ) -> Result<(), GrowError> {
        // A clip gives at least one segment per hand indexed (4.6 over both on average).
        let hands = self.options.sides.len().max(1);
        while self.library.len() < target {
            // Chunks shrink near the target so the library does not overshoot it by much.
            let left = target - self.library.len();
            let (config, clips) = self.clips.next_chunk((left / (2 * hands)).clamp(8, 256));
            let analysed = generate_and_analyse(&config, clips, &self.options, &mut self.timings)?;
            let before = self.library.len();
            let t = Instant::now();
            assemble_into(backend, &mut self.library, &analysed, &mut self.report)?;
            self.timings.features += t.elapsed().as_secs_f64();
            if self.library.len() == before {
                return Err(GrowError::NoSegments(analysed.len()));
            }
            progress(self.library.len().min(target), target);
        }
        if !self.report.hands_without_fingers.is_empty() {
            return Err(GrowError::NoFingers);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interleaved_clips_take_turns_by_type() {
        let config = DatasetConfig {
            seed: 1,
            reps: 3,
            freeform: 0,
            ..DatasetConfig::default()
        };
        let list = take_list(&config);
        let inter = interleaved_clips(&config);
        assert_eq!(inter.len(), list.len());
        // The first eight are repetition 1 of each type, in type order.
        for (k, (file, _)) in inter.iter().take(8).enumerate() {
            let want = format!("gestures/{}_01.bvh", GestureType::ALL[k].name());
            assert_eq!(file, &want);
        }
        assert_eq!(inter[8].0, "gestures/attention_02.bvh");
        let mut a: Vec<_> = list.iter().map(|x| x.0.clone()).collect();
        let mut b: Vec<_> = inter.iter().map(|x| x.0.clone()).collect();
        a.sort();
        b.sort();
        assert_eq!(a, b, "the same clips, reordered");
    }

    #[test]
    fn clip_stream_is_the_same_whatever_the_chunks() {
        let draw = |chunk: usize, total: usize| {
            let mut s = ClipStream::new(7);
            let mut out = Vec::new();
            while out.len() < total {
                let (config, clips) = s.next_chunk(chunk);
                out.extend(
                    clips
                        .iter()
                        .map(|(f, spec)| (config.seed, f.clone(), spec.clone())),
                );
            }
            out.truncate(total);
            out
        };
        let block = 8 * BLOCK_REPS;
        let a = draw(7, block + 20);
        let b = draw(256, block + 20);
        assert_eq!(a, b);
        // A chunk never crosses a block, and the second block has its own seed and names.
        let mut s = ClipStream::new(7);
        assert_eq!(s.next_chunk(block + 5).1.len(), block);
        assert_eq!(s.next_chunk(3).1.len(), 3);
        assert_eq!(a[0].1, "block0000/gestures/attention_01.bvh");
        assert_eq!(a[block].1, "block0001/gestures/attention_01.bvh");
        assert_ne!(a[0].0, a[block].0);
        let names: std::collections::HashSet<&String> = a.iter().map(|x| &x.1).collect();
        assert_eq!(names.len(), a.len(), "clip names repeat");
        // The held-out stream (seed + 1) shares no block seed with the library's.
        let mut held = ClipStream::new(8);
        let held_seeds: Vec<u64> = (0..4)
            .map(|_| {
                let (c, _) = held.next_chunk(block);
                c.seed
            })
            .collect();
        let mut lib = ClipStream::new(7);
        for _ in 0..4 {
            let (c, _) = lib.next_chunk(block);
            assert!(!held_seeds.contains(&c.seed));
        }
    }
}
