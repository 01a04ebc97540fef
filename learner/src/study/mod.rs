//! The study's experiments done properly: the sweep over its grid, the figures and tables
//! made from the sweep's run directories, and the PER-versus-uniform cost comparison.

pub mod aggregate;
pub mod compare;
pub mod figures;
pub mod grid;
pub mod load;
pub mod plot;
pub mod sweep;
pub mod table;

/// Why a study command failed.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// A flag or stored sweep description was unusable.
    #[error("{0}")]
    Config(String),
    /// A run directory's files could not be read back.
    #[error("reading {path}: {msg}")]
    Load {
        /// The file.
        path: std::path::PathBuf,
        /// What was wrong.
        msg: String,
    },
    /// A figure could not be drawn.
    #[error("drawing {path}: {msg}")]
    Plot {
        /// The PNG being drawn.
        path: std::path::PathBuf,
        /// The plotting backend's message.
        msg: String,
    },
    /// Some runs of a sweep failed; the others finished and are kept.
    #[error("{failed} of {total} runs failed: {first}")]
    Runs {
        /// Runs that failed.
        failed: usize,
        /// Runs attempted.
        total: usize,
        /// The first failure.
        first: String,
    },
    /// A termination signal stopped the command; finished runs are kept.
    #[error("stopped by a signal; finished runs are kept, and the same command resumes")]
    Interrupted,
    /// A file could not be written.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}
