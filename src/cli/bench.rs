//! `fmgpu bench`: a dispatcher over one sub-subcommand per benchmark (add a variant and a
//! `bench_<name>.rs` file for a new one).
use clap::{Args, Subcommand};

use super::Globals;

#[derive(Args)]
#[command(
    about = "Measure throughput of the engine's kernels",
    after_help = "Examples:\n  fmgpu bench dtw\n  fmgpu bench dtw --quick --json\n  fmgpu --backend cpu bench dtw --workload a"
)]
pub struct BenchArgs {
    #[command(subcommand)]
    command: BenchCommand,
}

#[derive(Subcommand)]
enum BenchCommand {
    Dtw(super::bench_dtw::DtwBenchArgs),
}

pub fn run(globals: &Globals, args: BenchArgs) -> anyhow::Result<()> {
    match args.command {
        BenchCommand::Dtw(a) => super::bench_dtw::run(globals, &a),
    }
}
