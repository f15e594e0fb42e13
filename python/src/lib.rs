//! fmgpu's native Python module (`fmgpu._fmgpu`): thin bindings of the library's own code
//! paths — the ones the CLI's `index`, `estimate`, `synth` and `eval` call — with the GIL
//! released while the backend works. `fmgpu/__init__.py` re-exports it.
use fmgpu::backend::{AnyBackend, BackendChoice};
use fmgpu::batch::{BatchSummary, Shard, Skip};
use fmgpu::engine::Backend;
use fmgpu::estimate::pipeline::{EstimateOptions, Estimator, Method};
use fmgpu::estimate::report::HandRecord;
use fmgpu::eval::{cross_validate_with_progress, CvMode, EvalOptions};
use fmgpu::gpu::GpuOptions;
use fmgpu::library::build::{
    build_library, index_files, BuildOptions, CsvRow, IndexOptions, IndexPlan, LabelSource,
};
use fmgpu::library::Library;
use fmgpu::mocap::hand::HandSide;
use fmgpu::mocap::{
    find_hands, read_bvh_with, write_bvh, Bvh, FrameRate, ReadOptions, WriteOptions,
};
use fmgpu::motion::analysis::{analyze_hand, take_features, HandTake};
use fmgpu::motion::fingers::{finger_rotations, HandLayout};
use fmgpu::synth::batch::{plan_outputs, BatchSynth, SynthJob, CHUNK};
use fmgpu::synth::{synthesize, SynthOptions, Transitions};
use numpy::{PyArray1, PyArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyUserWarning};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::collections::HashMap;
use std::ffi::CString;
use std::path::PathBuf;
use std::sync::Arc;

create_exception!(
    fmgpu,
    FmgpuError,
    PyException,
    "Base class of every fmgpu error."
);
create_exception!(
    fmgpu,
    BvhError,
    FmgpuError,
    "A BVH file cannot be read or written (the message names the file and line)."
);
create_exception!(
    fmgpu,
    LibraryError,
    FmgpuError,
    "A library cannot be built, read or written."
);
create_exception!(
    fmgpu,
    LabelError,
    FmgpuError,
    "A labels CSV or regular expression cannot be used (file and line)."
);
create_exception!(
    fmgpu,
    HandError,
    FmgpuError,
    "The hands of a skeleton cannot be found."
);
create_exception!(
    fmgpu,
    EstimateError,
    FmgpuError,
    "Estimation, synthesis or evaluation failed."
);
create_exception!(
    fmgpu,
    BackendError,
    FmgpuError,
    "The compute backend cannot be opened or failed."
);

/// Maps a Rust error onto the Python exception class `E`, keeping its whole message.
fn err<E: pyo3::type_object::PyTypeInfo>(e: impl std::fmt::Display) -> PyErr {
    PyErr::new::<E, _>(e.to_string())
}

fn bad_value(what: &str, given: &str, expected: &str) -> PyErr {
    pyo3::exceptions::PyValueError::new_err(format!("{what} {given:?}: expected {expected}"))
}

fn sides(hand: &str) -> PyResult<Vec<HandSide>> {
    match hand {
        "left" => Ok(vec![HandSide::Left]),
        "right" => Ok(vec![HandSide::Right]),
        "both" => Ok(HandSide::ALL.to_vec()),
        h => Err(bad_value("hand", h, "\"left\", \"right\" or \"both\"")),
    }
}

fn method(name: &str) -> PyResult<Method> {
    Method::parse(name).ok_or_else(|| {
        bad_value(
            "method",
            name,
            "\"frames\", \"mousas\", \"flat\" or \"joerg2012\"",
        )
    })
}

/// Opens the backend `name` asks for; what the CLI prints as a note becomes a warning.
fn open_backend(py: Python<'_>, name: &str) -> PyResult<AnyBackend> {
    let choice: BackendChoice = name
        .parse()
        .map_err(|_| bad_value("backend", name, "\"auto\", \"gpu\" or \"cpu\""))?;
    let (backend, note) = py
        .allow_threads(|| {
            let opts = GpuOptions::from_env().map_err(|e| e.to_string())?;
            AnyBackend::open(choice, &opts).map_err(|e| e.to_string())
        })
        .map_err(err::<BackendError>)?;
    if let Some(note) = note {
        let category = py.get_type::<PyUserWarning>();
        let text = CString::new(note).unwrap_or_default();
        PyErr::warn(py, &category, &text, 1)?;
    }
    Ok(backend)
}

/// A path, or a list of paths (files, or folders searched recursively for `*.bvh`, in
/// path order, as the CLI finds them).
fn bvh_inputs(paths: &Bound<'_, PyAny>) -> PyResult<Vec<PathBuf>> {
    let found = find_bvh(paths.py(), &given_paths(paths)?);
    if found.files.is_empty() {
        return Err(no_inputs(&found));
    }
    Ok(found.files)
}

/// `labels=`: a CSV path, a `{file: label}` dict (keys matched like the CSV's: the path as
/// given or the file name), or None; `label_regex=`: the CLI's `--label-regex`.
fn label_source(
    labels: Option<&Bound<'_, PyAny>>,
    label_regex: Option<&str>,
) -> PyResult<LabelSource> {
    match (labels, label_regex) {
        (Some(_), Some(_)) => Err(pyo3::exceptions::PyValueError::new_err(
            "give labels= or label_regex=, not both",
        )),
        (Some(l), None) if l.is_none() => Ok(LabelSource::None),
        (Some(l), None) => {
            if let Ok(d) = l.downcast::<PyDict>() {
                let mut rows = HashMap::new();
                for (i, (k, v)) in d.iter().enumerate() {
                    let file: PathBuf = k.extract()?;
                    let file = file.to_string_lossy().replace('\\', "/");
                    let label: String = v.extract()?;
                    if file.is_empty() || label.is_empty() {
                        return Err(err::<LabelError>(format!(
                            "labels dict: empty file or label at entry {}",
                            i + 1
                        )));
                    }
                    rows.insert(file, CsvRow { label, line: i + 1 });
                }
                return Ok(LabelSource::Csv {
                    path: PathBuf::from("labels dict"),
                    rows,
                });
            }
            let path: PathBuf = l.extract()?;
            LabelSource::from_csv(&path).map_err(err::<LabelError>)
        }
        (None, Some(re)) => LabelSource::from_regex(re).map_err(err::<LabelError>),
        (None, None) => Ok(LabelSource::None),
    }
}

