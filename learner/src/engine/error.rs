//! Why a run could not start or stopped with an error, by layer: the user's input (a
//! config value, a checkpoint that does not fit) apart from faults while running.

use super::agent::AgentError;
use super::ipc::launcher::ActorsError;
use crate::config::{ConfigError, Engine};
use crate::engine::checkpoint::CheckpointError;
use crate::replay::ReplayError;
use crate::rundir::IoError;
use dqn_env::EnvError;
use dqn_wire::WireError;

/// Everything that can stop a run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A configuration value is invalid.
    #[error("invalid configuration: {0}")]
    Config(#[from] ConfigError),
    /// The network or replay could not be built from the config.
    #[error("invalid configuration: {0}")]
    Agent(#[from] AgentError),
    /// A checkpoint could not be read, did not fit, or could not be written.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The checkpoint was written by the other engine.
    #[error("the checkpoint was written by the {written} engine, not the {asked} engine")]
    WrongEngine {
        /// The engine that wrote it.
        written: &'static str,
        /// The engine asked for.
        asked: &'static str,
    },
    /// The sync engine's state in the checkpoint holds steps its n-step window cannot.
    #[error(
        "the checkpoint's sync engine state holds {pending} pending steps that an n-step window of {n_step} cannot hold (or steps that are not valid single steps)"
    )]
    PendingSteps {
        /// Steps the checkpoint holds.
        pending: usize,
        /// The run's n.
        n_step: u64,
    },
    /// Writing the run directory failed.
    #[error(transparent)]
    Io(#[from] IoError),
    /// A file of the run to continue is missing or damaged.
    #[error("{0} (a resume needs the run's CSVs as its checkpoint left them)")]
    Damaged(crate::rundir::DamagedFile),
    /// Replay refused an update (e.g. a non-finite TD error).
    #[error("replay: {0}")]
    Replay(#[from] ReplayError),
    /// The environment was misused (a bug in an engine, reported instead of hidden).
    #[error("environment: {0}")]
    Env(#[from] EnvError),
    /// The transport failed.
    #[error(transparent)]
    Wire(#[from] WireError),
    /// Actor processes could not be started or all went away.
    #[error(transparent)]
    Actors(#[from] ActorsError),
    /// The shared memory free on this host cannot hold the run's services.
    #[error(
        "shared memory full: the run needs about {} under /dev/shm ({} for the learner's weights, credits and services, {} for each of {actors} actors' queues), and {} are free; free some (`df -h /dev/shm`), or lower --actors, --queue-depth, --actor-batch or --hidden",
        mib(*need), mib(*learner), mib(*per_actor), mib(*free)
    )]
    SharedMemory {
        /// Bytes needed.
        need: u64,
        /// Bytes free.
        free: u64,
        /// The learner's part.
        learner: u64,
        /// Each actor's part.
        per_actor: u64,
        /// Actors on this host.
        actors: usize,
    },
    /// The run secret could not be made or read.
    #[error(transparent)]
    Secret(#[from] dqn_wire::remote::SecretError),
    /// The ipc engine's training thread could not start or stopped early.
    #[error("the learner's training thread {0}")]
    TrainingThread(String),
}

/// Bytes as MiB with one decimal.
fn mib(bytes: u64) -> String {
    format!("{:.1} MiB", bytes as f64 / (1024.0 * 1024.0))
}

impl From<super::recorder::ResumeError> for RunError {
    fn from(e: super::recorder::ResumeError) -> Self {
        match e {
            super::recorder::ResumeError::Io(e) => Self::Io(e),
            super::recorder::ResumeError::Damaged(e) => Self::Damaged(e),
        }
    }
}

impl RunError {
    /// The refusal of a checkpoint of engine `written` for a run of engine `asked`.
    pub fn wrong_engine(written: Engine, asked: Engine) -> Self {
        Self::WrongEngine {
            written: written.name(),
            asked: asked.name(),
        }
    }

    /// True when the error is the user's input, not the run (exit code 2): a bad value,
    /// a checkpoint that cannot be used, a run id another learner holds, a missing actor
    /// binary.
    pub fn is_usage(&self) -> bool {
        match self {
            Self::Config(_)
            | Self::Agent(_)
            | Self::WrongEngine { .. }
            | Self::PendingSteps { .. }
            | Self::Damaged(_)
            | Self::SharedMemory { .. } => true,
            Self::Checkpoint(e) => e.is_usage(),
            Self::Wire(e) => e.is_usage(),
            Self::Actors(e) => e.is_usage(),
            Self::Secret(e) => !matches!(e, dqn_wire::remote::SecretError::Random(_)),
            Self::Io(_) | Self::Replay(_) | Self::Env(_) | Self::TrainingThread(_) => false,
        }
    }
}
