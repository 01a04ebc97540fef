//! The configuration's types: the engine and preset names, the hyperparameters, the
//! budgets, the multi-process part and the limits every value is checked against.

use crate::replay::{PerParams, ReplayKind};
use crate::trainer::Loss;
use dqn_env::EnvId;
use dqn_rollout::Schedule;

/// Where env stepping happens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "app", derive(clap::ValueEnum))]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "app", derive(clap::ValueEnum))]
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
    /// Env steps summed into each stored transition (n-step returns; 1 is one-step DQN,
    /// at most [`dqn_wire::MAX_N_STEP`]). A sum is cut where its episode ends: a
    /// terminated episode does not bootstrap, a truncated one bootstraps from its last
    /// observation, discounted by `gamma^k` for the `k` steps taken.
    #[serde(default = "one_step")]
    pub n_step: u64,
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
    /// A dueling head: the last layer gives the state's value and each action's
    /// advantage, and `Q = V + A - mean(A)` (Wang et al. 2016).
    #[serde(default)]
    pub dueling: bool,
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

impl Hyperparameters {
    /// How the steps of this run are scored where they are made: with `gamma` when new
    /// transitions start at their actor's priority (PER, `initial_priority = actor`),
    /// else not at all.
    pub fn scorer(&self) -> Option<dqn_rollout::Scorer> {
        (self.replay == ReplayKind::Per
            && self.per.initial_priority == crate::replay::InitialPriority::Actor)
            .then_some(dqn_rollout::Scorer { gamma: self.gamma })
    }

    /// The Q-network this run learns: the env's observation in, its actions out, the
    /// hidden widths and head between.
    pub fn net_shape(&self) -> Result<dqn_nn::NetShape, dqn_nn::NetError> {
        dqn_nn::NetShape::for_env_with(
            self.env.spec(),
            &self.hidden,
            dqn_nn::Head::of(self.dueling),
        )
    }
}

fn unit_scale() -> f32 {
    1.0
}

fn one_step() -> u64 {
    1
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
    /// Actor slots for actors joined by hand on this host, after the spawned and the
    /// remote ones (Python actors, `actor --index`). A run has at most
    /// [`dqn_wire::MAX_ACTORS`] slots in all.
    #[serde(default = "default_join_slots")]
    pub join_slots: usize,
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
            join_slots: default_join_slots(),
            lease: default_lease(),
            tls_ca: None,
            tls_cert: None,
            tls_key: None,
            run_secret_file: None,
        }
    }
}

fn default_join_slots() -> usize {
    2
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

impl TrainConfig {
    /// The actor slots the run's services are sized for: the spawned actors, the remote
    /// ones, and `join_slots` more for actors joined by hand on this host.
    pub fn actor_slots(&self) -> usize {
        self.ipc.remote_slots().end + self.ipc.join_slots
    }
}
