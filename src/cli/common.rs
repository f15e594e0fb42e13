//! Arguments and helpers several subcommands share: input file lists, hand selection,
//! label sources, progress, and the skip-and-report rules of batch commands (a summary,
//! `--errors FILE`, and exit status 3 when an input was skipped unless `--allow-skips`).
use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use fmgpu::batch::{find_inputs, BatchSummary, Inputs, Skip};
use fmgpu::estimate::candidates::PassiveContext;
use fmgpu::estimate::frames::{Confidence, FrameOptions, FrameRestrict, WindowOptions};
use fmgpu::estimate::model::{ModelOptions, PhaseChoice, ScorerChoice};
use fmgpu::estimate::pipeline::{EstimateOptions, FrameTune, Method};
use fmgpu::library::build::LabelSource;
use fmgpu::mocap::hand::HandSide;
use fmgpu::mocap::{Bvh, ReadOptions, ReadWarning};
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
/// `*.bvh`, each file once, in path order. What cannot be searched is printed and left
/// out; no file at all is an error. (Batch commands that count skips use
/// [`find_bvh_inputs`].)
pub fn collect_inputs(inputs: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let found = find_bvh_inputs(inputs)?;
    for s in &found.skipped {
        eprintln!("skipped {}", s.message);
    }
    Ok(found.files)
}

/// [`find_inputs`] for BVH files, with a note per duplicate and an error when nothing
/// was found.
pub fn find_bvh_inputs(inputs: &[PathBuf]) -> anyhow::Result<Inputs> {
    let found = find_inputs(inputs, "bvh");
    for l in &found.loops {
        eprintln!(
            "note: {} links back into a folder being searched (a loop): not followed",
            l.display()
        );
    }
    for (dropped, kept) in &found.duplicates {
        eprintln!(
            "note: {} is {} again: used once",
            dropped.display(),
            kept.display()
        );
    }
    if found.files.is_empty() {
        for s in &found.skipped {
            eprintln!("skipped {}", s.message);
        }
        bail!("no .bvh files found in the inputs given");
    }
    Ok(found)
}

/// Ends a process with a chosen status (its message, if any, printed as an error).
#[derive(Debug)]
pub struct Exit {
    pub code: u8,
    pub message: Option<String>,
}

impl std::fmt::Display for Exit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.message.as_deref().unwrap_or(""))
    }
}

impl std::error::Error for Exit {}

/// Exit status of a batch command that finished its output but skipped inputs.
pub const EXIT_SKIPPED: u8 = 3;

/// `--errors FILE` and `--allow-skips`: what a batch command does with skipped inputs.
#[derive(Args, Debug, Clone, Default)]
pub struct SkipArgs {
    /// Write every skipped input with its reason to FILE (JSON: used, skipped[path,
    /// reason, message]).
    #[arg(long, value_name = "FILE")]
    pub errors: Option<PathBuf>,
    /// Exit 0 even if some inputs were skipped (by default that is exit status 3).
    #[arg(long)]
    pub allow_skips: bool,
}

impl SkipArgs {
    /// Prints each skip and writes `--errors`.
    fn report(&self, summary: &BatchSummary) -> anyhow::Result<()> {
        for s in &summary.skipped {
            eprintln!("skipped ({}) {}", s.reason.name(), s.message);
        }
        if let Some(path) = &self.errors {
            summary.write_json(path)?;
        }
        Ok(())
    }

    /// A batch that produced nothing: the skips reported as [`SkipArgs::finish`] does, then
    /// `why` as the error (exit status 1, whatever `--allow-skips` says).
    pub fn nothing_done(&self, summary: &BatchSummary, why: String) -> anyhow::Result<()> {
        self.report(summary)?;
        bail!(why)
    }

    /// Prints each skip and the summary line, writes `--errors`, and fails with
    /// [`EXIT_SKIPPED`] when anything was skipped and skips are not allowed.
    pub fn finish(&self, summary: &BatchSummary, what: &str) -> anyhow::Result<()> {
        self.report(summary)?;
        if summary.skipped.is_empty() {
            return Ok(());
        }
        eprintln!("{}", summary.line(what));
        if self.allow_skips {
            return Ok(());
        }
        Err(Exit {
            code: EXIT_SKIPPED,
            message: Some(format!(
                "{} input(s) skipped (listed above{}); --allow-skips accepts that",
                summary.skipped.len(),
                self.errors
                    .as_ref()
                    .map(|p| format!(" and in {}", p.display()))
                    .unwrap_or_default()
            )),
        }
        .into())
    }
}

/// Progress of a batch over files and bytes: a bar on a terminal, a plain line every ten
/// seconds otherwise, nothing with `quiet`.
pub struct BatchProgress {
    bar: Option<ProgressBar>,
    plain: bool,
    what: String,
    start: std::time::Instant,
    last: std::sync::Mutex<std::time::Instant>,
}

