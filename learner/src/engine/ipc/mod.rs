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

use crate::checkpoint::{self, Checkpoint, EngineState, IpcState};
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
    resume: Option<&Checkpoint>,
) -> Result<(RunMetrics, PipelineMetrics), crate::Error> {
    let run_id = cfg.ipc.run_id.clone().unwrap_or_else(default_run_id);
    let bin = actor_binary(cfg)?;
    let mut core = LearnerCore::new(cfg)?;
    let first_generation = match resume {
        None => 0,
        Some(ck) => {
            let EngineState::Ipc(s) = &ck.engine else {
                return Err(crate::Error::Config(
                    "the checkpoint was written by the sync engine; resume it with --engine sync"
                        .into(),
                ));
            };
            core.restore(&ck.core)?;
            s.next_generation
        }
    };
    let num_params = core.online().params().len();
    // Room for two actors started by hand beside the spawned ones.
    let max_actors = cfg.ipc.actors + 2;
    let mut ports = LearnerPorts::create(&run_id, max_actors, cfg.ipc.queue_depth, num_params)?;
    ports.publish(core.online().params(), 0, false)?;
    let mut ingest = Ingest::new(cfg.ipc.actors, cfg.ipc.credit_window, first_generation);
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
            (i, first_generation),
            cfg,
            &actor_log(dir, i, first_generation),
        )?;
    }
    let mut rec = match resume {
        Some(ck) => Recorder::resume(dir, cfg.max_env_steps, progress, &ck.recorder)?,
        None => Recorder::new(dir, cfg.max_env_steps, progress)?,
    };
    let mut respawner = Respawner {
        bin: &bin,
        run_id: &run_id,
        dir,
        restarts: vec![0; cfg.ipc.actors],
        next_generation: first_generation + 1,
    };
    let outcome = train_loop(
        cfg,
        &mut core,
        &mut ports,
        &mut actors,
        &mut rec,
        &mut ingest,
        &mut respawner,
    );

    // Stop the actors whatever happened, keep counting what they still send.
    let stop = ports.publish(core.online().params(), core.updates(), true);
    let problems = actors.finish(STOP_TIMEOUT, || {
        while let Ok(Some(batch)) = ports.receive() {
            if ingest.accept_layout(batch.user_header()) {
                ingest.record(batch.user_header(), monotonic_ns(), ports.version());
            }
        }
    });
    while let Ok(Some(batch)) = ports.receive() {
        if ingest.accept_layout(batch.user_header()) {
            ingest.record(batch.user_header(), monotonic_ns(), ports.version());
        }
    }
    let stop_reason = outcome?;
    if cfg.checkpoint_every.is_some() || stop_reason == StopReason::Interrupted {
        write_checkpoint(cfg, &core, &mut rec, respawner.next_generation, dir)?;
    }
    rec.finish()?;
    stop?;
    let env_steps = core.inserted();
    for p in &problems {
        eprintln!("learner: {p}");
    }
    let metrics = super::final_metrics(cfg, &core, &rec, stop_reason, env_steps);
    Ok((metrics, ingest.metrics()))
}

/// Writes the learner's state; actors are not part of it (they start afresh on resume).
fn write_checkpoint(
    cfg: &TrainConfig,
    core: &LearnerCore,
    rec: &mut Recorder,
    next_generation: u32,
    dir: &RunDir,
) -> Result<(), crate::Error> {
    let ck = Checkpoint {
        config: cfg.clone(),
        core: core.state(cfg.checkpoint_replay),
        recorder: rec.state()?,
        engine: EngineState::Ipc(IpcState { next_generation }),
    };
    checkpoint::write(dir, &ck)?;
    Ok(())
}

/// The first multiple of `every` (offset by `start`) above `now`.
fn next_after(now: u64, start: u64, every: u64) -> u64 {
    if now < start {
        start + every
    } else {
        start + ((now - start) / every + 1) * every
    }
}

/// The run's episode budget is used up.
fn budget_spent(cfg: &TrainConfig, rec: &Recorder) -> bool {
    cfg.max_episodes.is_some_and(|m| rec.episodes() >= m)
}

