//! Preparing an ipc run before anything is written: the actor binary, the run id and
//! secret, the run's iceoryx2 services (whose creation fails when another learner holds
//! the run id), the shared memory they need, the Zenoh listener, and the lines that tell
//! the user how actors join.

use super::reach;
use crate::config::TrainConfig;
use crate::engine::error::RunError;
use crate::engine::ipc::launcher::actor_binary;
use crate::rundir::RunDir;
use dqn_wire::remote::{ListenLimits, RunSecret};
use dqn_wire::{LearnerLink, RecordLayout, RemoteLearnerLink, Settings, StaleCleanup};
use std::ops::Range;
use std::path::PathBuf;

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
    pub(super) run_id: String,
    pub(super) bin: PathBuf,
    pub(super) link: LearnerLink,
    pub(super) remote: Option<RemoteLearnerLink>,
    pub(super) settings: Settings,
    pub(super) stale: StaleCleanup,
}

/// The file in the run directory that holds the run secret.
pub const SECRET_FILE: &str = "run-secret";

/// Where the run secret of `cfg` in `dir` is: its `run_secret_file`, or `run-secret`
/// in the run directory.
pub fn secret_path(cfg: &TrainConfig, dir: &RunDir) -> PathBuf {
    cfg.ipc
        .run_secret_file
        .clone()
        .unwrap_or_else(|| dir.path().join(SECRET_FILE))
}

/// The run secret of `cfg` in `dir`: the one its file holds, or, in the run directory,
/// a new one written there (mode 0600). The run directory's is kept for its later runs
/// (a resume, a rerun) so that actors given it stay admitted; deleting the file makes a
/// new one.
pub fn run_secret(cfg: &TrainConfig, dir: &RunDir) -> Result<RunSecret, RunError> {
    let path = secret_path(cfg, dir);
    if cfg.ipc.run_secret_file.is_some() || path.exists() {
        return Ok(RunSecret::read(&path)?);
    }
    let secret = RunSecret::generate()?;
    secret.write_new(&path)?;
    Ok(secret)
}

/// Refuses a run whose services would not fit in the shared memory free on this host.
fn check_shared_memory(cfg: &TrainConfig, settings: &Settings) -> Result<(), RunError> {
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
    pub fn new(cfg: &TrainConfig, dir: &RunDir) -> Result<Self, RunError> {
        let bin = actor_binary(cfg.ipc.actor_bin.as_deref())?;
        let run_id = cfg.ipc.run_id.clone().unwrap_or_else(default_run_id);
        let shape = cfg
            .hyper
            .net_shape()
            .map_err(crate::engine::agent::AgentError::from)?;
        let settings = Settings {
            max_actors: cfg.actor_slots(),
            queue_depth: cfg.ipc.queue_depth,
            num_params: shape.num_params(),
            env: cfg.hyper.env,
            layout: RecordLayout::new(shape.input())
                .map_err(crate::engine::agent::AgentError::from)?,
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
                    layout: settings.layout,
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

/// The line that tells of the stale resources of crashed runs this run cleaned, if any.
pub(super) fn stale_line(stale: &StaleCleanup) -> Option<String> {
    if stale.cleaned + stale.failed == 0 {
        return None;
    }
    let failed = if stale.failed > 0 {
        format!(
            "; {} could not be cleaned (they belong to another user, or iceoryx2's files under /tmp/iceoryx2 were changed by hand)",
            stale.failed
        )
    } else {
        String::new()
    };
    Some(format!(
        "removed the stale shared-memory resources of {} dead iceoryx2 nodes (a crashed earlier run){failed}",
        stale.cleaned
    ))
}

/// The run id line: the run id, the actors it starts or waits for, and (with `listen`)
/// the command line a remote actor joins with.
pub(super) fn run_id_line(
    cfg: &TrainConfig,
    dir: &RunDir,
    run_id: &str,
    remote: Option<&RemoteLearnerLink>,
    max_actors: usize,
    remote_slots: &Range<usize>,
) -> String {
    let local = if cfg.ipc.actors == 0 {
        format!(
            "waiting for actors to join it by hand (slots {} to {})",
            remote_slots.end,
            max_actors - 1
        )
    } else {
        format!("starting {} actors", cfg.ipc.actors)
    };
    let listening = remote.map_or_else(String::new, |r| {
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
    format!("run id {run_id}; {local}{listening}")
}

/// The warning for an endpoint that carries remote actors' messages in the clear beyond
/// loopback, if it does.
pub(super) fn clear_text_warning(remote: Option<&RemoteLearnerLink>) -> Option<String> {
    let r = remote?;
    dqn_wire::remote::exposed_in_clear(r.endpoint()).then(|| {
        format!(
            "{} is plain TCP beyond loopback: remote actors' messages are authenticated by the run secret but anyone on the network can read them and the weights; listen on quic/HOST:PORT with --tls-ca, --tls-cert and --tls-key to encrypt them",
            r.endpoint()
        )
    })
}
