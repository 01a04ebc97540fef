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
pub mod launcher;
pub mod ledger;
mod reach;
pub mod roundtrip;
pub mod slots;

pub use launcher::{ActorsError, actor_binary};
pub use ledger::{ActorStats, PipelineMetrics};

use super::error::RunError;
use super::outcome::{RunMetrics, StopReason};
use super::session::Session;
use super::state::{EngineState, IpcState};
use crate::rundir::RunDir;
use credits::FlowControl;
use dqn_os::clock::monotonic_ns;
use dqn_rollout::Episode;
use dqn_rollout::launch::ActorArgs;
use dqn_wire::remote::{ListenLimits, RunSecret};
use dqn_wire::{
    BatchHeader, Credits, Incoming, Kind, LearnerLink, RemoteLearnerLink, RemoteMessage, Settings,
};
use launcher::Actors;
use ledger::{Admission, Ledger, Transport};
use slots::{Decision, Expected, Slots};
use std::path::PathBuf;
use std::time::{Duration, Instant};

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
/// Batches taken per ingest round before the learner looks at training again.
const INGEST_ROUND: usize = 16;
/// How often the learner looks at its actors (exits, stalls, late joiners): by time,
/// not per batch or per idle wake-up, so that it costs the same with 1 actor or 64.
const PEERS_EVERY: Duration = Duration::from_millis(10);
/// How often the learner looks for owners whose iceoryx2 node died.
const LIVENESS_EVERY: Duration = Duration::from_millis(250);
/// How long a remote owner's token must have been gone before its slot is freed: its
/// last message, sent before the token went, may still be on the way behind it.
const REMOTE_GONE_AFTER: Duration = Duration::from_millis(500);
/// How often the latest credits are sent again to remote actors (one dropped under
/// congestion is replaced).
const REMOTE_CREDITS_EVERY: Duration = Duration::from_millis(50);
/// How long staged weights wait for a remote actor to act with the last ones sent
/// before they go anyway.
const REMOTE_WEIGHTS_AFTER: Duration = Duration::from_millis(50);
/// How often the transport's figures go to TensorBoard.
const LOG_EVERY: Duration = Duration::from_secs(1);

/// A run id for this learner: process id and start time.
pub fn default_run_id() -> String {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0);
    format!("r{}-{stamp}", std::process::id())
}

/// What an ipc run needs before anything is written: the actor binary and the run's
/// services (whose creation fails when another learner holds the run id).
#[derive(Debug)]
pub struct Prepared {
    run_id: String,
    bin: PathBuf,
    link: LearnerLink,
    remote: Option<RemoteLearnerLink>,
    settings: Settings,
    stale: dqn_wire::StaleCleanup,
}

/// The file in the run directory that holds the run secret.
pub const SECRET_FILE: &str = "run-secret";

/// Where the run secret of `cfg` in `dir` is: its `run_secret_file`, or `run-secret`
/// in the run directory.
pub fn secret_path(cfg: &crate::config::TrainConfig, dir: &RunDir) -> PathBuf {
    cfg.ipc
        .run_secret_file
        .clone()
        .unwrap_or_else(|| dir.path().join(SECRET_FILE))
}

/// The run secret of `cfg` in `dir`: the one its file holds, or, in the run directory,
/// a new one written there (mode 0600). The run directory's is kept for its later runs
/// (a resume, a rerun) so that actors given it stay admitted; deleting the file makes a
/// new one.
pub fn run_secret(cfg: &crate::config::TrainConfig, dir: &RunDir) -> Result<RunSecret, RunError> {
    let path = secret_path(cfg, dir);
    if cfg.ipc.run_secret_file.is_some() || path.exists() {
        return Ok(RunSecret::read(&path)?);
    }
    let secret = RunSecret::generate()?;
    secret.write_new(&path)?;
    Ok(secret)
}

/// Refuses a run whose services would not fit in the shared memory free on this host.
fn check_shared_memory(
    cfg: &crate::config::TrainConfig,
    settings: &Settings,
) -> Result<(), RunError> {
    let need = settings.shared_memory(cfg.ipc.actor_batch);
    let total = need.total(cfg.ipc.actors);
    match dqn_wire::shared_memory_free() {
        Ok(free) if free < total => Err(RunError::SharedMemory {
            need: total,
            free,
            learner: need.learner,
            per_actor: need.per_actor,
            actors: cfg.ipc.actors,
        }),
        // Where /dev/shm cannot be asked, iceoryx2's own errors speak.
        _ => Ok(()),
    }
}