fn read_options(accept_frame_count: bool, fps: Option<f64>) -> PyResult<ReadOptions> {
    Ok(ReadOptions {
        accept_frame_count,
        fps: fps
            .map(|f| FrameRate::new(f).map_err(err::<BvhError>))
            .transpose()?,
    })
}

/// A BVH capture: its skeleton's joint names and its motion channels.
///
/// >>> bvh = fmgpu.read_bvh("datasets_mini/freeform/debate_01.bvh")
/// >>> bvh.frames, bvh.fps, bvh.channels.shape
/// (1204, 60.0, (1204, 156))
#[pyclass(module = "fmgpu", name = "Bvh", frozen)]
#[derive(Clone)]
struct PyBvh {
    bvh: Arc<Bvh>,
    /// The file it was read from (None for one synthesised in memory).
    #[pyo3(get)]
    path: Option<PathBuf>,
}

#[pymethods]
impl PyBvh {
    /// The number of frames.
    #[getter]
    fn frames(&self) -> usize {
        self.bvh.motion.num_frames
    }

    /// Frames per second (1 / Frame Time).
    #[getter]
    fn fps(&self) -> f64 {
        self.bvh.motion.fps()
    }

    /// Seconds per frame, as written after `Frame Time:`.
    #[getter]
    fn frame_time(&self) -> f64 {
        self.bvh.motion.frame_time
    }

    /// Every joint's name, in file order.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.bvh
            .skeleton
            .joints
            .iter()
            .map(|j| j.name.clone())
            .collect()
    }

    /// Each joint's parent index (None for a root), in file order.
    #[getter]
    fn parents(&self) -> Vec<Option<usize>> {
        self.bvh.skeleton.joints.iter().map(|j| j.parent).collect()
    }

    /// One name per channel column, `"Joint.Xrotation"`, in the order of `channels`.
    #[getter]
    fn channel_names(&self) -> Vec<String> {
        let mut out = Vec::with_capacity(self.bvh.motion.channels_per_frame);
        for j in &self.bvh.skeleton.joints {
            for c in &j.channels {
                out.push(format!("{}.{}", j.name, c.bvh_name()));
            }
        }
        out
    }

    /// The motion as a `frames × channels` float32 array (positions in file units,
    /// rotations in degrees, as the file stores them).
    #[getter]
    fn channels<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let m = &self.bvh.motion;
        let a = PyArray1::from_slice(py, &m.values);
        Ok(a.reshape([m.num_frames, m.channels_per_frame])?.into_any())
    }

    /// Writes the capture as a BVH file (atomically: the file appears whole or not at all).
    fn write_bvh(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.allow_threads(|| write_bvh(&path, &self.bvh, &WriteOptions::default()))
            .map_err(|e| err::<BvhError>(format!("writing {}: {e}", path.display())))
    }

    fn __repr__(&self) -> String {
        format!(
            "<fmgpu.Bvh {}: {} joints, {} frames at {:.6} fps>",
            self.path
                .as_ref()
                .map_or("(in memory)".into(), |p| p.display().to_string()),
            self.bvh.skeleton.joints.len(),
            self.bvh.motion.num_frames,
            self.bvh.motion.fps()
        )
    }
}

/// Reads a BVH file (the CLI's reader, with its `--accept-frame-count` and `--fps`).
///
/// >>> fmgpu.read_bvh("take.bvh", accept_frame_count=True, fps=30)
#[pyfunction]
#[pyo3(signature = (path, *, accept_frame_count=false, fps=None))]
fn read_bvh(
    py: Python<'_>,
    path: PathBuf,
    accept_frame_count: bool,
    fps: Option<f64>,
) -> PyResult<PyBvh> {
    let read = read_options(accept_frame_count, fps)?;
    let (bvh, warnings) = py
        .allow_threads(|| read_bvh_with(&path, &read))
        .map_err(err::<BvhError>)?;
    warn_all(py, warnings.iter().map(|w| w.to_string()))?;
    Ok(PyBvh {
        bvh: Arc::new(bvh),
        path: Some(path),
    })
}

fn warn_all(py: Python<'_>, notes: impl Iterator<Item = String>) -> PyResult<()> {
    let category = py.get_type::<PyUserWarning>();
    for n in notes {
        PyErr::warn(py, &category, &CString::new(n).unwrap_or_default(), 1)?;
    }
    Ok(())
}

/// `bvh_or_path`: a `Bvh` or the path of a BVH file.
fn input_bvh(py: Python<'_>, given: &Bound<'_, PyAny>) -> PyResult<PyBvh> {
    if let Ok(b) = given.downcast::<PyBvh>() {
        return Ok(b.get().clone());
    }
    let path: PathBuf = given.extract()?;
    read_bvh(py, path, false, None)
}

fn input_name(b: &PyBvh) -> String {
    b.path
        .as_ref()
        .map_or("the input".into(), |p| p.display().to_string())
}