impl BatchProgress {
    pub fn new(what: &str, quiet: bool) -> BatchProgress {
        use std::io::IsTerminal;
        let terminal = std::io::stderr().is_terminal();
        let bar = (terminal && !quiet).then(|| {
            let bar = ProgressBar::new(0);
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix} [{bar:30}] {bytes}/{total_bytes} {bytes_per_sec} eta {eta} {msg}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            bar.set_prefix(what.to_string());
            bar
        });
        let now = std::time::Instant::now();
        BatchProgress {
            bar,
            plain: !terminal && !quiet,
            what: what.to_string(),
            start: now,
            last: std::sync::Mutex::new(now),
        }
    }

    /// Reports `files` of `files_total` and `bytes` of `bytes_total` done.
    pub fn update(&self, files: usize, files_total: usize, bytes: u64, bytes_total: u64) {
        let secs = self.start.elapsed().as_secs_f64().max(1e-9);
        let rate = files as f64 / secs;
        if let Some(bar) = &self.bar {
            bar.set_length(bytes_total);
            bar.set_position(bytes);
            bar.set_message(format!("{files}/{files_total} files, {rate:.0} files/s"));
            return;
        }
        if !self.plain {
            return;
        }
        let mut last = self.last.lock().unwrap_or_else(|e| e.into_inner());
        let done = files == files_total;
        if last.elapsed().as_secs() < 10 && !done {
            return;
        }
        *last = std::time::Instant::now();
        let mb = bytes as f64 / 1e6;
        let left = (bytes_total.saturating_sub(bytes)) as f64 / (bytes as f64 / secs).max(1.0);
        eprintln!(
            "{}: {files}/{files_total} files, {mb:.0}/{:.0} MB, {:.1} MB/s, {rate:.1} files/s, eta {left:.0} s",
            self.what,
            bytes_total as f64 / 1e6,
            mb / secs
        );
    }

    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// Reads a BVH file under the global read options, printing what they let through; a
/// frame-count error names the option that accepts it.
pub fn read_input(path: &Path, read: &ReadOptions) -> anyhow::Result<Bvh> {
    read_input_or_skip(path, read).map_err(|s| anyhow::anyhow!(s.message))
}

/// [`read_input`] for batch commands: a file that cannot be read is a [`Skip`] with its
/// reason.
pub fn read_input_or_skip(path: &Path, read: &ReadOptions) -> Result<Bvh, Skip> {
    let (bvh, warnings) = fmgpu::library::build::read_or_skip(path, read)?;
    print_read_warnings(&warnings);
    Ok(bvh)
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
    #[arg(long, default_value_t = 1, value_parser = parse_blend)]
    pub blend: usize,
    /// Weight of the wrist position next to the orientation in the retrieval DTW (0 =
    /// orientation only, as Eq. 10).
    #[arg(long, default_value_t = 0.0, value_parser = parse_weight)]
    pub position_weight: f32,
    /// Per-frame method: where the window, weights, k, smoothing and pull come from: stored
    /// (the choice `fmgpu index` tuned on the library; tuned now if it has none), now (tune
    /// on the library now) or off (the values below). Giving any of --frames-k,
    /// --frames-window-s, --frames-weights, --frames-smoothing-s, --frames-pull turns tuning
    /// off.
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
    /// held-out distance of that frame's class (passive, or its gesture type) or closer
    /// keeps its neighbours' pose; from there to FAR times it is drawn to the library's
    /// median pose (a gesture the library lacks). `0,0`: off [default: 0.8,5].
    #[arg(long, value_delimiter = ',', num_args = 1, value_name = "NEAR,FAR")]
    pub frames_confidence: Vec<f32>,
    /// Per-frame method: how far a fully confident frame goes from the median pose toward
    /// its neighbours' pose, 0 to 1 [untuned: 1]. Less hedges where the library's neighbours
    /// are noisy; the tuning tries 1, 0.75 and 0.5.
    #[arg(long, value_name = "0..1")]
    pub frames_pull: Option<f32>,
    /// Per-frame method: every n-th library frame is a reference.
    #[arg(long, default_value_t = FrameOptions::default().stride)]
    pub frames_stride: usize,
}

/// `--method`'s parser (estimate, synth, the benchmarks).
pub fn parse_method(s: &str) -> Result<Method, String> {
    Method::parse(s)
        .ok_or_else(|| format!("unknown method {s:?}: frames, mousas, flat or joerg2012"))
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
        let pull = self.frames_pull.unwrap_or(d.pull);
        if !(pull.is_finite() && (0.0..=1.0).contains(&pull)) {
            bail!("--frames-pull {pull}: expected 0 to 1");
        }
        let fixed = self.frames_k.is_some()
            || self.frames_window_s.is_some()
            || !self.frames_weights.is_empty()
            || self.frames_smoothing_s.is_some()
            || self.frames_pull.is_some();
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
                    c => bail!("--frames-confidence {c:?}: expected NEAR,FAR (e.g. 0.8,5)"),
                },
                pull,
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

/// A finite number in `lo..=hi` (`what` names it in the error).
pub fn parse_in_range(s: &str, lo: f32, hi: f32, what: &str) -> Result<f32, String> {
    let v: f32 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number"))?;
    if !v.is_finite() || v < lo || v > hi {
        return Err(format!("{what} must be between {lo} and {hi}, not {s}"));
    }
    Ok(v)
}

fn parse_blend(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(k) if (1..=1000).contains(&k) => Ok(k),
        _ => Err(format!(
            "blend must be a whole number from 1 to 1000, not {s}"
        )),
    }
}

fn parse_weight(s: &str) -> Result<f32, String> {
    parse_in_range(s, 0.0, 1e6, "the position weight")
}

/// A smoothing σ in seconds: 0 (none) to 10 s (far wider than any gesture).
pub fn parse_smoothing(s: &str) -> Result<f32, String> {
    parse_in_range(s, 0.0, 10.0, "the smoothing (seconds)")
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
