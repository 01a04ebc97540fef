//! `learner bench pipeline`: the multi-process engine for a fixed time at several actor
//! counts, ingest-only and with training, so users see how cost grows with actors.

use super::Error;
use super::flags::flag_of;
use crate::config::{Engine, Field, Preset, TrainConfig};
use crate::engine::{self, RunOptions};
use crate::progress::Progress;
use crate::rundir::RunDir;
use dqn_common::EnvId;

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
    /// Environment the actors step (cartpole, acrobot, mountaincar), with its default
    /// preset.
    #[arg(long, value_name = "ENV", default_value_t = EnvId::CartPole, value_parser = super::builtin_env)]
    env: EnvId,
    /// Draws the scaling figures (updates/s and env steps/s, transit p99, against
    /// actors; median and range over repeated counts) into this directory.
    #[arg(long)]
    plot: Option<std::path::PathBuf>,
}

/// The figures of one measured row that the summary and the figures use.
#[derive(Debug, Clone, Copy)]
struct Row {
    train: bool,
    actors: usize,
    env_steps_per_s: f64,
    updates_per_s: f64,
    transit_p99_us: f64,
}

/// Median, low and high of `values` (not empty).
fn spread(mut values: Vec<f64>) -> (f64, f64, f64) {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    let median = if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    };
    (median, values[0], values[n - 1])
}

/// The rows of each (load, actor count), in the order they were first measured.
fn groups(rows: &[Row]) -> Vec<(bool, usize, Vec<Row>)> {
    let mut out: Vec<(bool, usize, Vec<Row>)> = Vec::new();
    for r in rows {
        match out
            .iter_mut()
            .find(|(t, a, _)| *t == r.train && *a == r.actors)
        {
            Some((_, _, v)) => v.push(*r),
            None => out.push((r.train, r.actors, vec![*r])),
        }
    }
    out
}

fn load_name(train: bool) -> &'static str {
    if train { "train" } else { "ingest" }
}

/// Prints median [low-high] per (load, actors) when any count was measured twice.
fn print_summary(rows: &[Row]) {
    let groups = groups(rows);
    if groups.iter().all(|(_, _, v)| v.len() < 2) {
        return;
    }
    println!("median [low-high] over the rows of each load and actor count:");
    for (train, actors, v) in &groups {
        let f = |get: fn(&Row) -> f64| {
            let (m, lo, hi) = spread(v.iter().map(get).collect());
            format!("{m:.0} [{lo:.0}-{hi:.0}]")
        };
        println!(
            "{:<7} {:>6} runs {:>2}  env steps/s {}  updates/s {}  transit99 us {}",
            load_name(*train),
            actors,
            v.len(),
            f(|r| r.env_steps_per_s),
            f(|r| r.updates_per_s),
            f(|r| r.transit_p99_us),
        );
    }
}

/// Draws the scaling figures into `dir`: throughput (updates/s with training, env
/// steps/s ingest-only) and transit p99, one bar group per actor count.
fn plot(dir: &std::path::Path, rows: &[Row]) -> Result<Vec<std::path::PathBuf>, Error> {
    use crate::study::plot::{BarGroup, bar_chart};
    let groups = groups(rows);
    let mut written = Vec::new();
    for (train, file, title, y, get) in [
        (
            true,
            "pipeline_updates.png",
            "Updates/s with training, against actors (2-core machine)",
            "updates/s",
            (|r: &Row| r.updates_per_s) as fn(&Row) -> f64,
        ),
        (
            false,
            "pipeline_ingest.png",
            "Env steps/s ingest-only, against actors (2-core machine)",
            "env steps/s",
            |r: &Row| r.env_steps_per_s,
        ),
    ] {
        let bars: Vec<BarGroup> = groups
            .iter()
            .filter(|(t, _, _)| *t == train)
            .map(|(_, actors, v)| BarGroup {
                label: format!("{actors} actors"),
                bars: vec![spread(v.iter().map(get).collect())],
            })
            .collect();
        if bars.is_empty() {
            continue;
        }
        let path = dir.join(file);
        bar_chart(&path, title, y, &[load_name(train)], &bars, None)?;
        written.push(path);
    }
    let mut counts: Vec<usize> = groups.iter().map(|(_, a, _)| *a).collect();
    counts.sort_unstable();
    counts.dedup();
    let loads: Vec<bool> = [false, true]
        .into_iter()
        .filter(|&t| groups.iter().any(|(g, _, _)| *g == t))
        .collect();
    let bars: Vec<BarGroup> = counts
        .iter()
        .map(|&actors| BarGroup {
            label: format!("{actors} actors"),
            bars: loads
                .iter()
                .map(|&t| {
                    groups
                        .iter()
                        .find(|(g, a, _)| *g == t && *a == actors)
                        .map_or((0.0, 0.0, 0.0), |(_, _, v)| {
                            spread(v.iter().map(|r| r.transit_p99_us).collect())
                        })
                })
                .collect(),
        })
        .collect();
    let names: Vec<&str> = loads.iter().map(|&t| load_name(t)).collect();
    let path = dir.join("pipeline_transit.png");
    bar_chart(
        &path,
        "Batch transit p99 against actors (2-core machine)",
        "transit p99 (us)",
        &names,
        &bars,
        None,
    )?;
    written.push(path);
    Ok(written)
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
    let mut cfg: TrainConfig = Preset::Default.config(p.env);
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
    if p.actors.contains(&0) {
        return Err(Error::Usage(
            "--actors 0 must be >= 1: the bench spawns the actors it measures".into(),
        ));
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
    // So is the figures' directory: a bad one fails now, not after the measurements.
    if let Some(dir) = &p.plot {
        std::fs::create_dir_all(dir).map_err(|e| {
            Error::Usage(format!("--plot {}: cannot create it: {e}", dir.display()))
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
    let mut rows = Vec::new();
    for &train in loads {
        for &actors in &p.actors {
            let cfg = row_config(&p, actors);
            let dir = RunDir::create(&scratch.0.join(format!("{train}-{actors}")))?;
            let opts = RunOptions {
                progress: Progress::Hidden,
                learn: train,
                tensorboard: false,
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
                load_name(train),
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
            rows.push(Row {
                train,
                actors,
                env_steps_per_s: m.env_steps_per_second,
                updates_per_s: m.updates_per_second,
                transit_p99_us: pm.batch_transit_us.p99,
            });
        }
    }
    drop(scratch);
    print_summary(&rows);
    if let Some(dir) = &p.plot {
        for path in plot(dir, &rows)? {
            println!("wrote {}", path.display());
        }
    }
    Ok(())
}
