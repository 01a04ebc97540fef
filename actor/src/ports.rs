//! The actor's iceoryx2 ports: transitions out, weights in, a wake-up event for the learner.

use crate::{ActorConfig, ActorError};
use dqn_common::messages::{
    self, BatchHeader, Credits, LAYOUT_VERSION, MAX_ACTORS, WeightsHeader, credits_event_service,
    credits_service, data_event_service, transitions_service, weights_service,
};
use dqn_common::{QNetwork, Transition};
use iceoryx2::node::Node;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

/// Retries of a full learner queue that only yield the core before sleeping between
/// retries: on 2 cores a spinning sender starves the learner it waits for.
const YIELDS_BEFORE_SLEEP: u64 = 64;
/// Sleep between retries once yielding has not freed the queue.
const RETRY_SLEEP: Duration = Duration::from_micros(50);

fn ipc<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> ActorError {
    move |e| ActorError::Ipc {
        what,
        detail: format!("{e:?}"),
    }
}

/// Produces the transitions of one batch, then completes its header once they are written.
pub trait BatchSource {
    /// The next transition of the batch.
    fn next(&mut self) -> Transition;
    /// Fills the header fields known only after the batch (env steps, epsilon, send time).
    fn finish(&mut self, header: &mut BatchHeader);
}

/// What a weights poll found.
pub enum WeightsPoll {
    /// Nothing newer.
    Unchanged,
    /// Newer weights, now loaded.
    Applied(WeightsHeader),
    /// The learner asked the actor to finish.
    Stop,
}

/// The open ports of one actor.
pub struct Ports {
    publisher: Publisher<ipc::Service, [Transition], BatchHeader>,
    weights: Subscriber<ipc::Service, [f32], WeightsHeader>,
    notifier: Notifier<ipc::Service>,
    credits: Subscriber<ipc::Service, Credits, ()>,
    credits_ready: Listener<ipc::Service>,
    granted: std::cell::Cell<u64>,
    index: usize,
    /// The learner's pid, from its weights (0 until the first weights arrive).
    learner_pid: std::cell::Cell<u32>,
    _node: Node<ipc::Service>,
}

impl std::fmt::Debug for Ports {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Ports")
    }
}

/// Retries `open` until it succeeds or `deadline` passes.
fn open_until<T, E: std::fmt::Debug>(
    cfg: &ActorConfig,
    start: Instant,
    what: &str,
    mut open: impl FnMut() -> Result<T, E>,
) -> Result<T, ActorError> {
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) if start.elapsed() >= cfg.connect_timeout => {
                return Err(ActorError::NoLearner {
                    run: cfg.run.clone(),
                    secs: start.elapsed().as_secs_f64(),
                    detail: format!("{what}: {e:?}"),
                });
            }
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

