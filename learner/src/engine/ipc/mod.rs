//! The multi-process engine: N actor processes feed this learner over iceoryx2 shared
//! memory; the learner stores every batch, trains when the session says updates are
//! owed, and broadcasts weights back. It differs from the sync engine only in how
//! transitions arrive.
//!
//! Rate limiting (Reverb's idea): the session owes `gradient_steps` updates per
//! `train_frequency` inserted transitions after `learning_starts`, the sync engine's
//! ratio. The learner trains while it owes updates, and stops reading batches while it is
//! more than `rate_error_buffer` updates behind, so results do not depend on how fast the
//! machine is. Flow control is by credits (see [`credits`]). When nothing is to be done
//! the learner sleeps on an iceoryx2 event that actors notify after every send; actors
//! sleep on one the learner notifies after granting credits.

pub mod credits;
pub mod launcher;
pub mod ledger;

pub use launcher::{ActorsError, actor_binary};
pub use ledger::{ActorStats, PipelineMetrics};

use super::error::RunError;
use super::outcome::{RunMetrics, StopReason};
use super::session::Session;
use super::state::{EngineState, IpcState};
use crate::rundir::RunDir;
use credits::FlowControl;
use dqn_common::Episode;
use dqn_common::clock::monotonic_ns;
use dqn_common::launch::ActorArgs;
use dqn_common::wire::{LearnerLink, Settings};
use launcher::Actors;
use ledger::{Admission, Ledger};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// How long the learner sleeps on the data event before it re-checks its actors.
const IDLE_WAIT: Duration = Duration::from_millis(20);
/// How long actors get to stop after the stop order before they are killed.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);
/// Seconds without any data, with no spawned actor alive, after which the run stops.
const NO_DATA_SECS: f64 = 2.0;
/// Batches taken per ingest round before the learner looks at training again.
const INGEST_ROUND: usize = 16;
/// Loop rounds between looks at the actors while data keeps flowing.
const CRASH_CHECK_ROUNDS: u64 = 4096;

/// A run id for this learner: process id and start time.
pub fn default_run_id() -> String {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0);
    format!("r{}-{stamp}", std::process::id())
}

/// Runs `session` with actor processes; `resumed` is the engine state of the checkpoint
/// it continues, if any. `dir` is the run directory (for the actors' logs).
pub fn run(
    session: Session<'_>,
    dir: &RunDir,
    resumed: Option<EngineState>,
) -> Result<(RunMetrics, PipelineMetrics), RunError> {
    let cfg = session.config();
    let first_generation = match resumed {
        None => 0,
        Some(EngineState::Ipc(s)) => s.next_generation,
        Some(other) => return Err(RunError::wrong_engine(other.engine(), cfg.hyper.engine)),
    };
    let run_id = cfg.ipc.run_id.clone().unwrap_or_else(default_run_id);
    let bin = actor_binary(cfg.ipc.actor_bin.as_deref())?;
    let settings = Settings {
        max_actors: cfg.actor_slots(),
        queue_depth: cfg.ipc.queue_depth,
        num_params: session.agent().online().params().len(),
    };
    let (mut link, stale) = LearnerLink::create(&run_id, &settings)?;
    if stale.cleaned + stale.failed > 0 {
        let failed = if stale.failed > 0 {
            format!("; {} could not be cleaned", stale.failed)
        } else {
            String::new()
        };
        session.println(format!(
            "learner: removed the stale shared-memory resources of {} dead iceoryx2 nodes (a crashed earlier run){failed}",
            stale.cleaned
        ));
    }
    link.publish(session.agent().online().params(), 0, false)?;
    let flow = FlowControl::new(cfg.ipc.credit_window);
    link.grant(flow.granted())?;
    session.announce(format!(
        "learner: run id {run_id}; starting {} actors",
        cfg.ipc.actors
    ));
    let mut runner = Runner {
        ledger: Ledger::new(cfg.ipc.actors, first_generation, settings.max_actors),
        flow,
        actors: Actors::default(),
        spawner: Spawner {
            bin,
            run_id,
            dir: dir.path().to_path_buf(),
            restarts: vec![0; cfg.ipc.actors],
            next_generation: first_generation + 1,
        },
        link,
        session,
    };
    for i in 0..cfg.ipc.actors {
        runner.spawn(i, first_generation)?;
    }
    let outcome = runner.train_loop();

    // Stop the actors whatever happened, and keep counting what they still send.
    let Runner {
        session,
        mut link,
        mut actors,
        mut ledger,
        spawner,
        ..
    } = runner;
    let stop = link.publish(
        session.agent().online().params(),
        session.agent().updates(),
        true,
    );
    let mut drain = || {
        while let Ok(Some(batch)) = link.receive() {
            let h = *batch.user_header();
            if ledger.admit(&h, batch.payload().len()) == Admission::Accepted {
                ledger.record(&h, monotonic_ns(), link.version());
            }
        }
    };
    let problems = actors.finish(STOP_TIMEOUT, &mut drain);
    drain();
    let reason = outcome?;
    let engine = EngineState::Ipc(IpcState {
        next_generation: spawner.next_generation,
    });
    let metrics = session.finish(reason, engine)?;
    stop?;
    for p in &problems {
        eprintln!("learner: {p}");
    }
    Ok((metrics, ledger.metrics()))
}

