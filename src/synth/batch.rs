//! Synthesis over many input files with skip-and-report: where each output goes, reading
//! and analysing each input (a file that cannot be used is a [`Skip`] with its reason),
//! one backend search per hand for a chunk of inputs, then each output assembled, written
//! (atomically) and reported. `fmgpu synth` and the Python package (`fmgpu.synth_files`,
//! which `fmgpu.ray.synth_archive` runs in each task) both synthesise through here, so
//! their outputs and report entries are the same.
use crate::batch::{Skip, SkipReason};
use crate::engine::Backend;
use crate::estimate::pipeline::{Estimator, SegmentEstimate, TakeEstimate};
use crate::estimate::stats::{angle_between, mean_quat};
use crate::library::build::read_or_skip;
use crate::library::Library;
use crate::mocap::hand::HandSide;
use crate::mocap::{find_hands, write_bvh, Bvh, Hands, ReadOptions, ReadWarning, WriteOptions};
use crate::motion::analysis::{analyze_hand, take_features, AnalysisError, HandTake};
use crate::motion::fingers::{finger_rotations, HandLayout};
use crate::motion::retarget::Retarget;
use crate::synth::{synthesize, Assembly, SynthOptions, Synthesis, Transition};
use glam::Quat;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Inputs synthesised per backend search: enough to batch the search, few enough that a
/// chunk's takes stay small in memory.
pub const CHUNK: usize = 16;

/// Why a batch cannot go on at all (a bad input is a [`Skip`], not this).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BatchError(pub String);

/// The error and its causes on one line, `what: why: because`.
fn chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

/// One library segment as the report names it.
#[derive(Serialize)]
pub struct SegmentReport {
    pub start: usize,
    pub end: usize,
    pub phase: &'static str,
    pub gesture: Option<String>,
    pub library_source: Option<String>,
    pub library_frames: Option<(u32, u32)>,
    pub dtw_distance: Option<f32>,
}

/// The finger-pose error of one hand against its true fingers, next to two still poses.
#[derive(Serialize)]
pub struct ErrorReport {
    /// Mean geodesic angle (degrees) over every finger joint the hands share and frame.
    pub synthesised_deg: f32,
    /// The library's mean hand pose, held still.
    pub library_mean_pose_deg: f32,
    /// The rig's rest pose (all finger rotations zero).
    pub rest_pose_deg: f32,
    /// Synthesised over true finger angular speed (1: as lively as the real hand).
    pub speed_ratio: f32,
}

/// The per-frame method's confidence over a hand's frames (see `--frames-confidence`).
#[derive(Serialize)]
pub struct ConfidenceReport {
    /// Mean per-frame confidence in [0, 1].
    pub mean: f32,
    /// Share of frames below full confidence (drawn toward the library's median pose).
    pub low_share: f32,
}

#[derive(Serialize)]
pub struct HandReport {
    pub hand: &'static str,
    /// The estimation method (`--method`).
    pub method: &'static str,
    /// Whether finger joints were added (the input had none for this hand).
    pub fingers_added: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confidence: Option<ConfidenceReport>,
    pub segments: Vec<SegmentReport>,
    pub transitions: Vec<Transition>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<ErrorReport>,
}

/// One input's entry of the report (`fmgpu synth --report`).
#[derive(Serialize)]
pub struct FileReport {
    pub input: String,
    pub output: String,
    pub frames: usize,
    pub transitions: &'static str,
    pub hands: Vec<HandReport>,
}

/// An input and where its output goes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SynthJob {
    pub input: PathBuf,
    pub output: PathBuf,
}

/// Where the output of each of `files` (found in the paths `given`) goes: one input may go
/// to the file `output`; otherwise `output` is a folder and each output keeps the input's
/// path below the given folder it was found in (or its file name). Two inputs bound for the
/// same output, or an output that would replace its input, are errors.
pub fn plan_outputs(
    given: &[PathBuf],
    files: &[PathBuf],
    output: &Path,
) -> Result<Vec<SynthJob>, BatchError> {
    let to_folder = files.len() > 1 || output.is_dir();
    if to_folder && output.exists() && !output.is_dir() {
        return Err(BatchError(format!(
            "{}: several inputs need -o to be a folder, and this is a file",
            output.display()
        )));
    }
    let mut jobs = Vec::with_capacity(files.len());
    if !to_folder {
        if let Some(f) = files.first() {
            jobs.push(SynthJob {
                input: f.clone(),
                output: output.to_path_buf(),
            });
        }
    }
    for f in files.iter().filter(|_| to_folder) {
        let rel = given
            .iter()
            .filter(|g| g.is_dir())
            .find_map(|dir| f.strip_prefix(dir).ok())
            .map(Path::to_path_buf)
            .or_else(|| f.file_name().map(PathBuf::from))
            .unwrap_or_else(|| f.clone());
        jobs.push(SynthJob {
            output: output.join(rel),
            input: f.clone(),
        });
    }
    let mut outputs: Vec<&PathBuf> = jobs.iter().map(|j| &j.output).collect();
    outputs.sort();
    if let Some(w) = outputs.windows(2).find(|w| w[0] == w[1]) {
        return Err(BatchError(format!(
            "two inputs would both be written to {}; give them different names",
            w[0].display()
        )));
    }
    for j in &jobs {
        if same_file(&j.input, &j.output) {
            return Err(BatchError(format!(
                "{}: the output would replace its input; choose another -o",
                j.input.display()
            )));
        }
    }
    Ok(jobs)
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}

