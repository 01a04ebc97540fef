//! A DQN run's configuration, in the parts that behave differently: the hyperparameters
//! (what a checkpoint fixes), the budgets (what a resumed run may change), and the
//! multi-process part (actors and transport; of it only the run id and the actor binary
//! may change on resume). Written whole to `config.json`, with the parts flattened so the
//! file reads as one table; presets give every value.

mod invalid;
pub mod memory;

pub use invalid::{ConfigError, Field, Rule};

use crate::replay::{MAX_TERMINAL_RESERVE, PerParams, ReplayKind};
use crate::trainer::Loss;
use dqn_env::EnvId;
use dqn_rollout::Schedule;

/// Where env stepping happens.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Engine {
    /// One thread steps the env and trains in turn: deterministic for a seed.
    Sync,
    /// Actor processes step envs and stream transitions over iceoryx2 to this learner.
    Ipc,
}

impl Engine {
    /// The lower-case name used on the command line, in directory names and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sync => "sync",
            Self::Ipc => "ipc",
        }
    }
}

/// A named starting point for the hyperparameters; flags override single fields.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// Tuned here, per environment, to solve it fast and reliably.
    Default,
    /// The study: two hidden layers of 8, MSE loss, `exp:0.9999` (made for CartPole-v1).
    Paper,
    /// rl-baselines3-zoo's DQN settings for the environment.
    Zoo,
}

impl Preset {
    /// The lower-case name used on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::Default => "default",
            Self::Paper => "paper",
            Self::Zoo => "zoo",
        }
    }
}

/// What a run learns with: fixed for its whole life, checkpoints included.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Hyperparameters {
    /// The environment learned (runs written before there was a choice are CartPole's).
    #[serde(default)]
    pub env: EnvId,
    /// The preset the values started from.
    pub preset: Preset,
    /// Engine.
    pub engine: Engine,
    /// Replay kind.
    pub replay: ReplayKind,
    /// Exploration schedule over an actor's env steps.
    pub schedule: Schedule,
    /// Root seed of every random stream.
    pub seed: u64,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Adam step size.
    pub learning_rate: f32,
    /// Factor on the learning rate from the first solving evaluation on (1: unchanged):
    /// a solved policy needs small corrections, and full-size steps on a buffer of mostly
    /// balanced states knock it over.
    #[serde(default = "unit_scale")]
    pub solved_lr_scale: f32,
    /// Discount factor.
    pub gamma: f32,
    /// Transitions per gradient step.
    pub batch_size: usize,
    /// Replay capacity in transitions.
    pub buffer_size: usize,
    /// Share of the replay capacity kept for terminated transitions, which a buffer that
    /// wraps then passes over (0: plain ring). Once a policy is good its failures are
    /// rare; without a few in replay the Q-values lose their anchor and drift up.
    #[serde(default)]
    pub terminal_reserve: f64,
    /// Env steps before the first gradient step.
    pub learning_starts: u64,
    /// Env steps between training rounds.
    pub train_frequency: u64,
    /// Gradient steps per training round.
    pub gradient_steps: u64,
    /// Env steps between target-network syncs (CleanRL's `target_network_frequency`).
    pub target_update: u64,
    /// Polyak factor at each sync: 1 is a hard copy.
    pub tau: f32,
    /// Regression loss.
    pub loss: Loss,
    /// Double DQN targets.
    pub double_dqn: bool,
    /// Global gradient-norm clip (None: off).
    pub max_grad_norm: Option<f32>,
    /// Env steps between greedy evaluations.
    pub eval_every: u64,
    /// Episodes per periodic evaluation.
    pub eval_episodes: usize,
    /// Episodes of the final evaluation.
    pub final_eval_episodes: usize,
    /// Include the replay buffer in checkpoints (needed for an exact resume).
    pub checkpoint_replay: bool,
    /// Prioritized replay's parameters (used with `replay = per`).
    pub per: PerParams,
}

fn unit_scale() -> f32 {
    1.0
}

/// When a run stops, how often it saves itself and how many threads train: a resumed run
/// may change these (none changes what is learned).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Budgets {
    /// Env-step budget.
    pub max_env_steps: u64,
    /// Training-episode budget (None: none); the run stops after this many episodes.
    pub max_episodes: Option<u64>,
    /// Wall-clock budget in seconds (None: none).
    pub max_seconds: Option<f64>,
    /// Stop at the first evaluation whose mean return reaches the env's reward threshold.
    pub until_solved: bool,
    /// Write a checkpoint every this many env steps and at the end (None: only when a
    /// signal stops the run).
    pub checkpoint_every: Option<u64>,
    /// Threads of each training step (1: the learner's own thread). A step computes the
    /// same bits on any number, so a seeded run learns the same whatever this is.
    #[serde(default = "one_thread")]
    pub learner_threads: usize,
}

