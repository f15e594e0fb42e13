//! Arguments and helpers several subcommands share: input file lists, hand selection,
//! label sources, and the progress bar.
use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use fmgpu::estimate::candidates::PassiveContext;
use fmgpu::estimate::frames::{Confidence, FrameOptions, FrameRestrict, WindowOptions};
use fmgpu::estimate::model::{ModelOptions, PhaseChoice, ScorerChoice};
use fmgpu::estimate::pipeline::{EstimateOptions, FrameTune, Method};
use fmgpu::library::build::LabelSource;
use fmgpu::mocap::hand::HandSide;
use fmgpu::mocap::{read_bvh_with, Bvh, BvhErrorKind, ReadOptions, ReadWarning};
use fmgpu::synth::{SynthOptions, TimeMap, Transitions};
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
    /// Per-frame method: where the window, weights, k and smoothing come from: stored (the
    /// choice `fmgpu index` tuned on the library; tuned now if it has none), now (tune on
    /// the library now) or off (the values below). Giving any of --frames-k,
    /// --frames-window-s, --frames-weights, --frames-smoothing-s turns tuning off.
    #[arg(long, default_value = "stored", value_parser = parse_frame_tune)]
    pub frames_tune: FrameTune,
    /// Per-frame method: library frames averaged per input frame [untuned: 8].
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=64))]
    pub frames_k: Option<u64>,
    /// Per-frame method: the wrist-motion window reaches this far before and after a frame
    /// [untuned: 0.5].
    #[arg(long, value_name = "SECONDS")]
    pub frames_window_s: Option<f32>,
    /// Per-frame method: weights of wrist position, orientation and velocity, `P,O,V`
    /// [untuned: 1,1,0.5].
    #[arg(long, value_delimiter = ',', num_args = 1, value_name = "P,O,V")]
    pub frames_weights: Vec<f32>,
    /// Per-frame method: σ of the temporal smoothing of the estimated poses [untuned: 0.05].
    #[arg(long, value_name = "SECONDS")]
    pub frames_smoothing_s: Option<f32>,
    /// Per-frame method: none (neighbours from any library frame) or type (from the frames
    /// of the segment's estimated phase and gesture type: the paper's hierarchy per frame).
    #[arg(long, default_value = "none", value_parser = parse_restrict)]
    pub frames_restrict: FrameRestrict,
    /// Per-frame method: a frame whose nearest library frame is NEAR times the typical
    /// held-out distance or closer keeps its neighbours' pose; from there to FAR times it is
    /// drawn to the library's mean pose (a gesture the library lacks). `0,0`: off.
    #[arg(long, value_delimiter = ',', num_args = 1, value_name = "NEAR,FAR")]
    pub frames_confidence: Vec<f32>,
    /// Per-frame method: every n-th library frame is a reference.
    #[arg(long, default_value_t = FrameOptions::default().stride)]
    pub frames_stride: usize,
}

fn parse_frame_tune(s: &str) -> Result<FrameTune, String> {
    match s {
        "stored" => Ok(FrameTune::Stored),
        "now" => Ok(FrameTune::Now),
        "off" => Ok(FrameTune::Off),
        _ => Err(format!("unknown tuning {s:?}: stored, now or off")),
    }
}

fn parse_restrict(s: &str) -> Result<FrameRestrict, String> {
    FrameRestrict::parse(s).ok_or_else(|| format!("unknown restriction {s:?}: none or type"))
}

