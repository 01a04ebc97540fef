//! `learner train`: a DQN run. A preset gives every value; each flag overrides one.

use crate::config::{Engine, Preset, TrainConfig};
use crate::engine::record::print_summary;
use crate::engine::sync;
use crate::replay::ReplayKind;
use crate::rundir::RunDir;
use crate::trainer::Loss;
use dqn_common::Schedule;
use std::path::PathBuf;

/// Flags of `learner train`. Unset flags take the preset's value (see README).
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Starting values: default (tuned here), paper (the study) or zoo (rl-baselines3-zoo).
    #[arg(long, value_enum, default_value_t = Preset::Default)]
    preset: Preset,
    /// Engine: sync (one thread, deterministic).
    #[arg(long, value_enum)]
    engine: Option<Engine>,
    /// Replay: none (newest transitions only), uniform or per (prioritized).
    #[arg(long, value_enum)]
    replay: Option<ReplayKind>,
    /// Epsilon schedule over env steps, e.g. exp:0.9999, linear:10000,end=0.02.
    #[arg(long)]
    schedule: Option<Schedule>,
    /// Root seed of every random stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Hidden layer widths, e.g. 64,64.
    #[arg(long, value_delimiter = ',')]
    hidden: Option<Vec<usize>>,
    /// Adam learning rate.
    #[arg(long)]
    learning_rate: Option<f32>,
    /// Discount factor.
    #[arg(long)]
    gamma: Option<f32>,
    /// Transitions per gradient step.
    #[arg(long)]
    batch_size: Option<usize>,
    /// Replay capacity.
    #[arg(long)]
    buffer_size: Option<usize>,
    /// Env steps before training starts.
    #[arg(long)]
    learning_starts: Option<u64>,
    /// Env steps between training rounds.
    #[arg(long)]
    train_frequency: Option<u64>,
    /// Gradient steps per training round.
    #[arg(long)]
    gradient_steps: Option<u64>,
    /// Env steps between target-network syncs.
    #[arg(long)]
    target_update: Option<u64>,
    /// Polyak factor per target sync (1 = hard copy).
    #[arg(long)]
    tau: Option<f32>,
    /// Loss: huber or mse.
    #[arg(long, value_enum)]
    loss: Option<Loss>,
    /// Double DQN targets (true/false).
    #[arg(long)]
    double_dqn: Option<bool>,
    /// Global gradient-norm clip; 0 turns clipping off.
    #[arg(long)]
    max_grad_norm: Option<f32>,
    /// Env-step budget.
    #[arg(long)]
    max_env_steps: Option<u64>,
    /// Wall-clock budget in seconds.
    #[arg(long)]
    max_seconds: Option<f64>,
    /// Stop at the first evaluation with mean return >= 475.
    #[arg(long)]
    until_solved: bool,
    /// Env steps between greedy evaluations.
    #[arg(long)]
    eval_every: Option<u64>,
    /// Episodes per periodic evaluation.
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// Episodes of the final evaluation.
    #[arg(long)]
    final_eval_episodes: Option<usize>,
    /// PER priority exponent alpha.
    #[arg(long)]
    per_alpha: Option<f64>,
    /// PER importance-sampling exponent at the start (annealed to 1).
    #[arg(long)]
    per_beta0: Option<f64>,
    /// Run directory (default: runs/train-seed<S>-<time>).
    #[arg(long)]
    out: Option<PathBuf>,
}

impl TrainArgs {
    /// Applies the flags over the preset and validates the result.
    pub fn resolve(self) -> Result<(TrainConfig, PathBuf), crate::Error> {
        let mut c = self.preset.config();
        c.seed = self.seed;
        macro_rules! set {
            ($($field:ident),*) => { $( if let Some(v) = self.$field { c.$field = v; } )* };
        }
        set!(
            engine,
            replay,
            schedule,
            hidden,
            learning_rate,
            gamma,
            batch_size,
            buffer_size,
            learning_starts,
            train_frequency,
            gradient_steps,
            target_update,
            tau,
            loss,
            double_dqn,
            max_env_steps,
            eval_every,
            eval_episodes,
            final_eval_episodes
        );
        if let Some(m) = self.max_grad_norm {
            c.max_grad_norm = (m != 0.0).then_some(m);
        }
        if self.max_seconds.is_some() {
            c.max_seconds = self.max_seconds;
        }
        c.until_solved |= self.until_solved;
        if let Some(a) = self.per_alpha {
            c.per.alpha = a;
        }
        if let Some(b) = self.per_beta0 {
            c.per.beta0 = b;
        }
        c.validate()?;
        let out = self
            .out
            .unwrap_or_else(|| RunDir::default_path("train", c.seed));
        Ok((c, out))
    }
}

pub(super) fn run(args: TrainArgs) -> Result<(), crate::Error> {
    let (cfg, out) = args.resolve()?;
    let dir = RunDir::create(&out)?;
    dir.write_json("config.json", &cfg)?;
    let metrics = match cfg.engine {
        Engine::Sync => sync::run(&cfg, &dir)?,
    };
    dir.write_json("metrics.json", &metrics)?;
    let label = format!(
        "DQN on CartPole-v1: engine {:?}, replay {:?}, schedule {}, preset {:?}, seed {}",
        cfg.engine, cfg.replay, cfg.schedule, cfg.preset, cfg.seed
    )
    .to_lowercase();
    print_summary(&label, &metrics, &dir);
    Ok(())
}
