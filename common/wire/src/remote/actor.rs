//! An actor's end across hosts: a Zenoh client session connected to the learner's.

use super::super::error::{WireError, remote};
use super::super::messages::{
    BatchHeader, Kind, MAX_ACTORS, SlotCredits, WeightsHeader, node_words,
};
use super::super::transport::{
    self, ActorTransport, BatchSource, Claimed, Credit, Farewell, LinkConfig, LinkError, SlotView,
    WeightsPoll,
};
use super::session::{keys, node_id, open_session};
use super::{RemoteConfig, RunSecret, codec, tls};
use crate::{RecordLayout, Records};
use dqn_nn::QNetwork;
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

/// How long an idle actor sleeps before it looks at signals and the learner again.
const IDLE_WAIT: Duration = Duration::from_millis(100);
/// Pause between two tries to reach the learner.
const RETRY_EVERY: Duration = Duration::from_millis(200);
/// How long a finishing actor waits for the learner to take its last message (the
/// learner waits 5 s for its actors after the stop order).
const LAST_MESSAGE_WAIT: Duration = Duration::from_secs(2);

/// Where a remote actor connects and how patient it is.
#[derive(Debug, Clone, PartialEq)]
pub struct RemoteActorConfig {
    /// Run, slot, batch size, env and time budgets, as for a local actor.
    pub link: LinkConfig,
    /// The learner's endpoint and the lease.
    pub remote: RemoteConfig,
}

/// What the learner's messages left for the actor, written by Zenoh's threads.
#[derive(Debug, Default)]
struct Inbox {
    /// The newest credits' header and this slot's part.
    credits: Option<SlotCredits>,
    /// The newest weights (highest version), header and parameters.
    weights: Option<(WeightsHeader, Vec<f32>)>,
    /// Set when newer weights arrived since the actor last looked.
    fresh_weights: bool,
    learner_seen: bool,
    learner_gone: bool,
    /// The first message from the learner that was no message (bytes of another layout).
    bad: Option<String>,
}

impl Inbox {
    fn take_weights(&mut self, h: WeightsHeader, params: Vec<f32>) {
        if self
            .weights
            .as_ref()
            .is_none_or(|(old, _)| h.version > old.version)
        {
            self.weights = Some((h, params));
            self.fresh_weights = true;
        }
    }
}

/// The inbox and the condition its writers signal.
#[derive(Debug, Default)]
struct Shared {
    inbox: Mutex<Inbox>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inbox> {
        self.inbox.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Changes the inbox and wakes the actor.
    fn update(&self, f: impl FnOnce(&mut Inbox)) {
        f(&mut self.lock());
        self.changed.notify_all();
    }

    /// Sleeps until the inbox changes or [`IDLE_WAIT`] passes.
    fn sleep(&self) {
        let guard = self.lock();
        let _ = self.changed.wait_timeout(guard, IDLE_WAIT);
    }

    fn weights_bytes(&self, bytes: &[u8]) {
        let mut params = Vec::new();
        match codec::decode_weights(bytes, &mut params) {
            Ok(h) => self.update(|i| i.take_weights(h, params)),
            Err(e) => self.update(|i| {
                i.bad
                    .get_or_insert(format!("weights from the learner: {e}"));
            }),
        }
    }
}

/// The open Zenoh session of one remote actor.
pub struct RemoteActorLink {
    shared: Arc<Shared>,
    batches: Publisher<'static>,
    matched: Arc<AtomicBool>,
    slot: Cell<SlotView>,
    /// One batch's records, reused from batch to batch.
    records: std::cell::RefCell<Records>,
    index: usize,
    run: String,
    env: dqn_env::EnvId,
    endpoint: String,
    connect_timeout: Duration,
    lease: Duration,
    node_id: u128,
    secret: RunSecret,
    _token: LivelinessToken,
    session: zenoh::Session,
}

impl std::fmt::Debug for RemoteActorLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteActorLink")
            .field("run", &self.run)
            .field("index", &self.index)
            .field("endpoint", &self.endpoint)
            .finish()
    }
}

