//! `fmgpu merge`: combines libraries indexed from disjoint parts of one archive (`index
//! --shard K/N`) into the library one `index` run over the whole archive writes.
use anyhow::Context;
use clap::Args;
use fmgpu::fsutil::check_output;
use fmgpu::library::merge::merge_libraries;
use std::path::{Path, PathBuf};

#[derive(Args)]
#[command(
    about = "Merge libraries built with `index --shard K/N` into one",
    after_help = "Example (a Slurm array job, one shard per task):\n  fmgpu index archive/ --labels labels.csv --shard ${SLURM_ARRAY_TASK_ID}/8 -o part${SLURM_ARRAY_TASK_ID}.fmlib\n  fmgpu merge part*.fmlib -o archive.fmlib\nThe result equals `fmgpu index archive/ --labels labels.csv -o archive.fmlib`, byte for byte\n(shards are not tuned; the merged library is)."
)]
pub struct MergeArgs {
    /// Libraries to merge (built alike, from disjoint inputs).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Library file to write.
    #[arg(short, long, value_name = "LIB.fmlib")]
    output: PathBuf,
    /// Do not tune the per-frame method on the merged library (as `index --no-tune`).
    #[arg(long)]
    no_tune: bool,
}

pub fn run(globals: &super::Globals, args: &MergeArgs) -> anyhow::Result<()> {
    let protected: Vec<(&'static str, &Path)> = args
        .inputs
        .iter()
        .map(|p| ("the input", p.as_path()))
        .collect();
    check_output(&args.output, &protected)?;
    let backend = (!args.no_tune)
        .then(|| super::open_backend(globals.backend))
        .transpose()?;
    let report = merge_libraries(&args.inputs, &args.output, backend.as_ref())
        .with_context(|| format!("merging into {}", args.output.display()))?;
    for t in &report.tunings {
        super::common::print_tuning(t);
    }
    println!(
        "wrote {}: {} segments from {} files of {} libraries",
        args.output.display(),
        report.segments,
        report.sources,
        args.inputs.len()
    );
    Ok(())
}