fn one_thread() -> usize {
    1
}

/// The multi-process engine's actors and transport.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IpcConfig {
    /// Actor processes to spawn.
    pub actors: usize,
    /// Per-actor schedules (actor i gets entry i); empty: every actor uses `schedule`,
    /// unless `apex` is set.
    pub actor_schedules: Vec<Schedule>,
    /// Give actor i of N the Ape-X constant epsilon `0.4^(1 + 7 i/(N-1))`.
    pub apex: bool,
    /// Transitions per shared-memory batch.
    pub actor_batch: usize,
    /// Environments each actor steps together, acting for all of them with one batched
    /// forward pass (each keeps its own seed streams and episodes).
    #[serde(default = "default_envs_per_actor")]
    pub envs_per_actor: usize,
    /// Broadcast weights every this many gradient steps.
    pub weights_every: u64,
    /// Gradient steps the learner may fall behind the target sample-to-insert ratio
    /// before it stops ingesting (and actors wait), like Reverb's error buffer.
    pub rate_error_buffer: u64,
    /// Batches each actor's queue at the learner holds before senders wait (a safety
    /// margin above `credit_window`, which normally keeps queues from filling).
    pub queue_depth: usize,
    /// Batches each actor may have in flight while the learner is not training-bound.
    pub credit_window: u64,
    /// While training-bound, grant the next batch once this few owed updates remain.
    pub credit_lead: u64,
    /// Times each actor slot is respawned after its process dies mid-run.
    pub actor_restarts: u32,
    /// Seconds an actor may hold credit without delivering a batch (while the learner is
    /// receiving) before it is declared stalled, its credit revoked and its slot freed.
    #[serde(default = "default_stall_timeout")]
    pub stall_timeout: f64,
    /// Actors that must have claimed a slot (spawned, joined by hand or remote) before
    /// the run's clock starts: its time budget, `seconds_to_solve` and the wall seconds
    /// of its CSVs leave out the wait (0: no wait); may change on resume.
    #[serde(default)]
    pub wait_for_actors: usize,
    /// Seconds the run waits for `wait_for_actors` actors before it fails; may change on
    /// resume.
    #[serde(default = "default_wait_timeout")]
    pub wait_timeout: f64,
    /// Run id in every service name (None: derived from the process id and time); may
    /// change on resume.
    pub run_id: Option<String>,
    /// Path of the actor binary (None: `actor` next to the learner's executable); may
    /// change on resume.
    pub actor_bin: Option<std::path::PathBuf>,
    /// Zenoh endpoint (`tcp/HOST:PORT`) to listen on for actors on other hosts (None:
    /// actors on this host only).
    #[serde(default)]
    pub listen: Option<String>,
    /// Actor slots for remote actors: indices `actors` to `actors + remote_actors - 1`.
    #[serde(default)]
    pub remote_actors: usize,
    /// Seconds without a word on a Zenoh link after which its peer counts as gone (a
    /// remote actor's slot is freed; a remote actor whose learner went silent exits).
    #[serde(default = "default_lease")]
    pub lease: f64,
    /// PEM file of the CA that remote actors' certificates must be signed by (with a
    /// `quic/` endpoint); may change on resume, as may the certificate and key.
    #[serde(default)]
    pub tls_ca: Option<std::path::PathBuf>,
    /// PEM file of the learner's certificate, naming the host remote actors connect to.
    #[serde(default)]
    pub tls_cert: Option<std::path::PathBuf>,
    /// PEM file of the learner's private key.
    #[serde(default)]
    pub tls_key: Option<std::path::PathBuf>,
    /// File of the run secret remote actors must hold (None: `run-secret` in the run
    /// directory, made on the first run there); may change on resume.
    #[serde(default)]
    pub run_secret_file: Option<std::path::PathBuf>,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            actors: 2,
            actor_schedules: Vec::new(),
            apex: false,
            actor_batch: 64,
            envs_per_actor: default_envs_per_actor(),
            weights_every: 10,
            rate_error_buffer: 250,
            run_id: None,
            actor_bin: None,
            queue_depth: 8,
            credit_window: 2,
            credit_lead: 2,
            actor_restarts: 3,
            stall_timeout: default_stall_timeout(),
            wait_for_actors: 0,
            wait_timeout: default_wait_timeout(),
            listen: None,
            remote_actors: 0,
            lease: default_lease(),
            tls_ca: None,
            tls_cert: None,
            tls_key: None,
            run_secret_file: None,
        }
    }
}

