//! The `learner` command line: raw clap arguments, validated into library configs.

mod bench;
mod certs;
mod compare;
mod curves;
mod error;
mod evaluate;
mod flags;
mod kernels;
mod presets;
mod qlearn;
mod report;
mod rows;
mod sweep;
mod train;
mod widths;

pub use error::Error;

/// An env this program steps itself (`--env` of the study commands and `evaluate`):
/// external and synthetic envs are for `learner train`, fed by the actors that step them.
fn builtin_env(name: &str) -> Result<dqn_env::EnvId, String> {
    match name.parse::<dqn_env::EnvId>() {
        Ok(env) if env.is_builtin() => Ok(env),
        Ok(env) => Err(format!(
            "{} envs are for `learner train`, fed by the actors that step them; this command steps its envs itself: cartpole, acrobot or mountaincar",
            env.name()
        )),
        Err(e) => Err(e.to_string()),
    }
}

/// An env the run's own Rust actors step (`bench pipeline --env`): a built-in one or a
/// synthetic one (`synthetic:D`); an external env has no actor of ours.
fn actor_env(name: &str) -> Result<dqn_env::EnvId, String> {
    match name.parse::<dqn_env::EnvId>() {
        Ok(env) if env.is_external() => Err(
            "external envs are for `learner train --env external`, fed by Python actors; the bench's actors step cartpole, acrobot, mountaincar or synthetic:D".into(),
        ),
        Ok(env) => Ok(env),
        Err(e) => Err(e.to_string()),
    }
}

use clap::{Parser, Subcommand};

/// Top-level arguments.
#[derive(Debug, Parser)]
#[command(
    name = "learner",
    version,
    about = "DQN on CartPole-v1, Acrobot-v1 and MountainCar-v0: learner, engines and study tools"
)]
pub struct Cli {
    /// Only warnings and errors on stderr (and no progress).
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    quiet: bool,
    /// More on stderr: -v debug, -vv trace (RUST_LOG, when set, decides instead, e.g.
    /// RUST_LOG=learner=debug,zenoh=info).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

impl Cli {
    /// How much goes to stderr: -1 quiet, 0 by default, 1 and up more.
    pub fn verbosity(&self) -> i8 {
        if self.quiet {
            -1
        } else {
            i8::try_from(self.verbose).unwrap_or(i8::MAX)
        }
    }
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Tabular Q-learning on a discretised state (the study's baseline).
    #[command(allow_negative_numbers = true)]
    Qlearn(qlearn::QLearnArgs),
    /// Train DQN on an environment (CartPole-v1 by default). Every value starts from the
    /// preset for the env; each flag given overrides one (`--print-config` shows the
    /// result).
    #[command(allow_negative_numbers = true)]
    Train(Box<train::TrainArgs>),
    /// List the presets (one TOML file per preset and env, built in), or print one.
    Presets(presets::PresetsArgs),
    /// Play greedy episodes of a saved policy (a run's best or last network) and print
    /// its mean return +- sd, min and max.
    #[command(allow_negative_numbers = true)]
    Evaluate(evaluate::EvaluateArgs),
    /// The study's grid (schedules x replays x seeds, plus tabular) with the sync engine,
    /// on every core, resumable; then its figures and summary table.
    #[command(allow_negative_numbers = true)]
    Sweep(sweep::SweepArgs),
    /// Redraw a sweep's figures and summary table from its run directories.
    Plot(sweep::PlotArgs),
    /// Learning curves of finished runs, grouped, as one figure (mean and band per
    /// group), with each run's final and best running mean.
    Curves(curves::CurvesArgs),
    /// PER against uniform replay: identical runs in both engines at several capacities.
    #[command(allow_negative_numbers = true)]
    CompareReplay(compare::CompareArgs),
    /// Benchmarks that need the real processes (see also `cargo bench -p dqn-benches`).
    Bench(bench::BenchArgs),
    /// A CA and a learner/actor certificate pair for remote actors over TLS (a test or
    /// private set-up; give your own CA's files where you have one).
    TlsCerts(certs::TlsCertsArgs),
}

/// How a command ended without an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// It ran to completion.
    Done,
    /// A termination signal stopped it; its results so far were written.
    Interrupted,
}

impl Outcome {
    /// Interrupted when a signal cut the command short, else done.
    fn from_interrupted(interrupted: bool) -> Self {
        if interrupted {
            Self::Interrupted
        } else {
            Self::Done
        }
    }
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> Result<Outcome, Error> {
    match cli.command {
        Command::Qlearn(args) => qlearn::run(args).map(Outcome::from_interrupted),
        Command::Bench(args) => bench::run(args).map(|()| Outcome::Done),
        Command::TlsCerts(args) => certs::run(args).map(|()| Outcome::Done),
        Command::Sweep(args) => sweep::run_sweep(args).map(|()| Outcome::Done),
        Command::Plot(args) => sweep::run_plot(args).map(|()| Outcome::Done),
        Command::Curves(args) => curves::run(args).map(|()| Outcome::Done),
        Command::CompareReplay(args) => compare::run(args).map(|()| Outcome::Done),
        Command::Train(args) => train::run(*args, cli.quiet).map(Outcome::from_interrupted),
        Command::Presets(args) => presets::run(args).map(|()| Outcome::Done),
        Command::Evaluate(args) => evaluate::run(args).map(Outcome::from_interrupted),
    }
}

/// Parses `LO:HI` into a pair of finite numbers.
pub(crate) fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let (lo, hi) = s
        .split_once(':')
        .ok_or_else(|| format!("'{s}' is not LO:HI"))?;
    let num = |t: &str| {
        t.trim()
            .parse::<f64>()
            .map_err(|_| format!("'{t}' in '{s}' is not a number"))
    };
    Ok((num(lo)?, num(hi)?))
}
