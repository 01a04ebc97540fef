//! `learner sweep` (the study's grid on every core, resumable) and `learner plot` (its
//! figures and summary table, redrawn from the run directories).

use super::Error;
use crate::config::Preset;
use crate::progress::Progress;
use crate::replay::ReplayKind;
use crate::study::grid::{STUDY_SCHEDULES, SweepSpec};
use crate::study::{StudyError, figures, sweep, table};
use dqn_env::EnvId;
use dqn_rollout::Schedule;
use std::path::{Path, PathBuf};

/// Flags of `learner sweep`.
#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// Directory of the sweep; rerunning with the same flags resumes it.
    #[arg(long, default_value = "runs/sweep")]
    out: PathBuf,
    /// Hyperparameters of every DQN run (the sync engine is always used).
    #[arg(long, value_enum, default_value_t = Preset::Paper)]
    preset: Preset,
    /// Environment of every DQN run: cartpole, acrobot or mountaincar. The tabular
    /// baseline is CartPole's, so other envs run without it.
    #[arg(long, value_name = "ENV", default_value_t = EnvId::CartPole, value_parser = super::builtin_env)]
    env: EnvId,
    /// Training episodes per DQN run.
    #[arg(long, default_value_t = 500)]
    episodes: u64,
    /// Env-step cap per DQN run (default: the env's time limit per episode, so episodes
    /// end every run).
    #[arg(long)]
    max_env_steps: Option<u64>,
    /// Seeds per cell (0..N).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// A schedule to sweep; repeat the flag for several (default: the study's seven).
    #[arg(long = "schedule")]
    schedules: Vec<Schedule>,
    /// Replays to sweep.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "none,uniform,per"
    )]
    replays: Vec<ReplayKind>,
    /// Episodes per tabular Q-learning run.
    #[arg(long, default_value_t = 2_000)]
    qlearn_episodes: u64,
    /// Leave out the tabular Q-learning baseline.
    #[arg(long)]
    no_qlearn: bool,
    /// Runs at a time (default: one per core).
    #[arg(long)]
    jobs: Option<usize>,
}

/// Flags of `learner plot`.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// A sweep directory (the one holding sweep.json).
    dir: PathBuf,
}

impl SweepArgs {
    fn resolve(self) -> Result<(SweepSpec, PathBuf, usize), Error> {
        let schedules = if self.schedules.is_empty() {
            STUDY_SCHEDULES
                .iter()
                .map(|s| s.parse().expect("the study's schedules are valid"))
                .collect()
        } else {
            self.schedules
        };
        let limit = u64::from(self.env.spec().max_episode_steps);
        let spec = SweepSpec {
            env: self.env,
            preset: self.preset,
            episodes: self.episodes,
            max_env_steps: self
                .max_env_steps
                .unwrap_or(self.episodes.saturating_mul(limit)),
            seeds: self.seeds,
            schedules,
            replays: self.replays,
            qlearn_episodes: (!self.no_qlearn && self.env == EnvId::CartPole)
                .then_some(self.qlearn_episodes),
            qlearn_schedule: crate::tabular::QLearnConfig::default().schedule,
        };
        let jobs = self
            .jobs
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        spec.validate(jobs)?;
        Ok((spec, self.out, jobs))
    }
}

/// Draws the figures and writes the summary of the sweep in `root`; prints where.
fn report(root: &Path, spec: &SweepSpec) -> Result<(), Error> {
    let rows = table::rows(root, spec)?;
    let md = table::write(root, &rows)?;
    dqn_os::outln!("{}", md.trim_end_matches('\n'));
    dqn_os::outln!(
        "  summary                {}",
        root.join("summary.md").display()
    );
    for png in figures::write_all(root, spec)? {
        dqn_os::outln!("  figure                 {}", png.display());
    }
    Ok(())
}

pub(super) fn run_sweep(args: SweepArgs) -> Result<(), Error> {
    let (spec, root, jobs) = args.resolve()?;
    let r = sweep::run(&spec, &root, jobs, Progress::Shown)?;
    dqn_os::outln!(
        "sweep {}: {} runs, {} already finished, {} run now on {jobs} threads",
        root.display(),
        r.total,
        r.skipped,
        r.ran
    );
    report(&root, &spec)
}

pub(super) fn run_plot(args: PlotArgs) -> Result<(), Error> {
    let path = args.dir.join("sweep.json");
    let text = std::fs::read_to_string(&path).map_err(|e| {
        Error::Usage(format!(
            "{}: {e}; give the directory of a `learner sweep`",
            path.display()
        ))
    })?;
    let spec: SweepSpec = serde_json::from_str(&text).map_err(|e| StudyError::Load {
        path: path.clone(),
        msg: e.to_string(),
    })?;
    if table::rows(&args.dir, &spec)?.is_empty() {
        return Err(Error::Usage(format!(
            "{} holds a sweep.json but no finished run: nothing to plot (run `learner sweep` with the same flags to make them)",
            args.dir.display()
        )));
    }
    report(&args.dir, &spec)
}
