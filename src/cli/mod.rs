//! Command-line shell: argument parsing and one module per subcommand.
mod bench;
mod bench_bvh;
mod bench_dtw;
mod bench_estimate;
mod bench_knn;
mod bench_pipeline;
mod common;
mod estimate;
mod eval;
mod gen_dataset;
mod index;
mod info;
mod inspect;
mod merge;
mod segment;
mod strip_fingers;
mod synth;

use clap::{Parser, Subcommand};
use fmgpu::backend::{AnyBackend, BackendChoice};
use fmgpu::gpu::GpuOptions;
use fmgpu::mocap::{FrameRate, ReadOptions};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "fmgpu",
    version,
    about = "Finger motion estimation and synthesis from wrist motion",
    after_help = "Examples:\n  fmgpu inspect take.bvh\n  fmgpu --accept-frame-count --fps 15 inspect truncated_export.bvh\n  fmgpu index datasets_mini/gestures --labels datasets_mini/labels.csv -o gestures.fmlib\n  fmgpu estimate take.bvh --library gestures.fmlib\n  fmgpu synth body.bvh --library gestures.fmlib -o body_fingers.bvh\n  fmgpu eval datasets_mini/gestures --labels datasets_mini/labels.csv\n  fmgpu info --json"
)]
struct Cli {
    /// Compute backend: `auto` takes a hardware GPU adapter, and the CPU backend (saying why,
    /// once) when there is none or only a software one (lavapipe, llvmpipe); `gpu` takes any
    /// adapter, a software one too, and fails without one; `cpu` never touches wgpu.
    /// WGPU_BACKEND and WGPU_ADAPTER_NAME narrow the adapter search.
    #[arg(
        long,
        global = true,
        default_value = "auto",
        value_name = "auto|gpu|cpu"
    )]
    backend: BackendChoice,
    /// Read BVH files whose MOTION data holds more or fewer frames than their `Frames:` line
    /// declares (truncated or mis-written exports): keep every whole frame present, drop a
    /// partial last frame, and warn on stderr. Without it such a file is an error.
    #[arg(long, global = true)]
    accept_frame_count: bool,
    /// Frame rate of the BVH files, frames per second (0 < N ≤ 10000): replaces the
    /// `Frame Time:` of every file read, with a warning where it differs (for exports whose
    /// header is wrong); `gen-dataset` writes its files at it (default 60).
    #[arg(long, global = true, value_name = "N")]
    fps: Option<FrameRate>,
    #[command(subcommand)]
    command: Command,
}

/// Options every subcommand can read.
pub struct Globals {
    pub backend: BackendChoice,
    /// How every BVH file is read (`--accept-frame-count`, `--fps`).
    pub read: ReadOptions,
}

#[derive(Subcommand)]
enum Command {
    Inspect(inspect::InspectArgs),
    Segment(segment::SegmentArgs),
    Index(index::IndexArgs),
    Merge(merge::MergeArgs),
    Estimate(estimate::EstimateArgs),
    Synth(synth::SynthCliArgs),
    StripFingers(strip_fingers::StripFingersArgs),
    Eval(eval::EvalArgs),
    /// Generate a labelled gesture dataset (BVH + labels), deterministic for a seed.
    GenDataset(gen_dataset::GenDatasetArgs),
    Info(info::InfoArgs),
    Bench(bench::BenchArgs),
}

/// Opens the backend `--backend` chose, printing the one-line note when `auto` took the
/// CPU (no usable adapter, or only a software one).
pub fn open_backend(choice: BackendChoice) -> anyhow::Result<AnyBackend> {
    let opts = GpuOptions::from_env()?;
    let (backend, note) = AnyBackend::open(choice, &opts)?;
    if let Some(n) = note {
        eprintln!("note: {n}");
    }
    Ok(backend)
}

