//! The learner's end of the wire: it creates the run's services and holds their
//! learner-side ports.

use super::error::{WireError, io};
use super::messages::{BatchHeader, Credits, CreditsHeader, LAYOUT_VERSION, WeightsHeader};
use super::services::{Ipc, Settings, credits, events, transitions, weights};
use super::transport::Incoming;
use dqn_os::clock::monotonic_ns;
use iceoryx2::node::{Node, NodeState, NodeView};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use std::collections::HashSet;
use std::time::Duration;

/// One received batch, still in shared memory.
pub type BatchSample = Sample<Ipc, [f32], BatchHeader>;

impl Incoming for BatchSample {
    fn header(&self) -> &BatchHeader {
        self.user_header()
    }

    fn words(&self) -> &[f32] {
        self.payload()
    }
}

/// Wakes the learner's sleep on local data from another thread (the remote transport's,
/// when a remote batch arrives): a helper thread with its own iceoryx2 node notifies the
/// data-ready event, so the learner sleeps on one event for both transports.
#[derive(Debug, Clone)]
pub struct Waker {
    tx: crossbeam::channel::Sender<()>,
}

impl Waker {
    /// Asks for one wake-up (wake-ups asked for while one is pending merge into it).
    pub fn wake(&self) {
        let _ = self.tx.try_send(());
    }
}

/// The shared memory of dead iceoryx2 nodes (a crashed earlier run) found and removed
/// when the learner's node was created.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StaleCleanup {
    /// Dead nodes whose resources were removed.
    pub cleaned: u64,
    /// Dead nodes whose resources could not be removed (e.g. another user's).
    pub failed: u64,
}

/// The learner's ports of one run.
pub struct LearnerLink {
    batches: transitions::Receiver,
    weights: weights::Sender,
    data_ready: Listener<Ipc>,
    credits: credits::Sender,
    /// One per actor slot.
    credits_ready: Vec<Notifier<Ipc>>,
    _transitions: transitions::Service,
    node: Node<Ipc>,
    env: dqn_env::EnvId,
    version: u64,
}

impl std::fmt::Debug for LearnerLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearnerLink")
            .field("version", &self.version)
            .finish()
    }
}

impl LearnerLink {
    /// Creates the services of run `run`. Fails with [`WireError::Create`] when they
    /// already exist: another learner runs with the same run id. The process's own
    /// signal handler is left in place (iceoryx2's is disabled).
    pub fn create(run: &str, settings: &Settings) -> Result<(Self, StaleCleanup), WireError> {
        super::validate_run_id(run)?;
        // Dead nodes are cleaned below, explicitly, so that the count can be reported.
        let mut config = iceoryx2::config::Config::global_config().clone();
        config.global.node.cleanup_dead_nodes_on_creation = false;
        let node = NodeBuilder::new()
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(super::error::node_failure)?;
        let stale = node.try_cleanup_dead_nodes();
        let stale = StaleCleanup {
            cleaned: stale.cleanups,
            failed: stale.failed_cleanups,
        };
        let t_service = transitions::create(&node, run, settings)?;
        let w_service = weights::create(&node, run, settings)?;
        let data = events::create_data_ready(&node, run, settings)?;
        let c_service = credits::create(&node, run, settings)?;
        let c_ready = (0..settings.max_actors)
            .map(|slot| events::create_credits_ready(&node, run, slot))
            .collect::<Result<Vec<_>, _>>()?;
        let link = Self {
            batches: transitions::subscriber(&t_service, settings.queue_depth)?,
            weights: weights::publisher(&w_service, settings.num_params)?,
            data_ready: events::listener(&data, "data-ready")?,
            credits: credits::publisher(&c_service, settings.max_actors)?,
            credits_ready: c_ready
                .iter()
                .map(|e| events::notifier(e, "credits-ready"))
                .collect::<Result<_, _>>()?,
            _transitions: t_service,
            node,
            env: settings.env,
            version: 0,
        };
        Ok((link, stale))
    }

    /// The next batch, if one is queued.
    #[inline]
    pub fn receive(&self) -> Result<Option<BatchSample>, WireError> {
        self.batches
            .receive()
            .map_err(io("transitions", "receiving"))
    }

    /// Version of the last weights published (0: none yet).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Publishes `params` as the next weights version (or a stop order); it wakes nobody:
    /// an actor takes the newest weights when it starts a batch. Returns the header sent
    /// (the remote transport sends the same).
    pub fn publish(
        &mut self,
        params: &[f32],
        updates: u64,
        stop: bool,
    ) -> Result<WeightsHeader, WireError> {
        self.version += 1;
        let sample = self
            .weights
            .loan_slice_uninit(params.len())
            .map_err(io("weights", "loaning"))?;
        let mut sample = sample.write_from_slice(params);
        let header = WeightsHeader {
            layout: LAYOUT_VERSION,
            stop: u32::from(stop),
            learner_pid: std::process::id(),
            env: self.env.code(),
            obs_dim: self.env.spec().obs_dim as u32,
            num_actions: self.env.spec().num_actions as u32,
            version: self.version,
            updates,
            publish_time_ns: monotonic_ns(),
        };
        *sample.user_header_mut() = header;
        sample.send().map_err(io("weights", "sending"))?;
        Ok(header)
    }

