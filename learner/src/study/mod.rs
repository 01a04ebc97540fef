//! The study's experiments done properly: the sweep over its grid, the figures and tables
//! made from the sweep's run directories, and the PER-versus-uniform cost comparison.

pub mod aggregate;
pub mod canvas;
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
    /// A value of the study's spec is unusable (named by its spec field).
    #[error("{field}: {problem}")]
    Invalid {
        /// The spec field (`episodes`, `seeds`, `schedules`, ...).
        field: &'static str,
        /// What is wrong with it.
        problem: String,
    },
    /// The directory holds a study with other settings.
    #[error("{} holds a study with other settings ({})", dir.display(), stored.display())]
    Mismatch {
        /// The study directory.
        dir: std::path::PathBuf,
        /// The stored description of the settings.
        stored: std::path::PathBuf,
    },
    /// A run directory's files could not be read back.
    #[error("reading {}: {msg}", path.display())]
    Load {
        /// The file.
        path: std::path::PathBuf,
        /// What was wrong.
        msg: String,
    },
    /// A figure could not be drawn.
    #[error("drawing {}: {msg}", path.display())]
    Plot {
        /// The PNG being drawn.
        path: std::path::PathBuf,
        /// The plotting backend's message.
        msg: String,
    },
    /// One run failed to start (its config, its directory).
    #[error(transparent)]
    Run(#[from] crate::engine::RunError),
    /// A tabular run failed.
    #[error(transparent)]
    Tabular(#[from] crate::tabular::TabularError),
    /// Some runs failed; the others finished and are kept.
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
    Io(#[from] crate::rundir::IoError),
    /// A run directory could not be used (another process holds it).
    #[error(transparent)]
    RunDir(#[from] crate::rundir::RunDirError),
}

impl StudyError {
    /// True when the error is the user's input (exit code 2).
    pub fn is_usage(&self) -> bool {
        match self {
            // A file given to read back (a spec, a run's metrics) is damaged: the user's
            // to fix, as a damaged checkpoint is.
            Self::Invalid { .. } | Self::Mismatch { .. } | Self::Load { .. } => true,
            Self::Run(e) => e.is_usage(),
            Self::Tabular(e) => e.is_usage(),
            Self::RunDir(_) => true,
            _ => false,
        }
    }
}

/// Whether the run directory `dir` holds a finished run: its `metrics.json` exists and
/// does not say a signal stopped it. A sweep or comparison skips finished runs on resume.
pub fn is_finished(dir: &std::path::Path) -> bool {
    let Ok(text) = std::fs::read_to_string(dir.join("metrics.json")) else {
        return false;
    };
    serde_json::from_str::<serde_json::Value>(&text)
        .is_ok_and(|v| v.get("stop_reason").and_then(|r| r.as_str()) != Some("interrupted"))
}

/// Creates (and locks) the study directory `root` and stores `spec` there as `file`, or
/// checks it against the one stored there, so that a resumed study never mixes runs of
/// different settings.
fn claim_dir<S: serde::Serialize>(
    root: &std::path::Path,
    file: &str,
    spec: &S,
) -> Result<crate::rundir::RunDir, StudyError> {
    let dir = crate::rundir::RunDir::create(root)?;
    let path = root.join(file);
    let load = |msg: String| StudyError::Load {
        path: path.clone(),
        msg,
    };
    let wanted = serde_json::to_value(spec).map_err(|e| load(e.to_string()))?;
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let stored: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| load(e.to_string()))?;
            if stored != wanted {
                return Err(StudyError::Mismatch {
                    dir: root.to_path_buf(),
                    stored: path,
                });
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => dir.write_json(file, spec)?,
        Err(e) => return Err(crate::rundir::IoError::new("reading", &path, e).into()),
    }
    Ok(dir)
}