impl MethodArgs {
    /// The estimator's options for `method` with these settings.
    pub fn estimate_options(&self, method: Method) -> anyhow::Result<EstimateOptions> {
        let d = FrameOptions::default();
        let weights = match self.frames_weights.as_slice() {
            [] => [
                d.window.position_weight,
                d.window.orientation_weight,
                d.window.velocity_weight,
            ],
            [p, o, v] if [p, o, v].iter().all(|w| w.is_finite() && **w >= 0.0) => [*p, *o, *v],
            w => bail!("--frames-weights {w:?}: expected three non-negative weights P,O,V"),
        };
        let window_s = self.frames_window_s.unwrap_or(d.window.half_width_s);
        if !(window_s.is_finite() && (0.0..=5.0).contains(&window_s)) {
            bail!("--frames-window-s {window_s}: expected 0 to 5 seconds");
        }
        let smoothing_s = self.frames_smoothing_s.unwrap_or(d.smoothing_s);
        if !(smoothing_s.is_finite() && (0.0..=2.0).contains(&smoothing_s)) {
            bail!("--frames-smoothing-s {smoothing_s}: expected 0 to 2 seconds");
        }
        let fixed = self.frames_k.is_some()
            || self.frames_window_s.is_some()
            || !self.frames_weights.is_empty()
            || self.frames_smoothing_s.is_some();
        Ok(EstimateOptions {
            method,
            blend: self.blend.max(1),
            position_weight: self.position_weight,
            model: self.model_options(),
            frames: FrameOptions {
                window: WindowOptions {
                    half_width_s: window_s,
                    samples_per_side: d.window.samples_per_side,
                    position_weight: weights[0],
                    orientation_weight: weights[1],
                    velocity_weight: weights[2],
                },
                k: self.frames_k.map_or(d.k, |k| k as usize),
                smoothing_s,
                restrict: self.frames_restrict,
                stride: self.frames_stride.max(1),
                confidence: match self.frames_confidence.as_slice() {
                    [] => d.confidence,
                    [near, far] if near.is_finite() && far.is_finite() && near >= &0.0 => {
                        Confidence {
                            near: *near,
                            far: *far,
                        }
                    }
                    c => bail!("--frames-confidence {c:?}: expected NEAR,FAR (e.g. 1.5,3)"),
                },
            },
            frames_tune: if fixed {
                FrameTune::Off
            } else {
                self.frames_tune
            },
            ..EstimateOptions::default()
        })
    }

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

/// How the estimated segments' finger motion is put together, shared by `synth` and `eval`.
#[derive(Args, Debug, Clone)]
pub struct SynthArgs {
    /// Transitions between consecutive segments: local (each hand part switches at its own
    /// best frame, the paper's §5), global (the whole hand at once, Kovar et al.), none (a
    /// cut).
    #[arg(long, value_enum, default_value = "local")]
    pub transitions: TransitionsArg,
    /// How a retrieved segment is laid onto the input's frames: dtw (along the warping
    /// path) or uniform (evenly stretched).
    #[arg(long, value_enum, default_value = "dtw")]
    pub time_map: TimeMapArg,
    /// Length of each transition blend, in seconds.
    #[arg(long, default_value_t = SynthOptions::default().blend_s, value_name = "SECONDS")]
    pub blend_s: f32,
    /// How far around a segment boundary the switch frame is searched, in seconds.
    #[arg(long, default_value_t = SynthOptions::default().search_s, value_name = "SECONDS")]
    pub search_s: f32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum TransitionsArg {
    Local,
    Global,
    None,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum TimeMapArg {
    Dtw,
    Uniform,
}

impl SynthArgs {
    pub fn options(&self) -> anyhow::Result<SynthOptions> {
        for (name, v) in [("--blend-s", self.blend_s), ("--search-s", self.search_s)] {
            if !(v.is_finite() && (0.0..=10.0).contains(&v)) {
                bail!("{name} {v}: expected seconds between 0 and 10");
            }
        }
        Ok(SynthOptions {
            transitions: match self.transitions {
                TransitionsArg::Local => Transitions::Local,
                TransitionsArg::Global => Transitions::Global,
                TransitionsArg::None => Transitions::None,
            },
            time_map: match self.time_map {
                TimeMapArg::Dtw => TimeMap::Dtw,
                TimeMapArg::Uniform => TimeMap::Uniform,
            },
            blend_s: self.blend_s,
            search_s: self.search_s,
            ..SynthOptions::default()
        })
    }
}

/// One hand's tuning: what was chosen and how it did on the held-out frames.
pub fn print_tuning(t: &fmgpu::estimate::tune::FrameTuning) {
    let held_out = match t.held_out {
        fmgpu::estimate::tune::HeldOut::Take => "takes",
        fmgpu::estimate::tune::HeldOut::Block => "blocks",
    };
    match t.chosen_trial() {
        Some(best) => println!(
            "tuned the per-frame method ({} hand, {} held-out {held_out}, {} frames): {}: \
             {:.2}° (mean pose {:.2}°), speed ratio {:.2}",
            t.side.name(),
            t.units,
            t.frames,
            t.describe_choice(),
            best.error_deg,
            t.mean_pose_deg,
            best.speed_ratio
        ),
        None => println!(
            "per-frame method ({} hand): too little to hold out for tuning; defaults kept",
            t.side.name()
        ),
    }
}

/// Fits `options` on one hand of `library` (read from `path`), saying so when the
/// per-frame method had to be tuned now because the library stores no tuning for the hand.
pub fn fit_estimator<'a, B: fmgpu::engine::Backend>(
    backend: &'a B,
    library: &'a fmgpu::library::Library,
    path: &Path,
    side: fmgpu::mocap::HandSide,
    options: EstimateOptions,
) -> anyhow::Result<fmgpu::estimate::pipeline::Estimator<'a, B>> {
    let stored = library.build.frame_tuning.iter().any(|t| t.side == side);
    if options.method == Method::Frames && options.frames_tune == FrameTune::Stored && !stored {
        eprintln!(
            "note: {} stores no per-frame tuning for the {side} hand (built with --no-tune or \
             by an older fmgpu); tuning it now (fmgpu index stores it)",
            path.display()
        );
    }
    let estimator = fmgpu::estimate::pipeline::Estimator::new(backend, library, side, options)
        .with_context(|| format!("fitting the {side}-hand library"))?;
    if options.frames_tune == FrameTune::Now || !stored {
        if let Some(t) = &estimator.tuning {
            print_tuning(t);
        }
    }
    Ok(estimator)
}