/// A motion library (`.fmlib`), as `fmgpu index` builds it, with the backend it computes on.
///
/// >>> lib = fmgpu.Library.build("datasets_mini/gestures", labels="datasets_mini/labels.csv")
/// >>> lib.save("gestures.fmlib")
/// >>> lib = fmgpu.Library.load("gestures.fmlib", backend="cpu")
/// >>> [h["hand"] for h in lib.estimate("datasets_mini/freeform/debate_01.bvh")]
/// ['left', 'right']
#[pyclass(module = "fmgpu", name = "Library", frozen)]
struct PyLibrary {
    library: Arc<Library>,
    backend: Arc<AnyBackend>,
    /// The file it was loaded from or built into (None: built into a temporary file).
    #[pyo3(get)]
    path: Option<PathBuf>,
}

/// A hand's estimator, fitted as `fmgpu estimate` and `fmgpu synth` fit it.
fn fit<'a>(
    backend: &'a AnyBackend,
    library: &'a Library,
    side: HandSide,
    options: EstimateOptions,
) -> Result<Estimator<'a, AnyBackend>, String> {
    Estimator::new(backend, library, side, options)
        .map_err(|e| format!("fitting the {side}-hand library: {e}"))
}

/// One hand of the input, analysed (the analysis settings the library was built with).
fn analyse(
    library: &Library,
    bvh: &PyBvh,
    map: &fmgpu::mocap::hand::HandMap,
) -> Result<HandTake, String> {
    analyze_hand(&bvh.bvh, map, &library.build.analysis)
        .map_err(|e| format!("{}: {e}", input_name(bvh)))
}

impl PyLibrary {
    fn name(&self) -> String {
        self.path
            .as_ref()
            .map_or("the library".into(), |p| p.display().to_string())
    }

    /// As `fmgpu synth`: an estimator per hand asked for that the library has (a hand it
    /// lacks is a note, and keeps the input's fingers).
    fn synth_estimators(
        &self,
        sides: &[HandSide],
        options: EstimateOptions,
        notes: &mut Vec<String>,
    ) -> Result<Vec<Estimator<'_, AnyBackend>>, String> {
        let mut estimators = Vec::new();
        for &side in sides {
            if !self.library.segments.iter().any(|s| s.side == side) {
                notes.push(format!(
                    "{} has no {side}-hand segments; that hand keeps the input's fingers",
                    self.name()
                ));
                continue;
            }
            estimators.push(fit(&self.backend, &self.library, side, options)?);
        }
        if estimators.is_empty() {
            return Err(format!(
                "{}: no segments of the hands asked for",
                self.name()
            ));
        }
        Ok(estimators)
    }

    /// `fmgpu synth` over `jobs`, a chunk at a time, as the CLI runs it: every output
    /// written, every input either reported or skipped with its reason.
    #[allow(clippy::too_many_arguments)]
    fn run_jobs<'py>(
        &self,
        py: Python<'py>,
        jobs: Vec<SynthJob>,
        skipped_up_front: Vec<Skip>,
        transitions: &str,
        hand: &str,
        method: &str,
        hand_map: Option<PathBuf>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (sides, options, synth) = synth_settings(hand, method, transitions)?;
        let mut notes = Vec::new();
        let result = py.allow_threads(|| -> Result<_, String> {
            let estimators = self.synth_estimators(&sides, options, &mut notes)?;
            let batch = BatchSynth::new(
                &self.library,
                estimators,
                synth,
                hand_map,
                ReadOptions::default(),
                None,
            )
            .map_err(|e| e.to_string())?;
            let mut reports = Vec::new();
            let mut summary = BatchSummary {
                used: 0,
                skipped: skipped_up_front,
            };
            let mut read_warnings = Vec::new();
            for chunk in jobs.chunks(CHUNK) {
                let done = batch
                    .run(&*self.backend, chunk)
                    .map_err(|e| e.to_string())?;
                notes.extend(done.notes);
                read_warnings.extend(done.read_warnings.iter().map(|w| w.to_string()));
                for outcome in done.outcomes {
                    match outcome {
                        Ok(r) => reports.push(r),
                        Err(skip) => summary.skipped.push(skip),
                    }
                }
            }
            summary.used = reports.len();
            let json = serde_json::json!({
                "jobs": jobs.len(),
                "used": summary.used,
                "reports": reports,
                "skipped": summary.skipped,
                "notes": notes,
            });
            Ok((json.to_string(), read_warnings))
        });
        let (json, read_warnings) = result.map_err(err::<EstimateError>)?;
        warn_all(py, read_warnings.into_iter())?;
        let report = json_loads(py, &json)?;
        let notes: Vec<String> = report.get_item("notes")?.extract()?;
        warn_all(py, notes.into_iter())?;
        Ok(report)
    }
}

/// What `hand=`, `method=` and `transitions=` of the synth calls ask for.
fn synth_settings(
    hand: &str,
    method: &str,
    transitions: &str,
) -> PyResult<(Vec<HandSide>, EstimateOptions, SynthOptions)> {
    let sides = sides(hand)?;
    let options = EstimateOptions {
        method: self::method(method)?,
        ..EstimateOptions::default()
    };
    let synth = SynthOptions {
        transitions: transitions_option(transitions)?,
        ..SynthOptions::default()
    };
    Ok((sides, options, synth))
}

fn transitions_option(name: &str) -> PyResult<Transitions> {
    match name {
        "local" => Ok(Transitions::Local),
        "global" => Ok(Transitions::Global),
        "none" => Ok(Transitions::None),
        t => Err(bad_value(
            "transitions",
            t,
            "\"local\", \"global\" or \"none\"",
        )),
    }
}

/// `jobs=`: `(input, output)` pairs.
fn synth_jobs(jobs: &Bound<'_, PyAny>) -> PyResult<Vec<SynthJob>> {
    let pairs: Vec<(PathBuf, PathBuf)> = jobs.extract()?;
    Ok(pairs
        .into_iter()
        .map(|(input, output)| SynthJob { input, output })
        .collect())
}

