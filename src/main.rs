//! The `fmgpu` command line: a thin shell over the library; see `fmgpu --help`.
mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
