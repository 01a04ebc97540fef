//! The run's five iceoryx2 services: their names, their settings (defined here once, for
//! both sides), and the constructors of each role's port, named as iceoryx2 names its
//! examples (`transitions::publisher` is the actor's end, `transitions::subscriber` the
//! learner's).
//!
//! | service | pattern | direction | settings |
//! |---|---|---|---|
//! | `dqn/<run>/transitions` | publish-subscribe `[f32]` (records of the run's width, payload aligned to 64 bytes) + [`BatchHeader`] | actors -> learner | 1 subscriber, one publisher per actor slot, queue of `queue_depth` batches, no history, no overflow (a full queue makes the sender wait) |
//! | `dqn/<run>/weights` | publish-subscribe `[f32]` + [`WeightsHeader`] | learner -> actors | 1 publisher, history 1 and overflow: latest value wins, late joiners get it |
//! | `dqn/<run>/credits` | publish-subscribe [`Credits`] | learner -> actors | like weights |
//! | `dqn/<run>/data-ready` | event | actors -> learner | wakes the learner after a send |
//! | `dqn/<run>/credits-ready/<slot>` | event, one per slot | learner -> one slot's actor | wakes the actor of a slot whose credit, ownership or refusal changed (all of them for the stop order); weights wake nobody: an actor takes the newest when it starts a batch |

use super::error::{WireError, io, port};
use super::messages::{BatchHeader, CreditsHeader, SlotCredit, WeightsHeader};
use crate::RecordLayout;
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use std::time::Duration;

/// The iceoryx2 service flavour: inter-process, shared memory.
pub type Ipc = ipc::Service;

/// What the learner decides about a run's services when it creates them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Settings {
    /// Actor slots (publishers of transitions, subscribers of weights and credits).
    pub max_actors: usize,
    /// Batches the learner's queue holds before senders wait.
    pub queue_depth: usize,
    /// Length of the flat weights vector.
    pub num_params: usize,
    /// The run's environment, announced with every weights broadcast.
    pub env: dqn_env::EnvId,
    /// The run's records (its env's observation width): what a batch's payload holds.
    pub layout: RecordLayout,
}

impl Settings {
    /// Nodes that may open a shared service at once: the learner, its remote waker and
    /// its training thread, every slot's actor, and a few claimants that come to be
    /// refused (iceoryx2's default of 20 would keep the 20th actor out).
    fn max_nodes(&self) -> usize {
        self.max_actors + events::SLOT_LISTENERS + 3
    }
}

/// iceoryx2's defaults that size a publisher's data segment (its config's
/// `subscriber-max-borrowed-samples` and `publisher-max-loaned-samples`).
const BORROWED_PER_SUBSCRIBER: usize = 2;
const LOANED_PER_PUBLISHER: usize = 2;
/// Bytes of iceoryx2's own header in front of every sample, rounded up.
const SAMPLE_HEADER: usize = 64;
/// Bytes of a service's management segments (its dynamic config, port lists, event
/// ids), rounded up: iceoryx2 keeps them in shared memory beside the data.
const SERVICE_OVERHEAD: u64 = 64 * 1024;

/// The shared memory (under `/dev/shm`) a run's services take once every port exists and
/// every sample has been written: iceoryx2 maps its segments sparse, so a full `/dev/shm`
/// shows only as a SIGBUS at the first write past what it can back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SharedMemory {
    /// The learner's own publishers (weights, credits) and the services' management.
    pub learner: u64,
    /// One actor's publisher of transition batches.
    pub per_actor: u64,
}

impl SharedMemory {
    /// The whole run's, with `actors` actors on this host.
    pub fn total(&self, actors: usize) -> u64 {
        self.learner
            .saturating_add(self.per_actor.saturating_mul(actors as u64))
    }
}

/// Bytes of a publisher's data segment: its samples (what its subscribers may queue and
/// borrow, its history, its own loans) of `sample` bytes each, each behind iceoryx2's
/// header, rounded up to whole pages.
fn data_segment(subscribers: usize, buffer: usize, history: usize, sample: usize) -> u64 {
    let samples = subscribers * (buffer + BORROWED_PER_SUBSCRIBER) + history + LOANED_PER_PUBLISHER;
    let chunk = (SAMPLE_HEADER + sample).next_multiple_of(64) as u64;
    (chunk * samples as u64).next_multiple_of(4096)
}