#[pymethods]
impl PyLibrary {
    /// Builds a library from captures with finger motion, exactly as `fmgpu index` does
    /// (streamed, per-frame method tuned unless `tune=False`), into `out` (a temporary file
    /// when None, removed once loaded).
    #[staticmethod]
    #[pyo3(signature = (paths, labels=None, *, label_regex=None, hand="both", backend="auto", hand_map=None, tune=true, out=None))]
    #[allow(clippy::too_many_arguments)]
    fn build(
        py: Python<'_>,
        paths: &Bound<'_, PyAny>,
        labels: Option<&Bound<'_, PyAny>>,
        label_regex: Option<&str>,
        hand: &str,
        backend: &str,
        hand_map: Option<PathBuf>,
        tune: bool,
        out: Option<PathBuf>,
    ) -> PyResult<PyLibrary> {
        let files = bvh_inputs(paths)?;
        let labels = label_source(labels, label_regex)?;
        let coverage = labels.check(&files).map_err(err::<LabelError>)?;
        warn_all(py, coverage.missing.iter().map(|s| s.message.clone()))?;
        if let Some(p) = &hand_map {
            fmgpu::mocap::hand::HandMapFile::load(p).map_err(err::<HandError>)?;
        }
        let backend = Arc::new(open_backend(py, backend)?);
        let options = IndexOptions {
            build: BuildOptions {
                hand_map,
                sides: sides(hand)?,
                ..Default::default()
            },
            tune,
            ..Default::default()
        };
        let temp = out.is_none();
        let path = match out {
            Some(p) => p,
            None => temp_library_path()?,
        };
        let result = py.allow_threads(|| -> Result<_, String> {
            let report = index_files(&*backend, &files, &labels, &path, &options, &|_| {})
                .map_err(|e| format!("indexing into {}: {e}", path.display()))?;
            if !report.written {
                let skipped: Vec<String> = report
                    .summary()
                    .skipped
                    .iter()
                    .map(|s| s.message.clone())
                    .collect();
                return Err(format!(
                    "no segments with finger motion in the inputs; nothing written{}",
                    if skipped.is_empty() {
                        String::new()
                    } else {
                        format!(" (skipped: {})", skipped.join("; "))
                    }
                ));
            }
            let library = Library::load(&path).map_err(|e| e.to_string())?;
            Ok((library, report))
        });
        if temp {
            // The library keeps its file open for the finger motion it reads lazily.
            let _ = std::fs::remove_file(&path);
        }
        let (library, report) = result.map_err(err::<LibraryError>)?;
        warn_all(
            py,
            report
                .summary()
                .skipped
                .iter()
                .map(|s| format!("skipped {}", s.message)),
        )?;
        Ok(PyLibrary {
            library: Arc::new(library),
            backend,
            path: (!temp).then_some(path),
        })
    }

    /// Opens a library file written by `fmgpu index`, `fmgpu merge` or `Library.save`.
    #[staticmethod]
    #[pyo3(signature = (path, *, backend="auto"))]
    fn load(py: Python<'_>, path: PathBuf, backend: &str) -> PyResult<PyLibrary> {
        let backend = Arc::new(open_backend(py, backend)?);
        let library = py
            .allow_threads(|| Library::load(&path))
            .map_err(err::<LibraryError>)?;
        Ok(PyLibrary {
            library: Arc::new(library),
            backend,
            path: Some(path),
        })
    }