/// Takes the next queued batch, if any, into replay; returns whether there was one.
/// Invalid transitions (non-finite, bad action) are counted and never stored.
fn store_next(
    cfg: &TrainConfig,
    core: &mut LearnerCore,
    ports: &LearnerPorts,
    rec: &mut Recorder,
    ingest: &mut Ingest,
) -> Result<bool, crate::Error> {
    let Some(batch) = ports.receive()? else {
        return Ok(false);
    };
    let h = *batch.user_header();
    if !ingest.accept_layout(&h) {
        return Ok(true);
    }
    ingest.record(&h, monotonic_ns(), ports.version());
    if h.last != 0 {
        return Ok(true);
    }
    let stats = ingest.actor(h.actor, h.generation);
    for t in batch.payload() {
        if core.inserted() >= cfg.max_env_steps || budget_spent(cfg, rec) {
            break;
        }
        if !t.is_valid() {
            stats.transitions_rejected_by_learner += 1;
            continue;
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
    Ok(true)
}

/// The stderr log of an actor incarnation in the run directory.
fn actor_log(dir: &RunDir, index: usize, generation: u32) -> std::path::PathBuf {
    if generation == 0 {
        dir.path().join(format!("actor-{index}.log"))
    } else {
        dir.path()
            .join(format!("actor-{index}.gen{generation}.log"))
    }
}

/// Notices actors that died mid-run and starts replacements, up to the restart limit.
struct Respawner<'a> {
    bin: &'a std::path::Path,
    run_id: &'a str,
    dir: &'a RunDir,
    restarts: Vec<u32>,
    next_generation: u32,
}

impl Respawner<'_> {
    /// Reaps dead actors: takes in every batch they sent, removes their iceoryx2
    /// resources, and respawns them while their slot has restarts left.
    fn handle_crashes(
        &mut self,
        cfg: &TrainConfig,
        core: &mut LearnerCore,
        ports: &mut LearnerPorts,
        actors: &mut Actors,
        rec: &mut Recorder,
        ingest: &mut Ingest,
    ) -> Result<(), crate::Error> {
        let gone = actors.reap();
        if gone.is_empty() {
            return Ok(());
        }
        // Complete batches the dead sent are still queued: keep them, then clean up.
        while store_next(cfg, core, ports, rec, ingest)? {}
        let cleaned = ports.cleanup_dead_nodes();
        for g in gone {
            ingest.crashed(g.index as u32, g.generation, g.how.clone());
            let used = &mut self.restarts[g.index];
            if *used >= cfg.ipc.actor_restarts {
                rec.println(format!(
                    "learner: actor {} {}; restart limit {} reached, going on without it",
                    g.index, g.how, cfg.ipc.actor_restarts
                ));
                continue;
            }
            *used += 1;
            let generation = self.next_generation;
            self.next_generation += 1;
            ingest.respawned(g.index as u32, generation, cfg.ipc.credit_window);
            ports.grant(ingest.granted())?;
            actors.spawn(
                self.bin,
                self.run_id,
                (g.index, generation),
                cfg,
                &actor_log(self.dir, g.index, generation),
            )?;
            rec.println(format!(
                "learner: actor {} {}; cleaned {cleaned} dead iceoryx2 nodes, respawned it (restart {} of {})",
                g.index, g.how, used, cfg.ipc.actor_restarts
            ));
        }
        Ok(())
    }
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
    respawner: &mut Respawner<'_>,
) -> Result<StopReason, crate::Error> {
    let owed_per_insert = cfg.gradient_steps as f64 / cfg.train_frequency as f64;
    let owed = |inserted: u64| {
        if cfg.ipc.train {
            (inserted.saturating_sub(cfg.learning_starts) as f64 * owed_per_insert) as u64
        } else {
            0
        }
    };
    let resumed_at = core.inserted();
    let mut next_target = next_after(resumed_at, cfg.learning_starts, cfg.target_update);
    let mut next_eval = next_after(resumed_at, 0, cfg.eval_every);
    let mut next_checkpoint = cfg
        .checkpoint_every
        .map_or(u64::MAX, |n| next_after(resumed_at, 0, n));
    let mut next_tick = 0;
    let mut last_data = std::time::Instant::now();
    let mut rounds: u64 = 0;
    loop {
        rounds += 1;
        let inserted = core.inserted();
        if inserted >= cfg.max_env_steps || budget_spent(cfg, rec) {
            return Ok(StopReason::Budget);
        }
        let mut progressed = false;

        // Ingest, unless the learner is too far behind its updates.
        if owed(inserted).saturating_sub(core.updates()) <= cfg.ipc.rate_error_buffer {
            for _ in 0..INGEST_ROUND {
                if !store_next(cfg, core, ports, rec, ingest)? {
                    break;
                }
                progressed = true;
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
        if inserted >= next_checkpoint {
            next_checkpoint = next_after(inserted, 0, cfg.checkpoint_every.unwrap_or(u64::MAX));
            write_checkpoint(cfg, core, rec, respawner.next_generation, respawner.dir)?;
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
            if rounds.is_multiple_of(4096) {
                if !ports.keep_running() {
                    return Ok(StopReason::Interrupted);
                }
                respawner.handle_crashes(cfg, core, ports, actors, rec, ingest)?;
            }
            continue;
        }
        if !ports.wait_for_data(IDLE_WAIT)? {
            return Ok(StopReason::Interrupted);
        }
        ports.connect_late_joiners()?;
        respawner.handle_crashes(cfg, core, ports, actors, rec, ingest)?;
        if actors.running() == 0 && last_data.elapsed().as_secs_f64() > NO_DATA_SECS {
            return Err(crate::Error::Actors(format!(
                "all {} spawned actors exited and no data arrived for {NO_DATA_SECS} s after {} env steps; see actor-*.log in the run directory",
                cfg.ipc.actors,
                core.inserted()
            )));
        }
    }
}