/// Starts actor processes: their binary, run id, logs, and each slot's restarts.
struct Spawner {
    bin: PathBuf,
    run_id: String,
    dir: PathBuf,
    restarts: Vec<u32>,
    next_generation: u32,
}

impl Spawner {
    /// The stderr log of an actor incarnation in the run directory.
    fn log(&self, index: usize, generation: u32) -> PathBuf {
        let name = if generation == 0 {
            format!("actor-{index}.log")
        } else {
            format!("actor-{index}.gen{generation}.log")
        };
        Path::new(&self.dir).join(name)
    }
}

/// The learner's side of a running ipc session.
struct Runner<'a> {
    session: Session<'a>,
    link: LearnerLink,
    actors: Actors,
    ledger: Ledger,
    flow: FlowControl,
    spawner: Spawner,
}

impl Runner<'_> {
    /// Starts incarnation `generation` of actor `index`.
    fn spawn(&mut self, index: usize, generation: u32) -> Result<(), RunError> {
        let cfg = self.session.config();
        let args = ActorArgs {
            run: self.spawner.run_id.clone(),
            index: index as u32,
            generation,
            schedule: cfg.ipc.schedule_of(index, cfg.hyper.schedule),
            seed: cfg.hyper.seed,
            batch_size: cfg.ipc.actor_batch,
            hidden: cfg.hyper.hidden.clone(),
        };
        let log = self.spawner.log(index, generation);
        self.actors.spawn(&self.spawner.bin, &args, &log)?;
        Ok(())
    }

    /// Receives, stores and trains until a budget, a solve (with `until_solved`), the
    /// time limit or a signal ends the run, or every actor is gone (an error).
    fn train_loop(&mut self) -> Result<StopReason, RunError> {
        let ipc = &self.session.config().ipc;
        let mut last_data = Instant::now();
        let mut rounds: u64 = 0;
        loop {
            rounds += 1;
            if let Some(reason) = self.session.exhausted() {
                return Ok(reason);
            }
            let mut progressed = false;
            // Receive, unless the learner is too far behind its updates.
            if self.session.owed() <= ipc.rate_error_buffer {
                for _ in 0..INGEST_ROUND {
                    if !self.store_next()? {
                        break;
                    }
                    progressed = true;
                }
            }
            self.grant_credits()?;
            if self.session.train(1)? > 0 {
                progressed = true;
                if self
                    .session
                    .agent()
                    .updates()
                    .is_multiple_of(ipc.weights_every)
                {
                    let agent = self.session.agent();
                    self.link
                        .publish(agent.online().params(), agent.updates(), false)?;
                }
            }
            let next_generation = self.spawner.next_generation;
            let state = || EngineState::Ipc(IpcState { next_generation });
            if let Some(reason) = self.session.due(&state)? {
                return Ok(reason);
            }
            if progressed {
                last_data = Instant::now();
                if rounds.is_multiple_of(CRASH_CHECK_ROUNDS) {
                    self.handle_crashes()?;
                }
                continue;
            }
            self.link.wait_for_data(IDLE_WAIT)?;
            self.link.connect_late_joiners()?;
            self.handle_crashes()?;
            if self.actors.running() == 0 && last_data.elapsed().as_secs_f64() > NO_DATA_SECS {
                return Err(ActorsError::AllGone {
                    actors: ipc.actors,
                    secs: NO_DATA_SECS,
                    env_steps: self.session.env_steps(),
                }
                .into());
            }
        }
    }

    /// Grants credits just in time: while training-bound, one batch at a time and only
    /// when the owed updates are nearly done; otherwise a window per actor.
    fn grant_credits(&mut self) -> Result<(), RunError> {
        let ipc = &self.session.config().ipc;
        let want = if !self.session.training_bound() {
            ipc.credit_window * ipc.actors as u64
        } else if self.session.owed() <= ipc.credit_lead {
            1
        } else {
            0
        };
        let live: Vec<(usize, u64)> = self.ledger.live().collect();
        if self.flow.top_up(want, &live) {
            self.link.grant(self.flow.granted())?;
        }
        Ok(())
    }

    /// Takes the next queued batch, if any, into replay; returns whether there was one.
    /// A batch whose header does not hold is counted and dropped; invalid transitions
    /// (non-finite, bad action) are counted and never stored.
    fn store_next(&mut self) -> Result<bool, RunError> {
        let Some(batch) = self.link.receive()? else {
            return Ok(false);
        };
        let h = *batch.user_header();
        let payload = batch.payload();
        if self.ledger.admit(&h, payload.len()) != Admission::Accepted {
            return Ok(true);
        }
        self.ledger.record(&h, monotonic_ns(), self.link.version());
        if h.is_last() {
            return Ok(true);
        }
        let (session, ledger) = (&mut self.session, &mut self.ledger);
        let stats = ledger.actor(h.actor, h.generation);
        for t in payload {
            if session.exhausted().is_some() {
                break;
            }
            if !t.is_valid() {
                stats.transitions_rejected_by_learner += 1;
                continue;
            }
            session.insert(t);
            stats.episode_return += f64::from(t.reward);
            stats.episode_length += 1;
            if t.episode_end() {
                let episode = Episode {
                    ret: stats.episode_return,
                    length: stats.episode_length,
                };
                stats.episode_return = 0.0;
                stats.episode_length = 0;
                session.episode(episode, h.epsilon)?;
            }
        }
        Ok(true)
    }

    /// Reaps dead actors: takes in every batch they sent, removes their iceoryx2
    /// resources, and respawns them while their slot has restarts left.
    fn handle_crashes(&mut self) -> Result<(), RunError> {
        let gone = self.actors.reap();
        if gone.is_empty() {
            return Ok(());
        }
        // Complete batches the dead sent are still queued: keep them, then clean up.
        while self.store_next()? {}
        let cleaned = self.link.cleanup_dead_nodes();
        let ipc = &self.session.config().ipc;
        for g in gone {
            self.ledger
                .crashed(g.index as u32, g.generation, g.how.clone());
            let used = &mut self.spawner.restarts[g.index];
            if *used >= ipc.actor_restarts {
                self.session.println(format!(
                    "learner: actor {} {}; restart limit {} reached, going on without it",
                    g.index, g.how, ipc.actor_restarts
                ));
                continue;
            }
            *used += 1;
            let used = *used;
            let generation = self.spawner.next_generation;
            self.spawner.next_generation += 1;
            self.ledger.respawned(g.index as u32, generation);
            self.flow.reset(g.index, ipc.credit_window);
            self.link.grant(self.flow.granted())?;
            self.spawn(g.index, generation)?;
            self.session.println(format!(
                "learner: actor {} {}; cleaned {cleaned} dead iceoryx2 nodes, respawned it (restart {used} of {})",
                g.index, g.how, ipc.actor_restarts
            ));
        }
        Ok(())
    }
}
