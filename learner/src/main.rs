//! `learner`: parse the command line, run it, map outcomes to exit codes
//! (2 for usage errors, 1 for run failures, 130 after a stop signal).

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    // First, so that a signal arriving at any later moment is seen by every wait.
    dqn_os::signal::install();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = learner::cli::Cli::parse();
    for bad in dqn_os::log::init("learner", cli.verbosity()) {
        tracing::warn!("RUST_LOG: '{bad}' is neither a level nor TARGET=LEVEL; ignored");
    }
    let code = match learner::cli::run(cli) {
        Ok(learner::cli::Outcome::Done) => ExitCode::SUCCESS,
        Ok(learner::cli::Outcome::Interrupted) => {
            if let Some(signal) = dqn_os::signal::requested_signal() {
                tracing::info!("stopped by {signal}; the results so far are written");
            }
            ExitCode::from(130)
        }
        Err(e) => {
            dqn_os::errln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    };
    dqn_os::console::report_lost_stdout("learner");
    code
}