/// Opens a session to the learner, trying again until the connect timeout (a learner
/// that starts a little later is found) or a signal.
fn reach(cfg: &RemoteActorConfig, start: Instant) -> Result<zenoh::Session, LinkError> {
    let warnings = tls::zenoh_warnings();
    loop {
        match open_session(&cfg.remote, false, None) {
            Ok(session) => return Ok(session),
            Err(e) => {
                if dqn_os::signal::termination_requested() {
                    return Err(LinkError::Interrupted);
                }
                let left = cfg.link.connect_timeout.saturating_sub(start.elapsed());
                if left.is_zero() {
                    return Err(LinkError::NoLearner {
                        run: cfg.link.run.clone(),
                        secs: start.elapsed().as_secs_f64(),
                        detail: match e {
                            WireError::Session { source, .. } => {
                                let why = warnings
                                    .and_then(tls::ZenohWarnings::last_connect_failure)
                                    .unwrap_or_else(|| source.to_string());
                                format!(
                                    "nothing answers at {} ({why}); {}",
                                    cfg.remote.endpoint,
                                    refusal_hint(&cfg.remote.endpoint)
                                )
                            }
                            other => other.to_string(),
                        },
                    });
                }
                std::thread::sleep(RETRY_EVERY.min(left));
            }
        }
    }
}

/// What a learner that refuses the connection may be refusing.
fn refusal_hint(endpoint: &str) -> &'static str {
    if endpoint.starts_with("quic/") {
        "a learner there refuses this actor unless its --tls-ca signed this actor's --tls-cert, and this actor's --tls-ca must have signed the learner's certificate, which must name the host of --connect"
    } else {
        "a learner that listens on quic/ refuses tcp/: connect with quic/ and --tls-ca, --tls-cert, --tls-key"
    }
}