/// What one chunk of inputs gave: per job, in the order given, its report entry or why it
/// was skipped; plus the notes and read warnings to pass on.
pub struct ChunkResult {
    pub outcomes: Vec<Result<FileReport, Skip>>,
    /// Things worth saying that skip nothing (a hand an input lacks).
    pub notes: Vec<String>,
    /// What [`ReadOptions`] let through, per file read.
    pub read_warnings: Vec<ReadWarning>,
}

/// One input, read and analysed.
struct Input {
    job: usize,
    bvh: Bvh,
    hands: Hands,
    takes: Vec<HandTake>,
}

/// Synthesis of many inputs against one library, with an estimator per hand fitted once.
pub struct BatchSynth<'a, B: Backend> {
    library: &'a Library,
    estimators: Vec<Estimator<'a, B>>,
    /// Per estimator, its hand's library mean pose (the report's reference point).
    means: Vec<Vec<Quat>>,
    options: SynthOptions,
    hand_map: Option<PathBuf>,
    read: ReadOptions,
    /// The same take with its real fingers (one input only), to score against.
    truth: Option<PathBuf>,
}

impl<'a, B: Backend> BatchSynth<'a, B> {
    pub fn new(
        library: &'a Library,
        estimators: Vec<Estimator<'a, B>>,
        options: SynthOptions,
        hand_map: Option<PathBuf>,
        read: ReadOptions,
        truth: Option<PathBuf>,
    ) -> Result<Self, BatchError> {
        let means = estimators
            .iter()
            .map(|e| library_mean_pose(library, e.side()))
            .collect::<Result<_, _>>()?;
        Ok(BatchSynth {
            library,
            estimators,
            means,
            options,
            hand_map,
            read,
            truth,
        })
    }

    pub fn options(&self) -> &SynthOptions {
        &self.options
    }

    /// Synthesises `jobs` (at most a [`CHUNK`] at a time is best): every input that can be
    /// used gets its output written and a report entry; one that cannot is a [`Skip`].
    /// Only a failure of the backend itself stops the chunk.
    pub fn run(&self, backend: &B, jobs: &[SynthJob]) -> Result<ChunkResult, BatchError> {
        let mut result = ChunkResult {
            outcomes: Vec::with_capacity(jobs.len()),
            notes: Vec::new(),
            read_warnings: Vec::new(),
        };
        let mut inputs = Vec::new();
        let mut read_skips: Vec<Option<Skip>> = vec![None; jobs.len()];
        for (j, job) in jobs.iter().enumerate() {
            match self.read_take(&job.input, &mut result) {
                Ok((bvh, hands, takes)) => inputs.push(Input {
                    job: j,
                    bvh,
                    hands,
                    takes,
                }),
                Err(skip) => read_skips[j] = Some(skip),
            }
        }
        let estimates = self.estimate_inputs(backend, &inputs)?;
        let mut finished: Vec<Option<Result<FileReport, Skip>>> =
            read_skips.into_iter().map(|s| s.map(Err)).collect();
        for (input, per_hand) in inputs.iter().zip(estimates) {
            let job = &jobs[input.job];
            let report = self.finish(job, input, &per_hand, &mut result.read_warnings);
            finished[input.job] = Some(report.map_err(|e| Skip {
                path: job.input.clone(),
                reason: SkipReason::OutputFailed,
                message: format!("{}: {e}", job.input.display()),
            }));
        }
        result.outcomes = finished
            .into_iter()
            .map(|o| o.ok_or_else(|| BatchError("an outcome per input".into())))
            .collect::<Result<_, _>>()?;
        Ok(result)
    }