fn default_envs_per_actor() -> usize {
    1
}

fn default_stall_timeout() -> f64 {
    5.0
}

fn default_wait_timeout() -> f64 {
    600.0
}

fn default_lease() -> f64 {
    dqn_wire::remote::DEFAULT_LEASE.as_secs_f64()
}

impl IpcConfig {
    /// The slots of remote actors (empty without `listen`).
    pub fn remote_slots(&self) -> std::ops::Range<usize> {
        let n = if self.listen.is_some() {
            self.remote_actors
        } else {
            0
        };
        self.actors..self.actors + n
    }

    /// The TLS files, when all three are given.
    pub fn tls(&self) -> Option<dqn_wire::remote::TlsFiles> {
        match (&self.tls_ca, &self.tls_cert, &self.tls_key) {
            (Some(ca), Some(cert), Some(key)) => Some(dqn_wire::remote::TlsFiles {
                ca: ca.clone(),
                cert: cert.clone(),
                key: key.clone(),
            }),
            _ => None,
        }
    }

    /// The Zenoh endpoint, lease and TLS files to listen with, and the run's `secret`,
    /// if the run listens.
    pub fn remote(&self, secret: dqn_wire::remote::RunSecret) -> Option<dqn_wire::RemoteConfig> {
        self.listen.as_ref().map(|endpoint| dqn_wire::RemoteConfig {
            endpoint: endpoint.clone(),
            lease: std::time::Duration::from_secs_f64(self.lease),
            tls: self.tls(),
            secret,
        })
    }

    /// The schedule actor `i` explores with.
    pub fn schedule_of(&self, i: usize, default: Schedule) -> Schedule {
        if let Some(s) = self.actor_schedules.get(i) {
            *s
        } else if self.apex {
            Schedule::apex(
                i,
                self.actors,
                dqn_rollout::schedule::APEX_EPSILON,
                dqn_rollout::schedule::APEX_ALPHA,
            )
        } else {
            default
        }
    }
}

/// A fully resolved DQN run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainConfig {
    /// What the run learns with.
    #[serde(flatten)]
    pub hyper: Hyperparameters,
    /// When it stops.
    #[serde(flatten)]
    pub budget: Budgets,
    /// The multi-process engine's settings (used with `engine = ipc`).
    pub ipc: IpcConfig,
}

/// Most transitions in one shared-memory batch.
pub const MAX_ACTOR_BATCH: usize = 4096;

/// Actor slots the learner keeps free beside its spawned actors, for actors joined by hand.
pub const SPARE_ACTOR_SLOTS: usize = 2;

/// Largest env-step count a budget or a cadence may name (10^12: weeks at a million
/// steps per second).
pub const MAX_STEPS: u64 = 1_000_000_000_000;
/// Most gradient steps one training round may ask for.
pub const MAX_GRADIENT_STEPS: u64 = 1_000_000;
/// Most episodes one evaluation may play.
pub const MAX_EVAL_EPISODES: usize = 100_000;
/// Most transitions per gradient step.
pub const MAX_BATCH_SIZE: usize = 65_536;
/// Longest wall-clock budget, in seconds (about four months).
pub const MAX_SECONDS: f64 = 1e7;
/// Largest gradient-norm clip.
pub const MAX_GRAD_NORM: f32 = 1e9;
/// Most batches an actor's queue may hold.
pub const MAX_QUEUE_DEPTH: usize = 1024;
/// Largest rate-error buffer or credit lead, in updates.
pub const MAX_LAG_UPDATES: u64 = 1_000_000_000;
/// Most respawns per actor slot.
pub const MAX_RESTARTS: u32 = 1_000_000;
/// Longest stall timeout, in seconds (a day).
pub const MAX_STALL_SECONDS: f64 = 86_400.0;