impl Prepared {
    /// Finds the actor binary and creates the run's services for `cfg` (and, if it
    /// listens for remote actors, the run secret in `dir`).
    pub fn new(cfg: &crate::config::TrainConfig, dir: &RunDir) -> Result<Self, RunError> {
        let bin = actor_binary(cfg.ipc.actor_bin.as_deref())?;
        let run_id = cfg.ipc.run_id.clone().unwrap_or_else(default_run_id);
        let shape = dqn_nn::NetShape::for_env(cfg.hyper.env.spec(), &cfg.hyper.hidden)
            .map_err(super::agent::AgentError::from)?;
        let settings = Settings {
            max_actors: cfg.actor_slots(),
            queue_depth: cfg.ipc.queue_depth,
            num_params: shape.num_params(),
            env: cfg.hyper.env,
        };
        let (link, stale) = LearnerLink::create(&run_id, &settings)?;
        // After the stale segments of crashed runs are cleaned, before a sample is
        // written: the segments are sparse, and a /dev/shm that cannot back them is a
        // SIGBUS later, not an error now.
        check_shared_memory(cfg, &settings)?;
        let listen = match cfg.ipc.listen {
            Some(_) => cfg.ipc.remote(run_secret(cfg, dir)?),
            None => None,
        };
        let remote = match listen {
            Some(remote) => {
                let waker = link.waker(&run_id)?;
                // Room for every remote slot's credit and its claim and last message: a
                // peer that keeps to its credit never finds the queue full, and one that
                // does not finds only its own share full.
                let per_slot = cfg.ipc.queue_depth + 2;
                let limits = ListenLimits {
                    batch_size: cfg.ipc.actor_batch,
                    per_slot,
                };
                Some(RemoteLearnerLink::listen(
                    &run_id,
                    &remote,
                    per_slot * cfg.ipc.remote_actors,
                    limits,
                    move || waker.wake(),
                )?)
            }
            None => None,
        };
        Ok(Self {
            run_id,
            bin,
            link,
            remote,
            settings,
            stale,
        })
    }
}

