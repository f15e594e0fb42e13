//! Command-line shell: argument parsing and one module per subcommand.
mod gen_dataset;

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
    /// Generate a labelled gesture dataset (BVH + labels), deterministic for a seed.
    GenDataset(gen_dataset::GenDatasetArgs),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result: anyhow::Result<()> = match cli.command {
        Command::Version => {
            println!("fmgpu {}", env!("CARGO_PKG_VERSION"));
            Ok(())
        }
        Command::GenDataset(args) => gen_dataset::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
