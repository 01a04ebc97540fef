//! The learner's end across hosts: a Zenoh session listening for remote actors.

use super::super::error::{Source, WireError, remote};
use super::super::messages::{
    Credits, CreditsHeader, Kind, LAYOUT_VERSION, MAX_ACTORS, WeightsHeader,
};
use super::codec;
use super::secret::{RunSecret, TAG_LEN};
use super::session::{keys, open_session};
use super::tls::{self, HandshakeRefusals};
use super::{ListenLimits, RemoteBatch, RemoteConfig, RemoteMessage, RemoteRefusals};
use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

/// Unauthenticated claims waiting at most, whoever sent them: past this they are only
/// counted, so a peer without the secret cannot fill the queue.
const UNAUTHENTICATED_IN_QUEUE: u32 = 4;
/// Zenoh itself drops received messages this many times the largest allowed (they are
/// not reassembled, so never held in memory; Zenoh does not report them).
const ZENOH_DROPS_BEYOND: usize = 16;

/// Counts of the checks run on Zenoh's threads, before a message is queued.
#[derive(Debug)]
struct GateCounts {
    unauthenticated: AtomicU64,
    oversized: AtomicU64,
    flooded: AtomicU64,
    overflowed: AtomicU64,
    /// Messages of each slot in the queue now.
    queued: [AtomicU32; MAX_ACTORS],
    unauthenticated_queued: AtomicU32,
}

/// What every received message passes before it is queued: its size, its tag, its
/// slot's share of the queue.
struct Gate {
    secret: RunSecret,
    limits: ListenLimits,
    counts: Arc<GateCounts>,
    tx: Sender<RemoteMessage>,
}

/// Takes one of at most `bound` places of `counter`; false when none is free.
fn take_place(counter: &AtomicU32, bound: u32) -> bool {
    counter
        .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
            (n < bound).then_some(n + 1)
        })
        .is_ok()
}

