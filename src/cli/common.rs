//! Arguments and helpers several subcommands share: input file lists, hand selection,
//! label sources, and the progress bar.
use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use fmgpu::estimate::model::{ModelOptions, PassiveContext, PhaseChoice, ScorerChoice};
use fmgpu::library::build::LabelSource;
use fmgpu::mocap::hand::HandSide;
use fmgpu::mocap::{read_bvh_with, Bvh, BvhErrorKind, ReadOptions, ReadWarning};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

/// Which hands to work on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum HandArg {
    Left,
    Right,
    Both,
}

impl HandArg {
    pub fn sides(self) -> Vec<HandSide> {
        match self {
            HandArg::Left => vec![HandSide::Left],
            HandArg::Right => vec![HandSide::Right],
            HandArg::Both => HandSide::ALL.to_vec(),
        }
    }
}

/// `--labels FILE | --label-regex RE`.
#[derive(Args, Debug, Clone)]
pub struct LabelArgs {
    /// CSV of `file,label` rows (file matched by path as given, path relative to the CSV,
    /// or file name).
    #[arg(long, value_name = "FILE", conflicts_with = "label_regex")]
    pub labels: Option<PathBuf>,
    /// Regular expression on file names; its first capture group is the label.
    #[arg(long, value_name = "RE")]
    pub label_regex: Option<String>,
}

impl LabelArgs {
    pub fn source(&self) -> anyhow::Result<LabelSource> {
        Ok(match (&self.labels, &self.label_regex) {
            (Some(p), _) => LabelSource::from_csv(p)?,
            (None, Some(re)) => LabelSource::from_regex(re)?,
            (None, None) => LabelSource::None,
        })
    }
}

/// The BVH files named by `inputs`: files as given, folders searched recursively for
/// `*.bvh` (sorted, so runs are reproducible).
pub fn collect_inputs(inputs: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            walk(p, &mut out).with_context(|| format!("reading folder {}", p.display()))?;
        } else if p.exists() {
            out.push(p.clone());
        } else {
            bail!("{}: no such file or folder", p.display());
        }
    }
    if out.is_empty() {
        bail!("no .bvh files found in the inputs given");
    }
    Ok(out)
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    entries.sort();
    for p in entries {
        if p.is_dir() {
            walk(&p, out)?;
        } else if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("bvh")) {
            out.push(p);
        }
    }
    Ok(())
}

/// Reads a BVH file under the global read options, printing what they let through; a
/// frame-count error names the option that accepts it.
pub fn read_input(path: &Path, read: &ReadOptions) -> anyhow::Result<Bvh> {
    match read_bvh_with(path, read) {
        Ok((bvh, warnings)) => {
            print_read_warnings(&warnings);
            Ok(bvh)
        }
        Err(e) => {
            let count = e
                .parse_error()
                .is_some_and(|p| p.kind == BvhErrorKind::FrameCountMismatch);
            if count && !read.accept_frame_count {
                bail!("{e}\n  (--accept-frame-count reads the whole frames the file holds)");
            }
            Err(e.into())
        }
    }
}

/// One `warning:` line on stderr per warning (each file's own, so once per file).
pub fn print_read_warnings(warnings: &[ReadWarning]) {
    for w in warnings {
        eprintln!("warning: {w}");
    }
}

/// A progress bar on stderr for `total` files (hidden when stderr is not a terminal).
pub fn progress_bar(total: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {elapsed_precise}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// The paper's method's settings, shared by `estimate` and `eval`.
#[derive(Args, Debug, Clone)]
pub struct MethodArgs {
    /// Phase decision: knn, printed, gaussian, pooled (all six features), sum, or, and
    /// (Eq. 1 over distance and orientation), or auto (best leave-one-out on the library).
    /// knn is the default because it carries best to free-form inputs (see README).
    #[arg(long, default_value = "knn", value_parser = parse_phase)]
    pub phase: PhaseChoice,
    /// Gesture-type scorer: auto (best leave-one-out on the library), printed (Eq. 9),
    /// gaussian, pooled or knn.
    #[arg(long, default_value = "auto", value_parser = parse_scorer)]
    pub scorer: ScorerChoice,
    /// Retrieval searches the active segments of this many best-scoring types; the
    /// retrieved segment's type is the answer (1 = the estimated type only, as the paper).
    #[arg(long, default_value_t = ModelOptions::default().type_shortlist)]
    pub type_shortlist: usize,
    /// How a preparation or retraction is retrieved: take (the one that belongs to the
    /// stroke retrieved next to it), type (any of the stroke's type), off (any, as the paper).
    #[arg(long, default_value = "take", value_parser = parse_passive_context)]
    pub passive_context: PassiveContext,
    /// Blend the k best retrievals (1 = the single best).
    #[arg(long, default_value_t = 1)]
    pub blend: usize,
    /// Weight of the wrist position next to the orientation in the retrieval DTW (0 =
    /// orientation only, as Eq. 10).
    #[arg(long, default_value_t = 0.0)]
    pub position_weight: f32,
}

impl MethodArgs {
    pub fn model_options(&self) -> ModelOptions {
        ModelOptions {
            phase: self.phase,
            scorer: self.scorer,
            type_shortlist: self.type_shortlist.max(1),
            passive_context: self.passive_context,
            ..ModelOptions::default()
        }
    }
}

fn parse_phase(s: &str) -> Result<PhaseChoice, String> {
    PhaseChoice::parse(s).ok_or_else(|| {
        format!("unknown phase choice {s:?}: auto, sum, or, and, printed, gaussian, pooled or knn")
    })
}

fn parse_passive_context(s: &str) -> Result<PassiveContext, String> {
    PassiveContext::parse(s)
        .ok_or_else(|| format!("unknown passive context {s:?}: take, type or off"))
}

fn parse_scorer(s: &str) -> Result<ScorerChoice, String> {
    ScorerChoice::parse(s)
        .ok_or_else(|| format!("unknown scorer {s:?}: auto, printed, gaussian, pooled or knn"))
}
