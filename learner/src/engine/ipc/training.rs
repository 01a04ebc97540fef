//! The training thread: the owed updates run beside the learner's receiving, so that a
//! batch that comes during an update is admitted, accounted and granted for at once,
//! not an update later. The session is shared behind a mutex that one side holds at a
//! time: this thread for a job of updates, the runner in between (it inserts what it
//! staged, evaluates and checkpoints). A job does every owed update: it ends when the
//! learner would wait for data anyway, so handing the session over costs no update.
//! At each weights broadcast the thread copies the weights out and wakes the runner,
//! which publishes them while the job goes on.

use crate::engine::error::RunError;
use crate::engine::session::Session;
use dqn_wire::Doorbell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, sync_channel};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::Scope;
use std::time::{Duration, Instant};

/// The session, whichever side had it last. A poisoned lock means the training thread
/// panicked; its scope raises that panic again, so the session is taken as it stands.
pub(super) fn lock<'m, 'a>(session: &'m Mutex<Session<'a>>) -> MutexGuard<'m, Session<'a>> {
    session.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A job of updates.
#[derive(Debug, Clone, Copy)]
pub(super) struct Job {
    /// Owed updates to do, at most.
    pub steps: u64,
    /// After this many updates of the job the runner is woken as well as at its end:
    /// then it grants the next batch's credit (0: only at the end).
    pub wake_after: u64,
}

/// The weights last copied out for publishing.
#[derive(Debug, Default)]
struct Weights {
    /// The online network's parameters (flat layout).
    params: Vec<f32>,
    /// Gradient steps they had taken.
    updates: u64,
    /// True until the runner has published them.
    fresh: bool,
}

/// The runner's handle on the training thread; the thread ends when it is dropped.
pub(super) struct TrainingThread {
    /// Jobs to the thread.
    jobs: SyncSender<Job>,
    /// Each job's outcome (updates done) back.
    done: Receiver<Result<u64, RunError>>,
    /// Updates done of the job in flight.
    progress: Arc<AtomicU64>,
    /// The weights to publish.
    weights: Arc<Mutex<Weights>>,
    /// The job in flight, while there is one (the thread holds the session).
    job: Option<Job>,
}

impl TrainingThread {
    /// Starts the thread in `scope`, training `session` of run `run` and copying its
    /// weights out every `weights_every` updates: it rings the run's data-ready event
    /// when weights or a job are done, so the runner sleeps on one event for data and
    /// for the trainer.
    pub fn spawn<'scope, 'env, 'a: 'env>(
        scope: &'scope Scope<'scope, 'env>,
        session: &'env Mutex<Session<'a>>,
        run: &str,
        weights_every: u64,
    ) -> Result<Self, RunError> {
        let (jobs, job_rx) = sync_channel::<Job>(1);
        let (done_tx, done) = sync_channel(1);
        let (ready_tx, ready_rx) = sync_channel(1);
        let progress = Arc::new(AtomicU64::new(0));
        let weights = Arc::new(Mutex::new(Weights::default()));
        let out = Outbox {
            progress: Arc::clone(&progress),
            weights: Arc::clone(&weights),
            weights_every,
        };
        let run = run.to_string();
        std::thread::Builder::new()
            .name("training".into())
            .spawn_scoped(scope, move || {
                let Some(bell) = Doorbell::open_reporting(&run, |r| {
                    let _ = ready_tx.send(r);
                }) else {
                    return;
                };
                while let Some(job) = next_job(&job_rx) {
                    let outcome = train(&mut lock(session), job, &out, &bell);
                    if done_tx.send(outcome).is_err() {
                        return;
                    }
                    bell.ring();
                }
            })
            .map_err(|e| RunError::TrainingThread(format!("could not be started: {e}")))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self {
                jobs,
                done,
                progress,
                weights,
                job: None,
            }),
            Ok(Err(e)) => Err(e.into()),
            Err(_) => Err(RunError::TrainingThread(
                "ended before it opened the data-ready event".into(),
            )),
        }
    }

    /// Hands the thread `job`; the session is the thread's until [`Self::finished`]
    /// returns the job's outcome.
    pub fn start(&mut self, job: Job) -> Result<(), RunError> {
        debug_assert!(self.job.is_none(), "one job at a time");
        self.progress.store(0, Ordering::Relaxed);
        self.jobs
            .send(job)
            .map_err(|_| RunError::TrainingThread("ended before its job".into()))?;
        self.job = Some(job);
        Ok(())
    }

    /// The outcome of the job in flight (updates done) once it is done; the session is
    /// the runner's again.
    pub fn finished(&mut self) -> Option<Result<u64, RunError>> {
        self.job?;
        let outcome = match self.done.try_recv() {
            Ok(outcome) => outcome,
            Err(TryRecvError::Empty) => return None,
            Err(TryRecvError::Disconnected) => Err(RunError::TrainingThread(
                "ended with a job in flight".into(),
            )),
        };
        self.job = None;
        Some(outcome)
    }

    /// Updates done so far of the job in flight.
    pub fn progress(&self) -> u64 {
        self.progress.load(Ordering::Relaxed)
    }

    /// Hands the weights copied out since the last call, if any, with their updates, to
    /// `publish`.
    pub fn take_weights<R>(&self, publish: impl FnOnce(&[f32], u64) -> R) -> Option<R> {
        let mut w = self.weights.lock().unwrap_or_else(PoisonError::into_inner);
        if !w.fresh {
            return None;
        }
        w.fresh = false;
        Some(publish(&w.params, w.updates))
    }
}