    /// Reads an input and analyses the hands there are estimators for; a file that cannot
    /// be used is a [`Skip`] with its reason.
    fn read_take(
        &self,
        path: &Path,
        result: &mut ChunkResult,
    ) -> Result<(Bvh, Hands, Vec<HandTake>), Skip> {
        let skip = |reason, message: String| Skip {
            path: path.to_path_buf(),
            reason,
            message: format!("{}: {message}", path.display()),
        };
        let (bvh, warnings) = read_or_skip(path, &self.read)?;
        result.read_warnings.extend(warnings);
        let hands = find_hands(&bvh.skeleton, self.hand_map.as_deref())
            .map_err(|e| skip(SkipReason::NoHands, e.to_string()))?;
        let mut takes = Vec::new();
        for e in &self.estimators {
            let Some(map) = hands.get(e.side()) else {
                result.notes.push(format!(
                    "{}: no {} hand found; it is left as it is",
                    path.display(),
                    e.side()
                ));
                continue;
            };
            let take = analyze_hand(&bvh, map, &self.library.build.analysis).map_err(|e| {
                let reason = match e {
                    AnalysisError::Invalid(_) => SkipReason::Malformed,
                    _ => SkipReason::BadMotion,
                };
                skip(reason, e.to_string())
            })?;
            takes.push(take);
        }
        if takes.is_empty() {
            return Err(skip(SkipReason::NoHands, "no hand to synthesise".into()));
        }
        Ok((bvh, hands, takes))
    }

    /// Per input, per analysed hand, the segment estimates (one search batch per hand).
    fn estimate_inputs(
        &self,
        backend: &B,
        inputs: &[Input],
    ) -> Result<Vec<Vec<TakeEstimate>>, BatchError> {
        let all: Vec<&HandTake> = inputs.iter().flat_map(|i| &i.takes).collect();
        let features = take_features(backend, &all)
            .map_err(|e| BatchError(format!("computing segment features: {}", chain(&e))))?;
        let mut out: Vec<Vec<TakeEstimate>> = inputs
            .iter()
            .map(|i| vec![TakeEstimate::default(); i.takes.len()])
            .collect();
        for e in &self.estimators {
            let mut batch = Vec::new();
            let mut owners = Vec::new();
            let mut k = 0;
            for (i, input) in inputs.iter().enumerate() {
                for (t, take) in input.takes.iter().enumerate() {
                    if take.side == e.side() {
                        batch.push((take, &features[k][..]));
                        owners.push((i, t));
                    }
                    k += 1;
                }
            }
            let estimates = e
                .estimate_takes(&batch)
                .map_err(|e| BatchError(chain(&e)))?;
            for ((i, t), estimates) in owners.into_iter().zip(estimates) {
                out[i][t] = estimates;
            }
        }
        Ok(out)
    }

    /// Assembles, writes and reports one input.
    fn finish(
        &self,
        job: &SynthJob,
        input: &Input,
        estimates: &[TakeEstimate],
        read_warnings: &mut Vec<ReadWarning>,
    ) -> Result<FileReport, String> {
        let library = self.library;
        let frames = input.bvh.motion.num_frames;
        let per_hand: Vec<(HandSide, &TakeEstimate)> = input
            .takes
            .iter()
            .zip(estimates)
            .map(|(take, est)| (take.side, est))
            .collect();
        let Synthesis {
            assemblies,
            output: out,
        } = synthesize(library, &input.bvh, &input.hands, &per_hand, &self.options)
            .map_err(|e| chain(&e))?;
        if let Some(dir) = job.output.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| format!("creating {}: {}", dir.display(), chain(&e)))?;
        }
        write_bvh(&job.output, &out.bvh, &WriteOptions::default())
            .map_err(|e| format!("writing {}: {}", job.output.display(), chain(&e)))?;

        let truth = match &self.truth {
            Some(p) => {
                let (bvh, warnings) = read_or_skip(p, &self.read).map_err(|s| s.message)?;
                read_warnings.extend(warnings);
                Some(bvh)
            }
            None => None,
        };
        let mut hands = Vec::new();
        for ((side, a), est) in assemblies.iter().zip(estimates) {
            let e = self
                .estimators
                .iter()
                .position(|e| e.side() == *side)
                .ok_or("an estimator per hand")?;
            // Scored against the truth, else against the input's own fingers, if it has some.
            let real = truth.as_ref().unwrap_or(&input.bvh);
            let error = self
                .true_fingers(real, *side)?
                .map(|(layout, rotations)| score(a, &self.means[e], &layout, &rotations))
                .transpose()?;
            let confidence = est.confidence.as_ref().filter(|c| !c.is_empty()).map(|c| {
                let n = c.len() as f32;
                ConfidenceReport {
                    mean: c.iter().sum::<f32>() / n,
                    low_share: c.iter().filter(|&&x| x < 1.0).count() as f32 / n,
                }
            });
            hands.push(HandReport {
                hand: side.name(),
                method: self.estimators[e].options.method.name(),
                fingers_added: out.added.contains(side),
                confidence,
                segments: est
                    .segments
                    .iter()
                    .map(|s| segment_report(library, s))
                    .collect(),
                transitions: a.transitions.clone(),
                error,
            });
        }
        Ok(FileReport {
            input: job.input.display().to_string(),
            output: job.output.display().to_string(),
            frames,
            transitions: self.options.transitions.name(),
            hands,
        })
    }

    /// A hand's true finger motion, when the take has finger joints for it.
    fn true_fingers(
        &self,
        bvh: &Bvh,
        side: HandSide,
    ) -> Result<Option<(HandLayout, Vec<Quat>)>, String> {
        let hands = find_hands(&bvh.skeleton, self.hand_map.as_deref()).map_err(|e| chain(&e))?;
        Ok(hands.get(side).filter(|m| m.has_fingers()).map(|m| {
            (
                HandLayout::of(&bvh.skeleton, m),
                finger_rotations(&bvh.skeleton, &bvh.motion, m),
            )
        }))
    }
}

