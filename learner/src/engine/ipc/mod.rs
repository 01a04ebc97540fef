//! The multi-process engine: N actor processes feed this learner over iceoryx2 shared
//! memory; the learner stores every batch, trains when the session says updates are
//! owed, and broadcasts weights back. It differs from the sync engine only in how
//! transitions arrive.
//!
//! Updates run on a training thread of their own ([`training`]) while this thread keeps
//! receiving: a batch that comes during an update is admitted (header, owner, credit,
//! accounts) at once and staged ([`stage`]); the runner inserts it when the update job
//! is done and the session is its own again.
//!
//! Rate limiting (Reverb's idea): the session owes `gradient_steps` updates per
//! `train_frequency` inserted transitions after `learning_starts`, the sync engine's
//! ratio. The learner trains while it owes updates, and stops reading batches while it is
//! more than `rate_error_buffer` updates behind, so results do not depend on how fast the
//! machine is. Flow control is by credits (see [`credits`]). When nothing is to be done
//! the learner sleeps on an iceoryx2 event that actors notify after every send; actors
//! sleep on one the learner notifies after granting credits.
//!
//! Peers are trusted by what they do: an actor's data counts only once its claim of a
//! slot was accepted ([`slots`]); an owner that holds credit and delivers nothing for the
//! stall timeout (while the learner is receiving) is declared stalled, its credit revoked
//! and its slot freed, and a spawned one is killed and respawned like a crashed one; an
//! owner joined by hand whose iceoryx2 node died loses its slot.
//!
//! With `listen`, actors on other hosts join over Zenoh into the remote slots, under the
//! same contract: the learner takes messages from both transports in one loop (local
//! first), publishes weights and credits on both, and loses a remote owner whose
//! liveliness token disappeared. Round trips ([`roundtrip`]) are timed on the learner's
//! clock for both, so that they compare.

pub mod credits;
mod inbox;
pub mod launcher;
pub mod ledger;
mod peers;
mod prepare;
mod reach;
mod remote;
pub mod roundtrip;
pub mod slots;
mod stage;
mod supervise;
mod training;

pub use launcher::{ActorsError, actor_binary};
pub use ledger::{ActorStats, PipelineMetrics};
pub use prepare::{Prepared, SECRET_FILE, default_run_id, run_secret, secret_path};

use super::error::RunError;
use super::outcome::{RunMetrics, StopReason};
use super::session::Session;
use super::state::{EngineState, IpcState};
use crate::config::TrainConfig;
use crate::rundir::RunDir;
use dqn_os::clock::monotonic_ns;
use dqn_wire::{LearnerLink, RecordLayout, RemoteLearnerLink};
use launcher::Actors;
use peers::Peers;
use remote::RemotePacing;
use slots::{Expected, Slots};
use stage::Stage;
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};
use supervise::{Patience, Spawner};
use training::{Job, TrainingThread, lock};

/// How long the learner sleeps on the data event before it re-checks its actors.
const IDLE_WAIT: Duration = Duration::from_millis(20);
/// How long a training-bound learner with nothing to train waits on the batch it granted
/// before it grants one more, to an owner holding none: a slow owner (a Python actor)
/// then never makes the learner idle while another could produce.
const STARVED_GRANT_AFTER: Duration = Duration::from_millis(1);
/// How long actors get to stop after the stop order before they are killed.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);
/// Seconds without any data, with no actor left, after which the run stops.
const NO_DATA_SECS: f64 = 2.0;
/// Batches taken per ingest round before the learner looks at training (or the trainer)
/// again.
const INGEST_ROUND: usize = 16;
/// How often the learner looks at its actors (exits, stalls, late joiners): by time,
/// not per batch or per idle wake-up, so that it costs the same with 1 actor or 64.
const PEERS_EVERY: Duration = Duration::from_millis(10);
/// How often the learner looks for owners whose iceoryx2 node died.
const LIVENESS_EVERY: Duration = Duration::from_millis(250);
/// How long a remote owner's token must have been gone before its slot is freed: its
/// last message, sent before the token went, may still be on the way behind it.
const REMOTE_GONE_AFTER: Duration = Duration::from_millis(500);
/// How often the transport's figures go to TensorBoard.
const LOG_EVERY: Duration = Duration::from_secs(1);

