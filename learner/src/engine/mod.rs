//! Engines: the loops that bring transitions to the learner. Both run one
//! [`session::Session`], which owns the run's policy; they differ only in where
//! transitions come from (in-process stepping, or actor processes over the transport).

pub mod agent;
pub mod checkpoint;
mod error;
pub mod eval;
pub mod ipc;
pub mod nstep;
pub mod outcome;
pub mod recorder;
pub mod session;
pub mod state;
pub mod sync;

pub use error::RunError;
pub use outcome::{Outcome, RunMetrics, StopReason};
pub use session::RunOptions;

use crate::config::{Engine, TrainConfig};
use crate::engine::checkpoint::Checkpoint;
use crate::rundir::RunDir;
use session::Session;

/// Runs `cfg` in `dir`, fresh or continuing `resume`: writes `config.json`, runs the
/// engine the config names, writes `metrics.json` (also when a signal stopped the run:
/// its `stop_reason` says so) and returns what it wrote.
pub fn run(
    cfg: &TrainConfig,
    dir: &RunDir,
    opts: RunOptions,
    resume: Option<&Checkpoint>,
) -> Result<Outcome, RunError> {
    cfg.validate()?;
    // What can fail before the run starts fails before anything is kept: a refused
    // start leaves the directory as it found it.
    let started = (|| {
        let prepared = match cfg.hyper.engine {
            Engine::Ipc => Some(ipc::Prepared::new(cfg, dir)?),
            Engine::Sync => None,
        };
        let opened = Session::open(cfg, dir, opts, resume)?;
        dir.write_json("config.json", cfg)?;
        Ok::<_, RunError>((prepared, opened))
    })();
    let (prepared, (session, resumed)) = match started {
        Ok(started) => started,
        Err(e) => {
            dir.undo_start();
            return Err(e);
        }
    };
    let outcome = match prepared {
        None => Outcome {
            metrics: sync::run(session, resumed)?,
            pipeline: None,
        },
        Some(prepared) => {
            let (metrics, pipeline) = ipc::run(session, prepared, dir, resumed)?;
            Outcome {
                metrics,
                pipeline: Some(pipeline),
            }
        }
    };
    dir.write_json("metrics.json", &outcome)?;
    Ok(outcome)
}
