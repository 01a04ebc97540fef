//! `learner train`: a DQN run. A preset gives every value, a config file may change any,
//! and each flag overrides one.

use super::Error;
use super::flags::{Overrides, flag_of};
use super::report::{print_pipeline, print_summary};
use crate::config::{ConfigFile, Preset, TrainConfig};
use crate::engine::checkpoint::Checkpoint;
use crate::engine::{self, RunOptions};
use crate::progress::Progress;
use crate::rundir::{Existing, RunDir};
use dqn_env::EnvId;
use std::path::PathBuf;

/// Flags of `learner train`. Unset flags take the preset's value (see README).
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Starting values: default (tuned here), paper (the study) or zoo (rl-baselines3-zoo).
    #[arg(long, value_enum)]
    preset: Option<Preset>,
    /// Environment: cartpole (CartPole-v1), acrobot (Acrobot-v1), mountaincar
    /// (MountainCar-v0), external (an env only actors joined by hand step, e.g. Python
    /// actors: ipc engine, --actors 0, with --obs-dim and --actions), or synthetic:D (D
    /// observation values, 1 to 4096, cheap dynamics, stepped by the run's Rust actors:
    /// ipc engine); the preset's values are that env's.
    #[arg(long, value_name = "ENV", conflicts_with = "resume")]
    env: Option<EnvId>,
    /// External env only: its observation length (1 to 4096).
    #[arg(long, value_name = "D", conflicts_with = "resume")]
    obs_dim: Option<u32>,
    /// External env only: its number of discrete actions (2 to 256).
    #[arg(long, value_name = "A", conflicts_with = "resume")]
    actions: Option<u32>,
    /// A config file in TOML: config.json's keys (`--print-config` prints them all), every
    /// one optional, laid over the preset for the env; its `preset` and
    /// `env` keys choose that preset, and every flag given overrides the file.
    #[arg(long, value_name = "FILE.toml", conflicts_with = "resume")]
    config: Option<PathBuf>,
    #[command(flatten)]
    flags: Overrides,
    /// Continue the run in DIR from its checkpoint. Only budgets (--max-env-steps,
    /// --max-episodes, --max-seconds, --until-solved), --checkpoint-every,
    /// --learner-threads and the ipc process and link flags (--actor-bin, --run-id,
    /// --actor-stall-timeout, --wait-for-actors, --wait-timeout, --listen, --lease,
    /// --tls-ca, --tls-cert, --tls-key, --run-secret-file) may be given with it; a budget
    /// the checkpoint has already spent is refused.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["out", "preset"])]
    resume: Option<PathBuf>,
    /// Run directory (default: runs/<env>-<engine>-<replay>-seed<S>-<UTC date>-<time>,
    /// e.g. runs/cartpole-ipc-per-seed0-20261218-204107, with -2, -3... if taken); one
    /// that holds a run is refused unless --overwrite is given.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace the run in --out if it holds one.
    #[arg(long, conflicts_with = "resume")]
    overwrite: bool,
    /// Write no TensorBoard event files (by default every run writes them into its
    /// directory, for `tensorboard --logdir`).
    #[arg(long)]
    no_tensorboard: bool,
    /// Print the resolved configuration (preset for the env, then every flag given; a
    /// resumed run's checkpoint, then its flags) as config.json would hold it, and exit
    /// without running or writing anything.
    #[arg(long)]
    print_config: bool,
    /// Seconds between two progress lines when stderr is not a terminal (0.1 to 86400;
    /// `-q` shows none).
    #[arg(long, value_name = "S", default_value_t = crate::progress::LINE_EVERY_SECONDS, value_parser = progress_seconds, conflicts_with = "quiet")]
    progress_every: f64,
}

/// `--progress-every`: a number of seconds in 0.1..=86400.
fn progress_seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not a number of seconds"))?;
    if (0.1..=86_400.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{s} is outside 0.1 to 86400 seconds"))
    }
}

/// A resolved `learner train`: what to run, where, and from which checkpoint.
#[derive(Debug)]
pub struct Resolved {
    /// The config.
    pub config: TrainConfig,
    /// The run directory.
    pub out: PathBuf,
    /// The checkpoint to continue from.
    pub resume: Option<Checkpoint>,
    /// What to do with an old run in `out`.
    pub existing: Existing,
    /// Write TensorBoard event files.
    pub tensorboard: bool,
    /// How the run shows its progress.
    pub progress: Progress,
    /// Only print the config.
    pub print_config: bool,
}

/// A config error phrased with flag names.
fn usage(e: crate::config::ConfigError) -> Error {
    Error::Usage(format!("invalid configuration: {}", e.describe(&flag_of)))
}

/// A config file that cannot be used, as a usage error.
fn file_usage(e: crate::config::ConfigFileError) -> Error {
    Error::Usage(format!("--config {e}"))
}

/// The env `--env`, `--obs-dim` and `--actions` name.
fn env_of(env: Option<EnvId>, obs_dim: Option<u32>, actions: Option<u32>) -> Result<EnvId, Error> {
    match (env.unwrap_or_default(), obs_dim, actions) {
        (EnvId::External { .. }, Some(d), Some(a)) => {
            EnvId::external(d, a).map_err(|e| Error::Usage(format!("--obs-dim/--actions: {e}")))
        }
        (EnvId::External { .. }, _, _) => Err(Error::Usage(
            "--env external needs --obs-dim D and --actions A (the sizes of the actors' env)"
                .into(),
        )),
        (builtin, None, None) => Ok(builtin),
        (builtin, _, _) => Err(Error::Usage(format!(
            "--obs-dim and --actions are for --env external; {builtin} has its own sizes (synthetic:D names its width)"
        ))),
    }
}

