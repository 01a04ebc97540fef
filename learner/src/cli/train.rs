//! `learner train`: a DQN run. A preset gives every value; each flag overrides one.

use crate::checkpoint::Checkpoint;
use crate::config::{Engine, Preset, TrainConfig};
use crate::engine::ipc::{self, PipelineMetrics};
use crate::engine::record::{RunMetrics, StopReason, print_pipeline, print_summary};
use crate::engine::sync;
use crate::progress::Progress;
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
    /// Engine: ipc (actor processes over shared memory) or sync (one thread, deterministic).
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
    /// Training-episode budget (the run also stops at --max-env-steps).
    #[arg(long)]
    max_episodes: Option<u64>,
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
    /// ipc: actor processes to spawn.
    #[arg(long)]
    actors: Option<usize>,
    /// ipc: schedule of one actor; give it once per actor, in index order.
    #[arg(long = "actor-schedule")]
    actor_schedules: Vec<Schedule>,
    /// ipc: give actor i of N the Ape-X epsilon 0.4^(1 + 7 i/(N-1)).
    #[arg(long)]
    apex: bool,
    /// ipc: transitions per shared-memory batch.
    #[arg(long)]
    actor_batch: Option<usize>,
    /// ipc: broadcast weights every K gradient steps.
    #[arg(long)]
    weights_every: Option<u64>,
    /// ipc: gradient steps the learner may lag its sample-to-insert ratio before actors wait.
    #[arg(long)]
    rate_error_buffer: Option<u64>,
    /// ipc: batches queued per actor before its sends wait.
    #[arg(long)]
    queue_depth: Option<usize>,
    /// ipc: batches each actor may have in flight while the learner is not training-bound.
    #[arg(long)]
    credit_window: Option<u64>,
    /// ipc: while training-bound, grant the next batch when this few owed updates remain.
    #[arg(long)]
    credit_lead: Option<u64>,
    /// ipc: times each actor is respawned after its process dies mid-run.
    #[arg(long)]
    actor_restarts: Option<u32>,
    /// ipc: run id used in every service name (default: derived from pid and time).
    #[arg(long)]
    run_id: Option<String>,
    /// ipc: path of the actor binary (default: `actor` next to this executable).
    #[arg(long)]
    actor_bin: Option<PathBuf>,
    /// Write a checkpoint every N env steps and at the end (else only when a signal stops
    /// the run).
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// Include the replay buffer in checkpoints (true/false; needed for an exact resume).
    #[arg(long)]
    checkpoint_replay: Option<bool>,
    /// Continue the run in DIR from its checkpoint. Only budgets (--max-env-steps,
    /// --max-episodes, --max-seconds, --until-solved), --checkpoint-every and the ipc
    /// process flags (--actor-bin, --run-id) may be given with it.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["out", "preset"])]
    resume: Option<PathBuf>,
    /// Run directory (default: runs/train-seed<S>-<time>).
    #[arg(long)]
    out: Option<PathBuf>,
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
}