/// Runs `session` with actor processes over the prepared services; `resumed` is the
/// engine state of the checkpoint it continues, if any. `dir` is the run directory (for
/// the actors' logs).
pub fn run(
    session: Session<'_>,
    prepared: Prepared,
    dir: &RunDir,
    resumed: Option<EngineState>,
) -> Result<(RunMetrics, PipelineMetrics), RunError> {
    let mut session = session;
    let mut runner = Runner::new(&mut session, prepared, dir, resumed)?;
    let switches_at_start = context_switches();
    runner.broadcast(&session, false)?;
    runner.publish_credits()?;
    // A signal that came before the actors would start leaves them unstarted.
    if session.interruption().is_none() {
        for i in 0..runner.cfg.ipc.actors {
            runner.spawn(i)?;
        }
    }
    let shared = Mutex::new(session);
    let outcome = std::thread::scope(|scope| {
        let (run, every) = (&runner.spawner.run_id, runner.cfg.ipc.weights_every);
        let mut trainer = TrainingThread::spawn(scope, &shared, run, every)?;
        runner.train_loop(&shared, &mut trainer)
    });
    let mut session = shared.into_inner().unwrap_or_else(PoisonError::into_inner);
    // The transport's last figures, while the actors still own their slots.
    let logged = session.log_scalars(&runner.peers.ledger.live_scalars());
    let (stop, problems) = runner.shut_down(&session);
    let reason = outcome?;
    logged?;
    let engine = runner.state();
    let Runner { mut peers, .. } = runner;
    let ledger = &mut peers.ledger;
    ledger.work.context_switches = context_switches().saturating_sub(switches_at_start);
    ledger.end_unfinished();
    let metrics = session.finish(reason, engine)?;
    stop?;
    for p in &problems {
        tracing::warn!("{p}");
    }
    Ok((metrics, ledger.metrics()))
}

/// Context switches of this process so far (voluntary and involuntary).
fn context_switches() -> u64 {
    // SAFETY: getrusage writes into the zeroed rusage struct it is given.
    let usage = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
        u
    };
    (usage.ru_nvcsw + usage.ru_nivcsw).max(0) as u64
}

/// What a checkpoint keeps of the ipc engine.
fn engine_state(slots: &Slots, ledger: &ledger::Ledger) -> EngineState {
    EngineState::Ipc(IpcState {
        next_generation: slots.next_generation(),
        slot_steps: slots.steps(),
        ledger: ledger.state(),
    })
}

/// The learner's side of a running ipc session, apart from the session itself (which
/// the training thread holds during updates): its transports, its actors and its book.
struct Runner<'a> {
    cfg: &'a TrainConfig,
    link: LearnerLink,
    /// The Zenoh session for remote actors, with `listen`.
    remote: Option<RemoteLearnerLink>,
    actors: Actors,
    /// Slot ownership, credit and accounts.
    peers: Peers,
    spawner: Spawner,
    patience: Patience,
    last_liveness: Instant,
    last_peers: Instant,
    /// What went to remote actors, and when.
    pacing: RemotePacing,
    /// When the transport's figures last went to TensorBoard.
    last_logged: Instant,
    /// Since when a training-bound learner has had nothing to train (None: it has).
    starved_since: Option<Instant>,
    /// Since when the run waits for `--wait-for-actors` actors, its clock held (None:
    /// it does not wait).
    waiting: Option<Instant>,
    /// Owners that may produce at once while not training-bound: twice the machine's cores
    /// (one producer per core left the learner waiting; more only queue their batches).
    producers: usize,
    /// Batches admitted and not yet inserted.
    stage: Stage,
    /// The run's records: what every batch's payload must be.
    layout: RecordLayout,
}