/// The backends a benchmark measures for `choice`: with `auto`, any GPU adapter (a
/// software one too, measured as such) and the CPU side by side; otherwise the one asked.
pub fn bench_backends(choice: BackendChoice) -> anyhow::Result<Vec<AnyBackend>> {
    if choice != BackendChoice::Auto {
        return Ok(vec![open_backend(choice)?]);
    }
    let mut backends = Vec::new();
    match open_backend(BackendChoice::Gpu) {
        Ok(g) => backends.push(g),
        Err(e) => eprintln!("note: no GPU backend to measure ({e})"),
    }
    backends.push(open_backend(BackendChoice::Cpu)?);
    Ok(backends)
}

/// On a machine without a desktop session (no `XDG_RUNTIME_DIR`), Mesa's device-select
/// Vulkan layer probes Wayland and prints "error: XDG_RUNTIME_DIR is invalid" twice per
/// instance. The layer only reorders adapters, and fmgpu picks its own, so it is turned off
/// there unless the user set `NODEVICE_SELECT` themselves. Runs before any thread exists.
fn quiet_headless_vulkan() {
    let runtime_dir_ok =
        std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_dir());
    if !runtime_dir_ok && std::env::var_os("NODEVICE_SELECT").is_none() {
        std::env::set_var("NODEVICE_SELECT", "1");
    }
}

pub fn main() -> ExitCode {
    quiet_headless_vulkan();
    // Before any thread starts: every thread inherits the blocked signals.
    fmgpu::fsutil::interrupt::install();
    quiet_stdout_errors();
    let cli = Cli::parse();
    let globals = Globals {
        backend: cli.backend,
        read: ReadOptions {
            accept_frame_count: cli.accept_frame_count,
            fps: cli.fps,
        },
    };
    let result: anyhow::Result<()> = match cli.command {
        Command::Inspect(args) => inspect::run(&globals, &args),
        Command::Segment(args) => segment::run(&globals, &args),
        Command::Index(args) => index::run(&globals, &args),
        Command::Merge(args) => merge::run(&globals, &args),
        Command::Estimate(args) => estimate::run(&globals, &args),
        Command::Synth(args) => synth::run(&globals, &args),
        Command::StripFingers(args) => strip_fingers::run(&globals, &args),
        Command::Eval(args) => eval::run(&globals, &args),
        Command::GenDataset(args) => gen_dataset::run(&globals, args),
        Command::Info(args) => info::run(&globals, &args),
        Command::Bench(args) => bench::run(&globals, args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => match e.downcast_ref::<common::Exit>() {
            Some(exit) => {
                if let Some(m) = &exit.message {
                    eprintln!("error: {m}");
                }
                ExitCode::from(exit.code)
            }
            None => {
                eprintln!("error: {}", error_chain(&e));
                ExitCode::FAILURE
            }
        },
    }
}

/// `println!` panics when standard output is closed (`fmgpu segment … | head`) or full.
/// A closed pipe means the reader has what it wanted: exit quietly, as Unix tools do; any
/// other write error is a one-line error and status 1, never a panic message.
fn quiet_stdout_errors() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if let Some(why) = msg.strip_prefix("failed printing to stdout: ") {
            if why.contains("Broken pipe") || why.contains("os error 32") {
                std::process::exit(0);
            }
            fmgpu::fsutil::remove_registered_temps();
            eprintln!("error: cannot write to standard output: {why}");
            std::process::exit(1);
        }
        default(info);
    }));
}

/// The error and its causes, `: `-joined, leaving out a cause whose text the message
/// already holds (library errors name their I/O cause themselves).
fn error_chain(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let part = cause.to_string();
        if text.contains(&part) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&part);
    }
    text
}

#[cfg(test)]
mod tests {
    use super::error_chain;

    #[test]
    fn causes_the_message_already_holds_are_not_repeated() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let lib = fmgpu::library::LibraryError::Io {
            path: "/x.fmlib".into(),
            source: io,
        };
        let e = anyhow::Error::new(lib).context("loading the library");
        assert_eq!(
            error_chain(&e),
            "loading the library: /x.fmlib: no such file"
        );
        let plain =
            anyhow::Error::new(std::io::Error::other("disk full")).context("writing out.bvh");
        assert_eq!(error_chain(&plain), "writing out.bvh: disk full");
    }
}
