//! `learner qlearn`: the tabular Q-learning baseline.

use super::Error;
use crate::progress::Progress;
use crate::rundir::{Existing, RunDir};
use crate::tabular::{self, QLearnConfig};
use dqn_rollout::Schedule;
use std::path::PathBuf;

/// Most episodes one tabular run may ask for.
const MAX_EPISODES: u64 = 1_000_000_000;

/// Flags of `learner qlearn`.
#[derive(Debug, clap::Args)]
pub struct QLearnArgs {
    /// Episodes to run.
    #[arg(long, default_value_t = 10_000)]
    episodes: u64,
    /// Epsilon schedule over global env steps (exp:B, linear:T, log:K, inverse:C, sin:B:W,
    /// const:E, with optional ,min=F).
    #[arg(long, default_value = "exp:0.9999")]
    schedule: Schedule,
    /// Root seed of every random stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Learning rate of the Bellman update, in (0, 1].
    #[arg(long, default_value_t = 0.1)]
    alpha: f64,
    /// Discount factor, in [0, 1].
    #[arg(long, default_value_t = 0.99)]
    gamma: f64,
    /// Bins per state component (x, x_dot, theta, theta_dot).
    #[arg(long, value_delimiter = ',', default_value = "1,1,6,12")]
    bins: Vec<usize>,
    /// Clip range LO:HI per state component, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_parser = super::parse_range,
        default_value = "-2.4:2.4,-3:3,-0.2095:0.2095,-0.8727:0.8727"
    )]
    ranges: Vec<(f64, f64)>,
    /// Run directory (default: runs/qlearn-seed<S>-<time>); one that holds a run is
    /// refused unless --overwrite is given.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace the run in --out if it holds one.
    #[arg(long)]
    overwrite: bool,
}

impl QLearnArgs {
    fn validate(self) -> Result<(QLearnConfig, PathBuf, Existing), Error> {
        if !(1..=MAX_EPISODES).contains(&self.episodes) {
            return Err(Error::Usage(format!(
                "--episodes {} must be in 1..={MAX_EPISODES}",
                self.episodes
            )));
        }
        if !(self.alpha > 0.0 && self.alpha <= 1.0) {
            return Err(Error::Usage(format!(
                "--alpha {} must be in (0, 1]",
                self.alpha
            )));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(Error::Usage(format!(
                "--gamma {} must be in [0, 1]",
                self.gamma
            )));
        }
        // Checks bins and ranges now, before a run directory is made.
        tabular::Discretiser::new(&self.bins, &self.ranges).map_err(|e| {
            let flag = match e {
                tabular::DiscretiserError::BadRange { .. } => "--ranges",
                tabular::DiscretiserError::Arity { .. } => "--bins and --ranges",
                _ => "--bins",
            };
            Error::Usage(format!("{flag}: {e}"))
        })?;
        let out = self
            .out
            .unwrap_or_else(|| RunDir::default_path("qlearn", self.seed));
        let cfg = QLearnConfig {
            episodes: self.episodes,
            schedule: self.schedule,
            alpha: self.alpha,
            gamma: self.gamma,
            bins: self.bins,
            ranges: self.ranges,
            seed: self.seed,
        };
        let existing = if self.overwrite {
            Existing::Replace
        } else {
            Existing::Refuse
        };
        Ok((cfg, out, existing))
    }
}

/// Runs `learner qlearn`; returns whether a termination signal cut the run short.
pub(super) fn run(args: QLearnArgs) -> Result<bool, Error> {
    let (cfg, out, existing) = args.validate()?;
    let dir = RunDir::create_new(&out, existing)?;
    let summary = tabular::run_in_dir(&cfg, &dir, Progress::Shown)?;
    dqn_os::outln!(
        "tabular Q-learning, schedule {}, seed {}",
        cfg.schedule,
        cfg.seed
    );
    dqn_os::outln!("  episodes               {}", summary.episodes);
    dqn_os::outln!("  env steps              {}", summary.env_steps);
    dqn_os::outln!("  wall seconds           {:.2}", summary.wall_seconds);
    dqn_os::outln!(
        "  final mean return/100  {:.1}",
        summary.final_mean_return_100
    );
    dqn_os::outln!(
        "  best mean return/100   {:.1}",
        summary.best_mean_return_100
    );
    match summary.episodes_to_solve {
        Some(e) => dqn_os::outln!("  solved (mean100 >= 475) after {e} episodes"),
        None => dqn_os::outln!("  not solved (mean100 never reached 475)"),
    }
    dqn_os::outln!("  run directory          {}", dir.path().display());
    Ok(summary.stop_reason == crate::engine::outcome::StopReason::Interrupted)
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    #[derive(Debug, clap::Parser)]
    struct Wrapper {
        #[command(flatten)]
        args: super::QLearnArgs,
    }

    #[test]
    fn flag_defaults_are_the_library_defaults() {
        let w = Wrapper::try_parse_from(["qlearn"]).expect("no flags parse");
        let (cfg, _, _) = w.args.validate().expect("defaults validate");
        assert_eq!(cfg, crate::tabular::QLearnConfig::default());
    }
}
