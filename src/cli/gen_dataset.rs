//! `fmgpu gen-dataset`: writes a procedural labelled gesture dataset (BVH files plus
//! labels.json and labels.csv), deterministic for a seed; see `fmgpu::dataset`.
use super::Globals;
use anyhow::Context;
use clap::Args;
use fmgpu::dataset::{take_list, write_dataset, DatasetConfig};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

#[derive(Args)]
#[command(after_help = "Example:\n  \
    fmgpu gen-dataset --out datasets_mini --seed 2015 --reps 8 --freeform 3\n      \
    regenerates the committed mini dataset (64 clips + 3 free-form takes) exactly;\n  \
    fmgpu gen-dataset --out /tmp/bench --seed 1 --reps 200 --freeform 30\n      \
    writes a 1630-file archive for benchmarks.")]
pub struct GenDatasetArgs {
    /// Folder to write into (created if missing; files of the same name are replaced).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the generator: the same seed gives byte-identical files.
    #[arg(long, default_value_t = DatasetConfig::default().seed)]
    seed: u64,
    /// Repetitions of each of the eight gesture types.
    #[arg(long, default_value_t = DatasetConfig::default().reps)]
    reps: usize,
    /// Free-form takes (20-28 s each), cycling conversation, debate, directions.
    #[arg(long, default_value_t = DatasetConfig::default().freeform)]
    freeform: usize,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

pub fn run(globals: &Globals, args: GenDatasetArgs) -> anyhow::Result<()> {
    let config = DatasetConfig {
        seed: args.seed,
        reps: args.reps,
        freeform: args.freeform,
        // `--fps` is global: the rate files are read at, and the rate these are written at.
        fps: globals
            .read
            .fps
            .map_or(DatasetConfig::default().fps, |r| r.fps()),
    };
    let total = take_list(&config).len() as u64;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} files, {elapsed} elapsed, {eta} left")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let manifest = write_dataset(&args.out, &config, &|_| bar.inc(1))
        .with_context(|| format!("generating into {}", args.out.display()))?;
    bar.finish_and_clear();
    let frames: usize = manifest.files.iter().map(|f| f.frames).sum();
    if !args.quiet {
        println!(
            "wrote {} files ({frames} frames at {} fps) and labels.json, labels.csv to {}",
            manifest.files.len(),
            config.fps,
            args.out.display()
        );
    }
    Ok(())
}