impl Preset {
    /// The preset's values for `env`.
    pub fn config(self, env: EnvId) -> TrainConfig {
        let schedule = |s: &str| -> Schedule { s.parse().expect("preset schedule is valid") };
        let default = Hyperparameters {
            env,
            preset: self,
            engine: Engine::Ipc,
            replay: ReplayKind::Uniform,
            schedule: schedule("linear:4000,end=0.02"),
            seed: 0,
            // 128x128, a 20k buffer with 5% kept for failures, and a tenth of the step
            // once solved: each of the four is needed to stay solved (issue 16).
            hidden: vec![128, 128],
            learning_rate: 3e-3,
            solved_lr_scale: 0.1,
            gamma: 0.99,
            batch_size: 64,
            buffer_size: 20_000,
            terminal_reserve: 0.05,
            learning_starts: 1_000,
            train_frequency: 6,
            gradient_steps: 1,
            target_update: 200,
            tau: 1.0,
            loss: Loss::Huber,
            double_dqn: true,
            max_grad_norm: Some(10.0),
            eval_every: 1_000,
            eval_episodes: 20,
            final_eval_episodes: 100,
            checkpoint_replay: true,
            per: PerParams::default(),
        };
        let zoo = Hyperparameters {
            terminal_reserve: 0.0,
            solved_lr_scale: 1.0,
            double_dqn: false,
            hidden: vec![256, 256],
            ..default.clone()
        };
        let (hyper, max_env_steps) = match (self, env) {
            (Self::Paper, _) => (
                Hyperparameters {
                    hidden: vec![8, 8],
                    learning_rate: 1e-3,
                    train_frequency: 1,
                    loss: Loss::Mse,
                    schedule: schedule("exp:0.9999"),
                    double_dqn: false,
                    max_grad_norm: None,
                    buffer_size: 10_000,
                    batch_size: 32,
                    learning_starts: 32,
                    target_update: 100,
                    terminal_reserve: 0.0,
                    solved_lr_scale: 1.0,
                    ..default
                },
                50_000,
            ),
            (Self::Default, EnvId::CartPole) => (default, 50_000),
            // An env only actors step: Acrobot's values, a general sparse-reward start.
            (Self::Default, EnvId::Acrobot)
            | (Self::Default | Self::Zoo, EnvId::External { .. }) => (
                Hyperparameters {
                    learning_rate: 1e-3,
                    buffer_size: 50_000,
                    terminal_reserve: 0.0,
                    solved_lr_scale: 1.0,
                    train_frequency: 4,
                    target_update: 250,
                    schedule: schedule("linear:12000,end=0.1"),
                    eval_every: 2_000,
                    eval_episodes: 10,
                    ..default
                },
                100_000,
            ),
            (Self::Default, EnvId::MountainCar) => (
                Hyperparameters {
                    learning_rate: 4e-3,
                    batch_size: 128,
                    buffer_size: 10_000,
                    terminal_reserve: 0.0,
                    solved_lr_scale: 1.0,
                    gamma: 0.98,
                    train_frequency: 16,
                    gradient_steps: 8,
                    target_update: 600,
                    schedule: schedule("linear:24000,end=0.07"),
                    eval_every: 2_000,
                    eval_episodes: 10,
                    ..default
                },
                200_000,
            ),
            (Self::Zoo, EnvId::CartPole) => (
                Hyperparameters {
                    learning_rate: 2.3e-3,
                    batch_size: 64,
                    buffer_size: 100_000,
                    learning_starts: 1_000,
                    gamma: 0.99,
                    target_update: 10,
                    train_frequency: 256,
                    gradient_steps: 128,
                    // 1 -> 0.04 over the first 16% of 50000 steps.
                    schedule: schedule("linear:8000,end=0.04"),
                    ..zoo
                },
                50_000,
            ),
            (Self::Zoo, EnvId::Acrobot) => (
                Hyperparameters {
                    learning_rate: 6.3e-4,
                    batch_size: 128,
                    buffer_size: 50_000,
                    // The zoo starts at 0; one batch is the least replay can sample.
                    learning_starts: 128,
                    gamma: 0.99,
                    target_update: 250,
                    // The zoo's gradient_steps = -1: one gradient step per env step.
                    train_frequency: 4,
                    gradient_steps: 4,
                    // 1 -> 0.1 over the first 12% of 100000 steps.
                    schedule: schedule("linear:12000,end=0.1"),
                    eval_every: 2_000,
                    eval_episodes: 10,
                    ..zoo
                },
                100_000,
            ),
            (Self::Zoo, EnvId::MountainCar) => (
                Hyperparameters {
                    learning_rate: 4e-3,
                    batch_size: 128,
                    buffer_size: 10_000,
                    learning_starts: 1_000,
                    gamma: 0.98,
                    target_update: 600,
                    train_frequency: 16,
                    gradient_steps: 8,
                    // 1 -> 0.07 over the first 20% of 120000 steps.
                    schedule: schedule("linear:24000,end=0.07"),
                    eval_every: 2_000,
                    eval_episodes: 10,
                    ..zoo
                },
                120_000,
            ),
        };
        TrainConfig {
            hyper,
            budget: Budgets {
                max_env_steps,
                max_episodes: None,
                max_seconds: None,
                until_solved: false,
                checkpoint_every: None,
                learner_threads: one_thread(),
            },
            ipc: IpcConfig {
                // No actor of ours can step an external env: its actors join by hand.
                actors: if env.is_external() {
                    0
                } else {
                    IpcConfig::default().actors
                },
                ..IpcConfig::default()
            },
        }
    }
}