    /// Writes the library to `path` atomically.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.allow_threads(|| self.library.save(&path))
            .map_err(err::<LibraryError>)
    }

    /// The backend it computes on: "gpu" or "cpu".
    #[getter]
    fn backend(&self) -> &'static str {
        self.backend.name()
    }

    /// The gesture labels, in index order.
    #[getter]
    fn labels(&self) -> Vec<String> {
        self.library.labels.clone()
    }

    /// The source files, as they were given when the library was built.
    #[getter]
    fn sources(&self) -> Vec<String> {
        self.library.sources.clone()
    }

    /// Every segment: a dict of hand, source, start, end (frames, inclusive), fps, phase
    /// and label (None for an unlabelled take).
    #[getter]
    fn segments<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let lib = &self.library;
        let list = PyList::empty(py);
        for s in &lib.segments {
            let d = PyDict::new(py);
            d.set_item("hand", s.side.name())?;
            d.set_item("source", &lib.sources[s.source as usize])?;
            d.set_item("start", s.start)?;
            d.set_item("end", s.end)?;
            d.set_item("fps", s.fps)?;
            d.set_item("phase", s.phase.name())?;
            d.set_item("label", s.label.and_then(|l| lib.labels.get(l as usize)))?;
            list.append(d)?;
        }
        Ok(list)
    }

    fn __len__(&self) -> usize {
        self.library.len()
    }

    fn __repr__(&self) -> String {
        format!(
            "<fmgpu.Library {}: {} segments, {} labels, {} sources, {} backend>",
            self.name(),
            self.library.len(),
            self.library.labels.len(),
            self.library.sources.len(),
            self.backend.name()
        )
    }

    /// Each hand's segments with phase, gesture type and best library match: the records
    /// `fmgpu estimate --json` prints, as a list of dicts (one per hand).
    #[pyo3(signature = (bvh, *, hand="both", method="frames", hand_map=None))]
    fn estimate<'py>(
        &self,
        py: Python<'py>,
        bvh: &Bound<'py, PyAny>,
        hand: &str,
        method: &str,
        hand_map: Option<PathBuf>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let input = input_bvh(py, bvh)?;
        let sides = sides(hand)?;
        let both = sides.len() > 1;
        let options = EstimateOptions {
            method: self::method(method)?,
            ..EstimateOptions::default()
        };
        let (records, notes) = py
            .allow_threads(|| -> Result<_, (String, bool)> {
                let (lib, backend) = (&*self.library, &*self.backend);
                let hands = find_hands(&input.bvh.skeleton, hand_map.as_deref())
                    .map_err(|e| (format!("{}: {e}", input_name(&input)), true))?;
                let mut out = Vec::new();
                let mut notes = Vec::new();
                for side in sides {
                    let Some(map) = hands.get(side) else {
                        if !both {
                            return Err((
                                format!("{}: no {side} hand found", input_name(&input)),
                                true,
                            ));
                        }
                        continue;
                    };
                    let take = analyse(lib, &input, map).map_err(|e| (e, false))?;
                    let features = take_features(backend, &[&take])
                        .map_err(|e| (e.to_string(), false))?
                        .remove(0);
                    let estimator = match fit(backend, lib, side, options) {
                        Ok(e) => e,
                        // As the CLI: with both hands asked for, a hand the library cannot
                        // serve is skipped and the other still estimated.
                        Err(e) if both => {
                            notes.push(format!("skipped the {side} hand: {e}"));
                            continue;
                        }
                        Err(e) => return Err((e, false)),
                    };
                    let estimates = estimator
                        .estimate(&take, &features)
                        .map_err(|e| (e.to_string(), false))?;
                    out.push(HandRecord::new(lib, &estimator, &estimates));
                }
                if out.is_empty() {
                    return Err((
                        format!("{}: no hands to estimate", input_name(&input)),
                        false,
                    ));
                }
                let json = serde_json::to_string(&out).map_err(|e| (e.to_string(), false))?;
                Ok((json, notes))
            })
            .map_err(|(e, hands)| {
                if hands {
                    err::<HandError>(e)
                } else {
                    err::<EstimateError>(e)
                }
            })?;
        warn_all(py, notes.into_iter())?;
        json_loads(py, &records)
    }

    /// `fmgpu synth PATHS --library LIB -o out`: every input found in `paths` synthesised
    /// into `out` (a folder for several inputs, the output mirroring the input names; a
    /// file for one), skip-and-report as the CLI: returns a dict with `used`, `reports`
    /// (the entries `--report` writes, in input order), `skipped` (path, reason, message:
    /// what `--errors` writes) and `notes`.
    ///
    /// >>> r = lib.synth_files("takes/", "out/")
    /// >>> r["used"], [(s["path"], s["reason"]) for s in r["skipped"]]
    #[pyo3(signature = (paths, out, *, transitions="local", hand="both", method="frames", hand_map=None))]
    #[allow(clippy::too_many_arguments)]
    fn synth_files<'py>(
        &self,
        py: Python<'py>,
        paths: &Bound<'py, PyAny>,
        out: PathBuf,
        transitions: &str,
        hand: &str,
        method: &str,
        hand_map: Option<PathBuf>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let given = given_paths(paths)?;
        let (jobs, skipped) = plan_jobs(py, &given, &out)?;
        self.run_jobs(py, jobs, skipped, transitions, hand, method, hand_map)
    }

    /// `synth_files` over given `(input, output)` pairs (from `fmgpu.synth_plan`, say): what
    /// each task of `fmgpu.ray.synth_archive` runs on its part of the inputs.
    ///
    /// >>> plan = fmgpu.synth_plan("takes/", "out/")
    /// >>> lib.synth_jobs(plan["jobs"][:8])["reports"]
    #[pyo3(signature = (jobs, *, transitions="local", hand="both", method="frames", hand_map=None))]
    fn synth_jobs<'py>(
        &self,
        py: Python<'py>,
        jobs: &Bound<'py, PyAny>,
        transitions: &str,
        hand: &str,
        method: &str,
        hand_map: Option<PathBuf>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let jobs = synth_jobs(jobs)?;
        self.run_jobs(py, jobs, Vec::new(), transitions, hand, method, hand_map)
    }

    /// The input with finger motion, as `fmgpu synth` writes it (one input).
    #[pyo3(signature = (bvh, *, transitions="local", hand="both", method="frames", hand_map=None))]
    fn synth(
        &self,
        py: Python<'_>,
        bvh: &Bound<'_, PyAny>,
        transitions: &str,
        hand: &str,
        method: &str,
        hand_map: Option<PathBuf>,
    ) -> PyResult<PySynthesis> {
        let input = input_bvh(py, bvh)?;
        let (sides, options, synth) = synth_settings(hand, method, transitions)?;
        let mut notes = Vec::new();
        let result = py.allow_threads(|| -> Result<_, String> {
            let (lib, backend) = (&*self.library, &*self.backend);
            let estimators = self.synth_estimators(&sides, options, &mut notes)?;
            let name = input_name(&input);
            let hands = find_hands(&input.bvh.skeleton, hand_map.as_deref())
                .map_err(|e| format!("{name}: {e}"))?;
            let mut takes = Vec::new();
            for e in &estimators {
                match hands.get(e.side()) {
                    Some(map) => takes.push(analyse(lib, &input, map)?),
                    None => notes.push(format!(
                        "{name}: no {} hand found; it is left as it is",
                        e.side()
                    )),
                }
            }
            if takes.is_empty() {
                return Err(format!("{name}: no hand to synthesise"));
            }
            let refs: Vec<&HandTake> = takes.iter().collect();
            let features = take_features(backend, &refs)
                .map_err(|e| format!("computing segment features: {e}"))?;
            let mut estimates = Vec::new();
            for (take, f) in takes.iter().zip(&features) {
                let e = estimators
                    .iter()
                    .find(|e| e.side() == take.side)
                    .ok_or("an estimator per hand")?;
                let mut est = e
                    .estimate_takes(&[(take, &f[..])])
                    .map_err(|e| e.to_string())?;
                estimates.push((take.side, est.remove(0)));
            }
            let per_hand: Vec<_> = estimates.iter().map(|(s, e)| (*s, e)).collect();
            let out = synthesize(lib, &input.bvh, &hands, &per_hand, &synth)
                .map_err(|e| format!("{name}: {e}"))?;
            // The rotations the written file holds, read back in the output's own rig.
            let mut joint_names = Vec::new();
            let mut joint_hands = Vec::new();
            let mut per_side = Vec::new();
            for (side, _) in &out.assemblies {
                let map = out.output.hands.get(*side).ok_or("a hand of the output")?;
                let layout = HandLayout::of(&out.output.bvh.skeleton, map);
                for j in &layout.joints {
                    joint_names.push(j.name.clone());
                    joint_hands.push(side.name());
                }
                per_side.push((
                    layout.joints.len(),
                    finger_rotations(&out.output.bvh.skeleton, &out.output.bvh.motion, map),
                ));
            }
            let frames = out.output.bvh.motion.num_frames;
            let confidence = estimates
                .iter()
                .filter_map(|(s, e)| e.confidence.clone().map(|c| (s.name(), c)))
                .collect();
            let joints = joint_names.len();
            let mut rotations = Vec::with_capacity(frames * joints * 4);
            for f in 0..frames {
                for (n, r) in &per_side {
                    for q in &r[f * n..(f + 1) * n] {
                        rotations.extend_from_slice(&q.to_array());
                    }
                }
            }
            Ok(PySynthesis {
                hands: out.assemblies.iter().map(|(s, _)| s.name()).collect(),
                fingers_added: out.output.added.iter().map(|s| s.name()).collect(),
                joint_names,
                joint_hands,
                frames,
                rotations,
                confidence,
                bvh: PyBvh {
                    bvh: Arc::new(out.output.bvh),
                    path: None,
                },
            })
        });
        warn_all(py, notes.into_iter())?;
        result.map_err(err::<EstimateError>)
    }
}