impl<'a> Runner<'a> {
    /// The runner of `session` over the prepared services, its book continuing
    /// `resumed`'s; says what was cleaned and how actors join.
    fn new(
        session: &mut Session<'a>,
        prepared: Prepared,
        dir: &RunDir,
        resumed: Option<EngineState>,
    ) -> Result<Self, RunError> {
        let cfg = session.config();
        let resumed = match resumed {
            None => None,
            Some(EngineState::Ipc(s)) => Some((s.next_generation, s.slot_steps, s.ledger)),
            Some(other) => return Err(RunError::wrong_engine(other.engine(), cfg.hyper.engine)),
        };
        let Prepared {
            run_id,
            bin,
            link,
            remote,
            settings,
            stale,
        } = prepared;
        if let Some(line) = prepare::stale_line(&stale) {
            tracing::info!("{line}");
        }
        let remote_slots = cfg.ipc.remote_slots();
        session.announce(prepare::run_id_line(
            cfg,
            dir,
            &run_id,
            remote.as_ref(),
            settings.max_actors,
            &remote_slots,
        ));
        if let Some(line) = prepare::clear_text_warning(remote.as_ref()) {
            tracing::warn!("{line}");
        }
        let expected = Expected {
            batch_size: cfg.ipc.actor_batch,
            num_params: settings.num_params,
            head: dqn_wire::head_code(dqn_nn::Head::of(cfg.hyper.dueling)),
            env: cfg.hyper.env,
        };
        let now = Instant::now();
        let mut runner = Runner {
            peers: Peers::new(settings.max_actors, remote_slots, expected, resumed),
            actors: Actors::default(),
            spawner: Spawner {
                bin,
                run_id,
                dir: dir.path().to_path_buf(),
                restarts: vec![0; cfg.ipc.actors],
            },
            patience: Patience {
                stall: Duration::from_secs_f64(cfg.ipc.stall_timeout),
                lease: Duration::from_secs_f64(cfg.ipc.lease),
            },
            last_liveness: now,
            last_peers: now,
            pacing: RemotePacing::new(now),
            last_logged: now,
            starved_since: None,
            waiting: None,
            producers: std::thread::available_parallelism().map_or(1, |n| n.get()) * 2,
            stage: Stage::new(settings.layout),
            layout: settings.layout,
            link,
            remote,
            cfg,
        };
        if cfg.ipc.wait_for_actors > 0 {
            session.hold_clock();
            runner.waiting = Some(Instant::now());
        }
        Ok(runner)
    }

    /// Stops the actors whatever happened, keeping count of what they still send, and
    /// closes the Zenoh session; returns the stop order's outcome and the actors'
    /// problems.
    fn shut_down(&mut self, session: &Session<'_>) -> (Result<u64, RunError>, Vec<String>) {
        let stop = self.stop_actors(session);
        let mut actors = std::mem::take(&mut self.actors);
        let stopping = Instant::now();
        let problems = actors.finish(STOP_TIMEOUT, || self.drain());
        self.drain();
        self.await_joined_by_hand(STOP_TIMEOUT.saturating_sub(stopping.elapsed()));
        if let Some(remote) = self.remote.take() {
            self.peers.ledger.remote = Some(remote.refusals());
            // Remote actors still there see the learner's token go at once; a failed close
            // loses nothing (they see it go by the lease) and does not fail the run.
            if let Err(e) = remote.close() {
                tracing::warn!("closing the Zenoh session: {e}");
            }
        }
        (stop, problems)
    }
}