    /// Publishes the slots' credits, ownership and the stop order, and wakes the actors
    /// of `wake` (all of them for a stop order).
    pub fn grant(
        &self,
        credits: &Credits,
        wake: impl IntoIterator<Item = usize>,
    ) -> Result<(), WireError> {
        let header = CreditsHeader {
            layout: LAYOUT_VERSION,
            learner_pid: std::process::id(),
            slots: credits.slots.len() as u32,
            ..credits.header
        };
        let sample = self
            .credits
            .loan_slice_uninit(credits.slots.len())
            .map_err(io("credits", "loaning"))?;
        let mut sample = sample.write_from_slice(&credits.slots);
        *sample.user_header_mut() = header;
        sample.send().map_err(io("credits", "sending"))?;
        if header.stop != 0 {
            return self.wake(0..self.credits_ready.len());
        }
        self.wake(wake)
    }

    fn wake(&self, slots: impl IntoIterator<Item = usize>) -> Result<(), WireError> {
        for slot in slots {
            if let Some(n) = self.credits_ready.get(slot) {
                n.notify().map_err(io("credits-ready", "notifying"))?;
            }
        }
        Ok(())
    }

    /// Delivers the latest weights and credits to actors that joined since the last send.
    pub fn connect_late_joiners(&self) -> Result<(), WireError> {
        self.weights
            .update_connections()
            .map_err(io("weights", "connecting late joiners"))?;
        self.credits
            .update_connections()
            .map_err(io("credits", "connecting late joiners"))
    }

    /// Sleeps until an actor signals new data or `timeout` passes, then clears the
    /// signals. A signal delivered to this process may cut the sleep short; the caller
    /// checks its own flag.
    pub fn wait_for_data(&self, timeout: Duration) -> Result<(), WireError> {
        match self.data_ready.timed_wait(|_| {}, timeout) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(io("data-ready", "waiting")(e)),
        }
    }

    /// The node ids of the iceoryx2 nodes that are alive on this host: a claimant whose
    /// node is not among them has died, whatever its pid says now.
    pub fn live_nodes(&self) -> Result<HashSet<u128>, WireError> {
        let mut alive = HashSet::new();
        Node::<Ipc>::list(self.node.config(), |state| {
            if let NodeState::Alive(view) = &state {
                alive.insert(view.id().value());
            }
            CallbackProgression::Continue
        })
        .map_err(io("nodes", "listing"))?;
        Ok(alive)
    }

    /// Removes the resources (ports, queues) of dead iceoryx2 nodes, e.g. a killed
    /// actor's, so that their slots can be reused; returns how many nodes were cleaned.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }

    /// A [`Waker`] for the data-ready event of run `run`; its thread ends when the last
    /// clone of the waker is dropped.
    pub fn waker(&self, run: &str) -> Result<Waker, WireError> {
        let (tx, rx) = crossbeam::channel::bounded::<()>(1);
        let (ready_tx, ready_rx) = crossbeam::channel::bounded(1);
        let run = run.to_string();
        let starting = |source: Box<dyn std::error::Error + Send + Sync>| WireError::Io {
            service: "data-ready",
            op: "starting the remote waker thread",
            source,
        };
        std::thread::Builder::new()
            .name("remote-waker".into())
            .spawn(move || {
                let Some(bell) = Doorbell::open_reporting(&run, |r| {
                    let _ = ready_tx.send(r);
                }) else {
                    return;
                };
                while rx.recv().is_ok() {
                    bell.ring();
                }
            })
            .map_err(|e| starting(Box::new(e)))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Waker { tx }),
            Ok(Err(e)) => Err(e),
            Err(e) => Err(starting(Box::new(e))),
        }
    }
}

/// The learner's data-ready event, rung from a thread of the learner other than the one
/// that sleeps on it (the remote waker's, the training thread's): it has an iceoryx2 node
/// of its own, because iceoryx2's ports stay on the thread that made them. Open it on the
/// thread that rings it.
pub struct Doorbell {
    notifier: Notifier<Ipc>,
    _service: events::Service,
    _node: Node<Ipc>,
}

impl Doorbell {
    /// Opens run `run`'s data-ready event for ringing, from the calling thread.
    pub fn open(run: &str) -> Result<Self, WireError> {
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(super::error::node_failure)?;
        let service = events::open_data_ready(&node, run)?;
        let notifier = events::notifier(&service, "data-ready")?;
        Ok(Self {
            notifier,
            _service: service,
            _node: node,
        })
    }

    /// Opens the doorbell like [`Self::open`] on a thread started to ring it, and tells
    /// the thread's starter how that went through `report`; None when it failed (the
    /// thread then has nothing to do).
    pub fn open_reporting(run: &str, report: impl FnOnce(Result<(), WireError>)) -> Option<Self> {
        match Self::open(run) {
            Ok(bell) => {
                report(Ok(()));
                Some(bell)
            }
            Err(e) => {
                report(Err(e));
                None
            }
        }
    }

    /// Wakes the learner's sleep on data, or its next one. A failed notification only
    /// delays the learner to its next idle wake-up; nothing is lost.
    pub fn ring(&self) {
        let _ = self.notifier.notify();
    }
}