impl Gate {
    fn pass(&self, sealed: &[u8]) {
        let c = &self.counts;
        if sealed.len() > self.limits.max_message() {
            c.oversized.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let Some(bytes) = self.secret.open(sealed) else {
            c.unauthenticated.fetch_add(1, Ordering::Relaxed);
            self.answer_unauthenticated(sealed);
            return;
        };
        let mut words = Vec::new();
        let message = match codec::decode_batch(bytes, self.limits.layout, &mut words) {
            Ok(header) => {
                let slot = header.actor as usize;
                let bound = u32::try_from(self.limits.per_slot).unwrap_or(u32::MAX);
                if slot >= MAX_ACTORS || !take_place(&c.queued[slot], bound) {
                    c.flooded.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                RemoteMessage::Batch(RemoteBatch { header, words })
            }
            Err(e) => RemoteMessage::Malformed(e),
        };
        self.enqueue(message);
    }

    /// Queues a claim without the secret's tag to be refused (a few at most).
    fn answer_unauthenticated(&self, sealed: &[u8]) {
        let c = &self.counts;
        let mut none = Vec::new();
        let unsealed = &sealed[..sealed.len().saturating_sub(TAG_LEN)];
        if let Ok(h) = codec::decode_batch(unsealed, self.limits.layout, &mut none)
            && h.kind() == Some(Kind::Claim)
            && take_place(&c.unauthenticated_queued, UNAUTHENTICATED_IN_QUEUE)
        {
            self.enqueue(RemoteMessage::UnauthenticatedClaim(h));
        }
    }

    /// Never blocks Zenoh's thread: a full queue drops the message and counts it (the
    /// sender's sequence gap shows what was lost).
    fn enqueue(&self, message: RemoteMessage) {
        if let Err(TrySendError::Full(m)) = self.tx.try_send(message) {
            self.counts.overflowed.fetch_add(1, Ordering::Relaxed);
            self.counts.release(&m);
        }
    }
}

impl Default for GateCounts {
    fn default() -> Self {
        Self {
            unauthenticated: AtomicU64::new(0),
            oversized: AtomicU64::new(0),
            flooded: AtomicU64::new(0),
            overflowed: AtomicU64::new(0),
            queued: std::array::from_fn(|_| AtomicU32::new(0)),
            unauthenticated_queued: AtomicU32::new(0),
        }
    }
}

impl GateCounts {
    /// Frees the queue place `message` held.
    fn release(&self, message: &RemoteMessage) {
        let counter = match message {
            RemoteMessage::Batch(b) => &self.queued[b.header.actor as usize],
            RemoteMessage::UnauthenticatedClaim(_) => &self.unauthenticated_queued,
            RemoteMessage::Malformed(_) => return,
        };
        counter.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Remote actors' liveliness, as their tokens say: `None` while a node's token is there,
/// the instant it disappeared once it did. A node never seen is in neither state.
type Liveliness = Arc<Mutex<HashMap<u128, Option<Instant>>>>;

/// The learner's Zenoh session and its declarations for one run.
pub struct RemoteLearnerLink {
    incoming: Receiver<RemoteMessage>,
    counts: Arc<GateCounts>,
    handshakes: Option<&'static HandshakeRefusals>,
    weights: Publisher<'static>,
    credits: Publisher<'static>,
    /// The credits last published, sent again by [`Self::refresh`].
    latest_credits: ZBytes,
    latest_weights: Arc<Mutex<ZBytes>>,
    /// The version of staged weights not yet published.
    unsent: Option<u64>,
    actors: Liveliness,
    endpoint: String,
    _token: LivelinessToken,
    session: zenoh::Session,
}

impl std::fmt::Debug for RemoteLearnerLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteLearnerLink")
            .field("endpoint", &self.endpoint)
            .finish()
    }
}

impl RemoteLearnerLink {
    /// Listens on `cfg.endpoint` for the remote actors of run `run`: at most `queue`
    /// received messages wait for the learner, within `limits`; `wake` is called after
    /// each arrives (it wakes the learner's sleep on local data).
    pub fn listen(
        run: &str,
        cfg: &RemoteConfig,
        queue: usize,
        limits: ListenLimits,
        wake: impl Fn() + Send + Sync + 'static,
    ) -> Result<Self, WireError> {
        super::super::validate_run_id(run)?;
        let handshakes = cfg
            .tls
            .as_ref()
            .and(tls::zenoh_warnings())
            .map(|w| &w.refused);
        let zenoh_limit = limits.max_message().saturating_mul(ZENOH_DROPS_BEYOND);
        let session = open_session(cfg, true, Some(zenoh_limit.max(1 << 20)))?;
        let (tx, incoming) = bounded(queue.max(1));
        let counts = Arc::new(GateCounts::default());
        let gate = Gate {
            secret: cfg.secret.clone(),
            limits,
            counts: Arc::clone(&counts),
            tx,
        };
        let key = keys::all_batches(run);
        session
            .declare_subscriber(&key)
            .callback(move |sample| {
                let payload = sample.payload();
                // Refused by its size before its bytes are copied out of Zenoh's buffers.
                if payload.len() > gate.limits.max_message() {
                    gate.counts.oversized.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                gate.pass(&payload.to_bytes());
                wake();
            })
            .background()
            .wait()
            .map_err(remote("subscribing", key))?;
        let latest_weights = Arc::new(Mutex::new(ZBytes::default()));
        let served = Arc::clone(&latest_weights);
        let key = keys::weights(run);
        session
            .declare_queryable(&key)
            .callback(move |query| {
                let latest = served
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .clone();
                if !latest.is_empty() {
                    // A late joiner that is already gone cannot be answered: nothing to do.
                    let _ = query.reply(query.key_expr().clone(), latest).wait();
                }
            })
            .background()
            .wait()
            .map_err(remote("declaring the queryable", key.clone()))?;
        let weights = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(remote("declaring the publisher", key))?;
        // Credits are latest-wins (each message holds every slot's state): dropped under
        // congestion and sent again by `refresh`, so that a cut link can never block the
        // learner, which serves its local actors meanwhile.
        let key = keys::credits(run);
        let credits = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(remote("declaring the publisher", key))?;
        let actors: Liveliness = Arc::default();
        let seen = Arc::clone(&actors);
        let key = keys::all_actors_alive(run);
        session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .callback(move |sample| {
                if let Some(node) = keys::node_of_token(sample.key_expr().as_str()) {
                    seen.lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .insert(node, (sample.kind() != SampleKind::Put).then(Instant::now));
                }
            })
            .background()
            .wait()
            .map_err(remote("subscribing to liveliness", key))?;
        let key = keys::learner_alive(run);
        let token = session
            .liveliness()
            .declare_token(&key)
            .wait()
            .map_err(remote("declaring the liveliness token", key))?;
        Ok(Self {
            incoming,
            counts,
            handshakes,
            weights,
            credits,
            latest_credits: ZBytes::default(),
            latest_weights,
            unsent: None,
            actors,
            endpoint: cfg.endpoint.clone(),
            _token: token,
            session,
        })
    }

    /// Where the learner listens.
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// The next message from a remote actor, if one arrived.
    #[inline]
    pub fn receive(&self) -> Option<RemoteMessage> {
        let message = self.incoming.try_recv().ok()?;
        self.counts.release(&message);
        Some(message)
    }

    /// What was refused so far before it reached the learner.
    pub fn refusals(&self) -> RemoteRefusals {
        let c = &self.counts;
        RemoteRefusals {
            tls_handshakes: self.handshakes.map(HandshakeRefusals::count),
            first_tls_refusal: self.handshakes.and_then(HandshakeRefusals::first),
            unauthenticated: c.unauthenticated.load(Ordering::Relaxed),
            oversized: c.oversized.load(Ordering::Relaxed),
            flooded: c.flooded.load(Ordering::Relaxed),
            overflowed: c.overflowed.load(Ordering::Relaxed),
        }
    }

    /// Keeps weights (with the header the local transport sent them with, so that both
    /// carry the same version) as the latest: late joiners' queries get them, and
    /// [`Self::send_weights`] publishes them.
    pub fn stage(&mut self, header: &WeightsHeader, params: &[f32]) {
        let bytes = ZBytes::from(codec::encode_weights(header, params));
        *self
            .latest_weights
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = bytes;
        self.unsent = Some(header.version);
    }

    /// Publishes the staged weights unless they were sent; returns the version sent.
    pub fn send_weights(&mut self) -> Result<Option<u64>, WireError> {
        let Some(version) = self.unsent.take() else {
            return Ok(None);
        };
        let bytes = self
            .latest_weights
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone();
        self.weights
            .put(bytes)
            .wait()
            .map_err(remote("publishing", self.weights.key_expr().to_string()))?;
        Ok(Some(version))
    }

    /// True while staged weights wait to be sent.
    pub fn weights_unsent(&self) -> bool {
        self.unsent.is_some()
    }

    /// Publishes the credits (the learner's pid means nothing on another host: it is
    /// left 0 there).
    pub fn grant(&mut self, credits: &Credits) -> Result<(), WireError> {
        let header = CreditsHeader {
            layout: LAYOUT_VERSION,
            learner_pid: 0,
            ..credits.header
        };
        self.latest_credits = ZBytes::from(codec::encode_credits(&header, &credits.slots));
        self.refresh()
    }

    /// Sends the latest credits again: one dropped under congestion is replaced (the
    /// learner calls this every few milliseconds).
    pub fn refresh(&self) -> Result<(), WireError> {
        if self.latest_credits.is_empty() {
            return Ok(());
        }
        self.credits
            .put(self.latest_credits.clone())
            .wait()
            .map_err(remote("publishing", self.credits.key_expr().to_string()))
    }

    /// True once remote node `node` was seen alive and its token has disappeared (its
    /// process died, its host went down, or its link was cut past the lease).
    pub fn is_gone(&self, node: u128) -> bool {
        self.gone_for(node).is_some()
    }

    /// How long ago remote node `node`'s token disappeared, if it did. Zenoh sends the
    /// token's undeclaration ahead of data still queued, and runs the liveliness and data
    /// callbacks apart, so an actor's last message can arrive just after its token is
    /// seen gone: whoever waits for that message gives it a moment.
    pub fn gone_for(&self, node: u128) -> Option<Duration> {
        self.actors
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(&node)
            .copied()
            .flatten()
            .map(|at| at.elapsed())
    }

    /// True while remote node `node`'s token is there.
    pub fn is_alive(&self, node: u128) -> bool {
        self.actors
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(&node)
            == Some(&None)
    }

    /// Closes the session: remote actors see the learner's token disappear at once.
    pub fn close(self) -> Result<(), WireError> {
        self.session
            .close()
            .wait()
            .map_err(|e: Source| WireError::Remote {
                op: "closing the session",
                key: self.endpoint.clone(),
                source: e,
            })
    }
}