impl Runner<'_> {
    /// What a checkpoint keeps of this engine.
    fn state(&self) -> EngineState {
        engine_state(&self.peers.slots, &self.peers.ledger)
    }

    /// Publishes the credits and slot ownership on both transports, and wakes the local
    /// actors of the slots that changed; the grants' times are kept for round trips.
    fn publish_credits(&mut self) -> Result<(), RunError> {
        self.write_credits(false);
        let Peers {
            ledger,
            flow,
            credits,
            ..
        } = &mut self.peers;
        ledger.work.credits_published += 1;
        let now = monotonic_ns();
        let changed = flow.take_changed().inspect(|&s| {
            if let Some(c) = credits.slots.get(s) {
                ledger.granted(s, c.granted, now);
            }
        });
        self.link.grant(credits, changed)?;
        if let Some(remote) = &mut self.remote {
            remote.grant(credits)?;
        }
        Ok(())
    }

    /// Publishes `session`'s online weights (or the stop order) on both transports;
    /// returns the version.
    fn broadcast(&mut self, session: &Session<'_>, stop: bool) -> Result<u64, RunError> {
        let agent = session.agent();
        self.publish(agent.online().params(), agent.updates(), stop)
    }

    /// Publishes `params` after `updates` gradient steps (or the stop order) on both
    /// transports; returns the version.
    fn publish(&mut self, params: &[f32], updates: u64, stop: bool) -> Result<u64, RunError> {
        let h = self.link.publish(params, updates, stop)?;
        if let Some(remote) = &mut self.remote {
            remote.stage(&h, params);
        }
        if stop || self.pacing.may_send() {
            self.send_remote_weights()?;
        }
        // The initial weights' round trip would time the actors' start-up, not the
        // pipeline: only trained weights are timed.
        if h.updates > 0 {
            self.peers
                .ledger
                .weights_published(h.version, h.publish_time_ns);
        }
        Ok(h.version)
    }

    /// Tells every actor to finish: the stop order in the credits (which wakes them all)
    /// and in the weights.
    fn stop_actors(&mut self, session: &Session<'_>) -> Result<u64, RunError> {
        self.write_credits(true);
        self.link.grant(&self.peers.credits, [])?;
        if let Some(remote) = &mut self.remote {
            remote.grant(&self.peers.credits)?;
        }
        self.broadcast(session, true)
    }

    /// Writes the credits as they are now into the peers' buffer, with the stop order
    /// when `stop`.
    pub(super) fn write_credits(&mut self, stop: bool) {
        let Peers {
            slots,
            flow,
            credits,
            ..
        } = &mut self.peers;
        slots.write_credits(flow.granted(), credits);
        credits.header.stop = u32::from(stop);
    }

    /// Receives, stores and trains until a budget, a solve (with `until_solved`), the
    /// time limit, divergence or a signal ends the run, or every actor is gone (an error).
    /// The session is the runner's except while `trainer` does a job of updates.
    fn train_loop(
        &mut self,
        shared: &Mutex<Session<'_>>,
        trainer: &mut TrainingThread,
    ) -> Result<StopReason, RunError> {
        let ipc = &self.cfg.ipc;
        let mut last_data = Instant::now();
        loop {
            let mut session = lock(shared);
            // What the last look at the actors staged (nothing staged is left behind).
            self.insert_staged(&mut session)?;
            if let Some(reason) = session.exhausted() {
                return Ok(reason);
            }
            self.check_wait(&mut session)?;
            // Receive, unless the learner is too far behind its updates (then actors'
            // stall clocks stop: it is the learner that does not take their batches).
            let receiving = session.owed() <= ipc.rate_error_buffer;
            let mut progressed = receiving && self.receive_round(Some(&mut session))?;
            if !receiving {
                self.peers.restart_stall_clocks();
            }
            self.insert_staged(&mut session)?;
            self.grant_credits(session.training_bound(), session.owed())?;
            let (bound, owed) = (session.training_bound(), session.owed());
            if owed > 0 {
                drop(session);
                // Woken when the next batch's credit is due, not only at the end.
                let wake_after = if bound {
                    owed.saturating_sub(ipc.credit_lead)
                } else {
                    0
                };
                trainer.start(Job {
                    steps: owed,
                    wake_after,
                })?;
                let done = self.receive_while_training(trainer, bound, owed, receiving)?;
                self.publish_trained(trainer)?;
                session = lock(shared);
                self.insert_staged(&mut session)?;
                progressed |= done > 0;
            }
            let (slots, ledger) = (&self.peers.slots, &self.peers.ledger);
            if let Some(reason) = session.due(&|| engine_state(slots, ledger))? {
                return Ok(reason);
            }
            if self.last_logged.elapsed() >= LOG_EVERY {
                self.last_logged = Instant::now();
                session.log_scalars(&self.peers.ledger.live_scalars())?;
            }
            let wait = if progressed {
                last_data = Instant::now();
                self.starved_since = None;
                None
            } else {
                Some(self.grant_when_starved(session.training_bound(), session.owed())?)
            };
            drop(session);
            if let Some(wait) = wait {
                self.link.wait_for_data(wait)?;
                self.peers.ledger.work.idle_waits += 1;
            }
            self.look_at_peers()?;
            if progressed {
                continue;
            }
            // With no actor of its own, the learner waits for actors joined by hand (until
            // a budget or a signal ends the run).
            let no_actor = self.actors.running() == 0 && self.peers.slots.owned().next().is_none();
            if ipc.actors > 0 && no_actor && last_data.elapsed().as_secs_f64() > NO_DATA_SECS {
                return Err(ActorsError::AllGone {
                    actors: ipc.actors,
                    secs: NO_DATA_SECS,
                    env_steps: lock(shared).env_steps(),
                }
                .into());
            }
        }
    }

    /// Takes up to [`INGEST_ROUND`] queued messages, their data into `session` when the
    /// runner holds it and into the stage otherwise; returns whether there was any.
    fn receive_round(&mut self, mut session: Option<&mut Session<'_>>) -> Result<bool, RunError> {
        let mut any = false;
        for _ in 0..INGEST_ROUND {
            if !self.store_next(session.as_deref_mut())? {
                break;
            }
            any = true;
        }
        Ok(any)
    }

    /// Publishes the weights the trainer copied out, if it has since the last call.
    fn publish_trained(&mut self, trainer: &TrainingThread) -> Result<(), RunError> {
        if let Some(published) =
            trainer.take_weights(|params, updates| self.publish(params, updates, false))
        {
            published?;
            self.peers.ledger.work.weights_published += 1;
        }
        Ok(())
    }

    /// Receives (when `receiving`), grants credits and looks at the actors while
    /// `trainer` does its job, sleeping on the data-ready event that both the actors and
    /// the trainer ring; returns the updates the job did. Credits are granted for the
    /// updates still owed: `owed` at the job's start, less those done, plus those the
    /// staged transitions will bring (`bound`: the learner was training-bound).
    fn receive_while_training(
        &mut self,
        trainer: &mut TrainingThread,
        bound: bool,
        owed: u64,
        receiving: bool,
    ) -> Result<u64, RunError> {
        let h = &self.cfg.hyper;
        loop {
            if let Some(done) = trainer.finished() {
                return done;
            }
            self.publish_trained(trainer)?;
            let any = receiving && self.receive_round(None)?;
            let staged = self.stage.transitions() as u64 / h.train_frequency * h.gradient_steps;
            let left = owed
                .saturating_sub(trainer.progress())
                .saturating_add(staged);
            self.grant_credits(bound, left)?;
            self.look_at_peers()?;
            if any {
                continue;
            }
            if let Some(done) = trainer.finished() {
                return done;
            }
            self.link.wait_for_data(IDLE_WAIT)?;
        }
    }

    /// Inserts the staged batches into `session`.
    fn insert_staged(&mut self, session: &mut Session<'_>) -> Result<(), RunError> {
        let mut stage = std::mem::take(&mut self.stage);
        for (h, transitions) in stage.iter() {
            self.insert(session, h, transitions)?;
        }
        stage.clear();
        self.stage = stage;
        Ok(())
    }

    /// Starts the run's clock once `--wait-for-actors` actors hold a slot; fails when
    /// they do not within `--wait-timeout`.
    fn check_wait(&mut self, session: &mut Session<'_>) -> Result<(), RunError> {
        let Some(since) = self.waiting else {
            return Ok(());
        };
        let ipc = &self.cfg.ipc;
        let (wanted, timeout) = (ipc.wait_for_actors, ipc.wait_timeout);
        let joined = self.peers.slots.owned().count();
        let waited = since.elapsed().as_secs_f64();
        if joined >= wanted {
            self.waiting = None;
            session.release_clock();
            session.announce(format!(
                "{joined} actors hold a slot after {waited:.1} s of waiting; the run's clock starts"
            ));
        } else if waited > timeout {
            return Err(ActorsError::NotJoined {
                joined,
                wanted,
                secs: timeout,
            }
            .into());
        }
        Ok(())
    }

    /// Grants credits just in time: while training-bound (`bound`), one batch at a time
    /// and only when the `owed` updates are nearly done; otherwise a window to twice as
    /// many owners as there are cores (more producing at once only queue their batches:
    /// by Little's law every batch in flight adds to the transit of all).
    fn grant_credits(&mut self, bound: bool, owed: u64) -> Result<(), RunError> {
        let ipc = &self.cfg.ipc;
        let want = if !bound {
            ipc.credit_window * self.peers.flow.owners().min(self.producers) as u64
        } else if owed <= ipc.credit_lead {
            1
        } else {
            0
        };
        if self.peers.flow.top_up(want, ipc.credit_window) {
            self.publish_credits()?;
        }
        Ok(())
    }

    /// Grants one more batch, to an owner that holds no credit, when the learner has been
    /// training-bound with nothing to train for [`STARVED_GRANT_AFTER`] (credits are
    /// work-conserving: round-robin turns give every owner its share, and no owner's
    /// slowness idles the learner); returns how long to wait for data.
    fn grant_when_starved(&mut self, bound: bool, owed: u64) -> Result<Duration, RunError> {
        if !bound || owed > 0 {
            self.starved_since = None;
            return Ok(IDLE_WAIT);
        }
        let since = *self.starved_since.get_or_insert_with(Instant::now);
        let waited = since.elapsed();
        if waited < STARVED_GRANT_AFTER {
            return Ok(STARVED_GRANT_AFTER - waited);
        }
        self.starved_since = Some(Instant::now());
        let want = (self.peers.flow.in_flight() + 1).min(self.peers.flow.owners() as u64);
        if self.peers.flow.top_up(want, 1) {
            self.peers.ledger.work.starved_grants += 1;
            self.publish_credits()?;
        }
        Ok(STARVED_GRANT_AFTER)
    }

    /// Looks at the actors at most every [`PEERS_EVERY`]: connects late joiners, reaps
    /// the dead, revokes the stalled and frees the slots of owners whose node died.
    fn look_at_peers(&mut self) -> Result<(), RunError> {
        if self.last_peers.elapsed() < PEERS_EVERY {
            return Ok(());
        }
        self.last_peers = Instant::now();
        self.link.connect_late_joiners()?;
        self.pace_remote()?;
        self.handle_crashes()?;
        self.detect_stalls()?;
        self.detect_lost_owners()
    }
}