impl Ports {
    /// Opens the learner's services for `cfg.run`, waiting up to `cfg.connect_timeout`.
    pub fn connect(cfg: &ActorConfig) -> Result<Self, ActorError> {
        messages::validate_run_id(&cfg.run).map_err(ActorError::Config)?;
        if cfg.index as usize >= MAX_ACTORS {
            return Err(ActorError::Config(format!(
                "--index {} must be below {MAX_ACTORS}",
                cfg.index
            )));
        }
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(ipc("node"))?;
        let name = |s: String| ServiceName::new(&s).map_err(ipc("service name"));
        let (t_name, w_name, e_name) = (
            name(transitions_service(&cfg.run))?,
            name(weights_service(&cfg.run))?,
            name(data_event_service(&cfg.run))?,
        );
        let start = Instant::now();
        let t_service = open_until(cfg, start, "transitions service", || {
            node.service_builder(&t_name)
                .publish_subscribe::<[Transition]>()
                .user_header::<BatchHeader>()
                .open()
        })?;
        let w_service = open_until(cfg, start, "weights service", || {
            node.service_builder(&w_name)
                .publish_subscribe::<[f32]>()
                .user_header::<WeightsHeader>()
                .open()
        })?;
        let e_service = open_until(cfg, start, "data event service", || {
            node.service_builder(&e_name).event().open()
        })?;
        let c_name = name(credits_service(&cfg.run))?;
        let ce_name = name(credits_event_service(&cfg.run))?;
        let credits = open_until(cfg, start, "credits service", || {
            node.service_builder(&c_name)
                .publish_subscribe::<Credits>()
                .open()
        })?
        .subscriber_builder()
        .create()
        .map_err(ipc("credits subscriber"))?;
        let credits_ready = open_until(cfg, start, "credits event service", || {
            node.service_builder(&ce_name).event().open()
        })?
        .listener_builder()
        .create()
        .map_err(ipc("credits listener"))?;
        let send_timeout = cfg.send_timeout;
        let publisher = t_service
            .publisher_builder()
            .initial_max_slice_len(cfg.batch_size)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                if info.elapsed_time >= send_timeout {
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
            .map_err(ipc("transitions publisher"))?;
        let weights = w_service
            .subscriber_builder()
            .create()
            .map_err(ipc("weights subscriber"))?;
        let notifier = e_service
            .notifier_builder()
            .create()
            .map_err(ipc("data notifier"))?;
        // A publisher delivers nothing until it is connected to the subscriber: wait for
        // the learner's subscriber before the first send.
        open_until(cfg, start, "learner subscriber", || {
            if t_service.dynamic_config().number_of_subscribers() > 0 {
                Ok(())
            } else {
                Err("no subscriber yet")
            }
        })?;
        Ok(Self {
            publisher,
            weights,
            notifier,
            credits,
            credits_ready,
            granted: std::cell::Cell::new(0),
            index: cfg.index as usize,
            learner_pid: std::cell::Cell::new(0),
            _node: node,
        })
    }

    /// Fails once the learner process is gone (known from its weights).
    pub fn check_learner(&self) -> Result<(), ActorError> {
        let pid = self.learner_pid.get();
        if pid != 0 && !messages::process_alive(pid) {
            return Err(ActorError::LearnerGone(format!(
                "learner process {pid} exited"
            )));
        }
        Ok(())
    }

    /// Reads the newest credits; returns how many batches this actor may have sent.
    fn refresh_credits(&self) -> Result<u64, ActorError> {
        while let Some(sample) = self.credits.receive().map_err(ipc("credits receive"))? {
            if sample.layout != LAYOUT_VERSION {
                return Err(ActorError::Incompatible(format!(
                    "learner sends credit layout {}, this actor speaks {LAYOUT_VERSION}",
                    sample.layout
                )));
            }
            self.granted.set(sample.granted[self.index]);
        }
        Ok(self.granted.get())
    }

    /// Waits, asleep on the learner's credits event, until batch `seq` may be produced.
    /// Returns false when new weights or a stop order should be looked at first, so the
    /// caller polls weights between waits.
    pub fn wait_for_credit(&self, seq: u64, timeout: Duration) -> Result<bool, ActorError> {
        let start = Instant::now();
        loop {
            if seq < self.refresh_credits()? {
                return Ok(true);
            }
            if self.weights.has_samples().map_err(ipc("weights poll"))? {
                return Ok(false);
            }
            self.check_learner()?;
            if start.elapsed() >= timeout {
                return Err(ActorError::LearnerGone(
                    "no credit granted within the send timeout".into(),
                ));
            }
            // A signal cutting the sleep short is not a failure: the loop looks again.
            match self
                .credits_ready
                .timed_wait(|_| {}, Duration::from_millis(10))
            {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(ipc("credits wait")(e)),
            }
        }
    }

    /// Blocks until the learner's first weights arrive and loads them.
    pub fn wait_for_weights(
        &self,
        cfg: &ActorConfig,
        net: &mut QNetwork,
    ) -> Result<WeightsHeader, ActorError> {
        let start = Instant::now();
        loop {
            match self.poll_weights(net, 0)? {
                WeightsPoll::Applied(h) => return Ok(h),
                WeightsPoll::Stop => {
                    return Err(ActorError::LearnerGone(format!(
                        "run '{}' was stopping when this actor joined",
                        cfg.run
                    )));
                }
                WeightsPoll::Unchanged if start.elapsed() >= cfg.connect_timeout => {
                    return Err(ActorError::NoLearner {
                        run: cfg.run.clone(),
                        secs: start.elapsed().as_secs_f64(),
                        detail: "no weights published".into(),
                    });
                }
                WeightsPoll::Unchanged => std::thread::sleep(Duration::from_millis(1)),
            }
        }
    }

    /// Loads the newest published weights if they are newer than `current`.
    pub fn poll_weights(
        &self,
        net: &mut QNetwork,
        current: u64,
    ) -> Result<WeightsPoll, ActorError> {
        let mut newest = None;
        while let Some(sample) = self.weights.receive().map_err(ipc("weights receive"))? {
            newest = Some(sample);
        }
        let Some(sample) = newest else {
            return Ok(WeightsPoll::Unchanged);
        };
        let h = *sample.user_header();
        if h.layout != LAYOUT_VERSION {
            return Err(ActorError::Incompatible(format!(
                "learner sends message layout {}, this actor speaks {LAYOUT_VERSION}",
                h.layout
            )));
        }
        self.learner_pid.set(h.learner_pid);
        if h.stop != 0 {
            return Ok(WeightsPoll::Stop);
        }
        if h.version <= current {
            return Ok(WeightsPoll::Unchanged);
        }
        net.load_params(sample.payload())
            .map_err(|e| ActorError::Incompatible(e.to_string()))?;
        Ok(WeightsPoll::Applied(h))
    }

    /// Loans a batch, writes `count` transitions from `source` straight into shared
    /// memory, completes the header, sends it and wakes the learner. Returns false when no
    /// subscriber received it.
    pub fn send_batch(
        &self,
        count: usize,
        header: &mut BatchHeader,
        source: &mut dyn BatchSource,
    ) -> Result<bool, ActorError> {
        let sample = self
            .publisher
            .loan_slice_uninit(count)
            .map_err(ipc("loan"))?;
        let mut sample = sample.write_from_fn(|_| source.next());
        source.finish(header);
        *sample.user_header_mut() = *header;
        let receivers = match sample.send() {
            Ok(n) => n,
            Err(_) => {
                return Err(ActorError::LearnerGone(
                    "its transitions queue stayed full for the send timeout".into(),
                ));
            }
        };
        self.notifier.notify().map_err(ipc("notify"))?;
        Ok(receivers > 0)
    }

    /// Sends the final message: no transitions, `seq` = batches sent.
    pub fn send_last(&self, header: &BatchHeader) -> Result<(), ActorError> {
        let mut header = *header;
        self.send_batch(0, &mut header, &mut Farewell)?;
        Ok(())
    }
}

/// The empty source of the final message.
struct Farewell;

impl BatchSource for Farewell {
    fn next(&mut self) -> Transition {
        Transition::default()
    }
    fn finish(&mut self, header: &mut BatchHeader) {
        header.send_time_ns = dqn_common::clock::monotonic_ns();
    }
}