impl RemoteActorLink {
    /// Connects to the learner of `cfg.link.run` at `cfg.remote.endpoint`, waiting up to
    /// the connect timeout for it to answer and for its liveliness token.
    pub fn connect(cfg: &RemoteActorConfig) -> Result<Self, LinkError> {
        let link = &cfg.link;
        super::super::validate_run_id(&link.run).map_err(WireError::from)?;
        if link.index as usize >= MAX_ACTORS {
            return Err(LinkError::BadIndex(link.index));
        }
        let start = Instant::now();
        let session = reach(cfg, start)?;
        let run = link.run.as_str();
        let shared = Arc::new(Shared::default());

        let on_learner = Arc::clone(&shared);
        let key = keys::learner_alive(run);
        session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .callback(move |sample| {
                let put = sample.kind() == SampleKind::Put;
                on_learner.update(|i| {
                    i.learner_seen |= put;
                    i.learner_gone = !put;
                });
            })
            .background()
            .wait()
            .map_err(remote("subscribing to liveliness", key))?;
        let on_credits = Arc::clone(&shared);
        let key = keys::credits(run);
        let index = link.index as usize;
        session
            .declare_subscriber(&key)
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                match codec::decode_credits(&bytes) {
                    Ok(c) => on_credits.update(|i| i.credits = Some(c.of_slot(index))),
                    Err(e) => on_credits.update(|i| {
                        i.bad
                            .get_or_insert(format!("credits from the learner: {e}"));
                    }),
                }
            })
            .background()
            .wait()
            .map_err(remote("subscribing", key))?;
        let on_weights = Arc::clone(&shared);
        let key = keys::weights(run);
        session
            .declare_subscriber(&key)
            .callback(move |sample| on_weights.weights_bytes(&sample.payload().to_bytes()))
            .background()
            .wait()
            .map_err(remote("subscribing", key))?;
        let key = keys::batches(run, link.index);
        let batches = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(remote("declaring the publisher", key.clone()))?;
        let matched = Arc::new(AtomicBool::new(false));
        let seen = Arc::clone(&matched);
        batches
            .matching_listener()
            .callback(move |status| seen.store(status.matching(), Ordering::Relaxed))
            .background()
            .wait()
            .map_err(remote("listening for matching subscribers", key))?;
        let node = node_id(&session);
        let key = keys::actor_alive(run, node);
        let token = session
            .liveliness()
            .declare_token(&key)
            .wait()
            .map_err(remote("declaring the liveliness token", key))?;
        let layout = RecordLayout::of_env(link.env)
            .map_err(|e| LinkError::Incompatible(format!("this actor's env: {e}")))?;
        let this = Self {
            shared,
            batches,
            matched,
            slot: Cell::new(SlotView::default()),
            records: std::cell::RefCell::new(Records::with_capacity(layout, link.batch_size)),
            index: link.index as usize,
            run: link.run.clone(),
            env: link.env,
            endpoint: cfg.remote.endpoint.clone(),
            connect_timeout: link.connect_timeout,
            lease: cfg.remote.lease,
            node_id: node,
            secret: cfg.remote.secret.clone(),
            _token: token,
            session,
        };
        this.await_learner(start)?;
        Ok(this)
    }

    /// Waits for the learner's liveliness token and its subscriber of this actor's
    /// batches: a Zenoh peer at the endpoint that is no learner of this run is not one
    /// to join, and a message sent before the subscriber is known would go nowhere.
    fn await_learner(&self, start: Instant) -> Result<(), LinkError> {
        loop {
            if self.shared.lock().learner_seen && self.matched.load(Ordering::Relaxed) {
                return Ok(());
            }
            if dqn_os::signal::termination_requested() {
                return Err(LinkError::Interrupted);
            }
            if start.elapsed() >= self.connect_timeout {
                return Err(LinkError::NoLearner {
                    run: self.run.clone(),
                    secs: start.elapsed().as_secs_f64(),
                    detail: format!(
                        "{} answers, but no learner of run '{}' is there",
                        self.endpoint, self.run
                    ),
                });
            }
            self.shared.sleep();
        }
    }

    /// Asks the learner's queryable for its latest weights (a late joiner's first).
    fn query_weights(&self, budget: Duration) -> Result<(), LinkError> {
        let key = keys::weights(&self.run);
        let replies = self
            .session
            .get(&key)
            .timeout(budget.max(Duration::from_millis(10)))
            .wait()
            .map_err(remote("querying", key))?;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                self.shared.weights_bytes(&sample.payload().to_bytes());
            }
        }
        Ok(())
    }

    /// Waits, at most [`LAST_MESSAGE_WAIT`], until the learner's credits show this slot
    /// freed (it took the last message) or the learner is gone. Closing the session at
    /// once could lose the last message: a QUIC link writes each priority on a stream of
    /// its own and drops what it has not delivered when it closes.
    fn await_release(&self) {
        let start = Instant::now();
        while start.elapsed() < LAST_MESSAGE_WAIT {
            let released = self.newest_credits().is_err() || !self.slot.get().held_by(self.node_id);
            if released || self.check_alive().is_err() {
                return;
            }
            self.shared.sleep();
        }
    }

    /// The newest credits, checked, applied to this slot's view.
    fn newest_credits(&self) -> Result<Option<SlotCredits>, LinkError> {
        let newest = {
            let mut inbox = self.shared.lock();
            if let Some(bad) = &inbox.bad {
                return Err(LinkError::Incompatible(bad.clone()));
            }
            inbox.credits.take()
        };
        if let Some(c) = &newest {
            transport::check_credits_layout(&c.header)?;
            let mut view = self.slot.get();
            view.apply(c);
            self.slot.set(view);
        }
        Ok(newest)
    }
}

impl ActorTransport for RemoteActorLink {
    fn node_id(&self) -> u128 {
        self.node_id
    }