impl Settings {
    /// What the run's services take in shared memory with batches of `batch` records
    /// (an estimate from iceoryx2's sizing rules, on the high side).
    pub fn shared_memory(&self, batch: usize) -> SharedMemory {
        let weights = data_segment(
            self.max_actors,
            1,
            1,
            std::mem::size_of::<WeightsHeader>() + 4 * self.num_params,
        );
        let credits = data_segment(
            self.max_actors,
            1,
            1,
            std::mem::size_of::<CreditsHeader>()
                + self.max_actors * std::mem::size_of::<SlotCredit>(),
        );
        let services = 4 + self.max_actors as u64;
        SharedMemory {
            learner: weights + credits + SERVICE_OVERHEAD * services,
            per_actor: data_segment(
                1,
                self.queue_depth,
                0,
                (std::mem::size_of::<BatchHeader>() + RECORD_ALIGN.value())
                    .saturating_add(batch.saturating_mul(self.layout.bytes())),
            ),
        }
    }
}

/// Bytes free for shared memory on this host: what an unprivileged writer may still take
/// under `/dev/shm`, where iceoryx2's segments live.
pub fn shared_memory_free() -> std::io::Result<u64> {
    let path = c"/dev/shm";
    // SAFETY: statvfs writes into the zeroed struct it is given; the path is a valid C
    // string.
    let st = unsafe {
        let mut st: libc::statvfs = std::mem::zeroed();
        if libc::statvfs(path.as_ptr(), &mut st) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        st
    };
    Ok((st.f_bavail as u64).saturating_mul(st.f_frsize as u64))
}

fn name(service: &'static str, run: &str, suffix: &str) -> Result<ServiceName, WireError> {
    ServiceName::new(&format!("dqn/{run}/{suffix}")).map_err(io(service, "naming"))
}

fn created<E: std::error::Error + Send + Sync + 'static>(
    service: &'static str,
    run: &str,
) -> impl FnOnce(E) -> WireError {
    let run = run.to_string();
    move |e| WireError::Create {
        service,
        run,
        source: Box::new(e),
    }
}

/// Bytes a batch's records are aligned to in shared memory (the service's payload
/// alignment): whole cache lines, as replay holds them.
const RECORD_ALIGN: Alignment = Alignment::ALIGN_64;

/// Transition batches, actors -> learner: records of the run's width.
pub mod transitions {
    use super::*;

    const SERVICE: &str = "transitions";

    /// The service handle.
    pub type Service = publish_subscribe::PortFactory<Ipc, [f32], BatchHeader>;
    /// The actor's end.
    pub type Sender = Publisher<Ipc, [f32], BatchHeader>;
    /// The learner's end.
    pub type Receiver = Subscriber<Ipc, [f32], BatchHeader>;

    /// Creates the service of run `run` (the learner does, once).
    pub fn create(node: &Node<Ipc>, run: &str, s: &Settings) -> Result<Service, WireError> {
        node.service_builder(&name(SERVICE, run, "transitions")?)
            .publish_subscribe::<[f32]>()
            .payload_alignment(RECORD_ALIGN)
            .user_header::<BatchHeader>()
            .max_publishers(s.max_actors)
            .max_subscribers(1)
            .max_nodes(s.max_nodes())
            .subscriber_max_buffer_size(s.queue_depth)
            .history_size(0)
            .enable_safe_overflow(false)
            .create()
            .map_err(created(SERVICE, run))
    }

    /// Opens the existing service of run `run` (an actor does).
    pub fn open(node: &Node<Ipc>, run: &str) -> Result<Service, WireError> {
        node.service_builder(&name(SERVICE, run, "transitions")?)
            .publish_subscribe::<[f32]>()
            .user_header::<BatchHeader>()
            .open()
            .map_err(io(SERVICE, "opening"))
    }

