//! `learner bench pipeline --obs-dims`: what a transition's width costs on its way into
//! replay. Each row runs the synthetic env of one width (`synthetic:D`) ingest-only, its
//! actors exploring only (epsilon 1: no forward pass, so the row measures the pipe, not
//! the policy), and says how many transitions and bytes a second reach replay, beside the
//! memory-copy rate of this machine measured in the same run: each transition is copied
//! once into the ring, so that rate is the bound of any path into it.

use super::Error;
use crate::bench::copy;
use crate::bench::kernels::Spread;
use crate::config::TrainConfig;
use crate::engine::{self, RunOptions};
use crate::progress::Progress;
use crate::rundir::RunDir;
use dqn_env::EnvId;
use dqn_wire::RecordLayout;
use std::path::Path;

/// Trials of the copy rate before and after the rows.
const COPY_TRIALS: usize = 5;
/// Bytes of records each row's ring holds: one size at every width, so that every ring
/// outgrows the caches and wraps early in its row (a ring that is still filling pays
/// for its growth and its first page touches).
const RING_BYTES: usize = 256 << 20;

/// What the width rows measure: each width at each actor count, for `seconds`.
pub(super) struct Widths<'a> {
    pub dims: &'a [u64],
    pub actors: &'a [usize],
    pub seconds: f64,
    pub actor_batch: usize,
    pub envs_per_actor: usize,
}

/// One measured row.
struct Row {
    dim: usize,
    actors: usize,
    transitions_per_s: f64,
    bytes_per_s: f64,
    dropped: u64,
}

/// The run config of the row of width `dim` with `actors` actors.
fn config(w: &Widths<'_>, dim: u64, actors: usize) -> Result<TrainConfig, Error> {
    let env = u32::try_from(dim)
        .ok()
        .and_then(|d| EnvId::synthetic(d).ok())
        .ok_or_else(|| {
            Error::Usage(format!(
                "--obs-dims {dim} is out of range: give widths of 1 to {}",
                dqn_wire::MAX_OBS_WIDTH
            ))
        })?;
    let mut cfg = super::rows::timed_row(env, actors, w.actor_batch, w.envs_per_actor, w.seconds);
    cfg.hyper.schedule = "const:1"
        .parse()
        .map_err(|e| Error::Usage(format!("the rows' schedule: {e}")))?;
    let record = RecordLayout::of_env(env).map_or(64, |l| l.bytes());
    cfg.hyper.buffer_size = (RING_BYTES / record).max(cfg.hyper.batch_size);
    cfg.validate().map_err(super::rows::row_usage)?;
    Ok(cfg)
}

/// The copy rate's trials, or a system error.
fn copy_rates() -> Result<Vec<f64>, Error> {
    copy::copy_rates(COPY_TRIALS).ok_or_else(|| Error::System {
        what: "allocating two 256 MiB buffers to measure the copy rate",
        source: std::io::Error::from(std::io::ErrorKind::OutOfMemory),
    })
}

/// Measures and prints the width rows into `scratch`.
pub(super) fn run(w: &Widths<'_>, scratch: &Path) -> Result<(), Error> {
    // Every row is checked before the first is measured.
    let configs = w
        .dims
        .iter()
        .flat_map(|&d| w.actors.iter().map(move |&n| (d, n)))
        .map(|(d, n)| config(w, d, n).map(|c| (d as usize, n, c)))
        .collect::<Result<Vec<_>, _>>()?;
    let mut rates = copy_rates()?;
    dqn_os::outln!(
        "widths: synthetic:D, ingest only, actors exploring only (epsilon 1), {} s per row, a ring of {} MiB of records, batches of {} transitions, {} env(s) per actor (2-core machine: actors and learner share the cores)",
        w.seconds,
        RING_BYTES >> 20,
        w.actor_batch,
        w.envs_per_actor
    );
    dqn_os::outln!(
        "{:>5} {:>9} {:>6} {:>14} {:>16} {:>10} {:>8}",
        "D",
        "record B",
        "actors",
        "transitions/s",
        "MB/s into replay",
        "of copy",
        "dropped"
    );
    let copy_now = Spread::of(rates.clone()).median;
    let mut rows = Vec::new();
    for (dim, actors, mut cfg) in configs {
        let name = format!("width{dim}-{actors}");
        cfg.ipc.run_id = Some(format!("bench{}-{name}", std::process::id()));
        let dir = RunDir::create(&scratch.join(&name))?;
        let opts = RunOptions {
            progress: Progress::Hidden,
            announce: false,
            learn: false,
            tensorboard: false,
        };
        let outcome = engine::run(&cfg, &dir, opts, None)?;
        let m = &outcome.metrics;
        let bytes = RecordLayout::new(dim).map_or(0, |l| l.bytes());
        let row = Row {
            dim,
            actors,
            transitions_per_s: m.env_steps_per_second,
            bytes_per_s: m.env_steps_per_second * bytes as f64,
            dropped: outcome.pipeline.map_or(0, |p| p.transitions_dropped),
        };
        dqn_os::outln!(
            "{:>5} {:>9} {:>6} {:>14.0} {:>16.1} {:>9.1}% {:>8}",
            row.dim,
            bytes,
            row.actors,
            row.transitions_per_s,
            row.bytes_per_s / 1e6,
            100.0 * row.bytes_per_s / copy_now,
            row.dropped
        );
        rows.push(row);
    }
    rates.extend(copy_rates()?);
    let copy = Spread::of(rates);
    dqn_os::outln!(
        "memory copy (one thread, {} MiB, {} trials before and {} after the rows): median {:.2} GB/s [{:.2}-{:.2}]",
        copy::COPY_BYTES >> 20,
        COPY_TRIALS,
        COPY_TRIALS,
        copy.median / 1e9,
        copy.min / 1e9,
        copy.max / 1e9
    );
    print_medians(&rows, copy.median);
    Ok(())
}

/// Prints median [low-high] per (width, actors) when any was measured twice, as a share
/// of the copy rate too.
fn print_medians(rows: &[Row], copy: f64) {
    let mut keys: Vec<(usize, usize)> = rows.iter().map(|r| (r.dim, r.actors)).collect();
    keys.dedup();
    let groups: Vec<(usize, usize, Vec<&Row>)> = keys
        .into_iter()
        .map(|(d, n)| {
            let v = rows
                .iter()
                .filter(|r| r.dim == d && r.actors == n)
                .collect();
            (d, n, v)
        })
        .collect();
    if groups.iter().all(|(_, _, v)| v.len() < 2) {
        return;
    }
    dqn_os::outln!("median [low-high] over the rows of each width and actor count:");
    for (dim, actors, v) in groups {
        let t = Spread::of(v.iter().map(|r| r.transitions_per_s).collect());
        let b = Spread::of(v.iter().map(|r| r.bytes_per_s / 1e6).collect());
        dqn_os::outln!(
            "D {dim:>4}  actors {actors}  runs {}  transitions/s {:.0} [{:.0}-{:.0}]  MB/s {:.1} [{:.1}-{:.1}]  {:.1}% of the copy rate",
            v.len(),
            t.median,
            t.min,
            t.max,
            b.median,
            b.min,
            b.max,
            100.0 * b.median * 1e6 / copy
        );
    }
}
