//! The learner's iceoryx2 services and ports for one run.

use dqn_common::messages::{
    BatchHeader, Credits, LAYOUT_VERSION, MAX_ACTORS, WeightsHeader, credits_event_service,
    credits_service, data_event_service, transitions_service, weights_service,
};
use dqn_common::{Transition, clock::monotonic_ns};
use iceoryx2::node::Node;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::time::Duration;

/// One received batch.
pub type BatchSample = Sample<ipc::Service, [Transition], BatchHeader>;

fn ipc_err<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> crate::Error {
    move |e| crate::Error::Ipc(format!("{what}: {e:?}"))
}

fn create_err<E: std::fmt::Debug>(run: &str, what: &'static str) -> impl FnOnce(E) -> crate::Error {
    let run = run.to_string();
    move |e| {
        crate::Error::Ipc(format!(
            "creating the {what} service of run '{run}' failed ({e:?}); is another learner using this run id?"
        ))
    }
}

/// The services the learner creates for a run, and its ends of them.
pub struct LearnerPorts {
    batches: Subscriber<ipc::Service, [Transition], BatchHeader>,
    weights: Publisher<ipc::Service, [f32], WeightsHeader>,
    listener: Listener<ipc::Service>,
    credits: Publisher<ipc::Service, Credits, ()>,
    credits_ready: Notifier<ipc::Service>,
    _transitions: PubSubFactory<ipc::Service, [Transition], BatchHeader>,
    node: Node<ipc::Service>,
    version: u64,
}

impl std::fmt::Debug for LearnerPorts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearnerPorts")
            .field("version", &self.version)
            .finish()
    }
}

impl LearnerPorts {
    /// Creates the run's services. Fails when they already exist: another learner runs
    /// with the same run id.
    pub fn create(
        run: &str,
        max_actors: usize,
        queue_depth: usize,
        num_params: usize,
    ) -> Result<Self, crate::Error> {
        // Dead nodes are cleaned below, explicitly, so that the count can be reported.
        let mut config = iceoryx2::config::Config::global_config().clone();
        config.global.node.cleanup_dead_nodes_on_creation = false;
        let node = NodeBuilder::new()
            .config(&config)
            .create::<ipc::Service>()
            .map_err(ipc_err("node"))?;
        let stale = node.try_cleanup_dead_nodes();
        if stale.cleanups + stale.failed_cleanups > 0 {
            eprintln!(
                "learner: removed the stale shared-memory resources of {} dead iceoryx2 nodes (a crashed earlier run){}",
                stale.cleanups,
                if stale.failed_cleanups > 0 {
                    format!("; {} could not be cleaned", stale.failed_cleanups)
                } else {
                    String::new()
                }
            );
        }
        let name = |s: String| ServiceName::new(&s).map_err(ipc_err("service name"));

        let transitions = node
            .service_builder(&name(transitions_service(run))?)
            .publish_subscribe::<[Transition]>()
            .user_header::<BatchHeader>()
            .max_publishers(max_actors)
            .max_subscribers(1)
            .subscriber_max_buffer_size(queue_depth)
            .history_size(0)
            .enable_safe_overflow(false)
            .create()
            .map_err(create_err(run, "transitions"))?;
        let weights_service = node
            .service_builder(&name(weights_service(run))?)
            .publish_subscribe::<[f32]>()
            .user_header::<WeightsHeader>()
            .max_publishers(1)
            .max_subscribers(max_actors)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .create()
            .map_err(create_err(run, "weights"))?;
        let event = node
            .service_builder(&name(data_event_service(run))?)
            .event()
            .max_notifiers(max_actors)
            .max_listeners(1)
            .create()
            .map_err(create_err(run, "data event"))?;
        let batches = transitions
            .subscriber_builder()
            .buffer_size(queue_depth)
            .create()
            .map_err(ipc_err("transitions subscriber"))?;
        let weights = weights_service
            .publisher_builder()
            .initial_max_slice_len(num_params)
            .create()
            .map_err(ipc_err("weights publisher"))?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(ipc_err("data listener"))?;
        let credits = node
            .service_builder(&name(credits_service(run))?)
            .publish_subscribe::<Credits>()
            .max_publishers(1)
            .max_subscribers(max_actors)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .create()
            .map_err(create_err(run, "credits"))?
            .publisher_builder()
            .create()
            .map_err(ipc_err("credits publisher"))?;
        let credits_ready = node
            .service_builder(&name(credits_event_service(run))?)
            .event()
            .max_notifiers(1)
            .max_listeners(max_actors)
            .create()
            .map_err(create_err(run, "credits event"))?
            .notifier_builder()
            .create()
            .map_err(ipc_err("credits notifier"))?;
        Ok(Self {
            batches,
            weights,
            listener,
            credits,
            credits_ready,
            _transitions: transitions,
            node,
            version: 0,
        })
    }

    /// The next batch, if one is queued.
    #[inline]
    pub fn receive(&self) -> Result<Option<BatchSample>, crate::Error> {
        self.batches.receive().map_err(ipc_err("receive"))
    }

    /// Version of the last weights published (0: none yet).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Publishes `params` as the next weights version (or a stop order), returning it.
    pub fn publish(
        &mut self,
        params: &[f32],
        updates: u64,
        stop: bool,
    ) -> Result<u64, crate::Error> {
        self.version += 1;
        let sample = self
            .weights
            .loan_slice_uninit(params.len())
            .map_err(ipc_err("weights loan"))?;
        let mut sample = sample.write_from_slice(params);
        *sample.user_header_mut() = WeightsHeader {
            layout: LAYOUT_VERSION,
            stop: u32::from(stop),
            learner_pid: std::process::id(),
            reserved: 0,
            version: self.version,
            updates,
            publish_time_ns: monotonic_ns(),
        };
        sample.send().map_err(ipc_err("weights send"))?;
        // Wake actors waiting for credit so they apply the weights now.
        self.credits_ready
            .notify()
            .map_err(ipc_err("credits notify"))?;
        Ok(self.version)
    }

    /// Grants actor `i` permission to have sent `granted[i]` batches, and wakes actors.
    pub fn grant(&self, granted: &[u64; MAX_ACTORS]) -> Result<(), crate::Error> {
        self.credits
            .send_copy(Credits {
                layout: LAYOUT_VERSION,
                reserved: 0,
                granted: *granted,
            })
            .map_err(ipc_err("credits send"))?;
        self.credits_ready
            .notify()
            .map_err(ipc_err("credits notify"))?;
        Ok(())
    }

    /// Delivers the latest weights to actors that joined since the last broadcast.
    pub fn connect_late_joiners(&self) -> Result<(), crate::Error> {
        self.weights
            .update_connections()
            .map_err(ipc_err("weights connections"))?;
        self.credits
            .update_connections()
            .map_err(ipc_err("credits connections"))
    }

    /// Sleeps until an actor signals new data or `timeout` passes; then clears the
    /// signals. Returns false when a termination signal (Ctrl-C, SIGTERM) arrived, which
    /// may also cut the sleep short.
    pub fn wait_for_data(&self, timeout: Duration) -> Result<bool, crate::Error> {
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(crate::Error::Ipc(format!("wait: {e:?}"))),
        }
        Ok(self.node.wait(Duration::ZERO).is_ok())
    }

    /// Removes the resources (ports, queues) of dead iceoryx2 nodes, e.g. a killed actor's,
    /// so that their slots can be reused; returns how many nodes were cleaned.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }

    /// False once a termination signal (Ctrl-C, SIGTERM) arrived.
    pub fn keep_running(&self) -> bool {
        self.node.wait(Duration::ZERO).is_ok()
    }
}
