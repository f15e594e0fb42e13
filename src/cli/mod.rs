//! Command-line shell: argument parsing and one module per subcommand.
pub mod bench_bvh;
mod inspect;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "fmgpu",
    version,
    about = "Finger motion estimation and synthesis from wrist motion"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the version.
    Version,
    Inspect(inspect::InspectArgs),
    // TEMPORARY until the `fmgpu bench` dispatcher lands: moves to `fmgpu bench bvh`.
    BenchBvh(bench_bvh::BenchBvhArgs),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result: anyhow::Result<()> = match cli.command {
        Command::Version => {
            println!("fmgpu {}", env!("CARGO_PKG_VERSION"));
            Ok(())
        }
        Command::BenchBvh(args) => bench_bvh::run(&args),
        Command::Inspect(args) => inspect::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