impl TrainArgs {
    /// Applies the flags over the preset (or over the checkpoint in `--resume DIR`, where
    /// only the flags a resumed run may change are accepted) and validates the result.
    pub fn resolve(self, quiet: bool) -> Result<Resolved, Error> {
        let progress = Progress::on_stderr(
            quiet,
            std::time::Duration::from_secs_f64(self.progress_every),
        );
        let Some(dir) = self.resume else {
            let file = match &self.config {
                Some(path) => Some(ConfigFile::read(path).map_err(file_usage)?),
                None => None,
            };
            let from_file = |f: &ConfigFile| f.env().map_err(file_usage);
            let env = match (&file, self.env, self.obs_dim, self.actions) {
                (Some(f), None, None, None) => from_file(f)?.unwrap_or_default(),
                _ => env_of(self.env, self.obs_dim, self.actions)?,
            };
            let preset = match (self.preset, &file) {
                (Some(p), _) => p,
                (None, Some(f)) => f.preset().map_err(file_usage)?.unwrap_or(Preset::Default),
                (None, None) => Preset::Default,
            };
            let mut c = preset.config(env);
            if let Some(f) = &file {
                c = f.apply(&c).map_err(file_usage)?;
            }
            self.flags.apply(&mut c);
            c.validate().map_err(usage)?;
            let out = self.out.unwrap_or_else(|| {
                let h = &c.hyper;
                let name = format!("{}-{}-{}", h.env, h.engine.name(), h.replay.name());
                RunDir::default_path(&name, h.seed)
            });
            return Ok(Resolved {
                config: c,
                out,
                resume: None,
                existing: if self.overwrite {
                    Existing::Replace
                } else {
                    Existing::Refuse
                },
                tensorboard: !self.no_tensorboard,
                progress,
                print_config: self.print_config,
            });
        };
        let fixed = self.flags.fixed_given();
        if !fixed.is_empty() {
            return Err(Error::Usage(format!(
                "{} cannot be changed when resuming: a resumed run keeps its checkpoint's hyperparameters",
                fixed.join(", ")
            )));
        }
        let ck = crate::engine::checkpoint::load(&dir).map_err(|e| Error::Run(e.into()))?;
        let mut c = ck.config.clone();
        self.flags.apply(&mut c);
        c.validate().map_err(usage)?;
        if let Some(spent) = spent_budget(&c, &ck) {
            return Err(Error::Usage(format!(
                "{spent}: nothing is left to run, so nothing was started; give a larger budget to continue {}",
                dir.display()
            )));
        }
        let out = if dir.is_dir() {
            dir
        } else {
            dir.parent().map(PathBuf::from).unwrap_or_default()
        };
        Ok(Resolved {
            config: c,
            out,
            resume: Some(ck),
            existing: Existing::Refuse,
            tensorboard: !self.no_tensorboard,
            progress,
            print_config: self.print_config,
        })
    }
}

/// The budget of `c` that the checkpoint `ck` has already used up, in words.
fn spent_budget(c: &TrainConfig, ck: &Checkpoint) -> Option<String> {
    let b = &c.budget;
    let steps = ck.agent.inserted;
    if steps >= b.max_env_steps {
        return Some(format!(
            "--max-env-steps {}: the checkpoint has already taken {steps} env steps",
            b.max_env_steps
        ));
    }
    let episodes = ck.recorder.episodes;
    if let Some(m) = b.max_episodes.filter(|&m| episodes >= m) {
        return Some(format!(
            "--max-episodes {m}: the checkpoint has already finished {episodes} episodes"
        ));
    }
    let seconds = ck.recorder.elapsed_seconds;
    b.max_seconds.filter(|&m| seconds >= m).map(|m| {
        format!(
            "--max-seconds {}: the checkpoint has already run {seconds:.1} s",
            crate::rundir::Short(m)
        )
    })
}

/// Runs `learner train`; returns whether a termination signal cut the run short.
/// Runs `learner train`; `quiet` shows no progress.
pub(super) fn run(args: TrainArgs, quiet: bool) -> Result<bool, Error> {
    let Resolved {
        config: cfg,
        out,
        resume,
        existing,
        tensorboard,
        progress,
        print_config,
    } = args.resolve(quiet)?;
    if print_config {
        let text = serde_json::to_string_pretty(&cfg)
            .map_err(|e| Error::Usage(format!("the configuration cannot be printed: {e}")))?;
        dqn_os::outln!("{text}");
        return Ok(false);
    }
    if cfg.hyper.engine == crate::config::Engine::Ipc {
        // Before the run directory exists: a wrong --actor-bin leaves nothing behind.
        engine::ipc::actor_binary(cfg.ipc.actor_bin.as_deref())
            .map_err(|e| Error::Run(e.into()))?;
    }
    let dir = match resume {
        Some(_) => RunDir::open_existing(&out)?,
        None => RunDir::create_new(&out, existing)?,
    };
    let opts = RunOptions {
        tensorboard,
        announce: true,
        ..RunOptions::new(progress)
    };
    let outcome = engine::run(&cfg, &dir, opts, resume.as_ref())?;
    let h = &cfg.hyper;
    let label = format!(
        "DQN on {}: {} engine, {} replay, schedule {}, {} preset, seed {}",
        h.env.spec().gym_id,
        h.engine.name(),
        h.replay.name(),
        h.schedule,
        h.preset.name(),
        h.seed
    );
    print_summary(&label, h, &outcome.metrics, &dir);
    if let Some(p) = &outcome.pipeline {
        print_pipeline(p);
    }
    if let Some(d) = outcome.metrics.divergence {
        return Err(Error::Diverged(d));
    }
    Ok(outcome.interrupted())
}
