//! `fmgpu bench`: a dispatcher over one sub-subcommand per benchmark (add a variant and a
//! `bench_<name>.rs` file for a new one).
use clap::{Args, Subcommand};

use super::Globals;

#[derive(Args)]
#[command(about = "Measure throughput of the engine's kernels")]
pub struct BenchArgs {
    #[command(subcommand)]
    command: BenchCommand,
}

#[derive(Subcommand)]
enum BenchCommand {
    Dtw(super::bench_dtw::DtwBenchArgs),
    Knn(super::bench_knn::KnnBenchArgs),
    Bvh(super::bench_bvh::BenchBvhArgs),
    Estimate(super::bench_estimate::EstimateBenchArgs),
    Pipeline(super::bench_pipeline::PipelineBenchArgs),
}

pub fn run(globals: &Globals, args: BenchArgs) -> anyhow::Result<()> {
    match args.command {
        BenchCommand::Dtw(a) => super::bench_dtw::run(globals, &a),
        BenchCommand::Knn(a) => super::bench_knn::run(globals, &a),
        BenchCommand::Bvh(a) => super::bench_bvh::run(&a),
        BenchCommand::Estimate(a) => super::bench_estimate::run(globals, &a),
        BenchCommand::Pipeline(a) => super::bench_pipeline::run(globals, &a),
    }
}
