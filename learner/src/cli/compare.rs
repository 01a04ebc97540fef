//! `learner compare-replay`: PER's wall-clock cost against uniform replay, run for run.

use super::Error;
use crate::config::{Engine, Preset};
use crate::study::compare::{self, CompareSpec, TARGET_RATIO};
use dqn_env::EnvId;
use std::path::PathBuf;

/// Flags of `learner compare-replay`.
#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Hyperparameters of every run.
    #[arg(long, value_enum, default_value_t = Preset::Default)]
    preset: Preset,
    /// Environment of every run: cartpole, acrobot or mountaincar.
    #[arg(long, value_name = "ENV", default_value_t = EnvId::CartPole, value_parser = super::builtin_env)]
    env: EnvId,
    /// Seeds (0..N), each run with both replays.
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Replay capacities.
    #[arg(long, value_delimiter = ',', default_value = "10000,100000,1000000")]
    capacities: Vec<usize>,
    /// Engines.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "sync,ipc")]
    engines: Vec<Engine>,
    /// Env steps per run (equal for both replays, so the updates are equal).
    #[arg(long, default_value_t = 50_000)]
    max_env_steps: u64,
    /// Actor processes of ipc runs.
    #[arg(long, default_value_t = 2)]
    actors: usize,
    /// Output directory.
    #[arg(long, default_value = "runs/compare-replay")]
    out: PathBuf,
}

pub(super) fn run(args: CompareArgs) -> Result<(), Error> {
    let spec = CompareSpec {
        env: args.env,
        preset: args.preset,
        seeds: args.seeds,
        capacities: args.capacities,
        engines: args.engines,
        max_env_steps: args.max_env_steps,
        actors: args.actors,
    };
    // Every config is checked before the first run starts.
    spec.validate()?;
    let root = compare::claim(&args.out, &spec)?;
    let total = spec.capacities.len() * spec.engines.len() * spec.seeds as usize * 2;
    let bar = crate::progress::bar(total as u64, "runs");
    let mut resumed = 0;
    let runs = compare::run(&spec, root.path(), |m, ran| {
        bar.inc(1);
        resumed += usize::from(!ran);
        bar.set_message(format!(
            "cap {} {:?} {:?} seed {}: {:.3} s/1k updates",
            m.capacity,
            m.engine,
            m.replay,
            m.seed,
            m.seconds_per_1k_updates()
        ));
    })?;
    bar.finish_and_clear();
    dqn_os::outln!(
        "compare-replay {}: {total} runs, {resumed} already finished, {} run now",
        args.out.display(),
        total - resumed
    );
    let comparisons: Vec<_> = spec
        .capacities
        .iter()
        .flat_map(|&c| spec.engines.iter().map(move |&e| (c, e)))
        .filter_map(|(c, e)| compare::compare(c, e, &runs))
        .collect();
    let png = compare::write(root.path(), &runs, &comparisons)?;
    dqn_os::outln!("{}", compare::markdown(&comparisons).trim_end_matches('\n'));
    dqn_os::outln!(
        "target: PER <= {TARGET_RATIO}x uniform per 1k updates; {} env steps per run, {} seeds",
        spec.max_env_steps,
        spec.seeds
    );
    dqn_os::outln!(
        "  table                  {}",
        root.path().join("compare.md").display()
    );
    dqn_os::outln!("  chart                  {}", png.display());
    Ok(())
}