/// How long the thread waits for its next job awake before it sleeps: about the
/// runner's turn between two jobs, so that a job handed over at once starts at once
/// instead of after a wake-up (tens of microseconds on a virtual machine).
const AWAKE_FOR: Duration = Duration::from_micros(300);

/// The next job, waiting awake for [`AWAKE_FOR`] and then asleep; None once the runner
/// has dropped its handle.
fn next_job(jobs: &Receiver<Job>) -> Option<Job> {
    let since = Instant::now();
    while since.elapsed() < AWAKE_FOR {
        match jobs.try_recv() {
            Ok(job) => return Some(job),
            Err(TryRecvError::Disconnected) => return None,
            Err(TryRecvError::Empty) => std::hint::spin_loop(),
        }
    }
    jobs.recv().ok()
}

/// What the thread tells the runner during a job.
struct Outbox {
    /// Updates done of the job in flight.
    progress: Arc<AtomicU64>,
    /// The weights to publish.
    weights: Arc<Mutex<Weights>>,
    /// Updates between two weights broadcasts.
    weights_every: u64,
}

/// Does `job`'s updates of `session`, one at a time so that the runner knows how many
/// are left (its credits are granted by that), copying the weights out at each
/// broadcast and ringing `bell` then and at the job's wake-up mark; stops early at a
/// signal, the time budget, a skipped or a diverged step.
fn train(
    session: &mut Session<'_>,
    job: Job,
    out: &Outbox,
    bell: &Doorbell,
) -> Result<u64, RunError> {
    let mut done = 0;
    while done < job.steps {
        if done > 0 && session.interruption().is_some() {
            break;
        }
        if session.train(1)? == 0 {
            break;
        }
        done += 1;
        out.progress.store(done, Ordering::Relaxed);
        let agent = session.agent();
        let broadcast = agent.updates().is_multiple_of(out.weights_every);
        if broadcast {
            let mut w = out.weights.lock().unwrap_or_else(PoisonError::into_inner);
            w.params.clear();
            w.params.extend_from_slice(agent.online().params());
            w.updates = agent.updates();
            w.fresh = true;
        }
        if (broadcast || done == job.wake_after) && done < job.steps {
            bell.ring();
        }
    }
    Ok(done)
}