/// A unique path for a library built in memory.
fn temp_library_path() -> PyResult<PathBuf> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    Ok(std::env::temp_dir().join(format!("fmgpu-python-{}-{n}.fmlib", std::process::id())))
}

/// Python's `json.loads`: the figures as Python reads the CLI's `--json` output.
fn json_loads<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

/// An input given finger motion by `Library.synth`.
///
/// >>> out = lib.synth("datasets_mini/freeform/debate_01.bvh", transitions="local")
/// >>> out.rotations.shape          # frames, finger joints, quaternion (x, y, z, w)
/// (1204, 30, 4)
/// >>> out.write_bvh("debate_fingers.bvh")
#[pyclass(module = "fmgpu", name = "Synthesis", frozen)]
struct PySynthesis {
    /// The hands synthesised ("left", "right").
    #[pyo3(get)]
    hands: Vec<&'static str>,
    /// The hands whose finger joints were added (the input had none).
    #[pyo3(get)]
    fingers_added: Vec<&'static str>,
    /// The finger joints of `rotations`, per hand in `hands` order, each hand's in the
    /// order of its parts (thumb to little finger) from the hand outwards.
    #[pyo3(get)]
    joint_names: Vec<String>,
    /// The hand of each joint of `joint_names`.
    #[pyo3(get)]
    joint_hands: Vec<&'static str>,
    #[pyo3(get)]
    frames: usize,
    rotations: Vec<f32>,
    /// Per hand, the per-frame method's confidence of every frame.
    confidence: Vec<(&'static str, Vec<f32>)>,
    bvh: PyBvh,
}

#[pymethods]
impl PySynthesis {
    /// The finger joints' local rotations as written: a `frames × joints × 4` float32
    /// array of unit quaternions in (x, y, z, w) order.
    #[getter]
    fn rotations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let a = PyArray1::from_slice(py, &self.rotations);
        Ok(a.reshape([self.frames, self.joint_names.len(), 4])?
            .into_any())
    }

    /// The per-frame method's confidence per hand: `{"left": array, ...}`, each a float32
    /// array of one value per frame in [0, 1] (1: the frame's nearest library frames are
    /// as near as a known gesture's; below 1 it is drawn toward the library's median pose).
    /// Empty for the segment methods.
    #[getter]
    fn confidence<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (side, c) in &self.confidence {
            d.set_item(*side, PyArray1::from_slice(py, c))?;
        }
        Ok(d)
    }

    /// The whole output capture (the input's body channels unchanged).
    #[getter]
    fn bvh(&self) -> PyBvh {
        self.bvh.clone()
    }

    /// Writes the output BVH: the same file `fmgpu synth` writes.
    fn write_bvh(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        self.bvh.write_bvh(py, path)
    }

    fn __repr__(&self) -> String {
        format!(
            "<fmgpu.Synthesis {} frames, hands {:?}, {} finger joints>",
            self.frames,
            self.hands,
            self.joint_names.len()
        )
    }
}

