//! `fmgpu gen-dataset`: writes a procedural labelled gesture dataset (BVH files plus
//! labels.json and labels.csv), deterministic for a seed; see `fmgpu::dataset`.
use super::Globals;
use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use fmgpu::dataset::{take_list, write_dataset, DatasetConfig, Preset, HARD_DEFAULT_TYPES};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    fmgpu gen-dataset --out datasets_mini --seed 2015 --reps 8 --freeform 3\n      \
    regenerates the committed mini dataset (64 clips + 3 free-form takes) exactly;\n  \
    fmgpu gen-dataset --out /tmp/bench --seed 1 --reps 200 --freeform 30\n      \
    writes a 1630-file archive for benchmarks;\n  \
    fmgpu gen-dataset --preset hard --out /tmp/hard --seed 1\n      \
    a hard set (24 types x 4 clips + 4 long takes, 30 fps) to evaluate on;\n  \
    fmgpu gen-dataset --preset hard --types 3 --reps 1 --freeform 0 --out datasets_mini/hard\n      \
    regenerates the committed small hard set exactly.")]
pub struct GenDatasetArgs {
    /// Folder to write into (created if missing; files of the same name are replaced).
    #[arg(long)]
    out: PathBuf,
    /// easy: the paper's eight gesture types, finger shape nearly a function of the type,
    /// wrist speeds designed for a clean segmentation. hard: as hard as real captures
    /// (20-40 made-up types of 1-4 sub-gestures, fingers only partly tied to the wrist,
    /// strokes often the fastest part, long takes); see datasets_mini/README.md.
    #[arg(long, value_enum, default_value = "easy")]
    preset: PresetArg,
    /// Gesture types of the hard preset (1-40, default 24; the easy preset has eight).
    #[arg(long, value_name = "N")]
    types: Option<usize>,
    /// Seed of the generator: the same seed gives byte-identical files.
    #[arg(long, default_value_t = DatasetConfig::default().seed)]
    seed: u64,
    /// Repetitions of each gesture type (default 8 easy, 4 hard).
    #[arg(long)]
    reps: Option<usize>,
    /// Free-form takes: 20-23 s each cycling conversation, debate, directions (easy,
    /// default 3), or 20-40 s of one type each, cycling through the types (hard, default 4).
    #[arg(long)]
    freeform: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum PresetArg {
    Easy,
    Hard,
}

pub fn run(globals: &Globals, args: GenDatasetArgs) -> anyhow::Result<()> {
    let defaults = match args.preset {
        PresetArg::Easy => DatasetConfig::default(),
        PresetArg::Hard => DatasetConfig::hard(),
    };
    let preset = match (args.preset, args.types) {
        (PresetArg::Easy, Some(_)) => bail!("--types is for --preset hard (easy has eight)"),
        (PresetArg::Easy, None) => Preset::Easy,
        (PresetArg::Hard, types) => Preset::Hard {
            types: types.unwrap_or(HARD_DEFAULT_TYPES),
        },
    };
    let config = DatasetConfig {
        seed: args.seed,
        reps: args.reps.unwrap_or(defaults.reps),
        freeform: args.freeform.unwrap_or(defaults.freeform),
        // `--fps` is global: the rate files are read at, and the rate these are written at.
        fps: globals.read.fps.map_or(defaults.fps, |r| r.fps()),
        preset,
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