    /// An actor's publisher of batches of up to `batch` records of `layout`. A full learner queue
    /// makes a send retry (yielding, then sleeping briefly: on 2 cores a spinning sender
    /// starves the learner it waits for); after `timeout` it fails once `go_on` says the
    /// learner is gone (or the actor must stop), and retries on while it lives.
    pub fn publisher(
        service: &Service,
        batch: usize,
        layout: RecordLayout,
        timeout: Duration,
        go_on: impl Fn() -> bool + Send + 'static,
    ) -> Result<Sender, WireError> {
        service
            .publisher_builder()
            .initial_max_slice_len(batch.saturating_mul(layout.stride()))
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                if info.elapsed_time >= timeout
                    && info.retries.is_multiple_of(LIVENESS_EVERY)
                    && !go_on()
                {
                    BackpressureAction::DiscardDataAndFail
                } else {
                    if info.retries < YIELDS_BEFORE_SLEEP {
                        std::thread::yield_now();
                    } else {
                        std::thread::sleep(RETRY_SLEEP);
                    }
                    BackpressureAction::Retry
                }
            })
            .create()
            .map_err(port(SERVICE, "publisher"))
    }

    /// The learner's subscriber, queueing up to `queue_depth` batches.
    pub fn subscriber(service: &Service, queue_depth: usize) -> Result<Receiver, WireError> {
        service
            .subscriber_builder()
            .buffer_size(queue_depth)
            .create()
            .map_err(port(SERVICE, "subscriber"))
    }

    /// Retries of a full queue that only yield the core before sleeping between retries.
    const YIELDS_BEFORE_SLEEP: u64 = 64;
    /// Sleep between retries once yielding has not freed the queue.
    const RETRY_SLEEP: Duration = Duration::from_micros(50);
    /// Retries between looks at the learner's liveness once the timeout has passed.
    const LIVENESS_EVERY: u64 = 256;
}

/// Weights, learner -> actors: the latest version wins.
pub mod weights {
    use super::*;

    const SERVICE: &str = "weights";

    /// The service handle.
    pub type Service = publish_subscribe::PortFactory<Ipc, [f32], WeightsHeader>;
    /// The learner's end.
    pub type Sender = Publisher<Ipc, [f32], WeightsHeader>;
    /// An actor's end.
    pub type Receiver = Subscriber<Ipc, [f32], WeightsHeader>;

    /// Creates the service of run `run`.
    pub fn create(node: &Node<Ipc>, run: &str, s: &Settings) -> Result<Service, WireError> {
        node.service_builder(&name(SERVICE, run, "weights")?)
            .publish_subscribe::<[f32]>()
            .user_header::<WeightsHeader>()
            .max_publishers(1)
            .max_subscribers(s.max_actors)
            .max_nodes(s.max_nodes())
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .create()
            .map_err(created(SERVICE, run))
    }

    /// Opens the existing service of run `run`.
    pub fn open(node: &Node<Ipc>, run: &str) -> Result<Service, WireError> {
        node.service_builder(&name(SERVICE, run, "weights")?)
            .publish_subscribe::<[f32]>()
            .user_header::<WeightsHeader>()
            .open()
            .map_err(io(SERVICE, "opening"))
    }

    /// The learner's publisher of `num_params` weights.
    pub fn publisher(service: &Service, num_params: usize) -> Result<Sender, WireError> {
        service
            .publisher_builder()
            .initial_max_slice_len(num_params)
            .create()
            .map_err(port(SERVICE, "publisher"))
    }

    /// An actor's subscriber.
    pub fn subscriber(service: &Service) -> Result<Receiver, WireError> {
        service
            .subscriber_builder()
            .create()
            .map_err(port(SERVICE, "subscriber"))
    }
}

/// Credits, learner -> actors: the latest grant wins.
pub mod credits {
    use super::*;

    const SERVICE: &str = "credits";

    /// The service handle.
    pub type Service = publish_subscribe::PortFactory<Ipc, [SlotCredit], CreditsHeader>;
    /// The learner's end.
    pub type Sender = Publisher<Ipc, [SlotCredit], CreditsHeader>;
    /// An actor's end.
    pub type Receiver = Subscriber<Ipc, [SlotCredit], CreditsHeader>;