/// Cross-validation of the method and its baselines over labelled captures: the report
/// `fmgpu eval --json` prints, as a dict.
///
/// >>> r = fmgpu.eval("datasets_mini/gestures", labels="datasets_mini/labels.csv", cv="file")
/// >>> [(m["method"], m["finger_error_deg"]) for m in r["methods"]][:2]
#[pyfunction]
#[pyo3(signature = (paths, labels=None, *, label_regex=None, cv="file", hand="both", backend="auto", oracle=true, only=None, details=false, hand_map=None))]
#[allow(clippy::too_many_arguments)]
fn eval<'py>(
    py: Python<'py>,
    paths: &Bound<'py, PyAny>,
    labels: Option<&Bound<'py, PyAny>>,
    label_regex: Option<&str>,
    cv: &str,
    hand: &str,
    backend: &str,
    oracle: bool,
    only: Option<Vec<String>>,
    details: bool,
    hand_map: Option<PathBuf>,
) -> PyResult<Bound<'py, PyAny>> {
    let files = bvh_inputs(paths)?;
    let labels = label_source(labels, label_regex)?;
    let backend = open_backend(py, backend)?;
    let cv = match cv {
        "segment" => CvMode::Segment,
        "file" => CvMode::File,
        "label" => CvMode::Label,
        "block" => CvMode::Block,
        c => {
            return Err(bad_value(
                "cv",
                c,
                "\"segment\", \"file\", \"label\" or \"block\"",
            ))
        }
    };
    let sides = sides(hand)?;
    let build = BuildOptions {
        hand_map,
        sides: sides.clone(),
        ..Default::default()
    };
    let options = EvalOptions {
        cv,
        sides,
        oracle,
        details,
        only: only.unwrap_or_default(),
        ..Default::default()
    };
    let (json, skipped) = py.allow_threads(|| -> Result<_, PyErr> {
        let (library, report) = build_library(&backend, &files, &labels, &build, &|_, _| {})
            .map_err(|e| err::<BackendError>(format!("computing segment features: {e}")))?;
        if library.labels.is_empty() {
            return Err(err::<LabelError>(
                "no input has a label: give labels= (a CSV or a dict) or label_regex=",
            ));
        }
        let result = cross_validate_with_progress(&backend, &library, &options, &|_, _, _| {})
            .map_err(err::<EstimateError>)?;
        let json = fmgpu::eval::report::report_json(&result).map_err(err::<EstimateError>)?;
        let skipped: Vec<String> = report
            .failed
            .iter()
            .map(|s| format!("skipped {}", s.message))
            .collect();
        Ok((json, skipped))
    })?;
    warn_all(py, skipped.into_iter())?;
    json_loads(py, &json)
}

/// The paths given: one path or a list.
fn given_paths(paths: &Bound<'_, PyAny>) -> PyResult<Vec<PathBuf>> {
    match paths.extract::<PathBuf>() {
        Ok(p) => Ok(vec![p]),
        Err(_) => paths.extract(),
    }
}

/// What `fmgpu synth` would do with `given` and `-o out`: the jobs, and the paths that
/// could not be searched.
fn plan_jobs(
    py: Python<'_>,
    given: &[PathBuf],
    out: &std::path::Path,
) -> PyResult<(Vec<SynthJob>, Vec<Skip>)> {
    let found = find_bvh(py, given);
    if found.files.is_empty() {
        return Err(no_inputs(&found));
    }
    let jobs = plan_outputs(given, &found.files, out).map_err(err::<BvhError>)?;
    Ok((jobs, found.skipped))
}

/// The CLI's search for inputs (a walk of folders, maybe on a network filesystem: the GIL
/// is released meanwhile).
fn find_bvh(py: Python<'_>, given: &[PathBuf]) -> fmgpu::batch::Inputs {
    py.allow_threads(|| fmgpu::batch::find_inputs(given, "bvh"))
}

fn no_inputs(found: &fmgpu::batch::Inputs) -> PyErr {
    let why: Vec<String> = found.skipped.iter().map(|s| s.message.clone()).collect();
    err::<BvhError>(format!(
        "no .bvh files found in the inputs given{}",
        if why.is_empty() {
            String::new()
        } else {
            format!(" ({})", why.join("; "))
        }
    ))
}

fn skips_json(skips: &[Skip]) -> serde_json::Value {
    serde_json::to_value(skips).unwrap_or_default()
}

/// The inputs a batch command takes from `paths` (files as given, folders searched for
/// `*.bvh`), each once, in path order, and the paths that could not be searched.
///
/// >>> fmgpu.find_inputs(["archive/"])["files"][:2]
#[pyfunction]
fn find_inputs<'py>(py: Python<'py>, paths: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let given = given_paths(paths)?;
    let found = find_bvh(py, &given);
    let files: Vec<String> = found
        .files
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let json = serde_json::json!({"files": files, "skipped": skips_json(&found.skipped)});
    json_loads(py, &json.to_string())
}

/// Where `fmgpu synth PATHS -o out` writes each input: `jobs`, a list of `(input,
/// output)` pairs in input order, and `skipped`, the paths that could not be searched.
///
/// >>> fmgpu.synth_plan("takes/", "out/")["jobs"][0]
/// ('takes/a.bvh', 'out/a.bvh')
#[pyfunction]
fn synth_plan<'py>(
    py: Python<'py>,
    paths: &Bound<'py, PyAny>,
    out: PathBuf,
) -> PyResult<Bound<'py, PyDict>> {
    let given = given_paths(paths)?;
    let (jobs, skipped) = plan_jobs(py, &given, &out)?;
    let d = PyDict::new(py);
    let pairs: Vec<(String, String)> = jobs
        .iter()
        .map(|j| {
            (
                j.input.to_string_lossy().into_owned(),
                j.output.to_string_lossy().into_owned(),
            )
        })
        .collect();
    d.set_item("jobs", pairs)?;
    d.set_item(
        "skipped",
        json_loads(py, &skips_json(&skipped).to_string())?,
    )?;
    Ok(d)
}