fn at_least(field: Field, v: u64, min: u64) -> Result<(), ConfigError> {
    if v < min {
        return Err(ConfigError::new(field, v, Rule::AtLeast(min)));
    }
    Ok(())
}

fn between(field: Field, v: u64, min: u64, max: u64) -> Result<(), ConfigError> {
    at_least(field, v, min)?;
    if v > max {
        return Err(ConfigError::new(field, v, Rule::AtMost(max)));
    }
    Ok(())
}

fn unit(field: Field, v: f64) -> Result<(), ConfigError> {
    if !(0.0..=1.0).contains(&v) {
        return Err(ConfigError::new(field, v, Rule::Within("in [0, 1]")));
    }
    Ok(())
}

fn seconds(field: Field, v: f64, max: f64) -> Result<(), ConfigError> {
    if !(v.is_finite() && v > 0.0 && v <= max) {
        let range = if max == MAX_SECONDS {
            "a number of seconds in (0, 1e7]"
        } else {
            "a number of seconds in (0, 86400]"
        };
        return Err(ConfigError::new(field, v, Rule::Within(range)));
    }
    Ok(())
}

impl TrainConfig {
    /// Checks every value, then the memory the run will need against what the machine
    /// has; the error names the field at fault (for memory, the largest consumer).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let (h, b, ipc) = (&self.hyper, &self.budget, &self.ipc);
        if h.hidden.is_empty() || h.hidden.contains(&0) {
            return Err(ConfigError::new(
                Field::Hidden,
                format!("{:?}", h.hidden),
                Rule::Other("give one or more widths >= 1".into()),
            ));
        }
        let shape = dqn_nn::NetShape::for_env(h.env.spec(), &h.hidden).map_err(|e| {
            ConfigError::new(
                Field::Hidden,
                format!("{:?}", h.hidden),
                Rule::Other(e.to_string()),
            )
        })?;
        if !(h.learning_rate.is_finite() && h.learning_rate > 0.0) {
            return Err(ConfigError::new(
                Field::LearningRate,
                h.learning_rate,
                Rule::Within("finite and > 0"),
            ));
        }
        if !(h.solved_lr_scale > 0.0 && h.solved_lr_scale <= 1.0) {
            return Err(ConfigError::new(
                Field::SolvedLrScale,
                h.solved_lr_scale,
                Rule::Within("in (0, 1]"),
            ));
        }
        unit(Field::Gamma, f64::from(h.gamma))?;
        between(
            Field::BatchSize,
            h.batch_size as u64,
            1,
            MAX_BATCH_SIZE as u64,
        )?;
        at_least(Field::BufferSize, h.buffer_size as u64, 1)?;
        for (field, v) in [
            (Field::TrainFrequency, h.train_frequency),
            (Field::TargetUpdate, h.target_update),
            (Field::MaxEnvSteps, b.max_env_steps),
            (Field::EvalEvery, h.eval_every),
            (Field::WeightsEvery, ipc.weights_every),
        ] {
            between(field, v, 1, MAX_STEPS)?;
        }
        between(Field::LearningStarts, h.learning_starts, 0, MAX_STEPS)?;
        between(
            Field::GradientSteps,
            h.gradient_steps,
            1,
            MAX_GRADIENT_STEPS,
        )?;
        for (field, v) in [
            (Field::EvalEpisodes, h.eval_episodes),
            (Field::FinalEvalEpisodes, h.final_eval_episodes),
        ] {
            between(field, v as u64, 1, MAX_EVAL_EPISODES as u64)?;
        }
        if h.batch_size > h.buffer_size {
            return Err(ConfigError::new(
                Field::BatchSize,
                h.batch_size,
                Rule::NotAbove(Field::BufferSize, h.buffer_size.to_string()),
            ));
        }
        if !(h.tau > 0.0 && h.tau <= 1.0) {
            return Err(ConfigError::new(
                Field::Tau,
                h.tau,
                Rule::Within("in (0, 1]"),
            ));
        }
        if let Some(m) = h.max_grad_norm
            && !(m.is_finite() && m > 0.0 && m <= MAX_GRAD_NORM)
        {
            return Err(ConfigError::new(
                Field::MaxGradNorm,
                m,
                Rule::Within("in (0, 1e9]"),
            ));
        }
        if !(0.0..=MAX_TERMINAL_RESERVE).contains(&h.terminal_reserve) {
            return Err(ConfigError::new(
                Field::TerminalReserve,
                h.terminal_reserve,
                Rule::Within("in [0, 0.5]"),
            ));
        }
        unit(Field::PerAlpha, h.per.alpha)?;
        unit(Field::PerBeta0, h.per.beta0)?;
        if let Some(n) = b.checkpoint_every {
            between(Field::CheckpointEvery, n, 1, MAX_STEPS)?;
        }
        if let Some(n) = b.max_episodes {
            between(Field::MaxEpisodes, n, 1, MAX_STEPS)?;
        }
        if let Some(s) = b.max_seconds {
            seconds(Field::MaxSeconds, s, MAX_SECONDS)?;
        }
        between(
            Field::LearnerThreads,
            b.learner_threads as u64,
            1,
            crate::trainer::MAX_THREADS as u64,
        )?;
        let most = (dqn_wire::MAX_ACTORS - SPARE_ACTOR_SLOTS) as u64;
        between(Field::Actors, ipc.actors as u64, 0, most)?;
        between(
            Field::RemoteActors,
            ipc.remote_actors as u64,
            0,
            most - ipc.actors as u64,
        )?;
        self.check_remote()?;
        self.check_external()?;
        between(
            Field::ActorBatch,
            ipc.actor_batch as u64,
            1,
            MAX_ACTOR_BATCH as u64,
        )?;
        between(
            Field::EnvsPerActor,
            ipc.envs_per_actor as u64,
            1,
            dqn_rollout::MAX_ENVS_PER_ACTOR as u64,
        )?;
        between(
            Field::QueueDepth,
            ipc.queue_depth as u64,
            2,
            MAX_QUEUE_DEPTH as u64,
        )?;
        at_least(Field::CreditWindow, ipc.credit_window, 1)?;
        if ipc.queue_depth as u64 <= ipc.credit_window {
            return Err(ConfigError::new(
                Field::QueueDepth,
                ipc.queue_depth,
                Rule::Above(Field::CreditWindow, ipc.credit_window.to_string()),
            ));
        }
        between(
            Field::RateErrorBuffer,
            ipc.rate_error_buffer,
            0,
            MAX_LAG_UPDATES,
        )?;
        between(Field::CreditLead, ipc.credit_lead, 0, MAX_LAG_UPDATES)?;
        between(
            Field::ActorRestarts,
            u64::from(ipc.actor_restarts),
            0,
            u64::from(MAX_RESTARTS),
        )?;
        seconds(
            Field::ActorStallTimeout,
            ipc.stall_timeout,
            MAX_STALL_SECONDS,
        )?;
        seconds(Field::WaitTimeout, ipc.wait_timeout, MAX_STALL_SECONDS)?;
        if ipc.wait_for_actors > self.actor_slots() {
            return Err(ConfigError::new(
                Field::WaitForActors,
                ipc.wait_for_actors,
                Rule::AtMost(self.actor_slots() as u64),
            ));
        }
        if !ipc.actor_schedules.is_empty() && ipc.actor_schedules.len() != ipc.actors {
            return Err(ConfigError::new(
                Field::ActorSchedule,
                ipc.actor_schedules.len(),
                Rule::OnePer(Field::Actors, ipc.actors.to_string()),
            ));
        }
        if let Some(run) = &ipc.run_id
            && let Err(e) = dqn_wire::validate_run_id(run)
        {
            return Err(ConfigError::new(
                Field::RunId,
                run,
                Rule::Other(e.to_string()),
            ));
        }
        self.check_memory(&shape)
    }

    /// Remote actors need a listening learner of the ipc engine, a usable endpoint and a
    /// lease in bounds.
    fn check_remote(&self) -> Result<(), ConfigError> {
        let ipc = &self.ipc;
        let lease = std::time::Duration::try_from_secs_f64(ipc.lease).ok();
        let lease_ok = lease.and_then(|l| dqn_wire::remote::check_lease(l).err());
        if lease.is_none() || lease_ok.is_some() {
            return Err(ConfigError::new(
                Field::Lease,
                ipc.lease,
                Rule::Other(lease_ok.unwrap_or_else(|| "give a number of seconds".into())),
            ));
        }
        let tls = [
            (Field::TlsCa, &ipc.tls_ca),
            (Field::TlsCert, &ipc.tls_cert),
            (Field::TlsKey, &ipc.tls_key),
        ];
        if tls.iter().any(|(_, p)| p.is_some())
            && let Some((field, _)) = tls.iter().find(|(_, p)| p.is_none())
        {
            return Err(ConfigError::new(
                *field,
                "none",
                Rule::Other("TLS needs all three of --tls-ca, --tls-cert and --tls-key".into()),
            ));
        }
        let Some(endpoint) = &ipc.listen else {
            if let Some(path) = &ipc.run_secret_file {
                return Err(ConfigError::new(
                    Field::RunSecretFile,
                    path.display(),
                    Rule::Other("a run secret is for a learner that listens (--listen)".into()),
                ));
            }
            if let Some((field, Some(path))) = tls.iter().find(|(_, p)| p.is_some()) {
                return Err(ConfigError::new(
                    *field,
                    path.display(),
                    Rule::Other(
                        "TLS files are for a learner that listens (--listen quic/HOST:PORT)".into(),
                    ),
                ));
            }
            if ipc.remote_actors > 0 {
                return Err(ConfigError::new(
                    Field::RemoteActors,
                    ipc.remote_actors,
                    Rule::Other(
                        "remote actors join over Zenoh: give the endpoint to listen on (--listen)"
                            .into(),
                    ),
                ));
            }
            return Ok(());
        };
        if let Err(e) = dqn_wire::remote::check_endpoint(endpoint, true) {
            return Err(ConfigError::new(Field::Listen, endpoint, Rule::Other(e)));
        }
        if let Err(e) = dqn_wire::remote::check_security(endpoint, ipc.tls().as_ref()) {
            let field = if e.starts_with("--tls-cert") {
                Field::TlsCert
            } else if e.starts_with("--tls-key") {
                Field::TlsKey
            } else if e.starts_with("--tls-ca") {
                Field::TlsCa
            } else {
                Field::Listen
            };
            return Err(ConfigError::new(field, endpoint, Rule::Other(e)));
        }
        if self.hyper.engine != Engine::Ipc {
            return Err(ConfigError::new(
                Field::Listen,
                endpoint,
                Rule::Other("remote actors feed the ipc engine: use it".into()),
            ));
        }
        if ipc.remote_actors == 0 {
            return Err(ConfigError::new(
                Field::RemoteActors,
                0,
                Rule::Other(
                    "a learner that listens (--listen) needs at least 1 remote actor slot".into(),
                ),
            ));
        }
        Ok(())
    }

    /// An external env is fed by actors joined by hand only, and the learner cannot
    /// evaluate it: the ipc engine, no spawned actors, no stop on solving.
    fn check_external(&self) -> Result<(), ConfigError> {
        let (h, ipc) = (&self.hyper, &self.ipc);
        let EnvId::External {
            obs_dim,
            num_actions,
        } = h.env
        else {
            return Ok(());
        };
        if let Err(e) = EnvId::external(obs_dim, num_actions) {
            return Err(ConfigError::new(
                Field::Engine,
                h.engine.name(),
                Rule::Other(e.to_string()),
            ));
        }
        let why = "an external env is stepped only by actors joined by hand";
        if h.engine != Engine::Ipc {
            return Err(ConfigError::new(
                Field::Engine,
                h.engine.name(),
                Rule::Other(format!("{why}: use the ipc engine")),
            ));
        }
        if ipc.actors != 0 {
            return Err(ConfigError::new(
                Field::Actors,
                ipc.actors,
                Rule::Other(format!(
                    "{why}: give 0 (the learner's actors cannot step it)"
                )),
            ));
        }
        if self.budget.until_solved {
            return Err(ConfigError::new(
                Field::UntilSolved,
                true,
                Rule::Other(format!(
                    "{why}; the learner cannot evaluate it, so no return counts as solved"
                )),
            ));
        }
        Ok(())
    }

    /// Refuses a run whose estimated memory is more than is available, naming its
    /// largest consumer.
    fn check_memory(&self, shape: &dqn_nn::NetShape) -> Result<(), ConfigError> {
        let parts = memory::estimate(self, shape);
        let needs = memory::total(&parts);
        let Err(e) = dqn_os::memory::ensure(needs) else {
            return Ok(());
        };
        let mut top: Vec<&memory::Part> = parts.iter().filter(|p| p.bytes > 0).collect();
        top.sort_by_key(|p| std::cmp::Reverse(p.bytes));
        let detail = top
            .iter()
            .take(3)
            .map(|p| format!("{} {}", p.what, dqn_os::memory::human(p.bytes)))
            .collect::<Vec<_>>()
            .join(", ");
        let biggest = top.first().copied().unwrap_or(&parts[0]);
        Err(ConfigError::new(
            biggest.field,
            &biggest.value,
            Rule::Memory {
                detail: format!("{e} ({detail})"),
            },
        ))
    }

    /// The actor slots the run's services are sized for: the spawned actors, the remote
    /// ones, and room for [`SPARE_ACTOR_SLOTS`] more joined by hand on this host.
    pub fn actor_slots(&self) -> usize {
        self.ipc.remote_slots().end + SPARE_ACTOR_SLOTS
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_zoo_matches_the_zoo() {
        for p in [Preset::Default, Preset::Paper, Preset::Zoo] {
            for env in EnvId::ALL {
                let c = p.config(env);
                c.validate().expect("preset validates");
                assert_eq!(c.hyper.env, env);
            }
        }
        let mountaincar = Preset::Zoo.config(EnvId::MountainCar);
        assert_eq!(
            (mountaincar.hyper.gamma, mountaincar.hyper.target_update),
            (0.98, 600)
        );
        let zoo = Preset::Zoo.config(EnvId::CartPole).hyper;
        assert_eq!(zoo.hidden, vec![256, 256]);
        assert_eq!((zoo.train_frequency, zoo.gradient_steps), (256, 128));
        assert!((zoo.schedule.epsilon(8000) - 0.04).abs() < 1e-12);
        assert!((zoo.schedule.epsilon(0) - 1.0).abs() < 1e-12);
        let paper = Preset::Paper.config(EnvId::CartPole).hyper;
        assert_eq!((paper.hidden.clone(), paper.loss), (vec![8, 8], Loss::Mse));
        for h in [zoo, paper] {
            assert_eq!(
                (h.terminal_reserve, h.solved_lr_scale),
                (0.0, 1.0),
                "as published"
            );
        }
    }

    #[test]
    fn bad_values_name_their_field() {
        let mut c = Preset::Default.config(EnvId::CartPole);
        c.hyper.batch_size = c.hyper.buffer_size + 1;
        let e = c.validate().unwrap_err();
        assert_eq!(e.field, Field::BatchSize);
        assert_eq!(
            e.to_string(),
            "batch_size 20001 is larger than buffer_size 20000"
        );
        for (reserve, scale, field) in [
            (0.6, 0.1, Field::TerminalReserve),
            (f64::NAN, 0.1, Field::TerminalReserve),
            (0.05, 0.0, Field::SolvedLrScale),
            (0.05, 1.5, Field::SolvedLrScale),
            (0.05, f32::NAN, Field::SolvedLrScale),
        ] {
            let mut c = Preset::Default.config(EnvId::CartPole);
            (c.hyper.terminal_reserve, c.hyper.solved_lr_scale) = (reserve, scale);
            assert_eq!(c.validate().unwrap_err().field, field, "{reserve} {scale}");
        }
        let mut c = Preset::Default.config(EnvId::CartPole);
        c.hyper.gradient_steps = 0;
        assert_eq!(c.validate().unwrap_err().field, Field::GradientSteps);
        let mut c = Preset::Default.config(EnvId::CartPole);
        c.hyper.per.alpha = 2.0;
        assert_eq!(c.validate().unwrap_err().field, Field::PerAlpha);
    }

    #[test]
    fn config_json_is_one_flat_table_with_the_ipc_part_nested() {
        let c = Preset::Default.config(EnvId::CartPole);
        let v = serde_json::to_value(&c).expect("serialises");
        assert_eq!(v["replay"], "uniform");
        assert_eq!(v["schedule"], "linear:4000,end=0.02");
        assert_eq!(v["max_env_steps"], 50_000);
        assert_eq!(v["ipc"]["actors"], 2);
        let back: TrainConfig = serde_json::from_value(v).expect("parses back");
        assert_eq!(back, c);
    }
}