    /// Creates the service of run `run`.
    pub fn create(node: &Node<Ipc>, run: &str, s: &Settings) -> Result<Service, WireError> {
        node.service_builder(&name(SERVICE, run, "credits")?)
            .publish_subscribe::<[SlotCredit]>()
            .user_header::<CreditsHeader>()
            .max_publishers(1)
            .max_subscribers(s.max_actors)
            .max_nodes(s.max_nodes())
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .create()
            .map_err(created(SERVICE, run))
    }

    /// Opens the existing service of run `run`.
    pub fn open(node: &Node<Ipc>, run: &str) -> Result<Service, WireError> {
        node.service_builder(&name(SERVICE, run, "credits")?)
            .publish_subscribe::<[SlotCredit]>()
            .user_header::<CreditsHeader>()
            .open()
            .map_err(io(SERVICE, "opening"))
    }

    /// The learner's publisher, of one credit per slot.
    pub fn publisher(service: &Service, slots: usize) -> Result<Sender, WireError> {
        service
            .publisher_builder()
            .initial_max_slice_len(slots.max(1))
            .create()
            .map_err(port(SERVICE, "publisher"))
    }

    /// An actor's subscriber.
    pub fn subscriber(service: &Service) -> Result<Receiver, WireError> {
        service
            .subscriber_builder()
            .create()
            .map_err(port(SERVICE, "subscriber"))
    }
}

/// The wake-up events: `data-ready` (actors notify the learner after a send) and one
/// `credits-ready/<slot>` per slot (the learner notifies the actor of a slot whose credit,
/// ownership or refusal changed), so that an idle actor is never woken for others.
pub mod events {
    use super::*;

    const DATA: &str = "data-ready";
    const CREDITS: &str = "credits-ready";
    /// Listeners one slot's event allows: its owner and a few claimants contending for it.
    pub const SLOT_LISTENERS: usize = 8;

    /// An event service handle.
    pub type Service = event::PortFactory<Ipc>;

    /// Creates `data-ready` of run `run`: one notifier per actor slot, one listener.
    pub fn create_data_ready(
        node: &Node<Ipc>,
        run: &str,
        s: &Settings,
    ) -> Result<Service, WireError> {
        node.service_builder(&name(DATA, run, DATA)?)
            .event()
            // One per slot, the learner's waker for remote arrivals and its training
            // thread's doorbell.
            .max_notifiers(s.max_actors + 2)
            .max_listeners(1)
            .max_nodes(s.max_nodes())
            .create()
            .map_err(created(DATA, run))
    }

    /// Creates `credits-ready/<slot>` of run `run`: the learner's one notifier and the
    /// listeners of the slot's actor and claimants.
    pub fn create_credits_ready(
        node: &Node<Ipc>,
        run: &str,
        slot: usize,
    ) -> Result<Service, WireError> {
        node.service_builder(&name(CREDITS, run, &format!("{CREDITS}/{slot}"))?)
            .event()
            .max_notifiers(1)
            .max_listeners(SLOT_LISTENERS)
            .max_nodes(SLOT_LISTENERS + 1)
            .create()
            .map_err(created(CREDITS, run))
    }

    /// Opens `data-ready` of run `run`.
    pub fn open_data_ready(node: &Node<Ipc>, run: &str) -> Result<Service, WireError> {
        node.service_builder(&name(DATA, run, DATA)?)
            .event()
            .open()
            .map_err(io(DATA, "opening"))
    }

    /// Opens `credits-ready/<slot>` of run `run`.
    pub fn open_credits_ready(
        node: &Node<Ipc>,
        run: &str,
        slot: usize,
    ) -> Result<Service, WireError> {
        node.service_builder(&name(CREDITS, run, &format!("{CREDITS}/{slot}"))?)
            .event()
            .open()
            .map_err(io(CREDITS, "opening"))
    }

    /// A notifier on `service` (named `what` in errors).
    pub fn notifier(service: &Service, what: &'static str) -> Result<Notifier<Ipc>, WireError> {
        service
            .notifier_builder()
            .create()
            .map_err(port(what, "notifier"))
    }

    /// A listener on `service` (named `what` in errors).
    pub fn listener(service: &Service, what: &'static str) -> Result<Listener<Ipc>, WireError> {
        service
            .listener_builder()
            .create()
            .map_err(port(what, "listener"))
    }
}