/// `fmgpu index PATHS -o out [--shard K/N]`: indexes the inputs (or shard `K` of `N` of
/// them, split by a hash of their path) into the library file `out`, with the CLI's
/// skip-and-report behaviour and its code. Returns the report: `written` (False when no
/// file gave a segment), `inputs` (all), `files` (this shard's), `used`, `skipped` (path,
/// reason, message, as `--errors` writes them; the first `skipped_up_front` of them are
/// the same in every shard: paths not searched, labelled files missing), `segments`,
/// `active`, `labels`, `resumed`. Shards are not tuned (`merge_libraries` tunes).
///
/// >>> r = fmgpu.index_shard("archive/", "part1.fmlib", shard=(1, 4), labels="archive/labels.csv")
/// >>> r["used"], r["files"], [(s["path"], s["reason"]) for s in r["skipped"]]
#[pyfunction]
#[pyo3(signature = (paths, out, *, shard=None, labels=None, label_regex=None, hand="both", backend="auto", hand_map=None, tune=true, resume=false, batch_mb=32))]
#[allow(clippy::too_many_arguments)]
fn index_shard<'py>(
    py: Python<'py>,
    paths: &Bound<'py, PyAny>,
    out: PathBuf,
    shard: Option<(u32, u32)>,
    labels: Option<&Bound<'py, PyAny>>,
    label_regex: Option<&str>,
    hand: &str,
    backend: &str,
    hand_map: Option<PathBuf>,
    tune: bool,
    resume: bool,
    batch_mb: u64,
) -> PyResult<Bound<'py, PyAny>> {
    let given = given_paths(paths)?;
    let found = find_bvh(py, &given);
    if found.files.is_empty() {
        return Err(no_inputs(&found));
    }
    let shard = shard
        .map(|(k, n)| Shard::parse(&format!("{k}/{n}")))
        .transpose()
        .map_err(pyo3::exceptions::PyValueError::new_err)?;
    if !(1..=65536).contains(&batch_mb) {
        return Err(bad_value("batch_mb", &batch_mb.to_string(), "1 to 65536"));
    }
    let labels = label_source(labels, label_regex)?;
    // As the CLI: the library must never replace an input, the labels or the hand map.
    let mut protected: Vec<(&'static str, &std::path::Path)> = found
        .files
        .iter()
        .map(|p| ("the input", p.as_path()))
        .collect();
    if let LabelSource::Csv { path, .. } = &labels {
        protected.push(("the labels file", path));
    }
    if let Some(p) = &hand_map {
        protected.push(("the hand map", p));
    }
    fmgpu::fsutil::check_output(&out, &protected).map_err(err::<LibraryError>)?;
    if let Some(p) = &hand_map {
        fmgpu::mocap::hand::HandMapFile::load(p).map_err(err::<HandError>)?;
    }
    let plan = IndexPlan::new(found, &labels, shard).map_err(err::<LabelError>)?;
    let options = IndexOptions {
        build: BuildOptions {
            hand_map,
            sides: sides(hand)?,
            ..Default::default()
        },
        batch_bytes: batch_mb << 20,
        resume,
        strict: false,
        tune: plan.tune(tune),
    };
    let backend = open_backend(py, backend)?;
    let json = py
        .allow_threads(|| -> Result<String, String> {
            let report = index_files(&backend, &plan.files, &labels, &out, &options, &|_| {})
                .map_err(|e| format!("indexing into {}: {e}", out.display()))?;
            let summary = plan.summary(&report);
            Ok(serde_json::json!({
                "output": out.to_string_lossy(),
                "written": report.written,
                "shard": plan.shard.map(|s| s.to_string()),
                "inputs": plan.found.files.len(),
                "files": plan.files.len(),
                "used": summary.used,
                "skipped": summary.skipped,
                "skipped_up_front": plan.skipped_up_front().count(),
                "segments": report.segments,
                "active": report.active,
                "labels": report.labels,
                "resumed": report.resumed,
            })
            .to_string())
        })
        .map_err(err::<LibraryError>)?;
    json_loads(py, &json)
}

/// `fmgpu merge PARTS -o out`: combines libraries indexed from disjoint shards of one
/// archive into the library one `index` run over the whole archive writes (the same
/// bytes), tuned as `fmgpu merge` tunes it unless `tune=False`. Returns `sources`,
/// `segments` and `tuned` (the hands tuned).
///
/// >>> fmgpu.merge_libraries(["part1.fmlib", "part2.fmlib"], "archive.fmlib", backend="cpu")["tuned"]
/// ['left', 'right']
#[pyfunction]
#[pyo3(signature = (parts, out, *, tune=true, backend="auto"))]
fn merge_libraries<'py>(
    py: Python<'py>,
    parts: Vec<PathBuf>,
    out: PathBuf,
    tune: bool,
    backend: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let protected: Vec<(&'static str, &std::path::Path)> =
        parts.iter().map(|p| ("the input", p.as_path())).collect();
    fmgpu::fsutil::check_output(&out, &protected).map_err(err::<LibraryError>)?;
    let backend = tune.then(|| open_backend(py, backend)).transpose()?;
    let report = py
        .allow_threads(|| fmgpu::library::merge::merge_libraries(&parts, &out, backend.as_ref()))
        .map_err(|e| err::<LibraryError>(format!("merging into {}: {e}", out.display())))?;
    let d = PyDict::new(py);
    d.set_item("output", out.to_string_lossy())?;
    d.set_item("sources", report.sources)?;
    d.set_item("segments", report.segments)?;
    let tuned: Vec<&str> = report.tunings.iter().map(|t| t.side.name()).collect();
    d.set_item("tuned", tuned)?;
    Ok(d)
}

/// fmgpu: finger motion for gesturing characters, estimated from wrist motion.
#[pymodule]
fn _fmgpu(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<PyBvh>()?;
    m.add_class::<PyLibrary>()?;
    m.add_class::<PySynthesis>()?;
    m.add_function(wrap_pyfunction!(read_bvh, m)?)?;
    m.add_function(wrap_pyfunction!(eval, m)?)?;
    m.add_function(wrap_pyfunction!(find_inputs, m)?)?;
    m.add_function(wrap_pyfunction!(synth_plan, m)?)?;
    m.add_function(wrap_pyfunction!(index_shard, m)?)?;
    m.add_function(wrap_pyfunction!(merge_libraries, m)?)?;
    m.add("FmgpuError", py.get_type::<FmgpuError>())?;
    m.add("BvhError", py.get_type::<BvhError>())?;
    m.add("LibraryError", py.get_type::<LibraryError>())?;
    m.add("LabelError", py.get_type::<LabelError>())?;
    m.add("HandError", py.get_type::<HandError>())?;
    m.add("EstimateError", py.get_type::<EstimateError>())?;
    m.add("BackendError", py.get_type::<BackendError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
