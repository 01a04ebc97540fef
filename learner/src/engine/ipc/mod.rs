//! The multi-process engine: N actor processes feed this learner over iceoryx2 shared
//! memory; the learner ingests every batch into replay, trains at a fixed
//! sample-to-insert ratio and broadcasts weights back.
//!
//! Rate limiting (Reverb's idea): the learner owes `gradient_steps / train_frequency`
//! updates per inserted transition after `learning_starts`. It trains while it owes
//! updates, and stops reading batches while it is more than `rate_error_buffer` updates
//! behind. Results therefore do not depend on how fast the machine is.
//!
//! Flow control: an actor steps its env only while it holds a credit. While training-bound
//! the learner keeps one batch outstanding, granted round-robin when its owed updates are
//! down to `credit_lead`, so a batch is produced just before it is needed and never waits
//! in a queue; in warm-up (or ingest-only) each actor may have `credit_window` batches in
//! flight. No actor can crowd another out. When nothing is to be done the learner sleeps on an
//! iceoryx2 event that actors notify after every send; actors sleep on one the learner
//! notifies after granting credits.

mod launcher;
mod ports;
mod stats;

pub use launcher::actor_binary;
pub use stats::{ActorStats, PipelineMetrics};

use crate::config::TrainConfig;
use crate::engine::core::LearnerCore;
use crate::engine::record::{Recorder, RunMetrics, StopReason};
use crate::progress::Progress;
use crate::rundir::RunDir;
use dqn_common::clock::monotonic_ns;
use launcher::Actors;
use ports::LearnerPorts;
use stats::Ingest;
use std::time::Duration;

/// How long the learner sleeps on the data event before it re-checks its actors.
const IDLE_WAIT: Duration = Duration::from_millis(20);
/// How long actors get to stop after the stop order before they are killed.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);
/// Seconds without any data, with no spawned actor alive, after which the run stops.
const NO_DATA_SECS: f64 = 2.0;
/// Batches taken per ingest round before the learner looks at training again.
const INGEST_ROUND: usize = 16;

/// A run id for this learner: process id and start time.
pub fn default_run_id() -> String {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0);
    format!("r{}-{stamp}", std::process::id())
}

/// Trains per `cfg` with actor processes, writing into `dir`.
pub fn run(
    cfg: &TrainConfig,
    dir: &RunDir,
    progress: Progress,
) -> Result<(RunMetrics, PipelineMetrics), crate::Error> {
    let run_id = cfg.ipc.run_id.clone().unwrap_or_else(default_run_id);
    let bin = actor_binary(cfg)?;
    let mut core = LearnerCore::new(cfg)?;
    let num_params = core.online().params().len();
    // Room for two actors started by hand beside the spawned ones.
    let max_actors = cfg.ipc.actors + 2;
    let mut ports = LearnerPorts::create(&run_id, max_actors, cfg.ipc.queue_depth, num_params)?;
    ports.publish(core.online().params(), 0, false)?;
    let mut ingest = Ingest::new(cfg.ipc.actors, cfg.ipc.credit_window);
    ports.grant(ingest.granted())?;
    if progress == Progress::Shown {
        eprintln!(
            "learner: run id {run_id}; starting {} actors",
            cfg.ipc.actors
        );
    }

    let mut actors = Actors::default();
    for i in 0..cfg.ipc.actors {
        actors.spawn(
            &bin,
            &run_id,
            i,
            cfg,
            &dir.path().join(format!("actor-{i}.log")),
        )?;
    }
    let mut rec = Recorder::new(dir, cfg.max_env_steps, progress)?;
    let outcome = train_loop(
        cfg,
        &mut core,
        &mut ports,
        &mut actors,
        &mut rec,
        &mut ingest,
    );

    // Stop the actors whatever happened, keep counting what they still send.
    let stop = ports.publish(core.online().params(), core.updates(), true);
    let problems = actors.finish(STOP_TIMEOUT, || {
        while let Ok(Some(batch)) = ports.receive() {
            ingest.record(batch.user_header(), monotonic_ns(), ports.version());
        }
    });
    while let Ok(Some(batch)) = ports.receive() {
        ingest.record(batch.user_header(), monotonic_ns(), ports.version());
    }
    rec.finish()?;
    let stop_reason = outcome?;
    stop?;
    let env_steps = core.inserted();
    for p in &problems {
        eprintln!("learner: {p}");
    }
    let metrics = super::final_metrics(cfg, &core, &rec, stop_reason, env_steps);
    Ok((metrics, ingest.metrics()))
}