impl TrainArgs {
    /// Flags that would change a checkpointed run's hyperparameters, if given.
    fn hyperparameter_flags(&self) -> Vec<&'static str> {
        let mut given = Vec::new();
        macro_rules! check {
            ($($field:ident => $flag:literal),*) => {
                $( if self.$field.is_some() { given.push($flag); } )*
            };
        }
        check!(
            engine => "--engine", replay => "--replay", schedule => "--schedule",
            hidden => "--hidden", learning_rate => "--learning-rate", gamma => "--gamma",
            batch_size => "--batch-size", buffer_size => "--buffer-size",
            learning_starts => "--learning-starts", train_frequency => "--train-frequency",
            gradient_steps => "--gradient-steps", target_update => "--target-update",
            tau => "--tau", loss => "--loss", double_dqn => "--double-dqn",
            max_grad_norm => "--max-grad-norm", eval_every => "--eval-every",
            eval_episodes => "--eval-episodes", final_eval_episodes => "--final-eval-episodes",
            per_alpha => "--per-alpha", per_beta0 => "--per-beta0", actors => "--actors",
            actor_batch => "--actor-batch", weights_every => "--weights-every",
            rate_error_buffer => "--rate-error-buffer", queue_depth => "--queue-depth",
            credit_window => "--credit-window", credit_lead => "--credit-lead",
            actor_restarts => "--actor-restarts", checkpoint_replay => "--checkpoint-replay"
        );
        if self.seed != 0 {
            given.push("--seed");
        }
        if !self.actor_schedules.is_empty() {
            given.push("--actor-schedule");
        }
        if self.apex {
            given.push("--apex");
        }
        given
    }

    /// Loads the checkpoint in `dir` and applies the budget flags over its config.
    fn resolve_resume(self, dir: PathBuf) -> Result<Resolved, crate::Error> {
        let given = self.hyperparameter_flags();
        if !given.is_empty() {
            return Err(crate::Error::Config(format!(
                "{} cannot be changed when resuming: a resumed run keeps its checkpoint's hyperparameters",
                given.join(", ")
            )));
        }
        let ck = crate::checkpoint::load(&dir)?;
        let mut c = ck.config.clone();
        if let Some(v) = self.max_env_steps {
            c.max_env_steps = v;
        }
        if self.max_episodes.is_some() {
            c.max_episodes = self.max_episodes;
        }
        if self.max_seconds.is_some() {
            c.max_seconds = self.max_seconds;
        }
        c.until_solved |= self.until_solved;
        if self.checkpoint_every.is_some() {
            c.checkpoint_every = self.checkpoint_every;
        }
        if self.run_id.is_some() {
            c.ipc.run_id = self.run_id;
        }
        if self.actor_bin.is_some() {
            c.ipc.actor_bin = self.actor_bin;
        }
        c.validate()?;
        let out = if dir.is_dir() {
            dir
        } else {
            dir.parent().map(PathBuf::from).unwrap_or_default()
        };
        Ok(Resolved {
            config: c,
            out,
            resume: Some(ck),
        })
    }

    /// Applies the flags over the preset (or the checkpoint, with `--resume`) and
    /// validates the result.
    pub fn resolve(mut self) -> Result<Resolved, crate::Error> {
        if let Some(dir) = self.resume.take() {
            return self.resolve_resume(dir);
        }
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
        if self.max_episodes.is_some() {
            c.max_episodes = self.max_episodes;
        }
        if self.max_seconds.is_some() {
            c.max_seconds = self.max_seconds;
        }
        c.until_solved |= self.until_solved;
        c.checkpoint_every = self.checkpoint_every;
        if let Some(v) = self.checkpoint_replay {
            c.checkpoint_replay = v;
        }
        if let Some(a) = self.per_alpha {
            c.per.alpha = a;
        }
        if let Some(b) = self.per_beta0 {
            c.per.beta0 = b;
        }
        if let Some(v) = self.actors {
            c.ipc.actors = v;
        }
        if !self.actor_schedules.is_empty() {
            c.ipc.actor_schedules = self.actor_schedules;
        }
        c.ipc.apex |= self.apex;
        if let Some(v) = self.actor_batch {
            c.ipc.actor_batch = v;
        }
        if let Some(v) = self.weights_every {
            c.ipc.weights_every = v;
        }
        if let Some(v) = self.rate_error_buffer {
            c.ipc.rate_error_buffer = v;
        }
        if let Some(v) = self.queue_depth {
            c.ipc.queue_depth = v;
        }
        if let Some(v) = self.credit_window {
            c.ipc.credit_window = v;
        }
        if let Some(v) = self.credit_lead {
            c.ipc.credit_lead = v;
        }
        if let Some(v) = self.actor_restarts {
            c.ipc.actor_restarts = v;
        }
        if self.run_id.is_some() {
            c.ipc.run_id = self.run_id;
        }
        if self.actor_bin.is_some() {
            c.ipc.actor_bin = self.actor_bin;
        }
        c.validate()?;
        let out = self
            .out
            .unwrap_or_else(|| RunDir::default_path("train", c.seed));
        Ok(Resolved {
            config: c,
            out,
            resume: None,
        })
    }
}

/// Runs `learner train`; returns whether a termination signal cut the run short.
pub(super) fn run(args: TrainArgs) -> Result<bool, crate::Error> {
    let Resolved {
        config: cfg,
        out,
        resume,
    } = args.resolve()?;
    let dir = RunDir::create(&out)?;
    dir.write_json("config.json", &cfg)?;
    let resume = resume.as_ref();
    let (metrics, pipeline) = match cfg.engine {
        Engine::Sync => (sync::run(&cfg, &dir, Progress::Shown, resume)?, None),
        Engine::Ipc => {
            let (m, p) = ipc::run(&cfg, &dir, Progress::Shown, resume)?;
            (m, Some(p))
        }
    };
    dir.write_json(
        "metrics.json",
        &AllMetrics {
            run: &metrics,
            pipeline: pipeline.as_ref(),
        },
    )?;
    let label = format!(
        "DQN on CartPole-v1: engine {:?}, replay {:?}, schedule {}, preset {:?}, seed {}",
        cfg.engine, cfg.replay, cfg.schedule, cfg.preset, cfg.seed
    )
    .to_lowercase();
    print_summary(&label, &metrics, &dir);
    if let Some(p) = &pipeline {
        print_pipeline(p);
    }
    Ok(metrics.stop_reason == StopReason::Interrupted)
}

/// `metrics.json`: the run's metrics, plus the transport's for the ipc engine.
#[derive(serde::Serialize)]
struct AllMetrics<'a> {
    #[serde(flatten)]
    run: &'a RunMetrics,
    #[serde(flatten)]
    pipeline: Option<&'a PipelineMetrics>,
}