/// Runs `session` with actor processes over the prepared services; `resumed` is the
/// engine state of the checkpoint it continues, if any. `dir` is the run directory (for
/// the actors' logs).
pub fn run(
    session: Session<'_>,
    prepared: Prepared,
    dir: &RunDir,
    resumed: Option<EngineState>,
) -> Result<(RunMetrics, PipelineMetrics), RunError> {
    let cfg = session.config();
    let resumed = match resumed {
        None => None,
        Some(EngineState::Ipc(s)) => Some(s),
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
    let num_params = settings.num_params;
    if stale.cleaned + stale.failed > 0 {
        let failed = if stale.failed > 0 {
            format!(
                "; {} could not be cleaned (they belong to another user, or iceoryx2's files under /tmp/iceoryx2 were changed by hand)",
                stale.failed
            )
        } else {
            String::new()
        };
        session.println(format!(
            "learner: removed the stale shared-memory resources of {} dead iceoryx2 nodes (a crashed earlier run){failed}",
            stale.cleaned
        ));
    }
    let (next_generation, slot_steps, ledger_state) = match resumed {
        Some(s) => (s.next_generation, s.slot_steps, Some(s.ledger)),
        None => (0, Vec::new(), None),
    };
    let remote_slots = cfg.ipc.remote_slots();
    let slots = Slots::new(
        settings.max_actors,
        remote_slots.clone(),
        next_generation,
        &slot_steps,
    );
    let switches_at_start = context_switches();
    let local = if cfg.ipc.actors == 0 {
        format!(
            "waiting for actors to join it by hand (slots {} to {})",
            remote_slots.end,
            settings.max_actors - 1
        )
    } else {
        format!("starting {} actors", cfg.ipc.actors)
    };
    let listening = remote.as_ref().map_or_else(String::new, |r| {
        let tls = if cfg.ipc.tls().is_some() {
            " --tls-ca CA --tls-cert CERT --tls-key KEY"
        } else {
            ""
        };
        let (connect, others) = reach::connect_endpoint(r.endpoint());
        let which = if connect == r.endpoint() && others.is_empty() {
            String::new()
        } else if others.is_empty() {
            " (this host's address; give another name of it if the actors' hosts reach it by one)".to_string()
        } else {
            let others: Vec<String> = others.iter().map(ToString::to_string).collect();
            format!(
                " (one of this host's addresses; its others: {}: give the one the actors' hosts reach)",
                others.join(", ")
            )
        };
        let secret = secret_path(cfg, dir);
        let secret = std::fs::canonicalize(&secret).unwrap_or(secret);
        format!(
            "; listening on {} for {} remote actors: actor --connect {connect}{tls} --run-secret-file {} --run {run_id} --index {} to {}{which}",
            r.endpoint(),
            remote_slots.len(),
            secret.display(),
            remote_slots.start,
            remote_slots.end - 1
        )
    });
    session.announce(format!("learner: run id {run_id}; {local}{listening}"));
    if let Some(r) = &remote
        && dqn_wire::remote::exposed_in_clear(r.endpoint())
    {
        session.println(format!(
            "learner: warning: {} is plain TCP beyond loopback: remote actors' messages are authenticated by the run secret but anyone on the network can read them and the weights; listen on quic/HOST:PORT with --tls-ca, --tls-cert and --tls-key to encrypt them",
            r.endpoint()
        ));
    }
    let mut runner = Runner {
        ledger: Ledger::new(settings.max_actors, ledger_state),
        flow: FlowControl::new(),
        slots,
        actors: Actors::default(),
        spawner: Spawner {
            bin,
            run_id,
            dir: dir.path().to_path_buf(),
            restarts: vec![0; cfg.ipc.actors],
        },
        expected: Expected {
            batch_size: cfg.ipc.actor_batch,
            num_params,
            env: cfg.hyper.env,
        },
        stall_timeout: Duration::from_secs_f64(cfg.ipc.stall_timeout),
        lease: Duration::from_secs_f64(cfg.ipc.lease),
        last_liveness: Instant::now(),
        last_peers: Instant::now(),
        last_refresh: Instant::now(),
        remote_weights: RemoteWeights {
            sent: 0,
            acked: 0,
            at: Instant::now(),
        },
        last_logged: Instant::now(),
        starved_since: None,
        waiting: None,
        producers: std::thread::available_parallelism().map_or(1, |n| n.get()) * 2,
        link,
        remote,
        session,
    };
    if cfg.ipc.wait_for_actors > 0 {
        runner.session.hold_clock();
        runner.waiting = Some(Instant::now());
    }
    runner.broadcast(false)?;
    runner.publish_credits()?;
    // A signal that came before the actors would start leaves them unstarted.
    if runner.session.interruption().is_none() {
        for i in 0..cfg.ipc.actors {
            runner.spawn(i)?;
        }
    }
    let outcome = runner.train_loop();
    // The transport's last figures, while the actors still own their slots.
    let logged = runner.session.log_scalars(&runner.ledger.live_scalars());

    // Stop the actors whatever happened, and keep counting what they still send.
    let stop = runner.stop_actors();
    let mut actors = std::mem::take(&mut runner.actors);
    let stopping = Instant::now();
    let problems = actors.finish(STOP_TIMEOUT, || runner.drain());
    runner.drain();
    runner.await_joined_by_hand(STOP_TIMEOUT.saturating_sub(stopping.elapsed()));
    if let Some(remote) = runner.remote.take() {
        runner.ledger.remote = Some(remote.refusals());
        // Remote actors still there see the learner's token go at once; a failed close
        // loses nothing (they see it go by the lease) and does not fail the run.
        if let Err(e) = remote.close() {
            runner
                .session
                .println(format!("learner: closing the Zenoh session: {e}"));
        }
    }
    let reason = outcome?;
    logged?;
    let engine = runner.state();
    let Runner {
        session,
        mut ledger,
        ..
    } = runner;
    ledger.work.context_switches = context_switches().saturating_sub(switches_at_start);
    ledger.end_unfinished();
    let metrics = session.finish(reason, engine)?;
    stop?;
    for p in &problems {
        dqn_os::errln!("learner: {p}");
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

/// How an owner joined by hand over `via` is found gone.
fn gone_how(via: Transport) -> &'static str {
    match via {
        Transport::Iceoryx2 => "its process is gone (iceoryx2 node dead)",
        Transport::Zenoh => {
            "its Zenoh liveliness token disappeared (process gone, host down, or link cut past the lease)"
        }
    }
}

/// What a checkpoint keeps of the ipc engine.
fn engine_state(slots: &Slots, ledger: &Ledger) -> EngineState {
    EngineState::Ipc(IpcState {
        next_generation: slots.next_generation(),
        slot_steps: slots.steps(),
        ledger: ledger.state(),
    })
}

/// Starts actor processes: their binary, run id, logs, and each slot's restarts.
struct Spawner {
    bin: PathBuf,
    run_id: String,
    dir: PathBuf,
    restarts: Vec<u32>,
}

impl Spawner {
    /// The stderr log of an actor incarnation in the run directory: `actor-<i>.log` for
    /// a slot's first process of this learner, `actor-<i>.gen<g>.log` for a respawn. A
    /// resumed run appends to the logs of the run before (see `launcher::open_log`).
    fn log(&self, index: usize, generation: u32) -> PathBuf {
        let name = if self.restarts.get(index).copied().unwrap_or(0) == 0 {
            format!("actor-{index}.log")
        } else {
            format!("actor-{index}.gen{generation}.log")
        };
        self.dir.join(name)
    }
}

/// Weights to remote actors are clocked by what they acknowledge: a new version goes out
/// once a remote actor's batch says it acted with the last one sent (or after
/// [`REMOTE_WEIGHTS_AFTER`]), so a slow link carries one weights message at a time, not a
/// queue of stale ones in front of the credits (a 50 Mbit/s link saw 200 ms credit round
/// trips behind queued weights).
#[derive(Debug, Clone, Copy)]
struct RemoteWeights {
    /// The version last sent.
    sent: u64,
    /// The newest version a remote actor's batch was acted with.
    acked: u64,
    /// When the last was sent.
    at: Instant,
}

/// The learner's side of a running ipc session.
struct Runner<'a> {
    session: Session<'a>,
    link: LearnerLink,
    /// The Zenoh session for remote actors, with `listen`.
    remote: Option<RemoteLearnerLink>,
    actors: Actors,
    ledger: Ledger,
    flow: FlowControl,
    slots: Slots,
    spawner: Spawner,
    expected: Expected,
    stall_timeout: Duration,
    /// The learner's own lease, which it holds every remote owner to: one it waits on
    /// that sends nothing for this long is gone, whatever lease its session asked for.
    lease: Duration,
    last_liveness: Instant,
    last_peers: Instant,
    /// When the remote actors last got the credits again.
    last_refresh: Instant,
    /// Weights to remote actors, clocked by their acknowledgements.
    remote_weights: RemoteWeights,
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
}

impl Runner<'_> {
    /// What a checkpoint keeps of this engine.
    fn state(&self) -> EngineState {
        engine_state(&self.slots, &self.ledger)
    }

    /// Publishes the credits and slot ownership on both transports, and wakes the local
    /// actors of the slots that changed; the grants' times are kept for round trips.
    fn publish_credits(&mut self) -> Result<(), RunError> {
        let credits = self.slots.credits(self.flow.granted());
        self.ledger.work.credits_published += 1;
        let now = monotonic_ns();
        let ledger = &mut self.ledger;
        let changed = self
            .flow
            .take_changed()
            .inspect(|&s| ledger.granted(s, credits.granted[s], now));
        self.link.grant(&credits, changed)?;
        if let Some(remote) = &mut self.remote {
            remote.grant(&credits)?;
        }
        Ok(())
    }

    /// Publishes the online network's weights (or the stop order) on both transports;
    /// returns the version.
    fn broadcast(&mut self, stop: bool) -> Result<u64, RunError> {
        let agent = self.session.agent();
        let params = agent.online().params();
        let h = self.link.publish(params, agent.updates(), stop)?;
        if let Some(remote) = &mut self.remote {
            remote.stage(&h, params);
        }
        if stop || self.remote_weights.acked >= self.remote_weights.sent {
            self.send_remote_weights()?;
        }
        // The initial weights' round trip would time the actors' start-up, not the
        // pipeline: only trained weights are timed.
        if h.updates > 0 {
            self.ledger.weights_published(h.version, h.publish_time_ns);
        }
        Ok(h.version)
    }

    /// Publishes the staged weights to remote actors, if any wait.
    fn send_remote_weights(&mut self) -> Result<(), RunError> {
        if let Some(remote) = &mut self.remote
            && let Some(version) = remote.send_weights()?
        {
            self.remote_weights.sent = version;
            self.remote_weights.at = Instant::now();
        }
        Ok(())
    }

    /// Tells every actor to finish: the stop order in the credits (which wakes them all)
    /// and in the weights.
    fn stop_actors(&mut self) -> Result<u64, RunError> {
        let credits = self.stop_credits();
        self.link.grant(&credits, [])?;
        if let Some(remote) = &mut self.remote {
            remote.grant(&credits)?;
        }
        self.broadcast(true)
    }

    /// The stop order, with the slots' owners as they are now.
    fn stop_credits(&self) -> Credits {
        let mut credits = self.slots.credits(self.flow.granted());
        credits.stop = 1;
        credits
    }

    /// Starts an actor in slot `index`, with a generation reserved for it.
    fn spawn(&mut self, index: usize) -> Result<(), RunError> {
        let cfg = self.session.config();
        let generation = self.slots.reserve(index);
        let args = ActorArgs {
            run: self.spawner.run_id.clone(),
            index: index as u32,
            generation,
            env: cfg.hyper.env,
            schedule: cfg.ipc.schedule_of(index, cfg.hyper.schedule),
            seed: cfg.hyper.seed,
            batch_size: cfg.ipc.actor_batch,
            hidden: cfg.hyper.hidden.clone(),
            envs: cfg.ipc.envs_per_actor,
        };
        let log = self.spawner.log(index, generation);
        self.actors.spawn(&self.spawner.bin, &args, &log)?;
        Ok(())
    }

    /// Receives, stores and trains until a budget, a solve (with `until_solved`), the
    /// time limit, divergence or a signal ends the run, or every actor is gone (an error).
    fn train_loop(&mut self) -> Result<StopReason, RunError> {
        let ipc = &self.session.config().ipc;
        let mut last_data = Instant::now();
        loop {
            if let Some(reason) = self.session.exhausted() {
                return Ok(reason);
            }
            self.check_wait()?;
            let mut progressed = false;
            // Receive, unless the learner is too far behind its updates (then actors'
            // stall clocks stop: it is the learner that does not take their batches).
            if self.session.owed() <= ipc.rate_error_buffer {
                for _ in 0..INGEST_ROUND {
                    if !self.store_next()? {
                        break;
                    }
                    progressed = true;
                }
            } else {
                self.restart_stall_clocks();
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
                    self.broadcast(false)?;
                    self.ledger.work.weights_published += 1;
                }
            }
            let (slots, ledger) = (&self.slots, &self.ledger);
            if let Some(reason) = self.session.due(&|| engine_state(slots, ledger))? {
                return Ok(reason);
            }
            if self.last_logged.elapsed() >= LOG_EVERY {
                self.last_logged = Instant::now();
                self.session.log_scalars(&self.ledger.live_scalars())?;
            }
            if progressed {
                last_data = Instant::now();
                self.starved_since = None;
            } else {
                let wait = self.grant_when_starved()?;
                self.link.wait_for_data(wait)?;
                self.ledger.work.idle_waits += 1;
            }
            self.look_at_peers()?;
            if progressed {
                continue;
            }
            // With no actor of its own, the learner waits for actors joined by hand (until
            // a budget or a signal ends the run).
            let no_actor = self.actors.running() == 0 && self.slots.owned().next().is_none();
            if ipc.actors > 0 && no_actor && last_data.elapsed().as_secs_f64() > NO_DATA_SECS {
                return Err(ActorsError::AllGone {
                    actors: ipc.actors,
                    secs: NO_DATA_SECS,
                    env_steps: self.session.env_steps(),
                }
                .into());
            }
        }
    }

    /// Starts the run's clock once `--wait-for-actors` actors hold a slot; fails when
    /// they do not within `--wait-timeout`.
    fn check_wait(&mut self) -> Result<(), RunError> {
        let Some(since) = self.waiting else {
            return Ok(());
        };
        let ipc = &self.session.config().ipc;
        let (wanted, timeout) = (ipc.wait_for_actors, ipc.wait_timeout);
        let joined = self.slots.owned().count();
        let waited = since.elapsed().as_secs_f64();
        if joined >= wanted {
            self.waiting = None;
            self.session.release_clock();
            self.session.announce(format!(
                "learner: {joined} actors hold a slot after {waited:.1} s of waiting; the run's clock starts"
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

    /// Grants credits just in time: while training-bound, one batch at a time and only
    /// when the owed updates are nearly done; otherwise a window to twice as many owners
    /// as there are cores (more producing at once only queue their batches: by Little's
    /// law every batch in flight adds to the transit of all).
    fn grant_credits(&mut self) -> Result<(), RunError> {
        let ipc = &self.session.config().ipc;
        let want = if !self.session.training_bound() {
            ipc.credit_window * self.flow.owners().min(self.producers) as u64
        } else if self.session.owed() <= ipc.credit_lead {
            1
        } else {
            0
        };
        if self.flow.top_up(want, ipc.credit_window) {
            self.publish_credits()?;
        }
        Ok(())
    }

    /// Grants one more batch, to an owner that holds no credit, when the learner has been
    /// training-bound with nothing to train for [`STARVED_GRANT_AFTER`] (credits are
    /// work-conserving: round-robin turns give every owner its share, and no owner's
    /// slowness idles the learner); returns how long to wait for data.
    fn grant_when_starved(&mut self) -> Result<Duration, RunError> {
        if !self.session.training_bound() || self.session.owed() > 0 {
            self.starved_since = None;
            return Ok(IDLE_WAIT);
        }
        let since = *self.starved_since.get_or_insert_with(Instant::now);
        let waited = since.elapsed();
        if waited < STARVED_GRANT_AFTER {
            return Ok(STARVED_GRANT_AFTER - waited);
        }
        self.starved_since = Some(Instant::now());
        let want = (self.flow.in_flight() + 1).min(self.flow.owners() as u64);
        if self.flow.top_up(want, 1) {
            self.ledger.work.starved_grants += 1;
            self.publish_credits()?;
        }
        Ok(STARVED_GRANT_AFTER)
    }

    /// Takes the next queued message, local first, if any; returns whether there was
    /// one.
    fn store_next(&mut self) -> Result<bool, RunError> {
        if let Some(batch) = self.link.receive()? {
            self.store(&batch, Transport::Iceoryx2)?;
            return Ok(true);
        }
        match self.remote.as_ref().and_then(RemoteLearnerLink::receive) {
            Some(RemoteMessage::Batch(batch)) => self.store(&batch, Transport::Zenoh)?,
            Some(RemoteMessage::Malformed(e)) => self.ledger.malformed(&e),
            Some(RemoteMessage::UnauthenticatedClaim(h)) => self.refuse_unauthenticated(&h)?,
            None => return Ok(false),
        }
        Ok(true)
    }

    /// Answers a claim without the run secret's tag with a refusal, so that its sender
    /// learns why (nothing else in it is used, and no slot changes hands).
    fn refuse_unauthenticated(&mut self, h: &BatchHeader) -> Result<(), RunError> {
        self.ledger.claim_refused();
        self.slots
            .refuse(h.actor as usize, h.node_id(), dqn_wire::Refusal::Secret);
        self.session.println(format!(
            "learner: refused a claim of actor slot {} without the run secret's tag",
            h.actor
        ));
        self.publish_credits()
    }

    /// True for a remote owner's batch beyond the credit it was granted (counted): a
    /// peer that does not keep to its credit gets nothing stored.
    fn beyond_credit(&mut self, h: &BatchHeader, via: Transport) -> bool {
        let beyond = via == Transport::Zenoh
            && h.kind() == Some(Kind::Data)
            && h.seq >= self.flow.granted()[h.actor as usize];
        if beyond {
            self.ledger.over_credit();
        }
        beyond
    }

    /// Uses one message that came by `via`. A message whose header does not hold, or
    /// that does not come from its slot's owner by the slot's transport, is counted and
    /// dropped; invalid transitions (non-finite, bad action) are counted and never stored,
    /// and transitions past the budget are counted as discarded.
    fn store(&mut self, batch: &impl Incoming, via: Transport) -> Result<(), RunError> {
        let h = *batch.header();
        if self.ledger.admit(&h, batch.transitions().len()) != Admission::Accepted {
            return Ok(());
        }
        let remote = via == Transport::Zenoh;
        match h.kind() {
            Some(Kind::Claim) => self.on_claim(&h, via)?,
            Some(Kind::Data) if self.slots.is_owner(&h, remote) => {
                if !self.beyond_credit(&h, via) && !self.ledger.replayed(&h) {
                    self.on_data(&h, batch.transitions(), via)?;
                }
            }
            Some(Kind::Last) if self.slots.is_owner(&h, remote) => self.on_last(&h, via)?,
            _ => self.ledger.unclaimed(),
        }
        Ok(())
    }

    /// Answers a claim that came by `via` in the credits message.
    fn on_claim(&mut self, h: &BatchHeader, via: Transport) -> Result<(), RunError> {
        let slot = h.actor as usize;
        let mut live_nodes = None;
        let (link, remote) = (&self.link, self.remote.as_ref());
        let mut alive = |node: u128| match remote {
            Some(r) if via == Transport::Zenoh => !r.is_gone(node),
            _ => live_nodes
                .get_or_insert_with(|| link.live_nodes().unwrap_or_default())
                .contains(&node),
        };
        match self
            .slots
            .decide(h, self.expected, via == Transport::Zenoh, &mut alive)
        {
            Decision::Accept {
                generation,
                displaced,
            } => {
                if let Some(old) = displaced {
                    self.lose(slot, old.generation, gone_how(via));
                }
                self.ledger.claimed(h.actor, generation, h.node_id(), via);
                self.flow.own(slot);
            }
            Decision::Refuse(why) => {
                self.ledger.claim_refused();
                self.flow.touch(slot);
                self.session.println(format!(
                    "learner: refused a claim of actor slot {slot} ({why:?})"
                ));
            }
        }
        self.publish_credits()
    }

    /// Stores the transitions of an owner's batch.
    fn on_data(
        &mut self,
        h: &BatchHeader,
        transitions: &[dqn_wire::Transition],
        via: Transport,
    ) -> Result<(), RunError> {
        let slot = h.actor as usize;
        self.ledger
            .record(h, monotonic_ns(), self.link.version(), via);
        if via == Transport::Zenoh {
            // A remote actor acted with the weights sent last: the next may go.
            let w = &mut self.remote_weights;
            w.acked = w.acked.max(h.policy_version);
            if w.acked >= w.sent {
                self.send_remote_weights()?;
            }
        }
        self.flow
            .note_used(slot, self.ledger.used(h.actor, h.generation));
        self.slots.progress(slot, h.env_steps);
        if let Some(o) = self.slots.owner_mut(slot) {
            o.waiting_since = None;
        }
        let env = self.session.config().hyper.env.spec();
        let (session, ledger) = (&mut self.session, &mut self.ledger);
        let stats = ledger.actor(h.actor, h.generation);
        let lanes = h.lane_count() as usize;
        if stats.running.len() < lanes {
            stats.running.resize(lanes, (0.0, 0));
        }
        for (i, t) in transitions.iter().enumerate() {
            if session.exhausted().is_some() || session.interruption().is_some() {
                stats.transitions_discarded += 1;
                continue;
            }
            if !t.is_valid(&env) {
                stats.transitions_rejected_by_learner += 1;
                continue;
            }
            session.insert(t);
            stats.transitions_stored += 1;
            let lane = &mut stats.running[i % lanes];
            lane.0 += f64::from(t.reward);
            lane.1 += 1;
            if t.episode_end() {
                let (ret, length) = std::mem::take(lane);
                session.episode(Episode { ret, length }, h.epsilon)?;
            }
        }
        Ok(())
    }

    /// An owner's final message: it sent everything and leaves; its slot is free again.
    fn on_last(&mut self, h: &BatchHeader, via: Transport) -> Result<(), RunError> {
        let slot = h.actor as usize;
        self.ledger
            .record(h, monotonic_ns(), self.link.version(), via);
        let used = self.ledger.used(h.actor, h.generation);
        self.slots.free(slot);
        self.flow.release(slot, used);
        self.publish_credits()
    }

    /// Takes in what is still queued on both transports after the stop order; nothing
    /// more is stored.
    fn drain(&mut self) {
        loop {
            let mut any = false;
            if let Ok(Some(batch)) = self.link.receive() {
                self.drain_one(&batch, Transport::Iceoryx2);
                any = true;
            }
            match self.remote.as_ref().and_then(RemoteLearnerLink::receive) {
                Some(RemoteMessage::Batch(batch)) => {
                    self.drain_one(&batch, Transport::Zenoh);
                    any = true;
                }
                Some(RemoteMessage::Malformed(e)) => {
                    self.ledger.malformed(&e);
                    any = true;
                }
                Some(RemoteMessage::UnauthenticatedClaim(_)) => {
                    self.ledger.claim_refused();
                    any = true;
                }
                None => {}
            }
            if !any {
                return;
            }
        }
    }

    /// Accounts for one message after the stop order: counted, freed on a last message.
    fn drain_one(&mut self, batch: &impl Incoming, via: Transport) {
        let h = *batch.header();
        if self.ledger.admit(&h, batch.transitions().len()) != Admission::Accepted {
            return;
        }
        if !self.slots.is_owner(&h, via == Transport::Zenoh) {
            self.ledger.unclaimed();
            return;
        }
        if self.beyond_credit(&h, via) || (h.kind() == Some(Kind::Data) && self.ledger.replayed(&h))
        {
            return;
        }
        self.ledger
            .record(&h, monotonic_ns(), self.link.version(), via);
        match h.kind() {
            Some(Kind::Data) => {
                self.ledger
                    .actor(h.actor, h.generation)
                    .transitions_discarded += u64::from(h.count);
            }
            Some(Kind::Last) => {
                self.slots.free(h.actor as usize);
                if via == Transport::Zenoh {
                    self.confirm_last_message();
                }
            }
            _ => {}
        }
    }

    /// Shows remote actors their freed slots: one waits for this before it closes its
    /// session (closing a QUIC link drops what it has not delivered). Credits lost under
    /// congestion go again with the next refresh.
    fn confirm_last_message(&mut self) {
        let credits = self.stop_credits();
        if let Some(remote) = &mut self.remote {
            let _ = remote.grant(&credits);
        }
    }

    /// The owners joined by hand (local or remote) that are gone: a local one whose
    /// iceoryx2 node died, a remote one whose liveliness token disappeared at least
    /// [`REMOTE_GONE_AFTER`] ago.
    fn gone_by_hand(&self) -> Result<Vec<(usize, slots::Owner)>, RunError> {
        let by_hand: Vec<_> = self
            .slots
            .owned()
            .filter(|(slot, o)| !self.actors.has(*slot, o.generation))
            .collect();
        let mut alive = None;
        let mut gone = Vec::new();
        for (slot, o) in by_hand {
            let dead = if self.slots.is_remote(slot) {
                self.remote
                    .as_ref()
                    .and_then(|r| r.gone_for(o.node))
                    .is_some_and(|d| d >= REMOTE_GONE_AFTER)
            } else {
                if alive.is_none() {
                    alive = Some(self.link.live_nodes()?);
                }
                alive.as_ref().is_some_and(|a| !a.contains(&o.node))
            };
            if dead {
                gone.push((slot, o));
            }
        }
        Ok(gone)
    }

    /// After the stop order, takes in what the owners still send (actors joined by hand
    /// are no children to wait for) until each has sent its last message or its node is
    /// dead, or `timeout` passes: their last batches are counted, not lost unseen.
    fn await_joined_by_hand(&mut self, timeout: Duration) {
        let start = Instant::now();
        let mut looked = start;
        while start.elapsed() < timeout && self.slots.owned().next().is_some() {
            if let Some(remote) = &self.remote
                && self.last_refresh.elapsed() >= REMOTE_CREDITS_EVERY
            {
                // The stop order again, for a remote actor whose copy was dropped.
                self.last_refresh = Instant::now();
                let _ = remote.refresh();
            }
            if self.link.wait_for_data(Duration::from_millis(2)).is_err() {
                break;
            }
            // Everything queued first: an actor sends its last message and then exits, so
            // its token may vanish while that message still waits in the queue.
            self.drain();
            if looked.elapsed() >= LIVENESS_EVERY {
                looked = Instant::now();
                if let Ok(gone) = self.gone_by_hand() {
                    self.drain();
                    for (slot, _) in gone {
                        self.slots.free(slot);
                    }
                }
            }
        }
    }

    /// Ends incarnation `generation`'s ownership of `slot` (`how` it was lost): its
    /// credit is revoked and the slot freed.
    fn lose(&mut self, slot: usize, generation: u32, how: &str) {
        self.ledger
            .crashed(slot as u32, generation, how.to_string());
        if self
            .slots
            .owner(slot)
            .is_some_and(|o| o.generation == generation)
        {
            let used = self.ledger.used(slot as u32, generation);
            self.flow.release(slot, used);
            self.slots.free(slot);
        }
    }

    /// The learner is not receiving: nobody is waited on.
    fn restart_stall_clocks(&mut self) {
        let owned: Vec<usize> = self.slots.owned().map(|(s, _)| s).collect();
        for slot in owned {
            if let Some(o) = self.slots.owner_mut(slot) {
                o.waiting_since = None;
            }
        }
    }

    /// Declares stalled every owner that has held credit for the stall timeout without
    /// delivering: revoked, freed, and (if spawned) killed, to be respawned on reaping.
    fn detect_stalls(&mut self) -> Result<(), RunError> {
        let now = Instant::now();
        let owned: Vec<_> = self.slots.owned().collect();
        let mut changed = false;
        for (slot, o) in owned {
            let used = self.ledger.used(slot as u32, o.generation);
            self.flow.note_used(slot, used);
            if self.flow.outstanding(slot) == 0 {
                if let Some(o) = self.slots.owner_mut(slot) {
                    o.waiting_since = None;
                }
                continue;
            }
            let since = o.waiting_since.unwrap_or(now);
            if let Some(owner) = self.slots.owner_mut(slot) {
                owner.waiting_since = Some(since);
            }
            let remote = self.slots.is_remote(slot);
            let limit = if remote {
                self.stall_timeout.min(self.lease)
            } else {
                self.stall_timeout
            };
            if now.duration_since(since) < limit {
                continue;
            }
            let how = if remote && limit == self.lease {
                format!(
                    "past the learner's {:.1} s lease: held credit and sent nothing for that long",
                    limit.as_secs_f64()
                )
            } else {
                format!(
                    "stalled: held credit and delivered nothing for {:.1} s",
                    limit.as_secs_f64()
                )
            };
            self.ledger.stalled(slot as u32, o.generation, how.clone());
            self.flow.release(slot, used);
            self.slots.free(slot);
            if self.actors.has(slot, o.generation) {
                self.actors.kill(slot, o.generation);
            }
            self.session.println(format!(
                "learner: actor {slot} {how}; its credit goes to the others"
            ));
            changed = true;
        }
        if changed {
            self.publish_credits()?;
        }
        Ok(())
    }

    /// Looks at the actors at most every [`PEERS_EVERY`]: connects late joiners, reaps
    /// the dead, revokes the stalled and frees the slots of owners whose node died.
    fn look_at_peers(&mut self) -> Result<(), RunError> {
        if self.last_peers.elapsed() < PEERS_EVERY {
            return Ok(());
        }
        self.last_peers = Instant::now();
        self.link.connect_late_joiners()?;
        if let Some(remote) = &self.remote
            && self.last_refresh.elapsed() >= REMOTE_CREDITS_EVERY
        {
            self.last_refresh = Instant::now();
            remote.refresh()?;
        }
        if self
            .remote
            .as_ref()
            .is_some_and(RemoteLearnerLink::weights_unsent)
            && self.remote_weights.at.elapsed() >= REMOTE_WEIGHTS_AFTER
        {
            self.send_remote_weights()?;
        }
        self.handle_crashes()?;
        self.detect_stalls()?;
        self.detect_lost_owners()
    }

    /// Frees the slots of owners joined by hand whose iceoryx2 node died or whose Zenoh
    /// liveliness token disappeared (spawned actors are reaped as children), keeping the
    /// complete batches they sent before.
    fn detect_lost_owners(&mut self) -> Result<(), RunError> {
        if self.last_liveness.elapsed() < LIVENESS_EVERY {
            return Ok(());
        }
        self.last_liveness = Instant::now();
        let gone = self.gone_by_hand()?;
        let changed = !gone.is_empty();
        for (slot, o) in gone {
            while self.store_next()? {}
            let via = if self.slots.is_remote(slot) {
                Transport::Zenoh
            } else {
                Transport::Iceoryx2
            };
            self.lose(slot, o.generation, gone_how(via));
            self.session.println(format!(
                "learner: actor {slot} (joined by hand over {}) is gone; its slot is free",
                via.name()
            ));
        }
        if changed {
            self.link.cleanup_dead_nodes();
            self.publish_credits()?;
        }
        Ok(())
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
            self.lose(g.index, g.generation, &g.how);
            self.slots.unreserve(g.index, g.generation);
            if g.signal == Some(libc::SIGBUS) {
                return Err(ActorsError::BusError { index: g.index }.into());
            }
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
            self.ledger.respawned();
            self.spawn(g.index)?;
            self.session.println(format!(
                "learner: actor {} {}; cleaned {cleaned} dead iceoryx2 nodes, respawned it (restart {used} of {})",
                g.index, g.how, ipc.actor_restarts
            ));
        }
        self.publish_credits()
    }
}
