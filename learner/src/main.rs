//! `learner`: parse the command line, run it, map failures to exit codes
//! (2 for usage errors, 1 for run failures).

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = learner::cli::Cli::parse();
    match learner::cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(if e.is_usage() { 2 } else { 1 })
        }
    }
}