fn segment_report(library: &Library, e: &SegmentEstimate) -> SegmentReport {
    let best = e.retrieved.first();
    let seg = best.map(|b| &library.segments[b.segment as usize]);
    SegmentReport {
        start: e.start,
        end: e.end,
        phase: e.phase.name(),
        gesture: e
            .gesture
            .and_then(|g| library.labels.get(g as usize).cloned()),
        library_source: seg.map(|s| library.sources[s.source as usize].clone()),
        library_frames: seg.map(|s| (s.start, s.end)),
        dtw_distance: best.map(|b| b.distance),
    }
}

/// The synthesised motion against the truth (both in the truth's rig), with the library's
/// mean pose and the rest pose as reference points.
fn score(
    a: &Assembly,
    mean: &[Quat],
    layout: &HandLayout,
    truth: &[Quat],
) -> Result<ErrorReport, String> {
    let joints = layout.joints.len().max(1);
    if truth.len() != a.frames * layout.joints.len() {
        return Err(format!(
            "the true take has {} frames, the input {}",
            truth.len() / joints,
            a.frames
        ));
    }
    let to_truth = Retarget::new(&a.layout, layout);
    let synthesised = to_truth.apply_frames(&a.rotations);
    let mut mean_pose = vec![Quat::IDENTITY; joints];
    to_truth.apply(mean, &mut mean_pose);
    let error = |p: &dyn Fn(usize) -> Quat| -> f32 {
        let sum: f64 = truth
            .iter()
            .enumerate()
            .map(|(i, &q)| angle_between(p(i), q).to_degrees() as f64)
            .sum();
        (sum / truth.len().max(1) as f64) as f32
    };
    let turn = |r: &[Quat]| -> f64 {
        r.iter()
            .zip(r.iter().skip(joints))
            .map(|(x, y)| angle_between(*x, *y) as f64)
            .sum()
    };
    Ok(ErrorReport {
        synthesised_deg: error(&|i| synthesised[i]),
        library_mean_pose_deg: error(&|i| mean_pose[i % joints]),
        rest_pose_deg: error(&|_| Quat::IDENTITY),
        speed_ratio: (turn(&synthesised) / turn(truth).max(1e-12)) as f32,
    })
}

/// The mean hand pose over every frame of a hand's library segments, in its working layout.
fn library_mean_pose(library: &Library, side: HandSide) -> Result<Vec<Quat>, BatchError> {
    let layout = library
        .working_layout(side)
        .ok_or_else(|| BatchError("the library's working layout".into()))?;
    let joints = layout.joints.len();
    let mut per_joint: Vec<Vec<Quat>> = vec![Vec::new(); joints];
    for (i, s) in library.segments.iter().enumerate() {
        if s.side != side || library.layouts[s.layout as usize] != *layout {
            continue;
        }
        let fingers = library.fingers(i).map_err(|e| BatchError(chain(&e)))?;
        for (k, q) in fingers.iter().enumerate() {
            per_joint[k % joints].push(*q);
        }
    }
    Ok(per_joint
        .into_iter()
        .map(|v| mean_quat(v.into_iter()).unwrap_or(Quat::IDENTITY))
        .collect())
}
