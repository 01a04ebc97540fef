//! `learner bench pipeline`: the multi-process engine for a fixed time at several actor
//! counts, ingest-only and with training, so users see how cost grows with actors.

use super::Error;
use super::flags::flag_of;
use crate::config::{Engine, Field, Preset, TrainConfig};
use crate::engine::{self, RunOptions};
use crate::progress::Progress;
use crate::rundir::RunDir;

/// Flags of `learner bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Debug, clap::Subcommand)]
enum BenchWhat {
    /// Actors -> learner throughput and latency over iceoryx2.
    #[command(allow_negative_numbers = true)]
    Pipeline(PipelineArgs),
}

/// Which learner loads to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Load {
    /// The learner only ingests into replay (measures the transport and the actors).
    Ingest,
    /// The learner trains at the default preset's sample-to-insert ratio.
    Train,
    /// Both, one after the other.
    Both,
}

#[derive(Debug, clap::Args)]
struct PipelineArgs {
    /// Actor counts to measure, e.g. 1,2,4.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    actors: Vec<usize>,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Learner load.
    #[arg(long, value_enum, default_value_t = Load::Both)]
    load: Load,
    /// Transitions per shared-memory batch.
    #[arg(long, default_value_t = 64)]
    actor_batch: usize,
}

/// The scratch directory of a bench, removed when the bench ends however it ends.
struct Scratch(std::path::PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The run config of one row: `actors` actors, learning or ingest-only.
fn row_config(p: &PipelineArgs, actors: usize) -> TrainConfig {
    let mut cfg: TrainConfig = Preset::Default.config();
    cfg.hyper.engine = Engine::Ipc;
    cfg.ipc.actors = actors;
    cfg.ipc.actor_batch = p.actor_batch;
    cfg.budget.max_env_steps = crate::config::MAX_STEPS;
    cfg.budget.max_seconds = Some(p.seconds);
    cfg.hyper.eval_every = crate::config::MAX_STEPS;
    cfg.hyper.final_eval_episodes = 1;
    cfg
}

pub(super) fn run(args: BenchArgs) -> Result<(), Error> {
    let BenchWhat::Pipeline(p) = args.what;
    if p.actors.is_empty() {
        return Err(Error::Usage("--actors needs at least one count".into()));
    }
    // Every row is checked before the table starts.
    for &actors in &p.actors {
        row_config(&p, actors).validate().map_err(|e| {
            Error::Usage(e.describe(&|f| match f {
                Field::MaxSeconds => "--seconds".into(),
                other => flag_of(other),
            }))
        })?;
    }
    let loads: &[bool] = match p.load {
        Load::Ingest => &[false],
        Load::Train => &[true],
        Load::Both => &[false, true],
    };
    let scratch =
        Scratch(std::env::temp_dir().join(format!("dqn-bench-pipeline-{}", std::process::id())));
    println!(
        "pipeline: {} s per row, batches of {} transitions, default preset (2-core machine: actors and learner share the cores)",
        p.seconds, p.actor_batch
    );
    println!(
        "{:<7} {:>6} {:>13} {:>13} {:>10} {:>10} {:>10} {:>12} {:>12} {:>8} {:>8}",
        "load",
        "actors",
        "env steps/s",
        "transitions/s",
        "updates/s",
        "transit50",
        "transit99",
        "staleness50",
        "staleness99",
        "lag p50",
        "dropped"
    );
    for &train in loads {
        for &actors in &p.actors {
            let cfg = row_config(&p, actors);
            let dir = RunDir::create(&scratch.0.join(format!("{train}-{actors}")))?;
            let opts = RunOptions {
                progress: Progress::Hidden,
                learn: train,
            };
            let outcome = engine::run(&cfg, &dir, opts, None)?;
            let m = &outcome.metrics;
            let Some(pm) = outcome.pipeline else {
                continue;
            };
            let per_s = |v: u64| v as f64 / m.wall_seconds.max(1e-9);
            let us = |count: u64, v: f64| {
                if count == 0 {
                    "-".to_string()
                } else {
                    format!("{v:.0}us")
                }
            };
            let st = &pm.weight_staleness_us;
            println!(
                "{:<7} {:>6} {:>13.0} {:>13.0} {:>10.0} {:>8.0}us {:>8.0}us {:>12} {:>12} {:>8.0} {:>8}",
                if train { "train" } else { "ingest" },
                actors,
                m.env_steps_per_second,
                per_s(pm.transitions_received),
                m.updates_per_second,
                pm.batch_transit_us.p50,
                pm.batch_transit_us.p99,
                us(st.count, st.p50),
                us(st.count, st.p99),
                pm.policy_lag.p50,
                pm.transitions_dropped
            );
        }
    }
    drop(scratch);
    Ok(())
}
