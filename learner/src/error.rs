//! The learner library's error type.

use dqn_common::{CartPoleError, NetError, ScheduleError};

/// Everything that can stop a learner run.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value is invalid: the user should change a flag.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A schedule spec did not parse.
    #[error(transparent)]
    Schedule(#[from] ScheduleError),
    /// A network shape or parameter vector was refused.
    #[error(transparent)]
    Net(#[from] NetError),
    /// The tabular grid was refused.
    #[error(transparent)]
    Grid(#[from] crate::tabular::DiscretiserError),
    /// The environment was misused (a bug in an engine, reported instead of hidden).
    #[error("environment: {0}")]
    Env(#[from] CartPoleError),
    /// An iceoryx2 operation failed.
    #[error("iceoryx2 {0}")]
    Ipc(String),
    /// Actor processes could not be started or all went away.
    #[error("actors: {0}")]
    Actors(String),
    /// A checkpoint could not be read, did not fit, or could not be written.
    #[error(transparent)]
    Checkpoint(#[from] crate::checkpoint::CheckpointError),
    /// A sweep, figure or comparison failed.
    #[error(transparent)]
    Study(#[from] crate::study::StudyError),
    /// Writing the run directory failed.
    #[error("run directory: {0}")]
    Io(#[from] std::io::Error),
}

impl Error {
    /// True when the error is the user's input, not the run (exit code 2).
    pub fn is_usage(&self) -> bool {
        matches!(
            self,
            Self::Config(_)
                | Self::Schedule(_)
                | Self::Net(_)
                | Self::Grid(_)
                | Self::Study(crate::study::StudyError::Config(_))
                | Self::Checkpoint(
                    crate::checkpoint::CheckpointError::Read { .. }
                        | crate::checkpoint::CheckpointError::Format { .. }
                        | crate::checkpoint::CheckpointError::Incompatible { .. }
                )
        )
    }
}