/// Ingests and trains until the budget, a solve (with `until_solved`), a signal, or the
/// loss of every actor (an error).
fn train_loop(
    cfg: &TrainConfig,
    core: &mut LearnerCore,
    ports: &mut LearnerPorts,
    actors: &mut Actors,
    rec: &mut Recorder,
    ingest: &mut Ingest,
) -> Result<StopReason, crate::Error> {
    let owed_per_insert = cfg.gradient_steps as f64 / cfg.train_frequency as f64;
    let owed = |inserted: u64| {
        if cfg.ipc.train {
            (inserted.saturating_sub(cfg.learning_starts) as f64 * owed_per_insert) as u64
        } else {
            0
        }
    };
    let mut next_target = cfg.learning_starts + cfg.target_update;
    let mut next_eval = cfg.eval_every;
    let mut next_tick = 0;
    let mut last_data = std::time::Instant::now();
    let mut rounds: u64 = 0;
    loop {
        rounds += 1;
        let inserted = core.inserted();
        let episodes_done = |rec: &Recorder| cfg.max_episodes.is_some_and(|m| rec.episodes() >= m);
        if inserted >= cfg.max_env_steps || episodes_done(rec) {
            return Ok(StopReason::Budget);
        }
        let mut progressed = false;

        // Ingest, unless the learner is too far behind its updates.
        if owed(inserted).saturating_sub(core.updates()) <= cfg.ipc.rate_error_buffer {
            for _ in 0..INGEST_ROUND {
                let Some(batch) = ports.receive()? else { break };
                let h = *batch.user_header();
                ingest.record(&h, monotonic_ns(), ports.version());
                progressed = true;
                if h.last != 0 {
                    continue;
                }
                let stats = ingest.actor(h.actor);
                for t in batch.payload() {
                    if core.inserted() >= cfg.max_env_steps || episodes_done(rec) {
                        break;
                    }
                    core.insert(t);
                    stats.episode_return += f64::from(t.reward);
                    stats.episode_length += 1;
                    if t.episode_end() {
                        let (ret, len) = (stats.episode_return, stats.episode_length);
                        stats.episode_return = 0.0;
                        stats.episode_length = 0;
                        rec.episode(core.inserted(), ret, len, h.epsilon)?;
                    }
                }
            }
        }

        // Grant credits just in time: while training-bound, one batch at a time and only
        // when the owed updates are nearly done; otherwise a window per actor.
        let inserted = core.inserted();
        let debt = owed(inserted).saturating_sub(core.updates());
        let training_bound = cfg.ipc.train && inserted >= cfg.learning_starts;
        let want = if !training_bound {
            cfg.ipc.credit_window * cfg.ipc.actors as u64
        } else if debt <= cfg.ipc.credit_lead {
            1
        } else {
            0
        };
        if ingest.top_up(want) {
            ports.grant(ingest.granted())?;
        }

        // Train while updates are owed.
        if core.updates() < owed(inserted) && core.inserted() as usize >= cfg.batch_size {
            let before = core.updates();
            core.train(1, inserted as f64 / cfg.max_env_steps as f64)
                .map_err(|e| crate::Error::Config(format!("replay: {e}")))?;
            if core.updates() > before {
                progressed = true;
                if core.updates().is_multiple_of(cfg.ipc.weights_every) {
                    ports.publish(core.online().params(), core.updates(), false)?;
                }
            }
        }
        while inserted >= next_target && inserted > cfg.learning_starts {
            core.sync_target();
            next_target += cfg.target_update;
        }
        if inserted >= next_eval {
            next_eval += cfg.eval_every;
            if rec.evaluate(core.online(), cfg, inserted, core.updates())? && cfg.until_solved {
                return Ok(StopReason::Solved);
            }
        }
        if inserted >= next_tick {
            next_tick = inserted + 1024;
            rec.tick(inserted, 0.0, core.updates());
            if cfg.max_seconds.is_some_and(|s| rec.elapsed() >= s) {
                return Ok(StopReason::TimeLimit);
            }
        }

        if progressed {
            last_data = std::time::Instant::now();
            if rounds.is_multiple_of(4096) && !ports.keep_running() {
                return Ok(StopReason::Interrupted);
            }
            continue;
        }
        if !ports.wait_for_data(IDLE_WAIT)? {
            return Ok(StopReason::Interrupted);
        }
        ports.connect_late_joiners()?;
        if actors.running() == 0 && last_data.elapsed().as_secs_f64() > NO_DATA_SECS {
            return Err(crate::Error::Actors(format!(
                "all {} spawned actors exited and no data arrived for {NO_DATA_SECS} s after {} env steps; see actor-*.log in the run directory",
                cfg.ipc.actors,
                core.inserted()
            )));
        }
    }
}