    /// Fails once the learner's liveliness token disappeared.
    fn check_alive(&self) -> Result<(), LinkError> {
        if self.shared.lock().learner_gone {
            return Err(LinkError::LearnerGone(format!(
                "its liveliness token at {} disappeared (the learner exited, its host went down, or the link was cut for longer than the {:.1} s lease)",
                self.endpoint,
                self.lease.as_secs_f64()
            )));
        }
        Ok(())
    }

    fn wait_for_weights(&self, net: &mut QNetwork) -> Result<WeightsHeader, LinkError> {
        let start = Instant::now();
        loop {
            self.query_weights(
                self.connect_timeout
                    .saturating_sub(start.elapsed())
                    .min(RETRY_EVERY),
            )?;
            match self.poll_weights(net, 0)? {
                WeightsPoll::Applied(h) => return Ok(h),
                WeightsPoll::Stop => {
                    return Err(LinkError::LearnerGone(format!(
                        "run '{}' was stopping when this actor joined",
                        self.run
                    )));
                }
                WeightsPoll::Unchanged if start.elapsed() >= self.connect_timeout => {
                    return Err(LinkError::NoLearner {
                        run: self.run.clone(),
                        secs: start.elapsed().as_secs_f64(),
                        detail: "no weights published".into(),
                    });
                }
                WeightsPoll::Unchanged => self.check_learner()?,
            }
        }
    }

    fn claim(
        &self,
        generation: u32,
        batch_size: usize,
        net: &dqn_nn::NetShape,
    ) -> Result<Claimed, LinkError> {
        let who = transport::Claimant {
            run: &self.run,
            index: self.index,
            env: self.env,
            timeout: self.connect_timeout,
            generation,
            batch_size,
            net,
        };
        transport::claim_slot(
            self,
            &who,
            || self.newest_credits(),
            || {
                self.shared.sleep();
                Ok(())
            },
        )
    }

    fn wait_for_credit(&self, seq: u64) -> Result<Credit, LinkError> {
        loop {
            self.newest_credits()?;
            if let Some(answer) = self.slot.get().credit(seq, self.node_id, self.index) {
                return answer;
            }
            self.check_learner()?;
            self.shared.sleep();
        }
    }

    fn poll_weights(&self, net: &mut QNetwork, current: u64) -> Result<WeightsPoll, LinkError> {
        let newest = {
            let mut inbox = self.shared.lock();
            if let Some(bad) = &inbox.bad {
                return Err(LinkError::Incompatible(bad.clone()));
            }
            if !std::mem::take(&mut inbox.fresh_weights) {
                return Ok(WeightsPoll::Unchanged);
            }
            inbox.weights.clone()
        };
        let Some((h, params)) = newest else {
            return Ok(WeightsPoll::Unchanged);
        };
        transport::check_weights(&h, &self.run, self.env)?;
        transport::apply_weights(&h, &params, net, current)
    }

    /// Collects `count` records from `source`, completes and stamps the header, and
    /// publishes header and records as one message (reliable, blocking under
    /// congestion: a batch is never dropped on the way).
    fn send_batch(
        &self,
        count: usize,
        header: &mut BatchHeader,
        source: &mut dyn BatchSource,
    ) -> Result<bool, LinkError> {
        let mut records = self.records.borrow_mut();
        records.fill_with(count, |out| source.next(out));
        source.finish(header);
        header.node = node_words(self.node_id);
        let mut bytes = codec::encode_batch(header, records.as_slice());
        self.secret.seal(&mut bytes);
        if let Err(e) = self.batches.put(bytes).wait() {
            self.check_alive()?;
            return Err(WireError::Remote {
                op: "publishing",
                key: self.batches.key_expr().to_string(),
                source: e,
            }
            .into());
        }
        Ok(self.matched.load(Ordering::Relaxed))
    }

    fn send_last(&self, header: &BatchHeader) -> Result<(), LinkError> {
        let mut header = *header;
        header.kind = Kind::Last as u32;
        self.send_batch(0, &mut header, &mut Farewell)?;
        self.await_release();
        self.session
            .close()
            .wait()
            .map_err(remote("closing the session", self.endpoint.clone()))?;
        Ok(())
    }
}
